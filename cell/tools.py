"""Suction cup and parallel jaw, acting in physics through an :class:`cell.arm.Arm`.

Suction attaches only when a seal forms: rays from a ring of rim points along the approach axis must
all hit the same body, at nearly equal distances (a flat patch under the whole rim) and with normals
facing the cup. The grip is a fixed constraint whose force is limited to the vacuum force; if the
part slips against the cup beyond a tolerance, the seal is lost and the part drops.
The jaw closes both fingers with a limited force; the part is held by friction alone.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from cell.arm import SCENE_GROUP, Arm
from cell.se3 import T_from_pos_quat, inv_T, pos_quat_from_T, rotation_angle_rad, transform_points


@dataclasses.dataclass(frozen=True)
class SealResult:
    """Outcome of a seal test."""

    ok: bool
    reason: str
    """'sealed', 'rim_miss' (a rim ray hits nothing or another body), 'not_flat' or 'too_far'."""
    body: int
    """Body under the cup centre (-1: none)."""
    rim_spread_m: float
    """Max minus min rim-ray distance."""


@dataclasses.dataclass(frozen=True)
class SuctionParams:
    vacuum_force_n: float = 25.0
    """Largest force the seal transmits (about 80 kPa over the cup area)."""
    rim_points: int = 16
    flatness_tol_m: float = 0.0015
    """Largest spread of rim contact distances for a seal."""
    normal_tol_deg: float = 25.0
    """Largest angle between a rim hit normal and the cup axis."""
    contact_dist_m: float = 0.004
    """The rim must be within this distance of the surface to attach."""
    slip_tol_m: float = 0.004
    """Drift of the part against the cup that breaks the seal."""
    slip_tol_rad: float = 0.08


class SuctionCup:
    """The suction tool of an Arm built with ``tool='suction'``."""

    def __init__(self, arm: Arm, params: SuctionParams = SuctionParams()):
        if arm.tool != "suction":
            raise ValueError(f"SuctionCup needs an arm with the suction tool, not {arm.tool!r}")
        self.arm, self.params = arm, params
        self.constraint: int | None = None
        self.held_body: int | None = None
        self._T_tcp_part: np.ndarray | None = None
        self.lost_seal = False

    def seal_test(self) -> SealResult:
        """Cast rim rays along the tool z axis from 5 mm behind the cup face; judge the seal."""
        p, P = self.arm.world.p, self.params
        T = self.arm.T_world_tcp()
        r = self.arm.geometry.cup_radius_m * 0.9
        ang = np.linspace(0, 2 * np.pi, P.rim_points, endpoint=False)
        rim_tcp = np.column_stack([r * np.cos(ang), r * np.sin(ang), np.full(P.rim_points, -0.005)])
        starts = np.vstack([[0.0, 0.0, -0.005], rim_tcp])
        ends = starts + [0.0, 0.0, 0.03]
        hits = p.rayTestBatch(transform_points(T, starts).tolist(), transform_points(T, ends).tolist(),
                              collisionFilterMask=SCENE_GROUP)
        center_body = hits[0][0]
        axis = T[:3, 2]
        rim = hits[1:]
        if any(h[0] < 0 or h[0] != center_body or h[0] == self.arm.body for h in rim):
            return SealResult(False, "rim_miss", center_body, float("nan"))
        d = np.array([h[2] for h in rim]) * 0.03 - 0.005
        spread = float(d.max() - d.min())
        normals = np.array([h[4] for h in rim])
        cosang = -(normals @ axis)
        if spread > P.flatness_tol_m or np.any(cosang < np.cos(np.radians(P.normal_tol_deg))):
            return SealResult(False, "not_flat", center_body, spread)
        if d.max() > P.contact_dist_m:
            return SealResult(False, "too_far", center_body, spread)
        return SealResult(True, "sealed", center_body, spread)

    def activate(self) -> SealResult:
        """Switch the vacuum on: attach the part under the cup if the seal test passes."""
        seal = self.seal_test()
        if seal.ok:
            p = self.arm.world.p
            T_w_tcp = self.arm.T_world_tcp()
            pos, quat = p.getBasePositionAndOrientation(seal.body)
            T_tcp_part = inv_T(T_w_tcp) @ T_from_pos_quat(pos, quat)
            # the constraint's parent frame is relative to the tcp link's centre of mass frame (= link frame here)
            cpos, cquat = pos_quat_from_T(T_tcp_part)
            self.constraint = p.createConstraint(self.arm.body, self.arm.tcp_link, seal.body, -1, p.JOINT_FIXED,
                                                 [0, 0, 0], cpos.tolist(), [0, 0, 0], cquat.tolist())
            p.changeConstraint(self.constraint, maxForce=self.params.vacuum_force_n)
            self.held_body, self._T_tcp_part, self.lost_seal = seal.body, T_tcp_part, False
        return seal

    def monitor(self) -> None:
        """Call after each physics step while holding: drops the part if it slipped beyond tolerance."""
        if self.held_body is None:
            return
        p = self.arm.world.p
        pos, quat = p.getBasePositionAndOrientation(self.held_body)
        T_now = inv_T(self.arm.T_world_tcp()) @ T_from_pos_quat(pos, quat)
        slip = np.linalg.norm(T_now[:3, 3] - self._T_tcp_part[:3, 3])
        turn = rotation_angle_rad(T_now[:3, :3], self._T_tcp_part[:3, :3])
        if slip > self.params.slip_tol_m or turn > self.params.slip_tol_rad:
            self.release()
            self.lost_seal = True

    def release(self) -> None:
        """Switch the vacuum off."""
        if self.constraint is not None:
            self.arm.world.p.removeConstraint(self.constraint)
        self.constraint, self.held_body, self._T_tcp_part = None, None, None


@dataclasses.dataclass(frozen=True)
class JawParams:
    grip_force_n: float = 40.0
    """Force per finger when closing."""
    finger_speed_m_s: float = 0.08
    """Opening and free finger motion."""
    squeeze_speed_m_s: float = 0.02
    """Closing onto the part. At 0.08 m/s the 40 N fingers pushed through the 3 mm walls of a round
    cap in the contact solver (closed to 33 mm on its 48 mm diameter, and it fell out in the lift);
    at 0.02 m/s they stop at its surface, as a real gripper's slow force-controlled grip does."""
    settle_s: float = 0.15
    """Squeezing on after the fingers stalled on the part, before the grip counts as closed."""
    stall_window_s: float = 0.05
    stall_m: float = 0.0002
    """The fingers have stalled when both touch something and the gap closed by less than
    ``stall_m`` over the last ``stall_window_s`` (a tenth of what they travel free at the squeeze
    speed); a grip that never stalls squeezes for as long as the fingers could still need to meet."""


