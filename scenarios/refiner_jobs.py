"""Training a refiner on BOP datasets and refining a results CSV with it."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from perception.object_model import load_bop_models
from refiner.inference import DEFAULT_PASSES, applied_correction, refine_scene
from refiner.training import concat_samples, make_samples
from scenarios.bop_read import load_frames, scene_dirs, scene_meta, stored_detector_params
from scenarios.bop_results import Estimate, read_results
from scenarios.proposal_segments import read_segments
from scenarios.refine_data import scene_observation, training_candidates


def build_training_set(datasets: list[Path], seed: int = 0, scenes: slice = slice(None), progress=None) -> tuple[dict, dict]:
    """(samples, provenance) from the scenes of BOP datasets (perturbed + detector refinement cases),
    with each scene's own detector settings (its segmenter's failure rates, the perturbed errors)."""
    parts, prov = [], {"datasets": [], "candidates": 0, "seed": seed}
    for ds in datasets:
        ds = Path(ds)
        models = load_bop_models(ds)
        det_csv = ds / "proposals" / "detector.csv"
        det = read_results(det_csv, models.keys()) if det_csv.exists() else []
        det_masks = read_segments(det_csv, det) if det_csv.exists() else None
        dirs = scene_dirs(ds)[scenes]
        for d in dirs:
            params = stored_detector_params(scene_meta(d))  # the scene's segmenter rates and perturbed errors
            for frame in load_frames(d):
                index = [i for i, e in enumerate(det) if e.scene_id == frame.scene_id and e.im_id == frame.im_id]
                masks = None if det_masks is None else [det_masks[i] for i in index]
                T0, Tg, ms, segs = training_candidates(frame, models, [det[i] for i in index], seed, params,
                                                       detector_masks=masks)
                if len(ms):
                    parts.append(make_samples(scene_observation(d, frame), T0, Tg, ms, seed=frame.scene_id,
                                              segments=segs))
            if progress is not None:
                progress.update(1)
        prov["datasets"].append({"path": str(ds), "scenes": [d.name for d in dirs], "detector_csv": det_csv.exists()})
    data = concat_samples(parts)
    prov["candidates"] = int(data["T0"].shape[0])
    return data, prov


def net_refiner(net, passes: int = DEFAULT_PASSES):
    """A refine function (observation, T0 (B, 4, 4), models, segments) -> (T, confidence, (B, 2)
    residual) of a network; ``segments`` (B list of (H, W) bool masks or None, or None)."""
    def refine(obs, T0, ms, segments=None):
        out = refine_scene(net, obs, T0, ms, passes=passes, segments=segments)
        return out.T_cam_part, out.confidence, out.residual
    return refine


def icp_refiner(obs, T0, ms, segments=None):
    """The ICP baseline as a refine function (residual = the applied correction); a candidate with a
    segment registers only the points in it."""
    from refiner.icp import icp_refine
    from refiner.inputs import in_segment

    keep = None if segments is None else [None if m is None else in_segment(obs, m) for m in segments]
    T, conf = icp_refine(obs.points_cam, T0, ms, keep)
    return T, conf, applied_correction(T0, T)


def polished(refine):
    """``refine`` followed by the ICP baseline from its poses: ICP's poses and confidence, and the
    whole correction from the coarse poses as the residual."""
    def refine_then_icp(obs, T0, ms, segments=None):
        T1, _, _ = refine(obs, T0, ms, segments)
        T, conf, _ = icp_refiner(obs, T1, ms, segments)
        return T, conf, applied_correction(np.asarray(T0, float), T)
    return refine_then_icp


DATASET_REFINERS = ("none", "icp")
"""Refiners without weights for dataset work, besides the learned ones (no ``oracle``: a dataset's
ground truth is what the refiners are scored against)."""


def none_refiner(obs, T0, ms, segments=None):
    """The coarse poses unchanged (confidence 1, zero residual)."""
    return np.array(T0, float), np.ones(len(T0)), np.zeros((len(T0), 2))


def checkpoint_refiner_name(meta: dict, checkpoint: Path) -> str:
    """The name a checkpoint's own network goes by: the refiner it was trained as, else the file's stem."""
    return meta["provenance"].get("refiner", Path(checkpoint).stem)


def dataset_refiner(name: str, checkpoint: Path | None = None, passes: int = DEFAULT_PASSES):
    """(refine function, network or None, metadata) for refiner ``name``: ``none``, ``icp``, a
    learned refiner from ``checkpoint`` or its shipped weights, or one of those followed by ICP
    (``NAME+icp``; the network is then NAME's). Used for datasets and, through
    :class:`scenarios.live_refiner.LiveRefiner`, for pick sessions."""
    from refiner.checkpoint import CheckpointError, load_named
    from refiner.registry import ICP_POLISH, LEARNED, POLISHED, UnknownRefiner, learned_base

    if checkpoint is not None and name in ("none", "icp", "oracle"):
        raise CheckpointError(f"checkpoint {checkpoint}: the refiner '{name}' has no weights to load; give a learned "
                              "refiner (NAME or NAME+icp), or no refiner name to use the checkpoint's own network")
    if name == "none":
        return none_refiner, None, {"sha256": None}
    if name == "icp":
        return icp_refiner, None, {"sha256": None}
    if learned_base(name) is None and checkpoint is None:
        raise UnknownRefiner(name, (*DATASET_REFINERS, *LEARNED, *POLISHED))
    if name.endswith(ICP_POLISH):
        refine, net, meta = dataset_refiner(name[: -len(ICP_POLISH)], checkpoint, passes)
        return polished(refine), net, meta
    net, meta = load_named(name, checkpoint)
    return net_refiner(net, passes), net, meta


def refine_results(dataset: Path, estimates: list[Estimate], refine, models: dict | None = None,
                   segments=None) -> tuple[list[Estimate], list[dict]]:
    """Refine every estimate of a results list scene by scene (all candidates of an image as one batch)
    with ``refine`` (see :func:`net_refiner`, :func:`icp_refiner`); ``segments[i]`` is estimate i's
    (H, W) segment mask or None (:func:`scenarios.proposal_segments.read_segments`).

    Returns the refined estimates (time = refinement seconds of the batch) and a sidecar row each
    (confidence, residual magnitude)."""
    models = load_bop_models(dataset) if models is None else models
    by_image: dict = {}
    for i, e in enumerate(estimates):
        by_image.setdefault((e.scene_id, e.im_id), []).append(i)
    out, side = [], []
    for d in scene_dirs(dataset):
        for frame in load_frames(d):
            index = by_image.get((frame.scene_id, frame.im_id), [])
            if not index:
                continue
            rows = [estimates[i] for i in index]
            masks = None if segments is None else [segments[i] for i in index]
            T0 = np.array([e.T_cam_part for e in rows])
            t0 = time.perf_counter()
            obs = scene_observation(d, frame)
            T, conf, mag = refine(obs, T0, [models[e.obj_id] for e in rows], masks)
            dt = time.perf_counter() - t0
            for e, Tr, c, m in zip(rows, T, conf, mag):
                out.append(Estimate(e.scene_id, e.im_id, e.obj_id, float(c), Tr, dt, 0))
                side.append({"scene_id": e.scene_id, "im_id": e.im_id, "obj_id": e.obj_id, "confidence": float(c),
                             "residual_t_mm": float(m[0] * 1000), "residual_r_deg": float(np.degrees(m[1]))})
    return out, side
