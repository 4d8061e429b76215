import csv
import json
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from perception.mask_degrade import degrade_masks, instance_map
from perception.proposals import DetectorParams, UnknownSource, get_source
from scenarios.bop_export import write_models, write_scene
from scenarios.bop_read import load_frames, scene_dirs
from scenarios.propose import propose_dataset
from scenarios.scene import build_scene
from scenarios.spec import parse_scenario

SCENARIO = """
name = "proposal-test"
[bin]
inner_length_mm = 260
inner_width_mm = 200
depth_mm = 150
[parts]
mix = ["seen"]
count = 14
[camera]
distance_mm = 560
tilt_deg = 20
"""


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds")
    s = parse_scenario(SCENARIO, "proposal-test.toml")
    write_models(out)
    for k in range(2):
        with build_scene(s, 100 + k) as scene:
            write_scene(scene, out, k, clean=False)
    return out


def cli(*args):
    return subprocess.run([sys.executable, "-m", "scenarios.cli", *map(str, args)], capture_output=True, text=True)


def test_proposals_are_deterministic_per_seed(dataset):
    _, a = propose_dataset(dataset, "detector", seed=3)
    _, b = propose_dataset(dataset, "detector", seed=3)
    _, c = propose_dataset(dataset, "detector", seed=4)
    assert len(a) > 10
    assert [e.obj_id for e in a] == [e.obj_id for e in b]
    assert all(np.array_equal(x.T_cam_part, y.T_cam_part) for x, y in zip(a, b))
    assert [e.obj_id for e in a] != [e.obj_id for e in c] or not all(
        np.allclose(x.T_cam_part, y.T_cam_part) for x, y in zip(a, c))


def test_leaked_mask_contains_points_of_another_part(dataset):
    frame = load_frames(scene_dirs(dataset)[0])[0]
    inst = instance_map(frame.gt, frame.depth_m.shape)
    segs = degrade_masks(frame.gt, frame.depth_m, DetectorParams(leak_prob=1.0, merge_prob=0.0),
                         np.random.default_rng(0))
    leaked = [s for s in segs if s.leaked]
    assert leaked
    foreign = [s for s in leaked if np.any((inst[s.mask] != s.gt_index) & (inst[s.mask] >= 0))]
    assert foreign, "no leaked segment took pixels of a neighbouring part"
    clean = degrade_masks(frame.gt, frame.depth_m, DetectorParams(leak_prob=0.0, merge_prob=0.0, erosion_px=0),
                          np.random.default_rng(0))
    assert all(np.all(inst[s.mask] == s.gt_index) for s in clean)


def test_proposal_rounds_add_segments_and_equal_one_call_each(dataset):
    """A pick asks for more segments when no grasp on the largest passes; the rounds must not
    re-estimate (or change) what an earlier round gave."""
    from perception.object_model import load_bop_models
    from perception.proposal_sources import proposal_rounds

    frame = load_frames(scene_dirs(dataset)[0])[0]
    models = load_bop_models(dataset)
    rounds = list(proposal_rounds("detector", frame, models, DetectorParams(), np.random.default_rng(5), (2, 4, 64)))
    assert [len(r) for r in rounds][:2] == [2, 4] and len(rounds) == 3 and len(rounds[-1]) > 4
    assert {p.gt_index for p in rounds[1]} <= {p.gt_index for p in rounds[2]}
    for r, n in zip(rounds[:2], (2, 4)):
        once = get_source("detector")(frame, models, DetectorParams(max_segments=n), np.random.default_rng(5))
        assert [(p.gt_index, p.score) for p in r] == [(p.gt_index, p.score) for p in once]
        assert all(np.array_equal(p.T_cam_part, q.T_cam_part) for p, q in zip(r, once))
    assert len(list(proposal_rounds("perturbed", frame, models, DetectorParams(), np.random.default_rng(5), (3, 6)))) == 1


def test_unknown_source_lists_available():
    with pytest.raises(UnknownSource, match="detector"):
        get_source("oracle-magic")


def test_all_sources_write_bop_csv_and_summary(dataset):
    for source in ("detector", "template", "perturbed"):
        r = cli("propose", dataset, "--source", source, "--json")
        assert r.returncode == 0, r.stderr
        summary = json.loads(r.stdout)
        assert summary["matched"] > 10 and 0 <= summary["overall"]["reproposal_share"] <= 1
        assert (dataset / "proposals" / f"{source}.csv").exists()
        assert "te_mm" in summary["refinement_cases"] and summary["by_family"]


