import numpy as np
import pytest

from cell.bin import BinSpec, inside_inner_volume, spawn_bin
from cell.clutter import SettleParams, spawn_pile
from cell.occupancy import occupancy
from cell.part_catalog import get_part, part_names
from cell.se3 import inv_T, make_T
from cell.world import World
from scenarios.scene import build_scene
from scenarios.spec import load_scenario, scenario_files


def pile_poses(seed, count=8):
    with World() as w:
        spec = BinSpec()
        spawn_bin(w, spec)
        pile = spawn_pile(w, spec, part_names(False), np.random.default_rng(seed), count=count)
        return [p.name for p in pile.parts], np.array([p.T_world_part for p in pile.parts])


def test_same_seed_same_pile_other_seed_other_pile():
    names_a, poses_a = pile_poses(5)
    names_b, poses_b = pile_poses(5)
    names_c, poses_c = pile_poses(6)
    assert names_a == names_b and np.array_equal(poses_a, poses_b)
    assert names_a != names_c or not np.allclose(poses_a, poses_c, atol=1e-3)


@pytest.mark.parametrize("name", sorted(scenario_files()))
def test_every_scenario_settles_within_timeout_inside_the_bin(name):
    s = load_scenario(name)
    params = SettleParams()
    with build_scene(s, seed=11) as scene:
        assert scene.pile.settle, "no settling happened"
        for r in scene.pile.settle:
            assert r.sim_time_s <= params.timeout_s + 1e-9
        last = scene.pile.settle[-1]
        assert last.settled or last.moving_parts <= 2, f"{last.moving_parts} parts still moving at the timeout"
        T_bin_world = inv_T(scene.bin.T_world_bin)
        centres = np.array([(T_bin_world @ p.T_world_part)[:3, 3] for p in scene.pile.parts])
        assert inside_inner_volume(scene.bin, centres).all()
        if s.parts.fill_ratio:
            assert scene.pile.occupancy >= s.parts.fill_ratio - 0.05 or len(scene.pile.parts) >= s.parts.max_parts
        else:
            assert len(scene.pile.parts) + len(scene.pile.escaped) == s.parts.count


def test_occupancy_of_a_flat_box_is_its_footprint():
    spec = BinSpec(inner_length_m=0.2, inner_width_m=0.2)
    m = get_part("stepped_block")  # footprint 50 x 32 mm lying flat
    occ = occupancy(spec, [(m, make_T(t=[0.0, 0.0, 0.02]))], cell_m=0.001)
    assert occ == pytest.approx(0.05 * 0.032 / 0.04, rel=0.05)


def test_a_polygon_shrinks_by_its_offset_on_every_side_and_a_sliver_vanishes():
    from cell.occupancy import _shrink_convex

    square = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]])
    for poly in (square, square[::-1]):  # either winding
        out = _shrink_convex(poly, 0.5)
        assert sorted(map(tuple, np.round(out, 12))) == [(0.5, 0.5), (0.5, 3.5), (3.5, 0.5), (3.5, 3.5)]
    assert _shrink_convex(np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 0.8], [0.0, 0.8]]), 0.5) is None


def test_polygons_shrunk_together_are_shrunk_each_as_alone():
    from cell.occupancy import _shrink_convex_all

    square = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]])
    sliver = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 0.8], [0.0, 0.8]])
    hexagon = 3.0 * np.column_stack([np.cos(np.arange(6) * np.pi / 3), np.sin(np.arange(6) * np.pi / 3)]) + 10
    line = np.array([[0.0, 0.0], [1.0, 1.0]])
    out = _shrink_convex_all([square, sliver, line, hexagon[::-1], square + 7], 0.5)
    assert out[1] is None and out[2] is None
    assert sorted(map(tuple, np.round(out[0], 12))) == [(0.5, 0.5), (0.5, 3.5), (3.5, 0.5), (3.5, 3.5)]
    assert np.allclose(out[4], out[0] + 7)
    apothem = np.linalg.norm(out[3] - 10, axis=1) * np.cos(np.pi / 6)  # a regular hexagon stays one
    assert len(out[3]) == 6 and np.allclose(apothem, 3.0 * np.cos(np.pi / 6) - 0.5)


def _largest_move_after_respawn_m(spec, pile, seconds=2.0):
    """Largest move of any part of ``pile`` over ``seconds`` after spawning it in a fresh World."""
    from cell.clutter import body_poses, respawn_pile

    with World() as w:
        spawn_bin(w, spec)
        ids = [p.body_id for p in respawn_pile(w, pile).parts]
        before = body_poses(w, ids)
        w.step(int(round(seconds / w.settings.time_step_s)))
        return float(np.max(np.linalg.norm(body_poses(w, ids)[:, :3, 3] - before[:, :3, 3], axis=1)))


def test_a_pile_recorded_off_rest_is_recorded_again_until_its_respawn_stays_still():
    from cell.clutter import Pile, PlacedPart, rest_after_respawn

    spec = BinSpec()
    rest_z = 2e-4 - get_part("stepped_block").mesh.vertices[:, 2].min()  # lying flat, bin frame
    lying = spec.T_world_bin @ make_T(t=[0.0, 0.0, rest_z])
    hovering = spec.T_world_bin @ make_T(t=[0.08, 0.0, rest_z + 0.035])
    names = ["stepped_block", "stepped_block"]
    pile = Pile(tuple(PlacedPart(-1, n, T, "centre") for n, T in zip(names, [lying, hovering])), (), 0.1, ())
    assert _largest_move_after_respawn_m(spec, pile) > 0.02
    rested = rest_after_respawn(spec, pile)
    assert len(rested.rest_moves_m) >= 2 and rested.rest_moves_m[0] > 0.02
    assert rested.rest_moves_m[-1] < SettleParams().rest_max_move_m
    assert len(rested.settle) == len(rested.rest_moves_m) - 1  # one settle per failed probe
    z = [(inv_T(spec.T_world_bin) @ p.T_world_part)[2, 3] for p in rested.parts]
    assert z[1] < rest_z + 0.003, f"the hovering block was not recorded where it fell: z = {z[1]:.3f} m"
    assert _largest_move_after_respawn_m(spec, rested) < 1e-3
    again = rest_after_respawn(spec, rested)  # at rest already: returned as it was, after one probe
    assert len(again.rest_moves_m) == 1
    assert all(np.array_equal(a.T_world_part, b.T_world_part) for a, b in zip(again.parts, rested.parts))


def test_a_dense_pile_stays_still_when_spawned_again():
    s = load_scenario("dense")
    with build_scene(s, seed=11) as scene:
        assert scene.pile.rest_moves_m and scene.pile.rest_moves_m[-1] < SettleParams().rest_max_move_m
        assert _largest_move_after_respawn_m(scene.bin, scene.pile) < SettleParams().rest_max_move_m
