import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from scenarios.bop_export import write_models, write_scene
from scenarios.propose import propose_dataset
from scenarios.scene import build_scene
from scenarios.spec import parse_scenario

SCENARIO = """
[bin]
inner_length_mm = 240
inner_width_mm = 180
depth_mm = 120
[parts]
mix = ["seen"]
count = 8
[camera]
width_px = 320
height_px = 240
distance_mm = 520
"""


def cli(*args):
    return subprocess.run([sys.executable, "-m", "scenarios.cli", *map(str, args)], capture_output=True, text=True)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("refds")
    s = parse_scenario(SCENARIO, "refine-test.toml")
    write_models(out)
    with build_scene(s, 5) as scene:
        write_scene(scene, out, 0, clean=False)
    propose_dataset(out, "perturbed", seed=1)
    return out


def test_train_then_refine_is_deterministic(dataset, tmp_path):
    ckpt = tmp_path / "wk.pt"
    r = cli("train", "--refiner", "waveletkan-compact", "--data", dataset, "--epochs", "2", "--out", ckpt)
    assert r.returncode == 0, r.stderr
    assert "trained waveletkan-compact" in r.stdout and ckpt.exists()
    runs = []
    for _ in range(2):
        r = cli("refine", dataset, "--proposals", "perturbed", "--checkpoint", ckpt, "--json")
        assert r.returncode == 0, r.stderr
        text = (dataset / "refined" / "waveletkan-compact-perturbed.csv").read_text()
        runs.append([line.split(",")[:6] for line in text.splitlines()[1:]])  # the time column is wall-clock
        summary = json.loads(r.stdout)
        assert summary["matched"] > 3
    # the same rows, poses and scores; two processes may differ in the last float32 bits of their
    # BLAS sums (seen once in a clean-clone CI run: 2e-7 in R), never by a different crop or pose
    a, b = runs
    assert len(a) == len(b) and [r[:3] for r in a] == [r[:3] for r in b]
    num = lambda rows, k: np.array([[float(x) for x in r[k].split()] for r in rows])
    assert np.allclose(num(a, 4), num(b, 4), atol=1e-5)  # R, row-major
    assert np.allclose(num(a, 5), num(b, 5), atol=1e-3)  # t, mm
    assert np.allclose(num(a, 3), num(b, 3), atol=1e-3)  # confidence
    side = json.loads((dataset / "refined" / "waveletkan-compact-perturbed.json").read_text())
    assert all(0.0 <= c["confidence"] <= 1.0 and c["residual_t_mm"] <= 20 * 3 ** 0.5 for c in side["candidates"])


def test_train_seed_sets_the_weights_and_is_recorded(dataset, tmp_path):
    from refiner.checkpoint import load_checkpoint

    nets = {}
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        r = cli("train", "--refiner", "waveletkan-compact", "--data", dataset, "--epochs", "1", "--train-seed", seed,
                "--out", tmp_path / f"{name}.pt")
        assert r.returncode == 0, r.stderr
        nets[name] = load_checkpoint(tmp_path / f"{name}.pt")
    assert nets["a"][1]["provenance"]["train_seed"] == 3 and nets["c"][1]["provenance"]["train_seed"] == 4
    # same data and seed: the same weights (up to the last float32 bits two processes' BLAS sums may differ by)
    weights = {n: torch.cat([t.flatten() for t in net.state_dict().values()]) for n, (net, _) in nets.items()}
    assert torch.allclose(weights["a"], weights["b"], atol=1e-5)
    assert (weights["a"] - weights["c"]).abs().max() > 1e-3


def test_bad_refiner_and_checkpoint_exit_2(dataset, tmp_path):
    r = cli("train", "--refiner", "gear-net", "--data", dataset, "--out", tmp_path / "x.pt")
    assert r.returncode == 2 and "waveletkan" in r.stderr and "Traceback" not in r.stderr
    junk = tmp_path / "junk.pt"
    junk.write_text("not torch")
    r = cli("refine", dataset, "--proposals", "perturbed", "--checkpoint", junk)
    assert r.returncode == 2 and "junk.pt" in r.stderr and "Traceback" not in r.stderr
    r = cli("refine", dataset, "--proposals", "detectr", "--refiner", "none")  # a typo: the sources there are listed
    assert r.returncode == 2 and "detectr.csv: no such results file" in r.stderr and "perturbed" in r.stderr
    r = cli("refine", dataset, "--proposals", "perturbed", "--refiner", "waveletkan", "--passes", "0")
    assert r.returncode == 2 and "argument --passes: a count is a positive integer" in r.stderr and "Traceback" not in r.stderr