def _independent_errors(dataset, csv_path):
    """te (mm), re (deg), ADD-S (mm) and the matched instance's visible fraction per CSV row, from
    scene_gt.json, scene_gt_info.json, models/*.ply and the formulas."""
    info = json.loads((dataset / "models" / "models_info.json").read_text())
    gts = {int(d.name): json.loads((d / "scene_gt.json").read_text()) for d in (dataset / "test").iterdir()}
    gt_info = {int(d.name): json.loads((d / "scene_gt_info.json").read_text()) for d in (dataset / "test").iterdir()}
    rows = list(csv.DictReader(open(csv_path)))
    out = []
    for row in rows:
        obj = int(row["obj_id"])
        R_e = np.array(row["R"].split(), float).reshape(3, 3)
        t_e = np.array(row["t"].split(), float)
        insts = [(k, g) for k, g in enumerate(gts[int(row["scene_id"])][row["im_id"]]) if g["obj_id"] == obj]
        k, g = min(insts, key=lambda kg: np.linalg.norm(np.array(kg[1]["cam_t_m2c"]) - t_e))
        visib = gt_info[int(row["scene_id"])][row["im_id"]][k]["visib_fract"]
        R_g, t_g = np.array(g["cam_R_m2c"]).reshape(3, 3), np.array(g["cam_t_m2c"])
        # every symmetry of the model, continuous axes sampled every 0.1 degree
        discrete = [np.eye(4)] + [np.array(S).reshape(4, 4) for S in info[str(obj)]["symmetries_discrete"]]
        rots = [np.eye(3)]
        for c in info[str(obj)]["symmetries_continuous"]:
            a = np.array(c["axis"], float)
            K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
            rots = [np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K for th in np.radians(np.arange(0, 360, 0.1))]
        re = min(np.degrees(np.arccos(np.clip((np.trace(R_e @ (R_g @ Rc @ D[:3, :3]).T) - 1) / 2, -1, 1)))
                 for D in discrete for Rc in rots)
        te = np.linalg.norm(t_e - t_g)
        mesh = trimesh.load(dataset / "models" / f"obj_{obj:06d}.ply")
        x = mesh.sample(3000, seed=1)
        a_g, a_e = x @ R_g.T + t_g, x @ R_e.T + t_e
        d = np.sqrt(((a_g[:, None] - a_e[None]) ** 2).sum(-1)).min(axis=1)
        out.append((te, re, d.mean(), visib))
    return np.array(out)


def test_errors_command_agrees_with_independent_computation(dataset):
    propose_dataset(dataset, "perturbed", seed=0)
    csv_path = dataset / "proposals" / "perturbed.csv"
    r = cli("errors", dataset, csv_path, "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)["overall"]
    ref = _independent_errors(dataset, csv_path)
    assert s["count"] == len(ref)
    assert s["te_mm"]["median"] == pytest.approx(np.median(ref[:, 0]), abs=1e-3)
    assert s["te_mm"]["p90"] == pytest.approx(np.percentile(ref[:, 0], 90), abs=1e-3)
    assert s["re_deg"]["median"] == pytest.approx(np.median(ref[:, 1]), abs=0.01)
    assert s["adds_mm"]["median"] == pytest.approx(np.median(ref[:, 2]), rel=0.05, abs=0.1)
    reprop = np.mean((ref[:, 0] > 20) | (ref[:, 1] > 12))
    assert s["reproposal_share"] == pytest.approx(reprop)
    assert s["precise_share"] == pytest.approx(np.mean((ref[:, 0] <= 2) & (ref[:, 1] <= 2)))
    # the 3 highest scores of each image, ties in file order
    rows = list(csv.DictReader(open(csv_path)))
    by_image = {}
    for i, row in enumerate(rows):
        by_image.setdefault((row["scene_id"], row["im_id"]), []).append(i)
    top = [i for idx in by_image.values() for i in sorted(idx, key=lambda i: -float(rows[i]["score"]))[:3]]
    mc = json.loads(r.stdout)["most_confident"]
    assert mc["count"] == len(top) < len(ref)
    assert mc["te_mm"]["median"] == pytest.approx(np.median(ref[top, 0]), abs=1e-3)
    # by the visible fraction of the matched instance, in bands of 0.2
    bands = json.loads(r.stdout)["by_visibility"]
    assert sum(b["count"] for b in bands.values()) == len(ref) and len(bands) >= 2
    for name, b in bands.items():
        lo, hi = map(float, name.split("-"))
        mine = (ref[:, 3] >= lo) & ((ref[:, 3] < hi) | (hi == 1.0))
        assert b["count"] == mine.sum() and b["te_mm"]["median"] == pytest.approx(np.median(ref[mine, 0]), abs=1e-3)
    assert mc["re_deg"]["median"] == pytest.approx(np.median(ref[top, 1]), abs=0.01)


@pytest.mark.parametrize("edit, words", [
    (lambda lines: [lines[0].replace(",time", "")] + [l.rsplit(",", 1)[0] for l in lines[1:]], ["header", "time"]),
    (lambda lines: lines[:1] + [",".join(["0", "0", "99"] + lines[1].split(",")[3:])], [":2", "unknown obj_id 99"]),
    (lambda lines: lines[:2] + [lines[2].replace(lines[2].split(",")[4], "1 0 0 0 2 0 0 0 1")], [":3", "not a rotation"]),
])
def test_malformed_csv_is_rejected_naming_the_line(dataset, tmp_path, edit, words):
    propose_dataset(dataset, "perturbed", seed=0)
    lines = (dataset / "proposals" / "perturbed.csv").read_text().splitlines()
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(edit(lines)) + "\n")
    r = cli("errors", dataset, bad)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    for w in words:
        assert w in r.stderr


