"""``binpick report DIR``: the campaign's numbers and figures from its run store only.

Writes ``DIR/report/index.html`` (one page), its PNG figures, and ``DIR/report/summary.json`` with
every number shown, keyed by refiner.
"""
from __future__ import annotations

import html
import json
import math
import statistics
from collections import Counter
from pathlib import Path

import numpy as np

from cell.bin import ZONES
from cell.part_catalog import get_part
from reports.figures import bar_chart, heat_map
from reports.paired import paired_comparison
from scenarios.pick_judge import CAUSES
from scenarios.pose_errors import VISIBILITY_BINS
from scenarios.run_store import RunStore

OCCUPANCY_BINS = (0.0, 0.3, 0.5, 0.7, 0.9, 1.01)
OCCUPANCY_LABELS = ("<30%", "30-50%", "50-70%", "70-90%", ">90%")


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a success share."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = successes / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def _level_order(v) -> tuple:
    """Sweep levels in order: numbers by value, then names (a proposal-source sweep) alphabetically."""
    return (isinstance(v, str), v)


def _median(xs) -> float:
    xs = [x for x in xs if x is not None and not math.isnan(x)]
    return float(statistics.median(xs)) if xs else float("nan")


EXECUTABLE_TE_MM, EXECUTABLE_RE_DEG = 5.0, 10.0
"""A refined pose is executable when a grasp planned on it lands where the judge accepts it: within
5 mm and 10 degrees of the truth (its GRASP_TOL_M and AXIS_TOL_DEG)."""


def _family(part: str) -> str:
    try:
        return get_part(part).family
    except (KeyError, ValueError):
        return "custom"


def _executable_recall(refined: list[tuple]) -> dict:
    """Share of the refined candidates per part family whose pose is executable (Fig. 3d)."""
    by = {}
    for te, re, _, _, part in refined:
        if te is not None and re is not None:
            by.setdefault(_family(part), []).append(te <= EXECUTABLE_TE_MM and re <= EXECUTABLE_RE_DEG)
    return {f: sum(v) / len(v) for f, v in sorted(by.items())}


def refiner_summary(picks: list[dict], refined: list[tuple]) -> dict:
    """Every reported number of one refiner, from its picks and its refined candidates
    (te mm, re deg, ADD-S mm, confidence, part)."""
    n, ok = len(picks), sum(p["success"] for p in picks)
    lo, hi = wilson_interval(ok, n)
    fails = Counter(p["cause"] for p in picks if not p["success"])
    heat = {}
    for z in ZONES:
        heat[z] = {}
        for k, label in enumerate(OCCUPANCY_LABELS):
            cell = [p for p in picks if p["zone"] == z and OCCUPANCY_BINS[k] <= p["occupancy"] < OCCUPANCY_BINS[k + 1]]
            heat[z][label] = {"picks": len(cell),
                              "failure_rate": (sum(not p["success"] for p in cell) / len(cell)) if cell else None}
    calib = []
    for k in range(10):
        b = [p for p in picks if k / 10 <= min(p["confidence"], 0.999999) < (k + 1) / 10]
        calib.append({"confidence_bin": [k / 10, (k + 1) / 10], "picks": len(b),
                      "success": (sum(p["success"] for p in b) / len(b)) if b else None})
    families = sorted({p["family"] for p in picks})
    conf_err = []
    for k in range(10):
        b = [r for r in refined if r[3] is not None and k / 10 <= min(r[3], 0.999999) < (k + 1) / 10]
        conf_err.append({"confidence_bin": [k / 10, (k + 1) / 10], "candidates": len(b),
                         "te_mm_median": _median(r[0] for r in b) if b else None})
    lat = [(p["refine_s"] or 0.0) * 1e3 for p in picks]
    visibility = []
    for v_lo, v_hi in zip(VISIBILITY_BINS[:-1], VISIBILITY_BINS[1:]):
        band = [p for p in picks if p.get("visib_fract") is not None and v_lo <= p["visib_fract"] < v_hi]
        if band:
            k = sum(p["success"] for p in band)
            visibility.append({"visible": [v_lo, min(v_hi, 1.0)], "picks": len(band), "pick_success": k / len(band),
                               "pick_success_ci95": list(wilson_interval(k, len(band)))})
    sweep = []
    for v in sorted({p["sweep_value"] for p in picks if p.get("sweep_value") is not None}, key=_level_order):
        lv = [p for p in picks if p["sweep_value"] == v]
        k = sum(p["success"] for p in lv)
        sweep.append({"value": v, "picks": len(lv), "pick_success": k / len(lv), "pick_success_ci95": list(wilson_interval(k, len(lv)))})
    return {
        "picks": n, "successes": ok, "pick_success": ok / n if n else float("nan"), "pick_success_ci95": [lo, hi],
        "refined_candidates": len(refined),
        "te_mm_median": _median(r[0] for r in refined), "re_deg_median": _median(r[1] for r in refined),
        "adds_mm_median": _median(r[2] for r in refined),
        "refine_ms_median": _median(lat),
        "refine_ms_p10_p90": [float(np.percentile(lat, 10)), float(np.percentile(lat, 90))] if lat else [None, None],
        "failure_causes": {c: fails.get(c, 0) for c in CAUSES},
        "failure_heat_map": heat,
        "confidence_calibration": calib,
        "confidence_vs_te_mm": conf_err,
        "success_by_sweep_level": sweep,
        "success_by_visibility": visibility,
        "success_by_family": {f: sum(p["success"] for p in picks if p["family"] == f) /
                              max(1, sum(p["family"] == f for p in picks)) for f in families},
        "executable_pose_recall_by_family": _executable_recall(refined),
    }


