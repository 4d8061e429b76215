"""Refiner inputs from BOP datasets: scene observations, training candidates, and refined results."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np

from cell import pose_metrics as pm
from perception.camera import backproject_K, smoothed_depth_normals
from perception.object_model import ObjectModel
from perception.proposals import REPROPOSAL_RE_RAD, REPROPOSAL_TE_M, DetectorParams, Frame
from refiner.inputs import SceneObservation
from scenarios.bop_read import read_json, scene_meta
from scenarios.seeds import scene_seed

STRIDE = 2
"""Every second pixel in each direction: the refiner's cloud (a quarter of the pixels)."""


def observation_from_arrays(depth_m: np.ndarray, K: np.ndarray, confidence: np.ndarray | None,
                            rgb: np.ndarray | None, T_cam_world: np.ndarray, T_world_bin: np.ndarray,
                            bin_size_m: tuple) -> SceneObservation:
    """The refiner's view of one image: (H, W) depth (m) and confidence, (H, W, 3) RGB, poses 4x4."""
    mask = np.zeros(depth_m.shape, bool)
    mask[::STRIDE, ::STRIDE] = True
    pts, px = backproject_K(depth_m, K, mask)
    normals = smoothed_depth_normals(depth_m, K, pixels=px)
    conf = confidence[px[:, 0], px[:, 1]] if confidence is not None else np.ones(len(pts))
    colours = rgb[px[:, 0], px[:, 1]] if rgb is not None else np.full((len(pts), 3), 128, np.uint8)
    return SceneObservation(pts, normals, conf, colours, T_cam_world @ T_world_bin, tuple(bin_size_m), px)


def scene_observation(scene_dir: Path, frame: Frame) -> SceneObservation:
    """The observed cloud of one exported frame with normals, confidence (if exported) and colour, and the bin."""
    im = frame.im_id
    conf_path = scene_dir / "confidence" / f"{im:06d}.png"
    conf_img = cv2.imread(str(conf_path), cv2.IMREAD_GRAYSCALE) if conf_path.exists() else None
    rgb_img = cv2.imread(str(scene_dir / "rgb" / f"{im:06d}.png"))
    cam = read_json(scene_dir / "scene_camera.json")[str(im)]
    T_cam_world = np.eye(4)
    if "cam_R_w2c" in cam:
        T_cam_world[:3, :3] = np.array(cam["cam_R_w2c"], float).reshape(3, 3)
        T_cam_world[:3, 3] = np.array(cam["cam_t_w2c"], float) * 1e-3
    meta = scene_meta(scene_dir)
    b = meta.get("bin", {"inner_length_mm": 1000, "inner_width_mm": 1000, "depth_mm": 300, "center_world_mm": [0, 0, 0]})
    T_world_bin = np.eye(4)
    T_world_bin[:3, 3] = np.array(b["center_world_mm"], float) * 1e-3
    return observation_from_arrays(frame.depth_m, frame.K, None if conf_img is None else conf_img / 255.0,
                                   None if rgb_img is None else rgb_img[:, :, ::-1], T_cam_world, T_world_bin,
                                   (b["inner_length_mm"] * 1e-3, b["inner_width_mm"] * 1e-3, b["depth_mm"] * 1e-3))


NEAR_SCALE = 0.25
"""Near-threshold candidates: the perturbed source's error scaled down (about 1 mm / 1 degree), so
the refiners learn to leave an already good pose alone and to finish the last millimetres, where
suction seals and jaw grasps are decided."""
OCCLUDED_VISIB = 0.6
"""Instances less visible than this (touching or under other parts) get their candidates twice."""


def training_candidates(frame: Frame, models: dict[int, ObjectModel], detector_rows: list, seed: int,
                        params: DetectorParams = DetectorParams(), repeats: int = 6, near_repeats: int = 3,
                        detector_masks=None) -> tuple[np.ndarray, np.ndarray, list, list]:
    """(T0 (B, 4, 4), T_gt (B, 4, 4), models (B), segments (B: (H, W) bool mask or None)) for training.

    Per visible instance: ``repeats`` candidates from the perturbed source and ``near_repeats`` at
    :data:`NEAR_SCALE` of its error, both doubled for instances near other parts (visible fraction
    below :data:`OCCLUDED_VISIB`), each with a fresh degraded segment of its instance; plus the
    detector's refinement cases with their segments (``detector_masks[i]`` for ``detector_rows[i]``,
    or None). Held-out categories never appear."""
    from perception.proposal_sources import PerturbParams, perturbed

    rng = np.random.default_rng(scene_seed(seed, frame.scene_id * 1000 + frame.im_id))
    T0, Tg, ms, segs = [], [], [], []
    params = dataclasses.replace(params, max_candidates=10_000)
    base = PerturbParams.of(params)
    near = base.scaled(NEAR_SCALE)
    for perturb, n in ((base, repeats), (near, near_repeats)):
        for _ in range(n):
            for p in perturbed(frame, models, params, rng, perturb):
                g = frame.gt[p.gt_index]
                for _ in range(2 if g.visib_fract < OCCLUDED_VISIB else 1):
                    T0.append(p.T_cam_part)
                    Tg.append(g.T_cam_part)
                    ms.append(models[g.obj_id])
                    segs.append(p.mask)
    for i, e in enumerate(detector_rows):
        cands = [g for g in frame.gt if g.obj_id == e.obj_id]
        if not cands:
            continue
        g = min(cands, key=lambda g: np.linalg.norm(g.T_cam_part[:3, 3] - e.T_cam_part[:3, 3]))
        m = models[e.obj_id]
        if (pm.te(e.T_cam_part, g.T_cam_part, m.discrete, m.axis)[0] > REPROPOSAL_TE_M
                or pm.re(e.T_cam_part, g.T_cam_part, m.discrete, m.axis)[0] > REPROPOSAL_RE_RAD):
            continue
        T0.append(e.T_cam_part)
        Tg.append(g.T_cam_part)
        ms.append(m)
        segs.append(None if detector_masks is None else detector_masks[i])
    keep = [i for i, m in enumerate(ms) if not m.held_out]
    return np.array([T0[i] for i in keep]).reshape(-1, 4, 4), np.array([Tg[i] for i in keep]).reshape(-1, 4, 4), \
        [ms[i] for i in keep], [segs[i] for i in keep]
