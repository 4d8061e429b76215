"""Executing one pick in physics and recording what happened (the facts a judge needs).

The motion arrives as plain arrays. Free-space motion runs kinematically (the arm is teleported):
the path to the pre-grasp, and the straight approach for as long as every link of the arm stays
``FREE_CLEARANCE_M`` from every part and the bin in physics (a distance query, not the planner's
belief); from there into contact, the grasp, the lift, the transfer while holding and the release
are simulated step by step. Contacts of the arm with the bin and with other parts, the seal or
finger gap, and any loss of the part are recorded. During the grasp and lift the other parts sleep
(are frozen) until the arm or a moving part touches them, then they are simulated
(:mod:`cell.sleeping`; optionally those farther than ``freeze_beyond_m`` from the target never
wake: a frozen part is an immovable wall to the ones the pick pushes); the awake parts that have
come to rest sleep again once the lifted part and the arm are clear of them, and the whole pile
during the transfer and release (nothing touches it then), which keeps a dense pile's step cost down.
A physics blow-up (non-finite state, a body moving faster than 10 m/s) ends the pick as a fault.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from cell.arm import HOME_Q_RAD, Arm
from cell.bin import BinSpec, inside_inner_volume, inside_tray
from cell.se3 import T_from_pos_quat, inv_T, transform_points
from cell.sleeping import RESLEEP_AFTER_S, SleepingParts, at_rest, contact_bodies, resting_on_something
from cell.tools import ParallelJaw, SuctionCup

MAX_SPEED_M_S = 10.0
RELEASE_SETTLE_S = 0.8
FREE_CLEARANCE_M = 0.015
"""Closer than this to a part or the bin, the arm's motion is simulated instead of teleported."""
NEARBY_M = 0.30
"""Bodies whose centre is this close to the target are the ones a clearance query looks at."""


@dataclasses.dataclass(frozen=True)
class Motion:
    """One sampled trajectory: (T,) times from 0, (T, 6) joint positions and velocities."""

    times_s: np.ndarray
    q_rad: np.ndarray
    qd_rad_s: np.ndarray


@dataclasses.dataclass(frozen=True)
class PickMotions:
    tool: str
    to_pregrasp: Motion
    approach: Motion
    lift: Motion
    transfer: Motion
    opening_m: float = 0.0


@dataclasses.dataclass
class ExecutionReport:
    """Measured facts of one executed pick."""

    grasp_state: str = "none"
    """suction: 'sealed' or the seal test's reason; jaw: 'closed' or 'empty' (fingers met)."""
    grasped_body: int = -1
    """Body held after the grasp (-1: none)."""
    held_after_lift: bool = False
    held_after_transfer: bool = False
    lost_in: str = ""
    """Phase in which a held part was lost ('lift' or 'transfer'), or ''."""
    robot_bin_contact: bool = False
    """The arm or tool touched the bin walls during approach, grasp or lift."""
    load_bin_contact: bool = False
    """The held part touched the bin walls while being lifted out."""
    robot_part_contacts: list = dataclasses.field(default_factory=list)
    """Bodies other than the target the tool touched during the approach."""
    target_in_tray: bool = False
    target_in_bin: bool = True
    """The target's centre is within the bin's inner volume grown by 2 cm."""
    tray_bodies: list = dataclasses.field(default_factory=list)
    """Part bodies resting in the tray after the release."""
    fault: str = ""
    """Non-empty on a physics fault: what went wrong."""
    approach_teleported_s: float = 0.0
    """How much of the approach (trajectory seconds) ran kinematically, clear of everything."""
    lift_clear_after_s: float | None = None
    """Simulated seconds into the lift after which arm and part were clear of the pile (None: never);
    from then on the simulated parts sleep (are frozen) as they come to rest."""
    parts_woken: int = 0
    """How many times during the grasp and lift a sleeping part was woken by a touch."""
    target_on_tool_after_lift: bool = False
    """The tool held the target when the lift ended, or the target touched the arm or tool then (a
    thin clip hooked on the closed fingers rides along without being between them)."""
    seconds: dict = dataclasses.field(default_factory=dict)


def _check_physics(world, bodies) -> str:
    p = world.p
    for b in bodies:
        pos, orn = p.getBasePositionAndOrientation(b)
        lin, _ = p.getBaseVelocity(b)
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(orn))):
            return f"body {b} has a non-finite pose"
        if np.linalg.norm(lin) > MAX_SPEED_M_S:
            return f"body {b} moves at {np.linalg.norm(lin):.1f} m/s"
    return ""