def build_report(out_dir: Path) -> Path:
    """Build ``out_dir/report`` from ``out_dir/campaign.sqlite``; returns the index.html path."""
    store = RunStore(out_dir, create=False)
    try:
        config, picks, code = store.config() or {}, store.picks(), store.code_version()
        scene_codes = store.scene_code_versions()
        refined = store.db.execute("SELECT refiner, te_mm, re_deg, adds_mm, confidence, part FROM candidates WHERE stage='refined' "
                                   "ORDER BY refiner, scene_id, pick_index, key").fetchall()
    finally:
        store.close()
    rep = Path(out_dir) / "report"
    rep.mkdir(parents=True, exist_ok=True)
    refiners = sorted({p["refiner"] for p in picks})
    summary = {"config": config, "code_version": code, "scene_code_versions": scene_codes, "refiners": {},
               "paired": paired_comparison(picks)}
    figures = []
    for r in refiners:
        s = refiner_summary([p for p in picks if p["refiner"] == r], [x[1:] for x in refined if x[0] == r])
        summary["refiners"][r] = s
        vals = np.array([[np.nan if s["failure_heat_map"][z][o]["failure_rate"] is None else s["failure_heat_map"][z][o]["failure_rate"]
                          for o in OCCUPANCY_LABELS] for z in ZONES], float)
        counts = np.array([[s["failure_heat_map"][z][o]["picks"] for o in OCCUPANCY_LABELS] for z in ZONES])
        figures.append(heat_map(rep / f"heat_{r}.png", vals, counts, list(ZONES), list(OCCUPANCY_LABELS),
                                f"{r}: failure rate by zone x occupancy"))
        causes = sorted(((n, c) for c, n in s["failure_causes"].items() if n), reverse=True)
        if causes:
            figures.append(bar_chart(rep / f"causes_{r}.png", [c for _, c in causes], [n for n, _ in causes],
                                     f"{r}: failure causes"))
        bins = [b for b in s["confidence_vs_te_mm"] if b["candidates"]]
        if bins:
            figures.append(bar_chart(rep / f"confidence_error_{r}.png",
                                     [f"conf {b['confidence_bin'][0]:.1f}-{b['confidence_bin'][1]:.1f} (n={b['candidates']})"
                                      for b in bins], [b["te_mm_median"] for b in bins],
                                     f"{r}: median te (mm) by confidence", "{:.1f} mm"))
        cal = [b for b in s["confidence_calibration"] if b["picks"]]
        if cal:
            figures.append(bar_chart(rep / f"calibration_{r}.png",
                                     [f"conf {b['confidence_bin'][0]:.1f}-{b['confidence_bin'][1]:.1f} (n={b['picks']})"
                                      for b in cal], [100 * b["success"] for b in cal],
                                     f"{r}: pick success (%) by confidence (calibration)", "{:.0f} %"))
        if s["success_by_sweep_level"]:
            lv = s["success_by_sweep_level"]
            param = (config.get("sweep") or "sweep level")
            figures.append(bar_chart(rep / f"sweep_{r}.png", [f"{param} = {x['value']:g}" if isinstance(x["value"], float) else f"{param} = {x['value']}" for x in lv],
                                     [100 * x["pick_success"] for x in lv], f"{r}: pick success (%) by {param}, 95 % CI",
                                     "{:.0f} %", [100 * x["pick_success_ci95"][0] for x in lv],
                                     [100 * x["pick_success_ci95"][1] for x in lv]))
        vis = s["success_by_visibility"]
        if vis:
            figures.append(bar_chart(rep / f"visibility_{r}.png",
                                     [f"visible {100 * x['visible'][0]:.0f}-{100 * x['visible'][1]:.0f} % (n={x['picks']})" for x in vis],
                                     [100 * x["pick_success"] for x in vis],
                                     f"{r}: pick success (%) by the target's visible fraction, 95 % CI", "{:.0f} %",
                                     [100 * x["pick_success_ci95"][0] for x in vis],
                                     [100 * x["pick_success_ci95"][1] for x in vis]))
        recall = s["executable_pose_recall_by_family"]
        if recall:
            figures.append(bar_chart(rep / f"recall_{r}.png", list(recall), [100 * v for v in recall.values()],
                                     f"{r}: executable pose recall by part family (%, te <= 5 mm, re <= 10 deg)",
                                     "{:.0f} %"))
        fam = s["success_by_family"]
        if fam:
            figures.append(bar_chart(rep / f"family_{r}.png", list(fam), [100 * v for v in fam.values()],
                                     f"{r}: pick success by part family (%)", "{:.0f} %"))
    if refiners:
        S = summary["refiners"]
        figures.insert(0, bar_chart(rep / "pick_success.png", refiners, [100 * S[r]["pick_success"] for r in refiners],
                                    "pick success (%), 95 % CI", "{:.0f} %",
                                    [100 * S[r]["pick_success_ci95"][0] for r in refiners],
                                    [100 * S[r]["pick_success_ci95"][1] for r in refiners]))
        figures.insert(1, bar_chart(rep / "latency.png", refiners, [S[r]["refine_ms_median"] for r in refiners],
                                    "refinement latency per frame (ms): median, 10-90 %", "{:.1f} ms",
                                    [S[r]["refine_ms_p10_p90"][0] for r in refiners],
                                    [S[r]["refine_ms_p10_p90"][1] for r in refiners]))
    (rep / "summary.json").write_text(json.dumps(summary, indent=1))
    index = rep / "index.html"
    index.write_text(_page(summary, refiners, figures))
    return index


