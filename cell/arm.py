"""The xArm6 in a World: joints, IK, and joint-space trajectory following in physics.

Trajectories are plain arrays (times, joint positions, joint velocities), so this layer needs
nothing from the planner. Tracking uses POSITION_CONTROL with velocity feed-forward.
"""
from __future__ import annotations

import dataclasses
import logging

import numpy as np

from cell.arm_urdf import TOOLS, ToolGeometry, arm_urdf_path
from cell.se3 import T_from_pos_quat, pos_quat_from_T, rotation_angle_rad
from cell.world import World

log = logging.getLogger(__name__)

ARM_JOINTS = (1, 2, 3, 4, 5, 6)
"""PyBullet joint indices of joints 1-6 (index 0 is the fixed world joint)."""
ARM_GROUP = 0x2
"""Collision filter group of the arm's links; the scene is in group 0x1."""
SCENE_GROUP = 0x1
HOME_Q_RAD = np.array([0.0, -0.6, -0.9, 0.0, 1.5, 0.0])
"""A joint configuration with the tool pointing down in front of the robot."""
FINGER_FRICTION = 1.2
FINGER_SPINNING_FRICTION = 0.01
"""The jaw fingers' friction coefficients while they grip (see :meth:`Arm.set_finger_friction`)."""


@dataclasses.dataclass(frozen=True)
class Tracking:
    """How well a trajectory was followed."""

    max_joint_error_rad: float
    final_joint_error_rad: float
    steps: int