def riding_on(world, body: int, part_bodies) -> set[int]:
    """The parts of ``part_bodies`` in contact with ``body``, directly or through one another."""
    parts, found, todo = set(part_bodies), set(), [body]
    while todo:
        for b in contact_bodies(world, todo.pop()) & (parts - found - {body}):
            found.add(b)
            todo.append(b)
    return found


def clear_of(world, body: int, others, clearance_m: float) -> bool:
    """True when no link of ``body`` is within ``clearance_m`` of any body in ``others``."""
    return all(not world.p.getClosestPoints(body, o, clearance_m) for o in others)


def free_prefix(world, arm: Arm, m: Motion, others, clearance_m: float = FREE_CLEARANCE_M) -> int:
    """Teleport the arm along ``m`` while it stays ``clearance_m`` clear of ``others``; the arm is
    left at the last clear sample (with its velocity), whose index is returned (0: none was clear
    beyond the start). The rest of ``m`` from there is for physics."""
    k = 0
    for i in range(len(m.times_s)):
        arm.set_q(m.q_rad[i])
        if not clear_of(world, arm.body, others, clearance_m):
            break
        k = i
    arm.set_q(m.q_rad[k], m.qd_rad_s[k])
    return k


def motion_from(m: Motion, k: int) -> Motion:
    """The part of ``m`` from sample ``k`` on, its times starting at 0."""
    return Motion(m.times_s[k:] - m.times_s[k], m.q_rad[k:], m.qd_rad_s[k:])


def body_position(world, body: int) -> np.ndarray:
    return np.array(world.p.getBasePositionAndOrientation(body)[0])


