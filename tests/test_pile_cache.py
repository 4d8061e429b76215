import numpy as np
import pytest

import scenarios.pile_cache as pile_cache
from cell.clutter import SettleParams
from scenarios.scene import build_scene
from scenarios.spec import parse_scenario

SMALL = parse_scenario("""
name = "cache-test"
[parts]
mix = ["seen"]
count = 5
""")


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("BINPICK_CACHE", str(tmp_path))
    return tmp_path


def _scene_facts(seed):
    with build_scene(SMALL, seed) as scene:
        return [p.name for p in scene.pile.parts], scene.T_cam_part(), scene.observation.depth_m.copy()


def test_a_cached_pile_builds_the_same_scene_without_simulating(fresh_cache, monkeypatch):
    names, T, depth = _scene_facts(3)
    assert len(list((fresh_cache / "piles").glob("3-*.json"))) == 1

    def no_simulation(*a, **k):
        raise AssertionError("the pile was simulated again")
    monkeypatch.setattr(pile_cache, "spawn_pile", no_simulation)
    names2, T2, depth2 = _scene_facts(3)
    assert names == names2 and np.array_equal(T, T2) and np.array_equal(depth, depth2)


def test_a_corrupt_entry_is_simulated_again_to_the_same_scene(fresh_cache, caplog):
    names, T, _ = _scene_facts(4)
    (path,) = (fresh_cache / "piles").glob("4-*.json")
    path.write_text("{not json")
    names2, T2, _ = _scene_facts(4)
    assert "unreadable" in caplog.text
    assert names == names2 and np.array_equal(T, T2)


def test_the_key_changes_with_seed_scenario_and_settling():
    base = pile_cache.pile_key(SMALL, 1, SettleParams())
    other = parse_scenario(SMALL_TEXT_WITH_COUNT_6)
    assert base != pile_cache.pile_key(SMALL, 2, SettleParams())
    assert base != pile_cache.pile_key(other, 1, SettleParams())
    assert base != pile_cache.pile_key(SMALL, 1, SettleParams(timeout_s=1.0))
    assert base == pile_cache.pile_key(SMALL, 1, SettleParams())


SMALL_TEXT_WITH_COUNT_6 = """
name = "cache-test"
[parts]
mix = ["seen"]
count = 6
"""


def test_scenarios_with_the_same_bin_and_parts_share_their_piles(fresh_cache, monkeypatch):
    import dataclasses

    names, T, _ = _scene_facts(6)

    def no_simulation(*a, **k):
        raise AssertionError("the pile was simulated again")
    monkeypatch.setattr(pile_cache, "spawn_pile", no_simulation)
    other = dataclasses.replace(SMALL, name="renamed", sensor=dataclasses.replace(SMALL.sensor, global_dropout=0.2))
    with build_scene(other, 6) as scene:
        assert [p.name for p in scene.pile.parts] == names and np.array_equal(scene.T_cam_part(), T)
