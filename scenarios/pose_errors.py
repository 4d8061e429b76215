"""Scoring pose estimates against a BOP dataset's ground truth, and the summary tables.

Matching rule: each estimate is compared with the ground-truth instance of the same object in the
same image whose translation is nearest (BOP results carry no instance index). An estimate for an
object absent from its image is counted as unmatched.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from cell import pose_metrics as pm
from perception.object_model import ObjectModel
from perception.proposals import REPROPOSAL_RE_RAD, REPROPOSAL_TE_M
from scenarios.bop_read import read_json, scene_dirs, scene_meta

OCCUPANCY_BINS = (0.0, 0.3, 0.5, 0.7, 0.8, 0.9, 1.01)
VISIBILITY_BINS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.01)
"""Bands of the matched instance's visible fraction (BOP ``visib_fract``): the paper's Fig. 3c."""
MOST_CONFIDENT = 3
"""Estimates per image in the ``most_confident`` group: what a pick planner, which tries the most
confident candidates first, picks from."""
PRECISE_TE_M, PRECISE_RE_RAD = 0.002, np.radians(2.0)
"""The ``precise_share`` of a group: estimates within 2 mm and 2 degrees."""


@dataclasses.dataclass(frozen=True)
class ScoredEstimate:
    scene_id: int
    im_id: int
    obj_id: int
    family: str
    gt_index: int
    te_m: float
    re_rad: float
    add_m: float
    adds_m: float
    mssd_m: float
    occupancy: float
    visib_fract: float
    """Visible fraction of the matched ground-truth instance (nan without scene_gt_info.json)."""
    reproposal: bool
    score: float
    """The estimate's score column (a refiner's confidence)."""


def load_ground_truth(dataset: Path) -> tuple[dict, dict]:
    """({(scene_id, im_id): [(obj_id, T_cam_part, visib_fract or nan)]}, {scene_id: occupancy or nan})
    from the scene_gt.json and scene_gt_info.json files."""
    gt, occ = {}, {}
    for d in scene_dirs(dataset):
        sid = int(d.name)
        infos = read_json(d / "scene_gt_info.json") if (d / "scene_gt_info.json").exists() else {}
        for im_key, insts in read_json(d / "scene_gt.json").items():
            rows = []
            info = infos.get(im_key, [])
            for k, g in enumerate(insts):
                T = np.eye(4)
                T[:3, :3] = np.array(g["cam_R_m2c"], float).reshape(3, 3)
                T[:3, 3] = np.array(g["cam_t_m2c"], float) * 1e-3
                vis = float(info[k].get("visib_fract", np.nan)) if k < len(info) else np.nan
                rows.append((int(g["obj_id"]), T, vis))
            gt[(sid, int(im_key))] = rows
        occ[sid] = float(scene_meta(d).get("occupancy", np.nan))
    return gt, occ


def score_estimates(estimates, gt: dict, occupancy: dict, models: dict[int, ObjectModel]) -> tuple[list[ScoredEstimate], int]:
    """(scored estimates, number unmatched)."""
    scored, unmatched = [], 0
    for e in estimates:
        cands = [(k, T, v) for k, (obj, T, v) in enumerate(gt.get((e.scene_id, e.im_id), [])) if obj == e.obj_id]
        if not cands:
            unmatched += 1
            continue
        k, T_g, vis = min(cands, key=lambda c: np.linalg.norm(c[1][:3, 3] - e.T_cam_part[:3, 3]))
        m = models[e.obj_id]
        t_err = float(pm.te(e.T_cam_part, T_g, m.discrete, m.axis)[0])
        r_err = float(pm.re(e.T_cam_part, T_g, m.discrete, m.axis)[0])
        scored.append(ScoredEstimate(
            e.scene_id, e.im_id, e.obj_id, m.family, k, t_err, r_err,
            float(pm.add(e.T_cam_part, T_g, m.points_m)[0]), float(pm.adds(e.T_cam_part, T_g, m.points_m)[0]),
            float(pm.mssd(e.T_cam_part, T_g, m.points_m[::4], m.symmetries)[0]),
            occupancy.get(e.scene_id, np.nan), vis, bool(t_err > REPROPOSAL_TE_M or r_err > REPROPOSAL_RE_RAD), float(e.score)))
    return scored, unmatched


def _stats(rows: list[ScoredEstimate]) -> dict:
    if not rows:
        return {"count": 0}
    te = np.array([r.te_m for r in rows]) * 1000
    re = np.degrees([r.re_rad for r in rows])
    ad = np.array([r.adds_m for r in rows]) * 1000
    q = lambda a: {"median": float(np.median(a)), "p90": float(np.percentile(a, 90))}  # noqa: E731
    precise = (te <= PRECISE_TE_M * 1000) & (re <= np.degrees(PRECISE_RE_RAD))
    return {"count": len(rows), "reproposal_share": float(np.mean([r.reproposal for r in rows])),
            "precise_share": float(precise.mean()), "te_mm": q(te), "re_deg": q(re), "adds_mm": q(ad)}


def most_confident(scored: list[ScoredEstimate], per_image: int = MOST_CONFIDENT) -> list[ScoredEstimate]:
    """The ``per_image`` highest-scoring estimates of every image (ties keep the input order)."""
    by_image: dict = {}
    for r in scored:
        by_image.setdefault((r.scene_id, r.im_id), []).append(r)
    return [r for rows in by_image.values() for r in sorted(rows, key=lambda r: -r.score)[:per_image]]


def summarize(scored: list[ScoredEstimate], unmatched: int = 0) -> dict:
    """Counts, re-proposal share, share within 2 mm and 2 degrees, median and 90th percentile of te
    (mm), re (deg), ADD-S (mm): over all estimates, over refinement cases only, over the
    ``MOST_CONFIDENT`` highest-scoring estimates of each image, per family, per occupancy band and per
    band of the instance's visible fraction."""
    out = {"count": len(scored) + unmatched, "matched": len(scored), "unmatched": unmatched,
           "overall": _stats(scored), "refinement_cases": _stats([r for r in scored if not r.reproposal]),
           "most_confident": _stats(most_confident(scored)),
           "by_family": {f: _stats([r for r in scored if r.family == f]) for f in sorted({r.family for r in scored})}}
    out["by_occupancy"] = _bands(scored, "occupancy", OCCUPANCY_BINS)
    out["by_visibility"] = _bands(scored, "visib_fract", VISIBILITY_BINS)
    return out