def test_segment_memory_recalls_an_unchanged_segment_only():
    from perception.segment_memory import SegmentMemory

    depth = np.full((40, 60), 0.8)
    mask = np.zeros(depth.shape, bool)
    mask[10:30, 10:30] = True
    mem = SegmentMemory()
    mem.store(3, mask, depth, np.eye(4), 0.001)
    eroded = np.zeros_like(mask)
    eroded[12:28, 12:28] = True  # the same surface, segmented a little tighter (IoU 0.64)
    assert mem.recall(3, eroded, depth + 0.0005) is not None
    assert mem.recall(4, mask, depth) is None  # another part
    assert mem.recall(3, mask, depth + 0.01) is None  # moved 1 cm along the ray
    assert mem.recall(3, np.roll(mask, 15, axis=1), depth) is None  # somewhere else
    mem.forget(eroded)
    assert mem.recall(3, mask, depth) is None


def test_an_unchanged_frame_is_refined_from_memory(dataset):
    """The second look at the same image finds every registered segment in memory, refines from its
    remembered pose each whose refined fit holds up (a poor fit that the refinement makes clearly
    worse is searched again, the rule), and lands where the full search did."""
    from cell import pose_metrics as pm
    from perception.object_model import load_bop_models
    from perception.proposal_sources import proposal_rounds
    from perception.segment_memory import SegmentMemory

    frame = load_frames(scene_dirs(dataset)[0])[0]
    models = load_bop_models(dataset)
    mem = SegmentMemory()
    first = list(proposal_rounds("detector", frame, models, DetectorParams(), np.random.default_rng(5), (4,), mem))[-1]
    assert mem.recalled == 0 and mem.stored == 4
    found = []
    recall = mem.recall
    mem.recall = lambda *a: found.append(recall(*a)) or found[-1]
    again = list(proposal_rounds("detector", frame, models, DetectorParams(), np.random.default_rng(5), (4,), mem))[-1]
    assert len(found) == 4 and all(r is not None for r in found)
    searched_again = [r for r in found if r.residual_m > 0.004]  # poor first fits (4.0 mm and over)
    assert mem.recalled >= 4 - len(searched_again) and mem.recalled >= 3
    by_gt = {p.gt_index: p for p in first}
    tracked = [p for p in again if not any(p.obj_id == r.obj_id for r in searched_again)]
    assert len(tracked) >= 3
    for p in tracked:
        q = by_gt[p.gt_index]
        m = models[p.obj_id]
        assert pm.te(p.T_cam_part, q.T_cam_part, m.discrete, m.axis)[0] < 0.002
        assert np.degrees(pm.re(p.T_cam_part, q.T_cam_part, m.discrete, m.axis)[0]) < 3.0


def test_perturbed_proposals_carry_their_instances_segment_and_the_same_poses(dataset, monkeypatch):
    import perception.proposal_sources as ps
    from perception.object_model import load_bop_models

    frame = load_frames(scene_dirs(dataset)[0])[0]
    models = load_bop_models(dataset)
    props = get_source("perturbed")(frame, models, DetectorParams(), np.random.default_rng(9))
    inst = instance_map(frame.gt, frame.depth_m.shape)
    with_mask = [p for p in props if p.mask is not None]
    assert len(with_mask) >= 0.8 * len(props) > 5
    own = [np.mean(inst[p.mask] == p.gt_index) for p in with_mask]
    assert np.median(own) > 0.9  # mostly the instance's own pixels; leaks and merges add others
    monkeypatch.setattr(ps, "degrade_masks", lambda *a, **k: [])
    bare = get_source("perturbed")(frame, models, DetectorParams(), np.random.default_rng(9))
    assert all(p.mask is None for p in bare)
    assert [(p.gt_index, p.score) for p in bare] == [(p.gt_index, p.score) for p in props]
    assert all(np.array_equal(p.T_cam_part, q.T_cam_part) for p, q in zip(bare, props))


