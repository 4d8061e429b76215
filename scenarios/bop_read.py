"""Reading BOP-format datasets (as written by ``binpick export-bop``, or by other tools)."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np

from perception.proposals import DetectorParams, Frame, GTInstance


class DatasetError(ValueError):
    """A dataset folder that is missing files or holds malformed ones; names the path."""


def scene_dirs(dataset: Path) -> list[Path]:
    """Scene folders under ``dataset/test`` in id order."""
    test = Path(dataset) / "test"
    if not test.is_dir():
        raise DatasetError(f"{dataset}: no test/ folder; is it a BOP dataset (binpick export-bop)?")
    dirs = sorted(d for d in test.iterdir() if d.is_dir() and d.name.isdigit())
    if not dirs:
        raise DatasetError(f"{test}: no scene folders")
    return dirs


def read_json(path: Path):
    """A JSON file of the dataset; DatasetError naming the path when missing or malformed."""
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise DatasetError(f"{path} is missing") from None
    except json.JSONDecodeError as e:
        raise DatasetError(f"{path}: not valid JSON ({e})") from None


def load_frames(scene_dir: Path) -> list[Frame]:
    """Every image of one scene folder as a Frame (sensor depth, K, ground truth with visible masks)."""
    cams, gts = read_json(scene_dir / "scene_camera.json"), read_json(scene_dir / "scene_gt.json")
    infos = read_json(scene_dir / "scene_gt_info.json") if (scene_dir / "scene_gt_info.json").exists() else {}
    frames = []
    for im_key in sorted(cams, key=int):
        cam = cams[im_key]
        im = int(im_key)
        depth_path = scene_dir / "depth" / f"{im:06d}.png"
        raw = cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise DatasetError(f"{depth_path} is missing or unreadable")
        depth_m = raw.astype(np.float64) * float(cam.get("depth_scale", 1.0)) * 1e-3
        gt = []
        for k, g in enumerate(gts.get(im_key, [])):
            T = np.eye(4)
            T[:3, :3] = np.array(g["cam_R_m2c"], float).reshape(3, 3)
            T[:3, 3] = np.array(g["cam_t_m2c"], float) * 1e-3
            mpath = scene_dir / "mask_visib" / f"{im:06d}_{k:06d}.png"
            m = cv2.imread(str(mpath), cv2.IMREAD_GRAYSCALE)
            mask = (m > 0) if m is not None else np.zeros(raw.shape, bool)
            vf = infos.get(im_key, [{}] * (k + 1))[k].get("visib_fract", float(mask.any()))
            gt.append(GTInstance(int(g["obj_id"]), T, mask, float(vf)))
        frames.append(Frame(int(scene_dir.name), im, depth_m, np.array(cam["cam_K"], float).reshape(3, 3), tuple(gt)))
    return frames


def scene_meta(scene_dir: Path) -> dict:
    """binpick's scene_meta.json (scenario, occupancy, zones, detector and sensor settings); {} if absent."""
    path = scene_dir / "scene_meta.json"
    return read_json(path) if path.exists() else {}


def stored_detector_params(meta: dict) -> DetectorParams:
    """The detector failure rates stored with a scene (defaults for foreign datasets)."""
    known = {f.name for f in dataclasses.fields(DetectorParams)}  # the scenario's 'source' is not a rate
    return DetectorParams(**{k: v for k, v in meta.get("detector", {}).items() if k in known})
