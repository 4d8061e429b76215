"""Paired comparison of refiners over the same scenes: which one picks more parts, scene by scene.

A ``compare`` campaign picks the same piles with every refiner, so two refiners can be compared
scene by scene (and sweep level by level): A is ahead in a scene when it picked more parts there
than B. Scenes where both picked as many are ties and are dropped, and the exact two-sided sign
test (scipy's ``binomtest``, p = 0.5) gives the chance of a split at least this uneven if neither
refiner were better. This uses the pairing that the per-refiner Wilson intervals ignore, so it
separates refiners that the intervals cannot. Nine refiners make 36 pairs, and up to about two of
them fall below p = 0.05 by chance alone, so every pair also carries Holm's step-down adjustment over
all the campaign's pairs (``p_holm``), which holds the chance of any false call to 0.05.
"""
from __future__ import annotations

from itertools import combinations

from scipy.stats import binomtest


def parts_picked(picks: list[dict]) -> dict[str, dict[tuple, int]]:
    """Successful picks per refiner and scene: {refiner: {(scene_id, sweep_value): count}}."""
    out: dict[str, dict[tuple, int]] = {}
    for p in picks:
        scenes = out.setdefault(p["refiner"], {})
        key = (p["scene_id"], p.get("sweep_value"))
        scenes[key] = scenes.get(key, 0) + int(bool(p["success"]))
    return out


def sign_test_p(ahead: int, behind: int) -> float:
    """Exact two-sided sign test over the untied scenes (1.0 when every scene is a tie)."""
    n = ahead + behind
    return 1.0 if n == 0 else float(binomtest(ahead, n, 0.5).pvalue)


def holm_adjusted(p_values: list[float]) -> list[float]:
    """Holm's step-down adjusted p-values, in the order given: the i-th smallest of m is multiplied
    by m - i + 1, then made non-decreasing in that order and capped at 1."""
    order = sorted(range(len(p_values)), key=lambda i: p_values[i])
    out, running = [1.0] * len(p_values), 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (len(p_values) - rank) * p_values[i]))
        out[i] = running
    return out


def paired_comparison(picks: list[dict]) -> dict[str, dict[str, dict]]:
    """{A: {B: {"scenes", "ahead", "behind", "ties", "parts_per_scene_diff", "p", "p_holm"}}} for
    every ordered pair of refiners, over the scenes both picked (``ahead``: scenes where A picked
    more parts than B; ``parts_per_scene_diff``: mean of A's minus B's parts over those scenes;
    ``p_holm``: ``p`` adjusted over all the unordered pairs)."""
    by = parts_picked(picks)
    out: dict[str, dict[str, dict]] = {r: {} for r in sorted(by)}
    pairs = list(combinations(sorted(by), 2))
    for a, b in pairs:
        shared = set(by[a]) & set(by[b])
        diff = [by[a][s] - by[b][s] for s in shared]
        ahead, behind = sum(d > 0 for d in diff), sum(d < 0 for d in diff)
        p = sign_test_p(ahead, behind)
        mean = sum(diff) / len(diff) if diff else float("nan")
        row = {"scenes": len(shared), "ties": len(shared) - ahead - behind, "p": p}
        out[a][b] = {**row, "ahead": ahead, "behind": behind, "parts_per_scene_diff": mean}
        out[b][a] = {**row, "ahead": behind, "behind": ahead, "parts_per_scene_diff": -mean}
    for (a, b), adjusted in zip(pairs, holm_adjusted([out[a][b]["p"] for a, b in pairs])):
        out[a][b]["p_holm"] = out[b][a]["p_holm"] = adjusted
    return out


def paired_lines(paired: dict[str, dict[str, dict]]) -> list[str]:
    """The unordered pairs of :func:`paired_comparison` as text lines, most significant first: the
    refiner ahead in more scenes named first (then the one with more parts), the scenes it is
    ahead-behind-tied, the mean difference in parts per scene, p and Holm's p ('*' where Holm's
    p < 0.05); a header line first."""
    rows = []
    for a in paired:
        for b, c in paired[a].items():
            lead = (c["ahead"], c["parts_per_scene_diff"], b) > (c["behind"], -c["parts_per_scene_diff"], a)
            if lead:  # each pair once, the leader (more scenes ahead, then more parts) first
                rows.append((c["p"], a, b, c))
    lines = [f"{'paired by scene':36s} {'ahead-behind-tied':>17s} {'parts/scene':>11s} {'p':>7s} {'Holm p':>7s}"]
    for p, a, b, c in sorted(rows, key=lambda r: (r[0], r[1], r[2])):
        mark = " *" if c["p_holm"] < 0.05 else ""
        split = f"{c['ahead']}-{c['behind']}-{c['ties']}"
        lines.append(f"{a + ' vs ' + b:36s} {split:>17s} {c['parts_per_scene_diff'] + 0.0:+11.2f} {p:7.3f} "
                     f"{c['p_holm']:7.3f}{mark}")
    return lines
