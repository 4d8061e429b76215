"""Jerk-limited trajectories with ruckig, sampled as plain arrays for the cell to follow.

The pip package only computes intermediate waypoints through a cloud service, so a path is timed
segment by segment, each rest to rest with phase synchronisation: all joints start and stop
together and the motion stays on the straight joint-space segment that the planner validated.
Cartesian lines are timed by a one-dimensional ruckig profile of the path parameter.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

SAMPLE_DT_S = 1.0 / 120.0


@dataclasses.dataclass(frozen=True)
class JointLimits:
    """Per-joint kinematic limits (radians, seconds). The xArm6's data sheet: 180 deg/s."""

    velocity_rad_s: np.ndarray
    acceleration_rad_s2: np.ndarray
    jerk_rad_s3: np.ndarray

    @staticmethod
    def xarm6(scale: float = 1.0) -> "JointLimits":
        v = np.full(6, np.pi) * scale
        return JointLimits(v, np.full(6, 8.0) * scale, np.full(6, 60.0) * scale)


@dataclasses.dataclass(frozen=True)
class JointTrajectory:
    """A sampled trajectory: (T,) times from 0, (T, 6) joint positions and velocities."""

    times_s: np.ndarray
    q_rad: np.ndarray
    qd_rad_s: np.ndarray

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1]) if len(self.times_s) else 0.0

    def then(self, other: "JointTrajectory") -> "JointTrajectory":
        """This trajectory followed by ``other`` (which must start where this one ends)."""
        t = np.concatenate([self.times_s, other.times_s[1:] + self.duration_s])
        return JointTrajectory(t, np.vstack([self.q_rad, other.q_rad[1:]]), np.vstack([self.qd_rad_s, other.qd_rad_s[1:]]))


def _profile(n: int, start, goal, vmax, amax, jmax, dt: float):
    otg, inp, traj = Ruckig(n), InputParameter(n), Trajectory(n)
    inp.current_position, inp.target_position = list(map(float, start)), list(map(float, goal))
    inp.current_velocity = inp.current_acceleration = [0.0] * n
    inp.target_velocity = inp.target_acceleration = [0.0] * n
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = list(vmax), list(amax), list(jmax)
    inp.synchronization = Synchronization.Phase
    result = otg.calculate(inp, traj)
    if result not in (Result.Working, Result.Finished):
        raise RuntimeError(f"ruckig could not time the segment: {result}")
    k = max(2, int(np.ceil(traj.duration / dt)) + 1)
    times = np.linspace(0.0, traj.duration, k)
    pos, vel = zip(*[traj.at_time(float(t))[:2] for t in times])
    return times, np.array(pos), np.array(vel)


def time_path(waypoints_rad: np.ndarray, limits: JointLimits, dt_s: float = SAMPLE_DT_S) -> JointTrajectory:
    """Time a (W, 6) joint path: one rest-to-rest ruckig segment per consecutive pair."""
    waypoints_rad = np.asarray(waypoints_rad, float)
    out = JointTrajectory(np.zeros(1), waypoints_rad[:1].copy(), np.zeros((1, waypoints_rad.shape[1])))
    for a, b in zip(waypoints_rad[:-1], waypoints_rad[1:]):
        if np.max(np.abs(b - a)) < 1e-9:
            continue
        t, q, qd = _profile(len(a), a, b, limits.velocity_rad_s, limits.acceleration_rad_s2, limits.jerk_rad_s3, dt_s)
        out = out.then(JointTrajectory(t, q, qd))
    return out


def time_line(length_m: float, speed_m_s: float, accel_m_s2: float, jerk_m_s3: float,
              dt_s: float = SAMPLE_DT_S) -> tuple[np.ndarray, np.ndarray]:
    """(T,) times and (T,) path fractions in [0, 1] of a jerk-limited straight move of ``length_m``."""
    if length_m < 1e-9:
        return np.zeros(2), np.array([0.0, 1.0])
    t, s, _ = _profile(1, [0.0], [length_m], [speed_m_s], [accel_m_s2], [jerk_m_s3], dt_s)
    return t, np.clip(s[:, 0] / length_m, 0.0, 1.0)
