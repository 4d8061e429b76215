"""Shaking the bin to free parts that no grasp can reach (against a wall, in a corner).

Real bin-picking cells shake or vibrate the bin when nothing left is pickable. Here the bin is
shaken horizontally, first along its length and then along its width, with the bin's acceleration
``a(t) = a_peak cos(2 pi f t)`` for whole cycles: its velocity ``a_peak sin(2 pi f t) / (2 pi f)``
and its displacement ``a_peak (1 - cos(2 pi f t)) / (2 pi f)^2`` are zero again at the end of every
cycle, so the bin ends where it started, at rest. The shake is
simulated in the bin's own frame, which the shake accelerates: the bin body stays where it is and
every part feels the inertial force ``-m a(t)`` at its centre of mass. The parts' motion relative
to the bin is then the same as with the bin moving, without teleporting a static body through
contacts. A part slides once the bin accelerates faster than friction can follow (part-on-bin
friction 0.6 x 0.6 = 0.36 in Bullet: 3.5 m/s^2), so a part held against a wall is thrown off it.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from cell.clutter import SettleParams, SettleReport, settle
from cell.world import World


@dataclasses.dataclass(frozen=True)
class ShakeParams:
    peak_accel_m_s2: float = 8.0
    """Amplitude of the bin's acceleration (at 3 Hz the bin travels 45 mm and back per cycle)."""
    frequency_hz: float = 3.0
    cycles_per_axis: int = 3
    settle: SettleParams = SettleParams(timeout_s=2.0)
    """How the pile is let come to rest afterwards."""


def bin_acceleration_m_s2(t_s: np.ndarray, params: ShakeParams) -> np.ndarray:
    """(T, 2) acceleration of the bin along its (x, y) axes, m/s^2, at times ``t_s`` (T,) from the
    shake's start: ``cycles_per_axis`` cosine cycles along x, then as many along y, zero after."""
    period = 1.0 / params.frequency_hz
    span = params.cycles_per_axis * period
    t = np.asarray(t_s, float)
    a = params.peak_accel_m_s2 * np.cos(2 * np.pi * params.frequency_hz * t)
    out = np.zeros((len(t), 2))
    out[:, 0] = np.where(t < span, a, 0.0)
    out[:, 1] = np.where((t >= span) & (t < 2 * span), a, 0.0)
    return out


def shake_bin(world: World, part_bodies, R_world_bin: np.ndarray, params: ShakeParams = ShakeParams()
              ) -> SettleReport:
    """Shake the bin (rotation ``R_world_bin`` (3, 3)) under the parts ``part_bodies``, then let them
    settle; returns how the settling went. Raises FloatingPointError on a physics blow-up."""
    p, dt = world.p, world.settings.time_step_s
    bodies = list(part_bodies)
    mass = np.array([p.getDynamicsInfo(b, -1)[0] for b in bodies])
    steps = int(round(2 * params.cycles_per_axis / params.frequency_hz / dt))
    accel_bin = bin_acceleration_m_s2((np.arange(steps) + 0.5) * dt, params)
    accel_world = accel_bin @ R_world_bin[:, :2].T  # (T, 3)
    for a in accel_world:
        for b, m in zip(bodies, mass):
            centre = p.getBasePositionAndOrientation(b)[0]
            p.applyExternalForce(b, -1, (-m * a).tolist(), centre, p.WORLD_FRAME)
        world.step(1)
    return settle(world, bodies, params.settle)
