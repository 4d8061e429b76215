"""Export scenes in the BOP format (https://bop.felk.cvut.cz), so that other tools can read them.

Layout written under the dataset directory::

    parts.json                         id, category, family, held-out flag, material
    models/obj_NNNNNN.ply              model surface in millimetres
    models/models_info.json            diameter, extents, symmetries (BOP fields, mm)
    test/SSSSSS/rgb/000000.png         one image per scene
    test/SSSSSS/depth/000000.png       uint16, depth_mm = value * depth_scale
    test/SSSSSS/confidence/000000.png  uint8, the sensor's per-pixel confidence x 255 (binpick extra)
    test/SSSSSS/mask/000000_KKKKKK.png     unoccluded silhouette of GT instance K
    test/SSSSSS/mask_visib/000000_KKKKKK.png visible mask of GT instance K
    test/SSSSSS/scene_gt.json          cam_R_m2c, cam_t_m2c (mm), obj_id
    test/SSSSSS/scene_camera.json      cam_K, depth_scale, cam_R_w2c, cam_t_w2c (mm)
    test/SSSSSS/scene_gt_info.json     bbox_obj, bbox_visib, px_count_*, visib_fract
    test/SSSSSS/scene_meta.json        binpick extras: scenario, seed, occupancy, zones, bin geometry

Object ids are the 1-based index of the category in the catalog, stable across datasets.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np

from cell.part_catalog import PART_NAMES, get_part
from cell.se3 import inv_T
from perception.visibility import silhouette_mask
from scenarios.scene import Scene

DEPTH_SCALE_MM = 0.1
"""Depth PNG units: depth in mm = stored value * DEPTH_SCALE_MM (0.1 mm steps, up to 6.5 m)."""


def obj_id(name: str) -> int:
    """Stable BOP object id of a catalog category."""
    return PART_NAMES.index(name) + 1


def category_of(obj: int) -> str:
    """Catalog category of a BOP object id; raises KeyError naming the valid ids."""
    if not 1 <= obj <= len(PART_NAMES):
        raise KeyError(f"unknown obj_id {obj}; valid ids are 1 to {len(PART_NAMES)}")
    return PART_NAMES[obj - 1]


def write_models(out: Path) -> None:
    """Write parts.json, every model as PLY in mm, and models_info.json."""
    (out / "models").mkdir(parents=True, exist_ok=True)
    info, parts = {}, []
    for name in PART_NAMES:
        m = get_part(name)
        i = obj_id(name)
        mesh_mm = m.mesh.copy()
        mesh_mm.apply_scale(1000.0)
        (out / "models" / f"obj_{i:06d}.ply").write_bytes(mesh_mm.export(file_type="ply", encoding="ascii"))
        lo, size = mesh_mm.bounds[0], mesh_mm.extents
        syms = []
        for S in m.symmetries_discrete:
            S_mm = S.copy()
            S_mm[:3, 3] *= 1000.0
            syms.append(S_mm.ravel().tolist())
        info[str(i)] = {
            "diameter": m.diameter_m * 1000.0, "min_x": lo[0], "min_y": lo[1], "min_z": lo[2],
            "size_x": size[0], "size_y": size[1], "size_z": size[2],
            "symmetries_discrete": syms,
            "symmetries_continuous": [{"axis": a.tolist(), "offset": [0.0, 0.0, 0.0]} for a in m.symmetries_continuous],
        }
        parts.append({"obj_id": i, "category": name, "family": m.family, "held_out": m.held_out,
                      "material": m.material})
    (out / "models" / "models_info.json").write_text(json.dumps(info, indent=1))
    (out / "parts.json").write_text(json.dumps(parts, indent=1))


def _bbox(mask: np.ndarray) -> list[int]:
    rows, cols = np.nonzero(mask)
    if len(rows) == 0:
        return [-1, -1, -1, -1]
    return [int(cols.min()), int(rows.min()), int(cols.max() - cols.min() + 1), int(rows.max() - rows.min() + 1)]


def write_scene(scene: Scene, out: Path, scene_id: int, clean: bool) -> Path:
    """Write one scene as ``out/test/{scene_id:06d}``; with ``clean`` the noise-free render is stored."""
    d = out / "test" / f"{scene_id:06d}"
    for sub in ("rgb", "depth", "confidence", "mask", "mask_visib"):
        (d / sub).mkdir(parents=True, exist_ok=True)
    rgb = scene.clean.rgb if clean else scene.observation.rgb
    depth = scene.clean.depth_m if clean else scene.observation.depth_m
    cv2.imwrite(str(d / "rgb" / "000000.png"), rgb[..., ::-1])
    depth_u16 = np.clip(np.round(depth * 1000.0 / DEPTH_SCALE_MM), 0, 65535).astype(np.uint16)
    cv2.imwrite(str(d / "depth" / "000000.png"), depth_u16)
    conf = np.ones_like(depth, np.float32) * (depth > 0) if clean else scene.observation.confidence
    cv2.imwrite(str(d / "confidence" / "000000.png"), np.round(conf * 255).astype(np.uint8))
    intr = scene.camera.intrinsics
    T_cam_world = inv_T(scene.camera.T_world_cam)
    gts, infos, zones = [], [], []
    for k, (part, T_cam_part, vis) in enumerate(zip(scene.pile.parts, scene.T_cam_part(), scene.visibility)):
        visib = scene.clean.seg == part.body_id
        full = silhouette_mask(get_part(part.name), T_cam_part, intr) | visib
        cv2.imwrite(str(d / "mask" / f"000000_{k:06d}.png"), full.astype(np.uint8) * 255)
        cv2.imwrite(str(d / "mask_visib" / f"000000_{k:06d}.png"), visib.astype(np.uint8) * 255)
        gts.append({"cam_R_m2c": T_cam_part[:3, :3].ravel().tolist(),
                    "cam_t_m2c": (T_cam_part[:3, 3] * 1000.0).tolist(), "obj_id": obj_id(part.name)})
        infos.append({"bbox_obj": _bbox(full), "bbox_visib": _bbox(visib),
                      "px_count_all": vis["px_count_all"],
                      "px_count_valid": int(np.count_nonzero(visib & (depth > 0))),
                      "px_count_visib": vis["px_count_visib"], "visib_fract": vis["visib_fract"]})
        zones.append(part.zone)
    camera = {"cam_K": intr.K.ravel().tolist(), "depth_scale": DEPTH_SCALE_MM,
              "cam_R_w2c": T_cam_world[:3, :3].ravel().tolist(), "cam_t_w2c": (T_cam_world[:3, 3] * 1000.0).tolist()}
    b = scene.bin
    meta = {"scenario": scene.scenario.name, "scenario_file": scene.scenario.source, "seed": scene.seed,
            "clean": clean, "occupancy": scene.pile.occupancy, "escaped": list(scene.pile.escaped),
            "zones": zones, "detector": dataclasses.asdict(scene.scenario.detector),
            "sensor": dataclasses.asdict(scene.scenario.sensor),
            "bin": {"inner_length_mm": b.inner_length_m * 1000, "inner_width_mm": b.inner_width_m * 1000,
                    "depth_mm": b.depth_m * 1000, "center_world_mm": [c * 1000 for c in b.center_world_m]}}
    for name, obj in (("scene_gt.json", {"0": gts}), ("scene_gt_info.json", {"0": infos}),
                      ("scene_camera.json", {"0": camera}), ("scene_meta.json", meta)):
        (d / name).write_text(json.dumps(obj, indent=1))
    return d