def execute_pick(world, arm: Arm, motions: PickMotions, target_body: int, part_bodies: list[int],
                 bin_body: int, spec: BinSpec, park_q: np.ndarray = HOME_Q_RAD,
                 freeze_beyond_m: float | None = None, sleep_until_touched: bool = True) -> ExecutionReport:
    """Run the pick in ``world``; the arm ends (teleported) at ``park_q``. With ``freeze_beyond_m``
    (m), parts whose centre is farther than that from the target's stay frozen while it is taken
    out; None simulates them all. With ``sleep_until_touched`` the other parts sleep until the arm
    or a moving part touches them and sleep again once at rest (:class:`cell.sleeping.SleepingParts`);
    otherwise they are all awake from the start until the lift is clear."""
    rep = ExecutionReport()
    p = world.p
    cup = SuctionCup(arm) if motions.tool == "suction" else None
    jaw = ParallelJaw(arm) if motions.tool == "jaw" else None

    def grip_step():
        if cup is not None:
            cup.monitor()
        else:
            jaw.hold()

    def watch_approach():
        touched = contact_bodies(world, arm.body)
        if bin_body in touched:
            rep.robot_bin_contact = True
        for b in part_bodies:
            if b != target_body and b not in rep.robot_part_contacts and b in touched:
                rep.robot_part_contacts.append(b)

    steps = [0]

    def approach_step() -> bool:
        """Suction: the vacuum is on during the approach; stop as soon as a seal forms (a compliant
        cup does not push the part around)."""
        watch_approach()
        steps[0] += 1
        return cup is not None and steps[0] % 2 == 0 and cup.seal_test().ok

    def held() -> int:
        if cup is not None:
            return cup.held_body if cup.held_body is not None else -1
        if jaw.opening_m() < 0.002:
            return -1
        touched = set().union(*(contact_bodies(world, arm.body, j) for j in arm.finger_joints))
        # between the fingers: touched by one and not fallen below the fingertips
        return next((b for b in part_bodies if b in touched), -1)

    def follow(m: Motion, on_step, from_here: bool = False):
        q = m.q_rad
        if from_here:  # blend out the offset between where the arm is and where the motion starts
            w = 1.0 - m.times_s / max(m.times_s[-1], 1e-9)
            q = q + w[:, None] * (arm.q() - q[0])
        arm.follow(m.times_s, q, m.qd_rad_s, on_step=on_step, settle_s=0.05)
        rep.fault = rep.fault or _check_physics(world, part_bodies)

    t0 = time.perf_counter()
    if jaw is not None:
        jaw.set_opening(motions.opening_m)
        for b in part_bodies:  # the other half of the fingers' friction anchors (see Arm), even where
            # PhysicsSettings.friction_anchors has them off
            p.changeDynamics(b, -1, frictionAnchor=1)
    arm.set_q(motions.to_pregrasp.q_rad[-1])
    rep.seconds["free"] = time.perf_counter() - t0

    centre = body_position(world, target_body)
    dist = {b: np.linalg.norm(body_position(world, b) - centre) for b in part_bodies}
    far = [b for b in part_bodies if freeze_beyond_m is not None and dist[b] > freeze_beyond_m]
    near = [b for b in part_bodies if b not in far]
    nearby = [bin_body] + [b for b in part_bodies if dist[b] <= NEARBY_M]
    sleepers = resting_on_something(world, [b for b in near if b != target_body]) if sleep_until_touched else []
    resleep = RESLEEP_AFTER_S if sleep_until_touched else None
    with world.frozen(far), SleepingParts(world, sleepers, movers=[arm.body], keep_awake=[target_body],
                                          resleep_after_s=resleep) as sleeping:
        sleeping.track([b for b in near if b not in sleepers])
        t0 = time.perf_counter()
        k_free = free_prefix(world, arm, motions.approach, nearby)
        rep.approach_teleported_s = float(motions.approach.times_s[k_free])
        follow(motion_from(motions.approach, k_free), approach_step)
        if not rep.fault:
            if cup is not None:
                rep.grasp_state = cup.activate().reason
            else:
                rep.grasp_state = "closed" if jaw.close() > 0.002 else "empty"
            rep.grasped_body = held()
        rep.seconds["grasp"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        if not rep.fault:
            lift_steps = [0]

            def on_lift():
                grip_step()
                watch_approach()
                b = held()
                # the walls, not the floor the part was lying on
                if b >= 0 and any(c[5][2] > spec.T_world_bin[2, 3] + 0.01 for c in p.getContactPoints(b, bin_body)):
                    rep.load_bin_contact = True
                lift_steps[0] += 1
                if lift_steps[0] % 5:
                    return
                if rep.lift_clear_after_s is None:
                    rest = [o for o in nearby if o != b]
                    if clear_of(world, arm.body, rest, FREE_CLEARANCE_M) and (b < 0 or clear_of(world, b, rest, FREE_CLEARANCE_M)):
                        rep.lift_clear_after_s = lift_steps[0] * world.settings.time_step_s
                if rep.lift_clear_after_s is not None:
                    # nothing the arm moves touches them any more: the awake parts that have come
                    # to rest sleep again; those still moving are simulated on
                    sleeping.sleep([o for o in sleeping.awake if o != b and at_rest(world, o)])
            follow(motions.lift, on_lift, from_here=True)
            held_now = held()
            rep.target_on_tool_after_lift = held_now == target_body or target_body in contact_bodies(world, arm.body)
            rep.held_after_lift = held_now >= 0 and rep.grasped_body >= 0
            if rep.grasped_body >= 0 and not rep.held_after_lift:
                rep.lost_in = "lift"
        rep.seconds["lift"] = time.perf_counter() - t0
        rep.parts_woken = sleeping.woken

    t0 = time.perf_counter()
    # once the part is out of the bin nothing touches the pile: it is frozen until the release is
    # over (Bullet's sleeping does not hold: a dense pile's contact jitter wakes it at once); parts
    # riding on the carried one are not the pile, and a frozen rider is a wall in the tool's path
    carried = held()
    riding = riding_on(world, carried, part_bodies) if carried >= 0 else set()
    with world.frozen([b for b in part_bodies if b != carried and b not in riding]):
        if not rep.fault and rep.held_after_lift:
            follow(motions.transfer, grip_step)
            rep.held_after_transfer = held() >= 0
            if not rep.held_after_transfer:
                rep.lost_in = "transfer"
        if cup is not None:
            cup.release()
        else:
            jaw.release(carried)
        if not rep.fault:
            world.step(int(RELEASE_SETTLE_S / world.settings.time_step_s))
            rep.fault = _check_physics(world, part_bodies)
    rep.seconds["transfer"] = time.perf_counter() - t0

    arm.set_q(park_q)
    pos = np.array([body_position(world, b) for b in part_bodies]).reshape(-1, 3)
    in_tray = inside_tray(spec, pos) if len(pos) else np.zeros(0, bool)
    rep.tray_bodies = [b for b, ok in zip(part_bodies, in_tray) if ok]
    rep.target_in_tray = target_body in rep.tray_bodies
    p_bin = transform_points(inv_T(spec.T_world_bin), body_position(world, target_body)[None])
    rep.target_in_bin = bool(inside_inner_volume(spec, p_bin, margin_m=0.02)[0])
    return rep


def T_world_body(world, body: int) -> np.ndarray:
    """4x4 world pose of a body's base."""
    pos, quat = world.p.getBasePositionAndOrientation(body)
    return T_from_pos_quat(pos, quat)