def test_icp_baseline_refines_perturbed_proposals(dataset):
    r = cli("refine", dataset, "--proposals", "perturbed", "--refiner", "icp", "--json")
    assert r.returncode == 0, r.stderr
    after = json.loads(r.stdout)
    before = json.loads(cli("errors", dataset, dataset / "proposals" / "perturbed.csv", "--json").stdout)
    assert after["matched"] == before["matched"] > 3
    # ICP pulls the perturbed poses (te around 9 mm) onto the observed surface: the surface distance
    # drops; it does not learn rotation (the README gives the numbers)
    assert after["overall"]["adds_mm"]["median"] < before["overall"]["adds_mm"]["median"]
    side = json.loads((dataset / "refined" / "icp-perturbed.json").read_text())
    assert all(c["residual_t_mm"] <= 20.0 + 1e-6 for c in side["candidates"])  # bounded: no divergence
    r = cli("refine", dataset, "--proposals", "perturbed")
    assert r.returncode == 2 and "--checkpoint" in r.stderr


def test_bench_refine_reports_accuracy_latency_split_and_sweep(dataset):
    r = cli("bench", "refine", dataset, "--proposals", "perturbed", "--refiners", "none,waveletkan-compact,waveletkan-compact+icp",
            "--repeats", "2", "--sweep", "atoms=1,4", "width=16", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    none, wk = out["refiners"]["none"], out["refiners"]["waveletkan-compact"]
    assert none["params"] == 0 and wk["params"] > 1000
    assert none["accuracy"]["overall"]["count"] == wk["accuracy"]["overall"]["count"] > 3
    assert "refinement_cases" in wk["accuracy"] and wk["accuracy"]["most_confident"]["count"] > 0
    for b in ("16", "64"):
        lat = wk["latency_ms"][b]
        assert set(lat) == {"crop", "features", "network", "total"} and lat["total"] > 0
        assert abs(lat["crop"] + lat["features"] + lat["network"] - lat["total"]) < 0.5 * lat["total"]
    chain = out["refiners"]["waveletkan-compact+icp"]
    assert chain["params"] == wk["params"] and set(chain["latency_ms"]["64"]) == {"solve", "total"}
    assert chain["latency_ms"]["64"]["total"] > wk["latency_ms"]["64"]["total"]  # the network's pass, then ICP
    grid = out["sweep"]
    assert [(g["atoms"], g["width"]) for g in grid] == [(1, 16), (4, 16)] and grid[0]["params"] < grid[1]["params"]
    r = cli("bench", "refine", dataset, "--sweep", "depth=3")
    assert r.returncode == 2 and "atoms=" in r.stderr


def test_generated_training_data_is_cached_and_never_holds_held_out_parts(tmp_path, monkeypatch):
    import scenarios.scene
    import scenarios.training_data as td
    from scenarios.spec import ScenarioError

    monkeypatch.setenv("BINPICK_CACHE", str(tmp_path / "cache"))
    path = tmp_path / "train.toml"
    path.write_text(SCENARIO.replace("count = 8", "count = 4"))
    ds = td.generated_dataset(str(path), 1, 3)
    assert (ds / "DONE").exists() and (ds / "proposals" / "detector.csv").exists()
    data, prov = td.cached_training_set([ds], seed=3)
    assert data["T0"].shape[0] == prov["candidates"] > 10

    def no_simulation(*a, **k):
        raise AssertionError("the cached dataset was simulated again")

    monkeypatch.setattr(scenarios.scene, "build_scene", no_simulation)
    monkeypatch.setattr("scenarios.refiner_jobs.build_training_set", no_simulation)
    assert td.generated_dataset(str(path), 1, 3) == ds
    again, _ = td.cached_training_set([ds], seed=3)
    assert again["T0"].shape == data["T0"].shape
    monkeypatch.undo()  # a damaged candidate set is built again from the cached scenes, not a crash
    monkeypatch.setenv("BINPICK_CACHE", str(tmp_path / "cache"))
    samples = next(ds.glob("samples-*.pt"))
    samples.write_bytes(samples.read_bytes()[:5000])
    rebuilt, _ = td.cached_training_set([ds], seed=3)
    assert torch.equal(rebuilt["T0"], data["T0"]) and td.cached_training_set([ds], seed=3)[0]["T0"].shape == data["T0"].shape
    held = tmp_path / "held.toml"
    held.write_text(SCENARIO.replace('mix = ["seen"]', 'mix = ["held-out"]'))
    with pytest.raises(ScenarioError, match="held-out"):
        td.generated_dataset(str(held), 1, 3)


def test_a_learned_refiner_followed_by_icp_is_icp_from_its_poses(dataset):
    from perception.object_model import load_bop_models
    from refiner.registry import UnknownRefiner
    from scenarios.bop_read import load_frames, scene_dirs
    from scenarios.bop_results import read_results
    from scenarios.live_refiner import pick_refiner
    from scenarios.refine_data import scene_observation
    from scenarios.refiner_jobs import applied_correction, dataset_refiner, icp_refiner

    models = load_bop_models(dataset)
    d = scene_dirs(dataset)[0]
    frame = load_frames(d)[0]
    rows = [e for e in read_results(dataset / "proposals" / "perturbed.csv", models.keys())
            if (e.scene_id, e.im_id) == (frame.scene_id, frame.im_id)]
    obs, T0, ms = scene_observation(d, frame), np.array([e.T_cam_part for e in rows]), [models[e.obj_id] for e in rows]
    chain, net, _ = dataset_refiner("waveletkan-compact+icp")
    base, base_net, _ = dataset_refiner("waveletkan-compact")
    T, conf, residual = chain(obs, T0, ms)
    T1, conf1, _ = base(obs, T0, ms)
    T2, conf2, _ = icp_refiner(obs, T1, ms)
    assert np.allclose(T, T2) and np.allclose(conf, conf2) and not np.allclose(T, T1)
    assert np.allclose(residual, applied_correction(T0, T))
    assert sum(p.numel() for p in net.parameters()) == sum(p.numel() for p in base_net.parameters())
    assert pick_refiner("transformer+icp").name == "transformer+icp"
    with pytest.raises(UnknownRefiner, match="waveletkan\\+icp"):
        dataset_refiner("gear-net+icp")
    r = cli("refine", dataset, "--proposals", "perturbed", "--refiner", "waveletkan-compact+icp", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["matched"] == len(read_results(dataset / "proposals" / "perturbed.csv", models.keys()))
    assert (dataset / "refined" / "waveletkan-compact+icp-perturbed.csv").exists()


def test_training_candidates_follow_the_perturbed_errors_their_scene_was_exported_with(dataset, tmp_path):
    import shutil

    from scenarios.refiner_jobs import build_training_set

    def rotation_errors_deg(ds):
        data, _ = build_training_set([ds], seed=3)
        R0, Rg = data["T0"][:, :3, :3].double(), data["T_gt"][:, :3, :3].double()
        cos = ((torch.einsum("bij,bij->b", R0, Rg) - 1) / 2).clamp(-1, 1)
        return np.degrees(torch.arccos(cos).numpy())

    wide = tmp_path / "wide"
    shutil.copytree(dataset, wide)
    meta_path = wide / "test" / "000000" / "scene_meta.json"
    meta = json.loads(meta_path.read_text())
    meta["detector"]["perturbed_rotation_deg"] = 12.0
    meta_path.write_text(json.dumps(meta))
    base, scaled = rotation_errors_deg(dataset), rotation_errors_deg(wide)
    assert len(base) == len(scaled) > 20
    assert np.median(scaled) > 2.5 * np.median(base)  # the same draws, three times the scale