def test_the_perturbed_error_scales_with_the_detector_settings_on_the_same_draws(dataset):
    import dataclasses

    from perception.object_model import load_bop_models

    frame = load_frames(scene_dirs(dataset)[0])[0]
    models = load_bop_models(dataset)

    def errors(**scales):
        props = get_source("perturbed")(frame, models, dataclasses.replace(DetectorParams(), **scales),
                                        np.random.default_rng(9))
        dt = np.array([p.T_cam_part[:3, 3] - frame.gt[p.gt_index].T_cam_part[:3, 3] for p in props])
        turn = np.array([np.arccos(np.clip((np.trace(frame.gt[p.gt_index].T_cam_part[:3, :3].T @ p.T_cam_part[:3, :3])
                                            - 1) / 2, -1, 1)) for p in props])
        return dt, turn

    dt, turn = errors()
    assert np.median(np.linalg.norm(dt, axis=1)) > 0.002 and np.median(np.degrees(turn)) > 0.5
    dt2, turn2 = errors(perturbed_lateral_mm=8.0, perturbed_axial_mm=12.0, perturbed_rotation_deg=2.0)
    small = turn < np.radians(60)  # far from the half turn, where the angle of a doubled rotation folds back
    assert np.allclose(dt2, 2 * dt) and np.allclose(turn2[small], turn[small] / 2)
    dt0, turn0 = errors(perturbed_lateral_mm=0.0, perturbed_axial_mm=0.0, perturbed_rotation_deg=0.0)
    assert np.abs(dt0).max() < 1e-12 and turn0.max() < 1e-6


def test_proposal_segments_are_written_beside_the_csv_and_must_belong_to_it(dataset):
    from perception.object_model import load_bop_models
    from scenarios.bop_results import read_results
    from scenarios.proposal_segments import SegmentsError, read_segments, segments_path
    from scenarios.seeds import scene_seed

    csv_path, estimates = propose_dataset(dataset, "detector", seed=2)
    models = load_bop_models(dataset)
    rows = read_results(csv_path, models.keys())
    masks = read_segments(csv_path, rows)
    assert segments_path(csv_path).exists() and len(masks) == len(rows)
    frame = load_frames(scene_dirs(dataset)[0])[0]
    rng = np.random.default_rng(scene_seed(2, frame.scene_id * 1000 + frame.im_id))
    props = get_source("detector")(frame, models, DetectorParams(), rng)
    for k, p in enumerate(props):  # the first image's rows come first, in the source's order
        assert np.array_equal(masks[k], p.mask)
    text = csv_path.read_text().splitlines()
    csv_path.write_text("\n".join(text[:-1]) + "\n")  # another version of the CSV
    with pytest.raises(SegmentsError, match="detector.segments.npz.*another version"):
        read_segments(csv_path, rows[:-1])
    r = cli("refine", dataset, "--proposals", "detector", "--refiner", "none")
    assert r.returncode == 2 and "detector.segments.npz" in r.stderr and "Traceback" not in r.stderr
    segments_path(csv_path).unlink()
    assert read_segments(csv_path, rows[:-1]) is None  # no sidecar: no segments, every point counts


def test_icp_with_segments_registers_only_the_segments_points(dataset):
    from perception.object_model import load_bop_models
    from refiner.icp import icp_refine
    from refiner.inputs import in_segment
    from scenarios.refine_data import scene_observation
    from scenarios.refiner_jobs import icp_refiner

    d = scene_dirs(dataset)[0]
    frame = load_frames(d)[0]
    models = load_bop_models(dataset)
    props = get_source("perturbed")(frame, models, DetectorParams(), np.random.default_rng(3))[:4]
    obs = scene_observation(d, frame)
    T0 = np.array([p.T_cam_part for p in props])
    ms = [models[p.obj_id] for p in props]
    masks = [p.mask for p in props]
    T, conf, _ = icp_refiner(obs, T0, ms, masks)
    for b, mask in enumerate(masks):
        alone, c = icp_refine(obs.points_cam[in_segment(obs, mask)], T0[b:b + 1], ms[b:b + 1])
        assert np.allclose(T[b], alone[0]) and np.isclose(conf[b], c[0])
    T_all, _, _ = icp_refiner(obs, T0, ms)
    assert not np.allclose(T, T_all)


def test_a_damaged_or_missing_model_file_is_refused_naming_it(dataset, tmp_path, capsys):
    import shutil

    from perception.object_model import ModelFileError, load_bop_models
    from scenarios.cli import main

    copy = tmp_path / "ds"
    shutil.copytree(dataset, copy)
    ply = sorted((copy / "models").glob("obj_*.ply"))[0]
    ply.write_text("ply garbage\n")
    with pytest.raises(ModelFileError, match=f"{ply.name}: not a readable PLY mesh"):
        load_bop_models(copy)
    ply.unlink()
    with pytest.raises(ModelFileError, match=f"{ply.name} is missing"):
        load_bop_models(copy)
    assert main(["errors", str(copy), str(copy / "proposals" / "detector.csv")]) == 2
    assert f"{ply.name} is missing" in capsys.readouterr().err
