"""``binpick bench refine``: accuracy per refiner on a dataset's proposals, and latency per batch.

Latency is measured on real candidates of the dataset's first image (repeated to fill a batch of
16 or 64), as the median of ``repeats`` runs, split into crop, features and network for the
learned refiners (ICP, alone or after a network, reports one ``solve`` stage). Wall-clock seconds
on this process's CPU threads (``torch.get_num_threads()``).
"""
from __future__ import annotations

import dataclasses

import statistics
import time
from pathlib import Path

import numpy as np

BATCHES = (16, 64)


def _batch(dataset: Path, estimates, models: dict, size: int, segments=None):
    """(observation, T0 (size, 4, 4), models, segments) from the first image with candidates,
    repeated to ``size`` (segments: a mask or None per candidate, or None)."""
    from scenarios.bop_read import load_frames, scene_dirs
    from scenarios.refine_data import scene_observation

    for d in scene_dirs(dataset):
        for frame in load_frames(d):
            rows = [i for i, e in enumerate(estimates) if (e.scene_id, e.im_id) == (frame.scene_id, frame.im_id)]
            if rows:
                idx = [rows[i] for i in np.arange(size) % len(rows)]
                return (scene_observation(d, frame), np.array([estimates[i].T_cam_part for i in idx]),
                        [models[estimates[i].obj_id] for i in idx],
                        None if segments is None else [segments[i] for i in idx])
    raise ValueError(f"{dataset}: the proposals have no candidates")


def net_latency(net, obs, T0, ms, repeats: int, passes: int = 1, segments=None) -> dict:
    """Median seconds per stage (crop, features, network) and in total for one batch."""
    from refiner.inference import refine_scene

    refine_scene(net, obs, T0, ms, passes=passes, segments=segments)  # warm-up
    # a fresh observation per run: its KD-trees are built inside the timed crop, as in a pick
    runs = [refine_scene(net, dataclasses.replace(obs), T0, ms, passes=passes, segments=segments).seconds
            for _ in range(repeats)]
    out = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    out["total"] = statistics.median(sum(r.values()) for r in runs)
    return out


def _function_latency(refine, obs, T0, ms, repeats: int, segments=None) -> dict:
    """Median seconds of a whole refine function (ICP, or a network followed by ICP) on one batch."""
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        refine(dataclasses.replace(obs), T0, ms, segments)
        times.append(time.perf_counter() - t)
    return {"solve": statistics.median(times), "total": statistics.median(times)}


def bench_refine(dataset: Path, proposals: str, refiners: list[str], repeats: int = 10,
                 sweep: dict | None = None) -> dict:
    """Accuracy summary, latency per batch size (ms) and parameter count per refiner; with ``sweep``
    ({"atoms": [...], "width": [...]}) also the latency and size of every WaveletKAN configuration."""
    import torch

    from perception.object_model import load_bop_models
    from refiner.networks import NetConfig, RefinerNet
    from refiner.registry import learned_base
    from scenarios.bop_results import read_results
    from scenarios.pose_errors import dataset_summary
    from scenarios.proposal_segments import read_segments
    from scenarios.refiner_jobs import dataset_refiner, refine_results

    dataset = Path(dataset)
    models = load_bop_models(dataset)
    csv_path = dataset / "proposals" / f"{proposals}.csv"
    estimates = read_results(csv_path, models.keys())
    segments = read_segments(csv_path, estimates)
    batches = {b: _batch(dataset, estimates, models, b, segments) for b in BATCHES}
    out = {"dataset": str(dataset), "proposals": proposals, "repeats": repeats,
           "torch_threads": torch.get_num_threads(), "cloud_points": len(batches[64][0].points_cam), "refiners": {}}
    for name in refiners:
        refine, net, meta = dataset_refiner(name)
        refined, _ = refine_results(dataset, estimates, refine, models, segments)
        summary = dataset_summary(dataset, refined, models)
        row = {"accuracy": {k: summary[k] for k in ("overall", "refinement_cases", "most_confident")},
               "params": sum(p.numel() for p in net.parameters()) if net is not None else 0, "latency_ms": {}}
        for b, (obs, T0, ms, segs) in batches.items():
            if net is not None and learned_base(name) == name:  # a network alone: split into its stages
                lat = net_latency(net, obs, T0, ms, repeats, segments=segs)
            elif name == "none":
                lat = {"total": 0.0}
            else:  # ICP, alone or after a network
                lat = _function_latency(refine, obs, T0, ms, max(1, repeats // 3), segs)
            row["latency_ms"][str(b)] = {k: v * 1000 for k, v in lat.items()}
        out["refiners"][name] = row
    if sweep:
        obs, T0, ms, segs = batches[64]
        grid = []
        for a in sweep.get("atoms", [4]):
            for w in sweep.get("width", [48]):
                torch.manual_seed(0)
                net = RefinerNet(NetConfig(atoms=int(a), width=int(w))).eval()
                lat = net_latency(net, obs, T0, ms, repeats, segments=segs)
                grid.append({"atoms": int(a), "width": int(w), "params": sum(p.numel() for p in net.parameters()),
                             "latency_ms_64": {k: v * 1000 for k, v in lat.items()}})
        out["sweep"] = grid
    return out


def parse_sweep(items: list[str]) -> dict:
    """``["atoms=1,2,4", "width=32,48"]`` -> {"atoms": [1, 2, 4], "width": [32, 48]}; ValueError names a bad item."""
    out = {}
    for item in items:
        key, _, values = item.partition("=")
        if key not in ("atoms", "width") or not values:
            raise ValueError(f"bad --sweep item {item!r}; use atoms=1,2,4,6,8 and/or width=32,48,64,80")
        try:
            out[key] = [int(v) for v in values.split(",")]
        except ValueError:
            raise ValueError(f"bad --sweep item {item!r}: values must be integers") from None
    return out
