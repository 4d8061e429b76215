import subprocess
import sys

import pytest

from scenarios.spec import ScenarioError, load_scenario, parse_scenario, scenario_files

GOOD = '[parts]\nmix = ["seen"]\ncount = 5\n'


def test_bundled_scenarios_are_valid():
    names = set(scenario_files())
    assert {"sparse", "dense", "deep-bin", "dropout", "unseen-parts"} <= names
    for n in names:
        load_scenario(n)
    assert load_scenario("deep-bin").bin.depth_mm == 360
    assert 0.7 <= load_scenario("dense").parts.fill_ratio <= 0.9
    assert set(load_scenario("unseen-parts").expanded_mix()) == {"hex_cap", "pipe_clamp", "lever"}
    assert not set(load_scenario("dense").expanded_mix()) & {"hex_cap", "pipe_clamp", "lever"}


@pytest.mark.parametrize("text, words", [
    (GOOD + "[bin]\ndepth_mm = 500\n", ["f.toml", "bin.depth_mm", "500", "80 to 360"]),
    (GOOD + "[bin]\ndeep = 1\n", ["f.toml", "unknown key", "bin.deep", "depth_mm"]),
    ("colour = 'red'\n" + GOOD, ["unknown key", "'colour'", "bin", "sensor"]),
    ('[parts]\ncount = "many"\n', ["parts.count", "many", "integer"]),
    ('[parts]\nmix = ["gear"]\ncount = 3\n', ["gear", "l_bracket", "seen"]),
    ('[parts]\ncount = 3\nfill_ratio = 0.5\n', ["exactly one", "count", "fill_ratio"]),
    (GOOD + "[sensor]\nglobal_dropout = 0.9\n", ["sensor.global_dropout", "0.9", "0 to 0.6"]),
    (GOOD + "[sensor]\nclean = 1\n", ["sensor.clean", "true or false"]),
    (GOOD + "[detector]\nperturbed_rotation_deg = 60\n", ["detector.perturbed_rotation_deg", "60", "0 to 45"]),
    (GOOD + "[planner]\nconfidence = \"best\"\n", ["planner.confidence", "best", "refiner, refiner_x_score"]),
    ("[bin\n", ["not valid TOML"]),
])
def test_malformed_scenarios_name_file_key_value_and_allowed(text, words):
    with pytest.raises(ScenarioError) as e:
        parse_scenario(text, "f.toml")
    for w in words:
        assert w in str(e.value)


