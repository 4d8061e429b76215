import json
import subprocess
import sys
import time

import pytest


def run(*args, **kw):
    return subprocess.run([sys.executable, "-m", "scenarios.cli", *args], capture_output=True, text=True, **kw)


def test_help_is_fast_and_imports_nothing_heavy():
    code = ("import sys, runpy; sys.argv=['binpick','--help']\n"
            "try:\n    runpy.run_module('scenarios.cli', run_name='__main__')\nexcept SystemExit: pass\n"
            "heavy = [m for m in ('torch', 'pybullet', 'trimesh', 'fcl', 'ompl') if m in sys.modules]\n"
            "print('HEAVY', heavy)")
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert "HEAVY []" in r.stdout
    assert "export-bop" in r.stdout
    assert time.perf_counter() - t0 < 5.0  # generous: a shared machine; the point is no heavy import


def test_scenarios_list_has_one_line_each():
    r = run("scenarios")
    assert r.returncode == 0
    lines = [ln for ln in r.stdout.splitlines() if ln.strip()]
    assert len(lines) >= 5 and any(ln.startswith("dense") for ln in lines)


def test_scene_command_writes_images_and_ground_truth(tmp_path):
    r = run("scene", "sparse", "--seed", "3", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    for f in ("rgb.png", "depth.png", "segmentation.png", "ground_truth.json"):
        assert (tmp_path / f).stat().st_size > 1000
    gt = json.loads((tmp_path / "ground_truth.json").read_text())
    assert len(gt["parts"]) == 12 and all("zone" in p and 0 <= p["visib_fract"] <= 1 for p in gt["parts"])
    assert "pybullet build time" not in r.stdout


def test_bench_scene_times_the_pile_simulation_apart_from_the_cached_build():
    r = run("bench", "scene", "--scenario", "sparse", "--repeats", "1", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["pile_simulation_s_median"] > 0 and out["scene_build_from_settled_pile_s_median"] > 0
    assert out["settle_steps_median"] > 0 and out["parts_median"] == 12


def test_bench_pick_times_a_pick_by_stage_and_execute_phase():
    r = run("bench", "pick", "--scenario", "sparse", "--picks", "1", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["picks"] == 1 and out["scenario"] == "sparse" and out["refiner"] == "oracle"
    stages = out["stage_s_median"]
    assert {"render", "propose", "refine", "plan", "execute"} <= set(stages)
    assert sum(stages.values()) == pytest.approx(out["pick_s_median"], rel=1e-6)
    assert out["picks_per_minute_one_core"] == pytest.approx(60 / out["pick_s_median"])
    (tool, phases), = out["execute_phase_s_median"].items()  # one pick, one tool
    assert tool in ("suction", "jaw") and phases["grasp"] > 0
    assert sum(phases.values()) <= stages["execute"] + 1e-6  # the phases are parts of the stage
    assert out["parts_woken_median"] >= 0


def test_a_negative_seed_zero_counts_and_zero_epochs_are_refused_by_name(tmp_path):
    r = run("pick", "sparse", "--seed", "-1")
    assert r.returncode == 2 and "a seed is a non-negative integer, not '-1'" in r.stderr and "Traceback" not in r.stderr
    for args in (("pick", "sparse", "--max-picks", "-1"), ("bench", "pick", "--picks", "0"), ("bench", "scene", "--repeats", "0"),
                 ("demo", "--scenes", "0"), ("demo", "--workers", "0"), ("export-bop", "sparse", "--scenes", "0", "--out", "x"),
                 ("run", "sparse", "--scenes", "0", "--out", "x"), ("compare", "sparse", "--refiners", "none", "--workers", "-2",
                                                                    "--out", "x")):
        r = run(*args)
        assert r.returncode == 2 and "a count is a positive integer" in r.stderr and "Traceback" not in r.stderr
    r = run("train", "--refiner", "mlp", "--data", str(tmp_path), "--epochs", "0", "--out", str(tmp_path / "x.pt"))
    assert r.returncode == 2 and "argument --epochs: a count is a positive integer, not '0'" in r.stderr
    assert "Traceback" not in r.stderr


def test_a_pick_checkpoint_runs_its_own_network_and_is_refused_for_a_refiner_without_weights(tmp_path):
    from refiner.checkpoint import CheckpointError, save_checkpoint
    from refiner.networks import NetConfig, RefinerNet
    from scenarios.live_refiner import pick_refiner

    path = tmp_path / "mine.pt"
    save_checkpoint(path, RefinerNet(NetConfig(kind="mlp")), {"refiner": "mlp"})
    own = pick_refiner(None, path)
    assert own.name == "mlp" and own.net is not None and own.net.cfg.kind == "mlp"
    assert pick_refiner(None).name == "none" and pick_refiner(None).net is None
    for name in ("none", "oracle", "icp"):
        with pytest.raises(CheckpointError, match="has no weights to load"):
            pick_refiner(name, path)