def _page(summary: dict, refiners: list[str], figures: list[Path]) -> str:
    S = summary["refiners"]
    head = "<tr><th>refiner</th><th>te median (mm)</th><th>re median (deg)</th><th>ADD-S median (mm)</th>" \
           "<th>pick success [95 % CI]</th><th>picks</th><th>refine latency median (ms)</th></tr>"
    rows = "".join(
        f"<tr><td>{html.escape(r)}</td><td>{S[r]['te_mm_median']:.2f}</td><td>{S[r]['re_deg_median']:.2f}</td>"
        f"<td>{S[r]['adds_mm_median']:.2f}</td><td>{S[r]['pick_success']:.1%} [{S[r]['pick_success_ci95'][0]:.1%}, "
        f"{S[r]['pick_success_ci95'][1]:.1%}]</td><td>{S[r]['picks']}</td><td>{S[r]['refine_ms_median']:.1f}</td></tr>"
        for r in refiners)
    imgs = "".join(f'<figure><img src="{f.name}" alt="{html.escape(f.stem)}"></figure>' for f in figures)
    paired = _paired_table(summary["paired"], refiners) if len(refiners) > 1 else ""
    cfg = html.escape(json.dumps({**summary["config"], "code_version": summary["code_version"]}, sort_keys=True))
    versions = summary.get("scene_code_versions", {})
    mixed = ("<p><strong>The scenes were picked by more than one code version</strong> (the campaign was resumed "
             "after the code changed), so the refiners' numbers may not be comparable: "
             + html.escape(", ".join(f"{v}: {n} scenes" for v, n in versions.items())) + ".</p>") if len(versions) > 1 else ""
    return ("<!DOCTYPE html><html><head><meta charset='utf-8'><title>binpick campaign report</title>"
            "<style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}"
            "td,th{border:1px solid #bbb;padding:4px 8px;text-align:right}figure{display:inline-block;margin:8px}"
            "</style></head><body><h1>binpick campaign report</h1>"
            f"<p><code>{cfg}</code></p>{mixed}<h2>Table 1: refiners compared</h2><table>{head}{rows}</table>"
            "<p>te / re / ADD-S over every refined candidate; pick success over every pick attempt (one cause per "
            f"failure, see the README).</p>{paired}<h2>Figures</h2>{imgs}<p>Numbers: summary.json.</p></body></html>")


def _paired_table(paired: dict, refiners: list[str]) -> str:
    """Row A, column B: scenes where A picked more parts than B - fewer, the sign test's p and its Holm adjustment."""
    def cell(a, b):
        if a == b:
            return "<td>-</td>"
        c = paired[a][b]
        text = f"{c['ahead']}-{c['behind']} (p {c['p']:.3f}, Holm {c['p_holm']:.3f})"
        return f"<td><b>{text}</b></td>" if c["p_holm"] < 0.05 else f"<td>{text}</td>"
    head = "<tr><th>A \\ B</th>" + "".join(f"<th>{html.escape(b)}</th>" for b in refiners) + "</tr>"
    rows = "".join(f"<tr><th>{html.escape(a)}</th>{''.join(cell(a, b) for b in refiners)}</tr>" for a in refiners)
    return ("<h2>Paired by scene</h2><table>" + head + rows + "</table><p>Scenes where the row's refiner picked more "
            "parts than the column's - fewer (ties left out), the exact two-sided sign test, and its p adjusted over "
            "all the pairs (Holm); bold: adjusted p &lt; 0.05.</p>")