class ParallelJaw:
    """The parallel-jaw tool of an Arm built with ``tool='jaw'``; both fingers commanded together."""

    def __init__(self, arm: Arm, params: JawParams = JawParams()):
        if arm.tool != "jaw":
            raise ValueError(f"ParallelJaw needs an arm with the jaw tool, not {arm.tool!r}")
        self.arm, self.params = arm, params

    def opening_m(self) -> float:
        """Current gap between the fingers."""
        p = self.arm.world.p
        return float(sum(p.getJointState(self.arm.body, j)[0] for j in self.arm.finger_joints))

    def _drive(self, target_each_m: float, force_n: float, speed_m_s: float | None = None) -> None:
        p = self.arm.world.p
        for j in self.arm.finger_joints:
            p.setJointMotorControl2(self.arm.body, j, p.POSITION_CONTROL, targetPosition=target_each_m,
                                    force=force_n, maxVelocity=speed_m_s or self.params.finger_speed_m_s)

    def set_opening(self, opening_m: float) -> None:
        """Teleport the fingers to a gap (no physics), and hold it."""
        for j in self.arm.finger_joints:
            self.arm.world.p.resetJointState(self.arm.body, j, opening_m / 2, 0.0)
        self._drive(opening_m / 2, 200.0)

    def open(self, opening_m: float | None = None, duration_s: float = 0.4) -> None:
        """Open to ``opening_m`` (default: fully) in physics."""
        g = self.arm.geometry.max_opening_m if opening_m is None else opening_m
        self._drive(g / 2, 200.0)
        self.arm.world.step(int(duration_s / self.arm.world.settings.time_step_s))

    def close(self, timeout_s: float = 1.5) -> float:
        """Close with the grip force: at the finger speed until a finger touches something, then at
        the squeeze speed until both fingers stall on the part (or for as long as they could still
        need to meet), and ``settle_s`` more; returns the final opening (m)."""
        P, world = self.params, self.arm.world
        p, dt = world.p, world.settings.time_step_s
        fingers = self.arm.finger_joints
        self._drive(0.0, P.grip_force_n)
        for _ in range(int(timeout_s / dt)):
            world.step(1)
            if self.opening_m() < 1e-3 or any(p.getContactPoints(self.arm.body, linkIndexA=j) for j in fingers):
                break
        self._drive(0.0, P.grip_force_n, P.squeeze_speed_m_s)
        window = max(1, int(round(P.stall_window_s / dt)))
        gaps = [self.opening_m()]
        for _ in range(int(np.ceil(gaps[0] / 2 / P.squeeze_speed_m_s / dt))):
            world.step(1)
            gaps.append(self.opening_m())
            if len(gaps) > window and gaps[-window - 1] - gaps[-1] < P.stall_m and \
                    all(p.getContactPoints(self.arm.body, linkIndexA=j) for j in fingers):
                break
        world.step(int(np.ceil(P.settle_s / dt)))
        return self.opening_m()

    def release(self, held_body: int, duration_s: float = 0.3, settle_s: float = 0.3) -> None:
        """Open fully to let go of ``held_body`` (-1: none) and wait ``settle_s``, with the fingers'
        friction and the part's friction anchor off meanwhile: in the contact solver a part
        squeezed for seconds stays anchored to a finger after the grip opens (a c_clamp hung 11 cm
        above the tray on an open finger until the arm moved away), so only geometry, a part
        hooked on a finger, can keep it there.

        A contact made while the friction was on can keep it (Bullet stores a friction coefficient
        with each contact point, and one that persists from step to step is not always made anew:
        a sleeve_long and a c_clamp hung on an open finger whose friction read 0, carrying their
        weight in friction). So the finger-part contacts are dropped for one step first, and the
        ones made after it have no friction."""
        p = self.arm.world.p
        self.arm.set_finger_friction(False)
        if held_body >= 0:
            p.changeDynamics(held_body, -1, frictionAnchor=0)
            self._drop_finger_contacts(held_body)
        try:
            self.open(duration_s=duration_s)
            self.arm.world.step(int(settle_s / self.arm.world.settings.time_step_s))
        finally:
            self.arm.set_finger_friction(True)
            if held_body >= 0:
                p.changeDynamics(held_body, -1, frictionAnchor=1)

    def _drop_finger_contacts(self, body: int) -> None:
        """Step once with collisions between the fingers and ``body`` off, which empties their
        contact manifolds; collisions are back on afterwards."""
        p = self.arm.world.p
        for j in self.arm.finger_joints:
            p.setCollisionFilterPair(self.arm.body, body, j, -1, 0)
        self.arm.world.step(1)
        for j in self.arm.finger_joints:
            p.setCollisionFilterPair(self.arm.body, body, j, -1, 1)

    def hold(self) -> None:
        """Keep squeezing (call before moving while holding)."""
        self._drive(0.0, self.params.grip_force_n, self.params.squeeze_speed_m_s)
