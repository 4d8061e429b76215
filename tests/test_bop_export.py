"""The BOP export, checked from the files alone (no binpick code reads them back)."""
import json

import cv2
import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from scenarios.bop_export import write_models, write_scene
from scenarios.scene import build_scene
from scenarios.spec import parse_scenario

SCENARIO = """
name = "bop-test"
[bin]
inner_length_mm = 300
inner_width_mm = 220
depth_mm = 150
[parts]
mix = ["seen"]
count = 10
[camera]
width_px = 480
height_px = 360
distance_mm = 600
tilt_deg = 28
"""


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("bop")
    s = parse_scenario(SCENARIO, "bop-test.toml")
    write_models(out)
    for k, seed in enumerate((21, 21, 22)):
        with build_scene(s, seed) as scene:
            write_scene(scene, out, k, clean=True)
    return out


def test_layout_and_models(dataset):
    parts = json.loads((dataset / "parts.json").read_text())
    assert len(parts) == 18 and sum(p["held_out"] for p in parts) == 3
    info = json.loads((dataset / "models" / "models_info.json").read_text())
    for p in parts:
        mesh = trimesh.load(dataset / "models" / f"obj_{p['obj_id']:06d}.ply")
        entry = info[str(p["obj_id"])]
        assert mesh.is_watertight
        assert entry["diameter"] == pytest.approx(np.max(np.linalg.norm(mesh.vertices[:, None] - mesh.vertices[None], axis=-1)), rel=0.01)
        assert 20 < entry["diameter"] < 120  # millimetres
    sleeve = info[str(next(p["obj_id"] for p in parts if p["category"] == "sleeve_short"))]
    assert sleeve["symmetries_continuous"][0]["axis"] == [0.0, 0.0, 1.0] and len(sleeve["symmetries_discrete"]) == 1
    d = dataset / "test" / "000000"
    for f in ("rgb/000000.png", "depth/000000.png", "scene_gt.json", "scene_camera.json", "scene_gt_info.json",
              "mask_visib/000000_000000.png", "mask/000000_000000.png"):
        assert (d / f).exists(), f


def test_clean_depth_backprojects_onto_posed_models_at_oblique_view(dataset):
    d = dataset / "test" / "000000"
    cam = json.loads((d / "scene_camera.json").read_text())["0"]
    gts = json.loads((d / "scene_gt.json").read_text())["0"]
    infos = json.loads((d / "scene_gt_info.json").read_text())["0"]
    K = np.array(cam["cam_K"]).reshape(3, 3)
    R_w2c = np.array(cam["cam_R_w2c"]).reshape(3, 3)
    assert np.degrees(np.arccos(abs(R_w2c[2] @ [0, 0, -1]))) >= 20  # optical axis tilted from vertical
    depth_mm = cv2.imread(str(d / "depth" / "000000.png"), cv2.IMREAD_UNCHANGED).astype(float) * cam["depth_scale"]
    checked = 0
    for k, (gt, info) in enumerate(zip(gts, infos)):
        mask = cv2.imread(str(d / "mask_visib" / f"000000_{k:06d}.png"), cv2.IMREAD_GRAYSCALE) > 0
        if info["px_count_visib"] < 100:
            continue
        rows, cols = np.nonzero(mask & (depth_mm > 0))
        z = depth_mm[rows, cols]
        pts_cam = np.column_stack([(cols - K[0, 2]) * z / K[0, 0], (rows - K[1, 2]) * z / K[1, 1], z])
        mesh = trimesh.load(dataset / "models" / f"obj_{gt['obj_id']:06d}.ply")
        R, t = np.array(gt["cam_R_m2c"]).reshape(3, 3), np.array(gt["cam_t_m2c"])
        surface = mesh.sample(60000) @ R.T + t
        dist, _ = cKDTree(surface).query(pts_cam)
        assert np.median(dist) < 1.0, f"instance {k}: median {np.median(dist):.2f} mm"
        checked += 1
    assert checked >= 5


def test_parts_rest_inside_the_bin(dataset):
    d = dataset / "test" / "000000"
    cam = json.loads((d / "scene_camera.json").read_text())["0"]
    meta = json.loads((d / "scene_meta.json").read_text())
    R_w2c, t_w2c = np.array(cam["cam_R_w2c"]).reshape(3, 3), np.array(cam["cam_t_w2c"])
    c = np.array(meta["bin"]["center_world_mm"])
    for gt in json.loads((d / "scene_gt.json").read_text())["0"]:
        p_world = R_w2c.T @ (np.array(gt["cam_t_m2c"]) - t_w2c) - c
        assert abs(p_world[0]) < meta["bin"]["inner_length_mm"] / 2
        assert abs(p_world[1]) < meta["bin"]["inner_width_mm"] / 2
        assert 0 < p_world[2] < meta["bin"]["depth_mm"]


def test_same_seed_same_scene_gt_other_seed_other(dataset):
    gt = [(dataset / "test" / f"{k:06d}" / "scene_gt.json").read_text() for k in range(3)]
    assert gt[0] == gt[1]
    assert gt[0] != gt[2]
