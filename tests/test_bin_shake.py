"""Shaking the bin: the motion returns to rest where it started, and a part in a corner is thrown off it."""
import numpy as np

from cell.bin import BinSpec, spawn_bin, wall_distances_m
from cell.bin_shake import ShakeParams, bin_acceleration_m_s2, shake_bin
from cell.clutter import settle
from cell.part_body import spawn_part
from cell.part_catalog import get_part
from cell.pick_execution import T_world_body
from cell.se3 import inv_T, make_T, transform_points
from cell.world import World


def test_the_shaken_bin_ends_at_rest_where_it_started():
    P = ShakeParams()
    dt = 1e-4
    t = np.arange(0.0, 2 * P.cycles_per_axis / P.frequency_hz + 0.2, dt) + dt / 2
    a = bin_acceleration_m_s2(t, P)
    v = np.cumsum(a, axis=0) * dt
    x = np.cumsum(v, axis=0) * dt
    assert np.abs(a).max() > 0.99 * P.peak_accel_m_s2
    assert np.abs(v[-1]).max() < 1e-3 and np.abs(x[-1]).max() < 1e-4  # back at rest, at the start
    assert np.abs(x).max() > 0.01  # it did move: centimetres
    assert not np.any((a[:, 0] != 0) & (a[:, 1] != 0))  # one axis at a time


def test_a_part_in_a_corner_is_shaken_off_the_walls():
    spec = BinSpec()
    m = get_part("box_housing")
    with World() as w:
        spawn_bin(w, spec)
        half = m.extents_m / 2
        corner = np.array([spec.inner_length_m / 2 - half[0] - 0.001, spec.inner_width_m / 2 - half[1] - 0.001, half[2] + 0.002])
        body = spawn_part(w, m, spec.T_world_bin @ make_T(t=corner))
        settle(w, [body])

        def walls_mm():
            p_bin = transform_points(inv_T(spec.T_world_bin), T_world_body(w, body)[None, :3, 3])
            return np.sort(wall_distances_m(spec, p_bin)[0])[:2] * 1e3

        before = walls_mm()
        report = shake_bin(w, [body], spec.T_world_bin[:3, :3])
        after = walls_mm()
    assert report.settled
    assert after.min() > before.min() + 10  # off both walls by at least a centimetre
    assert after.min() > 0  # and still inside the bin