def _bands(scored: list[ScoredEstimate], field: str, edges: tuple) -> dict:
    """{'lo-hi': stats} of the estimates whose ``field`` lies in [lo, hi), for the non-empty bands."""
    bands = {}
    for lo, hi in zip(edges[:-1], edges[1:]):
        rows = [r for r in scored if lo <= getattr(r, field) < hi]
        if rows:
            bands[f"{lo:.1f}-{min(hi, 1.0):.1f}"] = _stats(rows)
    return bands


def dataset_summary(dataset: Path, estimates, models: dict[int, ObjectModel]) -> dict:
    """:func:`summarize` of ``estimates`` scored against the ground truth of a BOP ``dataset``."""
    gt, occ = load_ground_truth(dataset)
    scored, unmatched = score_estimates(estimates, gt, occ, models)
    return summarize(scored, unmatched)


def format_summary(summary: dict) -> str:
    """Human-readable table of a summary."""
    lines = [f"{summary['count']} estimates, {summary['matched']} matched, {summary['unmatched']} unmatched"]
    header = f"{'group':22s} {'n':>5s} {'reprop':>7s} {'precise':>7s} {'te med':>7s} {'te p90':>7s} {'re med':>7s} {'re p90':>7s} {'ADD-S med':>9s} {'p90':>7s}"
    lines.append(header)

    def row(name, s):
        if not s.get("count"):
            return f"{name:22s} {0:5d}"
        return (f"{name:22s} {s['count']:5d} {s['reproposal_share'] * 100:6.1f}% {s['precise_share'] * 100:6.1f}% "
                f"{s['te_mm']['median']:7.2f} "
                f"{s['te_mm']['p90']:7.2f} {s['re_deg']['median']:7.2f} {s['re_deg']['p90']:7.2f} "
                f"{s['adds_mm']['median']:9.2f} {s['adds_mm']['p90']:7.2f}")

    lines.append(row("overall", summary["overall"]))
    lines.append(row("refinement cases", summary["refinement_cases"]))
    lines.append(row(f"{MOST_CONFIDENT} most confident/image", summary["most_confident"]))
    for f, s in summary["by_family"].items():
        lines.append(row(f"family {f}", s))
    for b, s in summary["by_occupancy"].items():
        lines.append(row(f"occupancy {b}", s))
    for b, s in summary.get("by_visibility", {}).items():
        lines.append(row(f"visible {b}", s))
    lines.append("(te and ADD-S in mm, re in degrees; re-proposal: te > 20 mm or re > 12 deg; precise: te <= 2 mm "
                 "and re <= 2 deg; most confident: the highest scores of each image)")
    return "\n".join(lines)
