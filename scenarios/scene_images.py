"""Images of a scene a person can look at, and its ground truth as JSON."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from cell.part_catalog import get_part
from cell.se3 import inv_T
from scenarios.scene import Scene


def depth_colormap(depth_m: np.ndarray) -> np.ndarray:
    """(H, W, 3) BGR image of depth (turbo colour map over the valid range; black = no return)."""
    valid = depth_m > 0
    out = np.zeros(depth_m.shape + (3,), np.uint8)
    if valid.any():
        lo, hi = np.percentile(depth_m[valid], [1, 99])
        norm = np.clip((depth_m - lo) / max(hi - lo, 1e-6), 0, 1)
        out = cv2.applyColorMap((norm * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
        out[~valid] = 0
    return out


def segmentation_overlay(scene: Scene) -> np.ndarray:
    """(H, W, 3) BGR: the RGB image with each part tinted and labelled with its name and zone."""
    img = scene.clean.rgb[..., ::-1].copy()
    seg = scene.clean.seg
    rng = np.random.default_rng(0)
    for part in scene.pile.parts:
        mask = seg == part.body_id
        if not mask.any():
            continue
        colour = rng.integers(60, 255, 3)
        img[mask] = (0.45 * img[mask] + 0.55 * colour).astype(np.uint8)
        rows, cols = np.nonzero(mask)
        org = (int(cols.mean()) - 20, int(rows.mean()))
        for thick, col in ((3, (0, 0, 0)), (1, (255, 255, 255))):
            cv2.putText(img, f"{part.name} [{part.zone}]", org, cv2.FONT_HERSHEY_SIMPLEX, 0.33, col, thick, cv2.LINE_AA)
    return img


def ground_truth(scene: Scene) -> dict:
    """JSON-ready ground truth: scenario, seed, occupancy, and per part pose, zone, visibility."""
    T_cam_world = inv_T(scene.camera.T_world_cam)
    parts = []
    for part, vis in zip(scene.pile.parts, scene.visibility):
        m = get_part(part.name)
        parts.append({
            "body_id": part.body_id, "name": part.name, "family": m.family, "zone": part.zone,
            "T_world_part": part.T_world_part.tolist(), "T_cam_part": (T_cam_world @ part.T_world_part).tolist(),
            **vis,
        })
    return {
        "scenario": scene.scenario.name, "seed": scene.seed, "occupancy": scene.pile.occupancy,
        "escaped": list(scene.pile.escaped), "T_world_cam": scene.camera.T_world_cam.tolist(),
        "K": scene.camera.intrinsics.K.tolist(), "parts": parts,
    }


def write_scene_images(scene: Scene, out_dir: Path) -> list[Path]:
    """Write rgb.png, depth.png (colour map of the sensor depth), segmentation.png and ground_truth.json."""
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {
        "rgb.png": scene.observation.rgb[..., ::-1],
        "depth.png": depth_colormap(scene.observation.depth_m),
        "segmentation.png": segmentation_overlay(scene),
    }
    written = []
    for name, img in files.items():
        cv2.imwrite(str(out_dir / name), img)
        written.append(out_dir / name)
    gt = out_dir / "ground_truth.json"
    gt.write_text(json.dumps(ground_truth(scene), indent=1))
    written.append(gt)
    return written