def test_cli_reports_scenario_errors_with_exit_2_and_no_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(GOOD + "[camera]\ntilt_deg = 75\n")
    r = subprocess.run([sys.executable, "-m", "scenarios.cli", "scenarios", "check", str(bad)],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert "camera.tilt_deg" in r.stderr and "0 to 60" in r.stderr
    assert "Traceback" not in r.stderr
    r = subprocess.run([sys.executable, "-m", "scenarios.cli", "scene", str(tmp_path / "none.toml"), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True)
    assert r.returncode == 2 and "dense" in r.stderr and "Traceback" not in r.stderr


def test_custom_mesh_in_scenario(tmp_path):
    from cell.part_catalog import get_part

    m = get_part("box_housing").mesh.copy()
    m.apply_scale(1000)
    m.export(tmp_path / "my_part.stl")
    s = parse_scenario('[parts]\nmix = ["u_bracket"]\ncount = 2\ncustom_meshes = ["my_part.stl"]\n',
                       str(tmp_path / "s.toml"))
    assert s.expanded_mix() == ["my_part", "u_bracket"]
    with pytest.raises(ScenarioError, match="custom_meshes"):
        parse_scenario('[parts]\ncount = 2\ncustom_meshes = ["nothere.stl"]\n', str(tmp_path / "s.toml"))


def test_sweep_levels_and_bad_sweeps():
    base = load_scenario("dense").source
    text = open(base).read()
    s = parse_scenario(text + '\n[sweep]\nparameter = "bin.depth_mm"\nvalues = [120, 200]\n', "swept.toml")
    levels = s.sweep_levels()
    assert [v for v, _ in levels] == [120.0, 200.0]
    assert [lv.bin.depth_mm for _, lv in levels] == [120.0, 200.0]
    assert all(lv.parts == s.parts and not lv.sweep.parameter for _, lv in levels)
    assert load_scenario("dense").sweep_levels() == [(None, load_scenario("dense"))]
    by_source = parse_scenario(text + '\n[sweep]\nparameter = "detector.source"\nvalues = ["detector", "perturbed"]\n',
                               "swept.toml").sweep_levels()
    assert [(v, lv.detector.source) for v, lv in by_source] == [("detector", "detector"), ("perturbed", "perturbed")]
    by_rank = parse_scenario(text + '\n[sweep]\nparameter = "planner.confidence"\nvalues = ["refiner", "refiner_x_score"]\n',
                             "swept.toml").sweep_levels()
    assert [(v, lv.planner.confidence) for v, lv in by_rank] == [("refiner", "refiner"),
                                                                  ("refiner_x_score", "refiner_x_score")]
    with pytest.raises(ScenarioError, match="detector.source = 'magic' is not allowed; choose one of detector, template"):
        parse_scenario('[parts]\ncount = 2\n[detector]\nsource = "magic"\n', "s.toml")
    for sweep, words in (('parameter = "sensor.clean"\nvalues = [1]', ["sensor.clean", "numeric"]),
                         ('parameter = "detector.source"\nvalues = ["oracle"]', ["oracle", "perturbed"]),
                         ('parameter = "bin.depth_mm"\nvalues = [500]', ["depth_mm", "500", "80 to 360"]),
                         ('parameter = "parts.fill_ratio"\nvalues = []', ["empty"])):
        with pytest.raises(ScenarioError) as e:
            parse_scenario(text + "\n[sweep]\n" + sweep, "swept.toml")
        assert all(w in str(e.value) for w in words), str(e.value)


def test_the_perturbed_sources_error_is_a_sweepable_scenario_key_that_reaches_the_proposals():
    from scenarios.bop_read import stored_detector_params
    from scenarios.scene import detector_params

    s = parse_scenario(GOOD + '[detector]\nsource = "perturbed"\nperturbed_rotation_deg = 8\n'
                       '[sweep]\nparameter = "detector.perturbed_lateral_mm"\nvalues = [1, 10]\n', "s.toml")
    levels = [detector_params(lv) for _, lv in s.sweep_levels()]
    assert [(p.perturbed_lateral_mm, p.perturbed_rotation_deg) for p in levels] == [(1.0, 8.0), (10.0, 8.0)]
    assert detector_params(load_scenario("dense")).perturbed_axial_mm == 6.0
    # an exported scene keeps them (scene_meta's 'detector'), so 'binpick propose' draws the same errors
    stored = stored_detector_params({"detector": {"source": "perturbed", "perturbed_rotation_deg": 8.0}})
    assert stored.perturbed_rotation_deg == 8.0 and stored.perturbed_lateral_mm == 4.0


def test_scenarios_keys_lists_every_key_with_its_real_default():
    from scenarios.spec import scenario_keys, toml_value

    keys = scenario_keys()
    top = [f"{k} = {toml_value(v)}" for k, v, _, _ in keys if "." not in k]
    sections: dict[str, list[str]] = {}
    for k, v, _, _ in keys:
        if "." in k:
            sec, name = k.split(".")
            sections.setdefault(sec, []).append(f"{name} = {toml_value(5 if k == 'parts.count' else v)}")
    text = "\n".join(top + [f"[{sec}]\n" + "\n".join(lines) for sec, lines in sections.items()]) + "\n"
    assert parse_scenario(text, "all.toml") == parse_scenario("[parts]\ncount = 5\n", "all.toml")
    assert {k: a for k, _, a, _ in keys}["detector.perturbed_rotation_deg"] == "0 to 45"
    r = subprocess.run([sys.executable, "-m", "scenarios.cli", "scenarios", "keys"], capture_output=True, text=True)
    assert r.returncode == 0 and len(r.stdout.splitlines()) == len(keys)
    assert any(line.split()[:3] == ["detector.source", '"detector"', "one"] for line in r.stdout.splitlines())


def test_the_seal_margin_is_3_mm_by_default_and_the_planners_default_is_the_same():
    from planner.plan_params import PlanParams
    assert parse_scenario(GOOD).planner.seal_offset_mm == 3.0
    assert PlanParams().seal_offset_m == pytest.approx(parse_scenario(GOOD).planner.seal_offset_mm * 1e-3)
    assert parse_scenario(GOOD + "[planner]\nseal_offset_mm = 0\n").planner.seal_offset_mm == 0.0
    with pytest.raises(ScenarioError, match="planner.seal_offset_mm.*0 to 10"):
        parse_scenario(GOOD + "[planner]\nseal_offset_mm = 12\n", "s.toml")
    assert parse_scenario(GOOD).planner.lift_retreat_mm == 0.0 and PlanParams().retreat_m == 0.0
    assert parse_scenario(GOOD + "[planner]\nlift_retreat_mm = 70\n").planner.lift_retreat_mm == 70.0


def test_every_part_is_simulated_by_default_and_freezing_far_parts_is_a_sweepable_choice():
    assert parse_scenario(GOOD).execution.freeze_beyond_mm == 0.0
    assert parse_scenario(GOOD + "[execution]\nfreeze_beyond_mm = 100\n").execution.freeze_beyond_mm == 100.0
    with pytest.raises(ScenarioError, match="execution.freeze_beyond_mm.*0 to 2000"):
        parse_scenario(GOOD + "[execution]\nfreeze_beyond_mm = -5\n", "s.toml")
    s = parse_scenario(GOOD + '[sweep]\nparameter = "execution.freeze_beyond_mm"\nvalues = [0, 100]\n')
    assert [lvl.execution.freeze_beyond_mm for _, lvl in s.sweep_levels()] == [0.0, 100.0]


def test_parts_sleep_until_touched_by_default_and_the_awake_cell_is_a_key_away():
    assert parse_scenario(GOOD).execution.sleep_until_touched is True
    assert parse_scenario(GOOD + "[execution]\nsleep_until_touched = false\n").execution.sleep_until_touched is False
    with pytest.raises(ScenarioError, match="execution.sleep_until_touched.*true or false"):
        parse_scenario(GOOD + "[execution]\nsleep_until_touched = 1\n", "s.toml")
