"""Campaigns: determinism across worker counts, resume after SIGKILL, store safety."""
import os
import signal
import sqlite3
import subprocess
import sys
import time

import pytest

from scenarios.campaign import CampaignSpec, run_campaign
from scenarios.cli import main
from scenarios.run_store import RunStore, StoreError

TINY = """
name = "tiny"
description = "three parts, for campaign tests"
[bin]
inner_length_mm = 320
inner_width_mm = 240
depth_mm = 200
[parts]
mix = ["gearbox_housing", "box_housing", "stepped_block"]
count = 3
"""


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    path = tmp_path_factory.mktemp("scn") / "tiny.toml"
    path.write_text(TINY)
    return str(path)


def picks_of(out):
    store = RunStore(out, create=False)
    try:
        return [{k: v for k, v in p.items() if not k.endswith("_s")} for p in store.picks()]
    finally:
        store.close()


@pytest.fixture(scope="module")
def serial_run(tiny, tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    run_campaign(CampaignSpec(tiny, ("oracle",), 2, 7, max_picks=2), out, workers=1).close()
    return out


def test_one_and_two_workers_give_identical_picks(tiny, serial_run, tmp_path):
    run_campaign(CampaignSpec(tiny, ("oracle",), 2, 7, max_picks=2), tmp_path, workers=2).close()
    a, b = picks_of(serial_run), picks_of(tmp_path)
    assert len(a) == 4 and a == b


def test_ray_and_local_give_identical_picks(tiny, serial_run, tmp_path):
    pytest.importorskip("ray")
    run_campaign(CampaignSpec(tiny, ("oracle",), 2, 7, max_picks=2), tmp_path, workers=2, backend="ray").close()
    assert picks_of(tmp_path) == picks_of(serial_run)


def test_a_sweep_runs_every_level_on_the_same_piles(tiny, serial_run, tmp_path):
    import json

    from reports.report import build_report

    swept = tmp_path / "swept.toml"
    swept.write_text(open(tiny).read() + '[sweep]\nparameter = "sensor.global_dropout"\nvalues = [0.0, 0.3]\n')
    out = tmp_path / "run"
    run_campaign(CampaignSpec(str(swept), ("oracle",), 1, 7, max_picks=2), out, workers=1).close()
    picks = picks_of(out)
    assert sorted({(p["scene_id"], p["sweep_value"]) for p in picks}) == [(0, 0.0), (1, 0.3)]
    strip = lambda rows: [{k: v for k, v in p.items() if k != "sweep_value"} for p in rows]  # noqa: E731
    # level 0.0 is the unswept scenario (dropout 0 is the default): the same pile gives the same picks
    assert strip([p for p in picks if p["scene_id"] == 0]) == strip([p for p in picks_of(serial_run) if p["scene_id"] == 0])
    summary = json.loads((build_report(out).parent / "summary.json").read_text())
    levels = summary["refiners"]["oracle"]["success_by_sweep_level"]
    assert [lv["value"] for lv in levels] == [0.0, 0.3]
    assert sum(lv["picks"] for lv in levels) == len(picks)
    assert summary["config"]["sweep"] == "sensor.global_dropout"


def test_a_proposal_source_sweep_picks_from_each_source(tiny, tmp_path):
    import json

    from reports.report import build_report

    swept = tmp_path / "sources.toml"
    swept.write_text(open(tiny).read() + '[sweep]\nparameter = "detector.source"\nvalues = ["detector", "perturbed"]\n')
    out = tmp_path / "run"
    run_campaign(CampaignSpec(str(swept), ("none",), 1, 7, max_picks=1), out, workers=1).close()
    picks = picks_of(out)
    assert sorted(p["sweep_value"] for p in picks) == ["detector", "perturbed"]
    with sqlite3.connect(out / "campaign.sqlite") as db:  # the perturbed level's coarse poses are off the truth
        coarse = dict(db.execute("SELECT s.sweep_value, MAX(c.te_mm) FROM candidates c JOIN scenes s USING "
                                 "(refiner, scene_id) WHERE c.stage = 'coarse' GROUP BY s.sweep_value").fetchall())
    assert coarse["perturbed"] > 0.5
    report = build_report(out)
    levels = json.loads((report.parent / "summary.json").read_text())["refiners"]["none"]["success_by_sweep_level"]
    assert [lv["value"] for lv in levels] == ["detector", "perturbed"]
    assert (report.parent / "sweep_none.png").exists()


def test_unknown_backend_is_refused_before_any_work(tiny, tmp_path):
    from scenarios.campaign import BackendError

    with pytest.raises(BackendError, match="local, ray"):
        run_campaign(CampaignSpec(tiny, ("oracle",), 1, 7), tmp_path, backend="dask")
    assert not (tmp_path / "campaign.sqlite").exists()


def test_rerun_skips_finished_scenes_and_writes_nothing_twice(tiny, serial_run):
    before = picks_of(serial_run)
    run_campaign(CampaignSpec(tiny, ("oracle",), 2, 7, max_picks=2), serial_run).close()
    assert picks_of(serial_run) == before


def test_resume_after_sigkill_gives_the_same_picks(tiny, serial_run, tmp_path):
    cmd = [sys.executable, "-m", "scenarios.cli", "run", tiny, "--refiner", "oracle", "--scenes", "2", "--seed", "7",
           "--max-picks", "2", "--out", str(tmp_path)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=os.environ.copy())
    db = tmp_path / "campaign.sqlite"
    deadline = time.time() + 120
    while time.time() < deadline:  # kill as soon as the first scene is committed, mid-way through the second
        if db.exists():
            try:
                with sqlite3.connect(db) as c:
                    if c.execute("SELECT COUNT(*) FROM scenes").fetchone()[0] >= 1:
                        break
            except sqlite3.OperationalError:
                pass
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    with sqlite3.connect(db) as c:
        assert c.execute("SELECT COUNT(*) FROM scenes").fetchone()[0] == 1
    assert subprocess.run(cmd, capture_output=True).returncode == 0
    assert picks_of(tmp_path) == picks_of(serial_run)


def test_a_campaign_resumed_by_other_code_says_so_in_its_report(tiny, serial_run, tmp_path, monkeypatch, caplog):
    import json
    import shutil

    import scenarios.run_store
    from reports.report import build_report

    shutil.copy(serial_run / "campaign.sqlite", tmp_path / "campaign.sqlite")
    with sqlite3.connect(tmp_path / "campaign.sqlite") as c:  # scene 1 not picked yet
        for table in ("scenes", "picks", "candidates"):
            c.execute(f"DELETE FROM {table} WHERE scene_id = 1")
    first = RunStore(tmp_path, create=False).scene_code_versions()
    monkeypatch.setattr(scenarios.run_store, "code_version", lambda: "feedfacefeedface")
    with caplog.at_level("WARNING", logger="scenarios.campaign"):
        run_campaign(CampaignSpec(tiny, ("oracle",), 2, 7, max_picks=2), tmp_path, workers=1).close()
    assert "feedfacefeedface" in caplog.text
    assert picks_of(tmp_path) == picks_of(serial_run)
    store = RunStore(tmp_path, create=False)
    assert store.scene_code_versions() == {**first, "feedfacefeedface": 1} and sum(first.values()) == 1
    store.close()
    page = build_report(tmp_path).read_text()
    summary = json.loads((tmp_path / "report" / "summary.json").read_text())
    assert len(summary["scene_code_versions"]) == 2 and "more than one code version" in page


def test_a_store_from_before_scene_code_versions_and_visibility_opens_with_them_unrecorded(serial_run, tmp_path):
    import shutil

    shutil.copy(serial_run / "campaign.sqlite", tmp_path / "campaign.sqlite")
    with sqlite3.connect(tmp_path / "campaign.sqlite") as c:
        c.executescript("CREATE TABLE old AS SELECT refiner, scene_id, seed, parts, occupancy, picks, seconds, "
                        "sweep_value FROM scenes; DROP TABLE scenes; ALTER TABLE old RENAME TO scenes;")
        c.execute("ALTER TABLE picks DROP COLUMN visib_fract")
    before = [{k: v for k, v in p.items() if k != "visib_fract"} for p in picks_of(serial_run)]
    store = RunStore(tmp_path, create=False)
    assert store.scene_code_versions() == {"unrecorded": 2} and len(store.done()) == 2
    store.close()
    after = picks_of(tmp_path)
    assert {p["visib_fract"] for p in after} == {None} and [{k: v for k, v in p.items() if k != "visib_fract"}
                                                          for p in after] == before


def test_a_different_command_on_a_store_is_refused_and_the_store_kept(tiny, serial_run, capsys):
    before = picks_of(serial_run)
    assert main(["run", tiny, "--refiner", "oracle", "--scenes", "3", "--seed", "7", "--max-picks", "2",
                 "--out", str(serial_run)]) == 2
    assert "scenes" in capsys.readouterr().err
    assert picks_of(serial_run) == before


def test_compare_prints_the_refiners_paired_by_scene(tiny, tmp_path, capsys):
    assert main(["compare", tiny, "--refiners", "oracle,none", "--scenes", "1", "--seed", "7", "--max-picks", "1",
                 "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "paired by scene" in out and ("oracle vs none" in out or "none vs oracle" in out)


def test_the_store_knows_a_scenario_by_content_not_by_path(tiny, tmp_path):
    from scenarios.spec import load_scenario

    spec = CampaignSpec(tiny, ("oracle",), 2, 7, max_picks=2)
    moved = tmp_path / "elsewhere" / "tiny.toml"
    moved.parent.mkdir()
    moved.write_text(open(tiny).read())
    assert spec.config(load_scenario(tiny)) == spec.config(load_scenario(str(moved)))
    changed = tmp_path / "tiny.toml"
    changed.write_text(open(tiny).read().replace("count = 3", "count = 2"))
    assert spec.config(load_scenario(tiny)) != spec.config(load_scenario(str(changed)))


def test_foreign_or_missing_store_is_refused(tmp_path):
    with pytest.raises(StoreError, match="no run store"):
        RunStore(tmp_path / "nothing", create=False)
    bad = tmp_path / "foreign"
    bad.mkdir()
    with sqlite3.connect(bad / "campaign.sqlite") as c:
        c.execute("CREATE TABLE other (x)")
    with pytest.raises(StoreError, match="not a binpick run store"):
        RunStore(bad)
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "campaign.sqlite").write_bytes(b"not sqlite at all" * 100)
    with pytest.raises(StoreError):
        RunStore(tmp_path / "junk")


def test_unknown_refiner_is_refused_before_any_work(tiny, tmp_path, capsys):
    assert main(["run", tiny, "--refiner", "nope", "--scenes", "1", "--out", str(tmp_path / "x")]) == 2
    assert "unknown refiner" in capsys.readouterr().err
    assert not (tmp_path / "x" / "campaign.sqlite").exists()


def test_report_builds_and_its_numbers_match_the_picks_table(serial_run):
    import json

    from reports.report import build_report, wilson_interval

    index = build_report(serial_run)
    rep = index.parent
    page = index.read_text()
    for img in ("pick_success.png", "latency.png", "heat_oracle.png", "confidence_error_oracle.png",
                "calibration_oracle.png", "family_oracle.png", "recall_oracle.png"):
        assert (rep / img).stat().st_size > 0 and img in page
    summary = json.loads((rep / "summary.json").read_text())
    picks = picks_of(serial_run)
    s = summary["refiners"]["oracle"]
    ok = sum(p["success"] for p in picks)
    assert s["picks"] == len(picks) and s["successes"] == ok
    assert s["pick_success_ci95"] == list(wilson_interval(ok, len(picks)))
    assert sum(s["failure_causes"].values()) == len(picks) - ok
    cells = sum(c["picks"] for z in s["failure_heat_map"].values() for c in z.values())
    assert cells == len(picks)
    assert summary["config"]["refiners"] == ["oracle"]
    assert summary["paired"] == {"oracle": {}} and "Paired by scene" not in page  # nothing to pair with
    assert len(summary["scene_code_versions"]) == 1 and "more than one code version" not in page
    vis = s["success_by_visibility"]  # the target's visible fraction, in bands of 0.2
    assert sum(b["picks"] for b in vis) == len(picks) and "visibility_oracle.png" in page
    for b in vis:
        mine = [p for p in picks if b["visible"][0] <= p["visib_fract"] < b["visible"][1] + (b["visible"][1] == 1.0)]
        assert b["picks"] == len(mine) and b["pick_success"] == sum(p["success"] for p in mine) / len(mine)
    from scenarios.code_version import code_version
    assert summary["code_version"] == code_version() and len(code_version()) == 16
    assert set(summary["refiners"]["oracle"]["executable_pose_recall_by_family"].values()) == {1.0}  # oracle poses
    fams = {p["family"] for p in picks}
    assert set(s["success_by_family"]) == fams
    for f in fams:
        mine = [p for p in picks if p["family"] == f]
        assert s["success_by_family"][f] == sum(p["success"] for p in mine) / len(mine)
    assert sum(b["candidates"] for b in s["confidence_vs_te_mm"]) == s["refined_candidates"]


def test_wilson_interval_known_values():
    from reports.report import wilson_interval

    lo, hi = wilson_interval(8, 10)
    assert abs(lo - 0.490) < 1e-3 and abs(hi - 0.943) < 1e-3
    assert wilson_interval(0, 10)[0] == 0.0


def test_report_of_a_missing_store_exits_2(tmp_path, capsys):
    assert main(["report", str(tmp_path / "none")]) == 2
    assert "no run store" in capsys.readouterr().err


def test_export_csv_has_every_pick(serial_run):
    import csv

    from scenarios.export import export_store

    paths = export_store(serial_run, "csv")
    with open(next(p for p in paths if p.name == "picks.csv")) as f:
        rows = list(csv.DictReader(f))
    picks = picks_of(serial_run)
    assert len(rows) == len(picks)
    assert [r["part"] for r in rows] == [p["part"] for p in picks]
    assert main(["export", str(serial_run), "--format", "xlsx"]) == 2