class Arm:
    """An xArm6 with one tool ('suction' or 'jaw'), fixed at ``T_world_base``."""

    def __init__(self, world: World, tool: str = "suction", T_world_base: np.ndarray | None = None,
                 geometry: ToolGeometry = ToolGeometry()):
        if tool not in TOOLS:
            raise ValueError(f"unknown tool {tool!r}; available: {', '.join(TOOLS)}")
        self.world, self.tool, self.geometry = world, tool, geometry
        p = world.p
        pos, quat = pos_quat_from_T(np.eye(4) if T_world_base is None else T_world_base)
        self.body = p.loadURDF(arm_urdf_path(tool, geometry), basePosition=pos.tolist(),
                               baseOrientation=quat.tolist(), useFixedBase=True)
        names = {p.getJointInfo(self.body, j)[12].decode(): j for j in range(p.getNumJoints(self.body))}
        self.tcp_link = names["tcp"]
        self.finger_joints = tuple(names[n] for n in ("finger_left", "finger_right") if n in names)
        info = [p.getJointInfo(self.body, j) for j in ARM_JOINTS]
        self.lower_rad = np.array([i[8] for i in info])
        self.upper_rad = np.array([i[9] for i in info])
        self._movable = [j for j in range(p.getNumJoints(self.body)) if p.getJointInfo(self.body, j)[2] != p.JOINT_FIXED]
        lo, hi = ([p.getJointInfo(self.body, j)[k] for j in self._movable] for k in (8, 9))
        self._null_space_bounds = dict(lowerLimits=lo, upperLimits=hi, jointRanges=[b - a for a, b in zip(lo, hi)])
        """Null-space IK bounds, one entry per movable joint (the jaw's fingers too)."""
        self._turns_freely = self.upper_rad - self.lower_rad > 2 * np.pi
        self.max_force_n = np.array([i[10] for i in info]) * 2.0
        self.max_velocity_rad_s = np.array([i[11] for i in info])
        for j in range(-1, p.getNumJoints(self.body)):
            p.changeDynamics(self.body, j, linearDamping=0.0, angularDamping=0.0)
            # own group, so that sensing rays (mask SCENE_GROUP) pass through the arm and its tool
            p.setCollisionFilterGroupMask(self.body, j, ARM_GROUP, 0xFFFF)
        self.set_finger_friction(True)
        self.set_q(HOME_Q_RAD)

    def set_finger_friction(self, on: bool) -> None:
        """The jaw fingers' friction: gripping (on), or none at all while they let go (off)."""
        for j in self.finger_joints:
            # friction anchors keep a pinched part from creeping out of the fingers (PyBullet's
            # friction otherwise lets thin parts slip at any grip force)
            self.world.p.changeDynamics(self.body, j, lateralFriction=FINGER_FRICTION if on else 0.0,
                                        spinningFriction=FINGER_SPINNING_FRICTION if on else 0.0,
                                        frictionAnchor=int(on))

    # -- state ----------------------------------------------------------------------------------
    def q(self) -> np.ndarray:
        """(6,) joint positions, radians."""
        return np.array([s[0] for s in self.world.p.getJointStates(self.body, ARM_JOINTS)])

    def set_q(self, q_rad: np.ndarray, qd_rad_s: np.ndarray | None = None) -> None:
        """Teleport the joints (no physics) to (6,) positions, with (6,) velocities (default 0), and hold them."""
        qd = np.zeros(6) if qd_rad_s is None else np.asarray(qd_rad_s, float)
        for j, v, w in zip(ARM_JOINTS, q_rad, qd):
            self.world.p.resetJointState(self.body, j, float(v), float(w))
        self._command(np.asarray(q_rad, float), qd)

    def T_world_tcp(self) -> np.ndarray:
        """4x4 world pose of the tool centre point."""
        s = self.world.p.getLinkState(self.body, self.tcp_link, computeForwardKinematics=True)
        return T_from_pos_quat(s[4], s[5])

    # -- inverse kinematics ---------------------------------------------------------------------
    def solve_ik(self, T_world_tcp: np.ndarray, q_seed: np.ndarray | None = None, restarts: int = 4,
                 tol_m: float = 5e-4, tol_rad: float = 2e-3, rng: np.random.Generator | None = None):
        """Joint positions (6,) reaching ``T_world_tcp``, or None; the arm's state is restored after.

        PyBullet's damped least-squares IK with 100 iterations, restarted from the seed and then
        from random configurations; a solution must be within limits and tolerance. When none is,
        the same restarts run PyBullet's null-space IK, which keeps the joints inside their limits
        (for suction approaches tilted about 50 degrees over the bin the plain solver's answers lay
        outside them). The +-360 degree joints are returned at the turn nearest the seed.
        """
        saved = self.q()
        seed = saved if q_seed is None else np.asarray(q_seed, float)
        pos, quat = pos_quat_from_T(T_world_tcp)
        try:
            for null_space in (False, True):
                rng_k = rng or np.random.default_rng(0)
                for k in range(restarts + 1):
                    q = self._ik_attempt(pos, quat, seed if k == 0 else rng_k.uniform(self.lower_rad, self.upper_rad),
                                         null_space)
                    T = self.T_world_tcp()
                    dp = np.linalg.norm(T[:3, 3] - T_world_tcp[:3, 3])
                    dr = rotation_angle_rad(T[:3, :3], T_world_tcp[:3, :3])
                    q = self._nearest_turn(q, seed)
                    in_limits = np.all(q >= self.lower_rad - 1e-6) and np.all(q <= self.upper_rad + 1e-6)
                    if dp < tol_m and dr < tol_rad and in_limits:
                        return q
        finally:
            self._reset_q(saved)
        return None

    def _nearest_turn(self, q_rad: np.ndarray, near_rad: np.ndarray) -> np.ndarray:
        """(6,) ``q_rad`` with each joint that can turn more than once (the xArm6's +-360 degree
        joints) moved by whole turns to the angle nearest ``near_rad`` where that is within its
        limits: a wrist at +300 degrees is the pose of one at -60 degrees, nearer a seed at 0."""
        turns = np.round((np.asarray(near_rad, float) - q_rad) / (2 * np.pi))
        moved = q_rad + 2 * np.pi * turns
        ok = self._turns_freely & (moved >= self.lower_rad) & (moved <= self.upper_rad)
        return np.where(ok, moved, q_rad)

    def _ik_attempt(self, pos: np.ndarray, quat: np.ndarray, q_start: np.ndarray, null_space: bool) -> np.ndarray:
        """(6,) joints of three chained IK solves from ``q_start``; the arm is left there (for FK)."""
        p, q = self.world.p, q_start
        fingers = {j: p.getJointState(self.body, j)[0] for j in self.finger_joints}
        for _ in range(3):
            self._reset_q(q)
            limits = {}
            if null_space:  # rest pose: where the attempt is
                rest = {**dict(zip(ARM_JOINTS, q)), **fingers}
                limits = dict(self._null_space_bounds, restPoses=[rest[j] for j in self._movable])
            sol = p.calculateInverseKinematics(self.body, self.tcp_link, pos.tolist(), quat.tolist(),
                                               maxNumIterations=100, residualThreshold=1e-6, **limits)
            q = np.array(sol[:6])
        self._reset_q(q)
        return q

    def _reset_q(self, q_rad) -> None:
        for j, v in zip(ARM_JOINTS, q_rad):
            self.world.p.resetJointState(self.body, j, float(v), 0.0)

    # -- control --------------------------------------------------------------------------------
    def _command(self, q_rad: np.ndarray, qd_rad_s: np.ndarray) -> None:
        self.world.p.setJointMotorControlArray(
            self.body, list(ARM_JOINTS), self.world.p.POSITION_CONTROL, targetPositions=q_rad.tolist(),
            targetVelocities=qd_rad_s.tolist(), forces=self.max_force_n.tolist(),
            positionGains=[0.3] * 6, velocityGains=[1.0] * 6)

    def follow(self, times_s: np.ndarray, q_rad: np.ndarray, qd_rad_s: np.ndarray | None = None,
               on_step=None, settle_s: float = 0.1) -> Tracking:
        """Track a sampled trajectory in physics: (T,) times from 0, (T, 6) positions and velocities.

        Targets are interpolated linearly at every physics step; ``on_step()`` runs after each step
        (tools use it to monitor their grasp) and stops the motion where it returns True. The last
        target is held for ``settle_s`` more.
        """
        times_s = np.asarray(times_s, float)
        q_rad = np.asarray(q_rad, float)
        qd = np.zeros_like(q_rad) if qd_rad_s is None else np.asarray(qd_rad_s, float)
        if not (np.all(np.isfinite(q_rad)) and np.all(np.diff(times_s) >= 0)):
            raise ValueError("trajectory has non-finite positions or decreasing times")
        dt = self.world.settings.time_step_s
        n = int(np.ceil((times_s[-1] + settle_s) / dt))
        worst = 0.0
        for k in range(1, n + 1):
            t = min(k * dt, times_s[-1])
            target = np.array([np.interp(t, times_s, q_rad[:, j]) for j in range(6)])
            vel = np.array([np.interp(t, times_s, qd[:, j]) for j in range(6)]) if k * dt <= times_s[-1] else np.zeros(6)
            self._command(target, vel)
            self.world.step()
            worst = max(worst, float(np.max(np.abs(self.q() - target))))
            if on_step is not None and on_step():
                self._command(self.q(), np.zeros(6))
                return Tracking(worst, float(np.max(np.abs(self.q() - target))), k)
        return Tracking(worst, float(np.max(np.abs(self.q() - q_rad[-1]))), n)

    def move_linear(self, T_world_tcp_goal: np.ndarray, speed_m_s: float = 0.1, on_step=None,
                    steps: int = 20) -> Tracking:
        """Move the TCP along a straight line (orientation slerped) by IK at ``steps`` waypoints.

        Raises RuntimeError when a waypoint has no IK solution. For collision-aware motion use the
        planner; this is the cell's own primitive for short approach and lift moves.
        """
        from scipy.spatial.transform import Rotation, Slerp

        T0 = self.T_world_tcp()
        dist = float(np.linalg.norm(T_world_tcp_goal[:3, 3] - T0[:3, 3]))
        slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([T0[:3, :3], T_world_tcp_goal[:3, :3]])))
        qs, q = [self.q()], self.q()
        for s in np.linspace(0.0, 1.0, steps + 1)[1:]:
            T = np.eye(4)
            T[:3, :3] = slerp([s]).as_matrix()[0]
            T[:3, 3] = (1 - s) * T0[:3, 3] + s * T_world_tcp_goal[:3, 3]
            q = self.solve_ik(T, q_seed=q)
            if q is None:
                raise RuntimeError(f"no IK solution on the line to {np.round(T_world_tcp_goal[:3, 3], 3)} m")
            qs.append(q)
        duration = max(dist / speed_m_s, 0.2)
        times = np.linspace(0.0, duration, len(qs))
        qs = np.array(qs)
        qd = np.gradient(qs, times, axis=0)
        return self.follow(times, qs, qd, on_step=on_step)
