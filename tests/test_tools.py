import numpy as np
import pytest

from cell.arm import Arm
from cell.clutter import settle
from cell.part_body import spawn_part
from cell.part_catalog import get_part
from cell.part_model import build_part_model
from cell.part_pieces import box
from cell.se3 import make_T, rot_x, rot_y
from cell.tools import ParallelJaw, SuctionCup


def down(xyz):
    """TCP pose pointing straight down at a world point."""
    return make_T(rot_x(np.pi), xyz)


def place(world, name, xy=(0.40, 0.0)):
    m = get_part(name)
    body = spawn_part(world, m, make_T(t=[xy[0], xy[1], m.extents_m[2] / 2 + 0.001]))
    settle(world, [body])
    return body


def grip_box(world, T_tcp, hold_steps):
    """A 30 x 40 x 30 mm box spawned between the jaw's fingers at ``T_tcp`` (1 mm from each 40 mm
    face, so they close before it falls away), gripped and held; (arm, jaw, body, closed gap)."""
    m = build_part_model("test_box_30x40x30", "test", "matte", False, box((0.03, 0.04, 0.03)), 1000.0, [], [],
                         (0.5, 0.5, 0.5, 1.0), {"builder": "test_box"})
    arm = Arm(world, "jaw")
    jaw = ParallelJaw(arm)
    arm.set_q(arm.solve_ik(T_tcp))
    jaw.set_opening(0.042)
    body = spawn_part(world, m, T_tcp)
    gap = jaw.close()
    for _ in range(hold_steps):
        jaw.hold()
        world.step(1)
    return arm, jaw, body, gap


def z_of(world, body):
    return world.p.getBasePositionAndOrientation(body)[0][2]


def suction_lift(world, body, x, y=0.0):
    arm = Arm(world, "suction")
    cup = SuctionCup(arm)
    top = world.p.getAABB(body)[1][2]
    arm.set_q(arm.solve_ik(down([x, y, top + 0.05])))
    arm.move_linear(down([x, y, top + 0.002]), speed_m_s=0.05)
    seal = cup.activate()
    z0 = z_of(world, body)
    arm.move_linear(down([x, y, top + 0.22]), speed_m_s=0.2, on_step=cup.monitor)
    return seal, z_of(world, body) - z0, cup


def test_suction_lifts_part_20cm_with_seal(floor_world):
    body = place(floor_world, "gearbox_housing")
    seal, lift, cup = suction_lift(floor_world, body, 0.40)
    assert seal.ok and seal.body == body
    assert lift > 0.19
    assert not cup.lost_seal


def test_suction_fails_on_edge(floor_world):
    body = place(floor_world, "gearbox_housing")
    # the housing is 48 mm long: 2.8 cm off centre the cup rim hangs over the edge
    seal, lift, _ = suction_lift(floor_world, body, 0.428)
    assert not seal.ok and seal.reason in ("rim_miss", "not_flat")
    assert lift < 0.005


def test_suction_fails_over_hole(floor_world):
    body = place(floor_world, "sleeve_short")  # a tube standing on end: the cup centre is over the bore
    seal, lift, _ = suction_lift(floor_world, body, 0.40)
    assert not seal.ok
    assert lift < 0.005


def test_jaw_lifts_box_shaped_part(floor_world):
    arm = Arm(floor_world, "jaw")
    jaw = ParallelJaw(arm)
    body = place(floor_world, "stepped_block")
    jaw.set_opening(0.07)
    arm.set_q(arm.solve_ik(down([0.40, 0.0, 0.10])))
    arm.move_linear(down([0.40, 0.0, 0.012]), speed_m_s=0.05)
    gap = jaw.close()
    assert gap == pytest.approx(get_part("stepped_block").extents_m[1], abs=0.003)
    z0 = z_of(floor_world, body)
    arm.move_linear(down([0.40, 0.0, 0.21]), speed_m_s=0.2, on_step=jaw.hold)
    assert z_of(floor_world, body) - z0 > 0.18


def test_ik_round_trip(world):
    arm = Arm(world, "suction")
    T = down([0.45, 0.1, 0.15])
    q = arm.solve_ik(T)
    assert q is not None
    arm.set_q(q)
    T_got = arm.T_world_tcp()
    assert np.linalg.norm(T_got[:3, 3] - T[:3, 3]) < 1e-3


def test_trajectory_following_tracks_within_tolerance(world):
    arm = Arm(world, "suction")
    q0 = arm.q()
    q1 = q0 + np.array([0.3, 0.2, -0.2, 0.1, 0.2, 0.3])
    t = np.linspace(0, 1.5, 60)
    s = 0.5 - 0.5 * np.cos(np.pi * t / t[-1])
    ds = 0.5 * np.pi / t[-1] * np.sin(np.pi * t / t[-1])
    q = q0 + s[:, None] * (q1 - q0)
    qd = ds[:, None] * (q1 - q0)
    tr = arm.follow(t, q, qd)
    assert tr.max_joint_error_rad < np.radians(1.0)
    assert tr.final_joint_error_rad < np.radians(0.1)


def test_jaw_stops_at_a_thin_walled_cap_and_lifts_it(floor_world):
    # a round cap (3 mm walls) standing on its rim, gripped across its 48 mm diameter: closing at
    # full finger speed, the 40 N fingers pushed through the walls in the contact solver (here to a
    # 40 mm gap)
    m = get_part("round_cap")
    body = spawn_part(floor_world, m, make_T(rot_y(np.pi / 2), [0.40, 0.0, m.extents_m[0] / 2 + 0.002]))
    settle(floor_world, [body])
    centre = np.array(floor_world.p.getBasePositionAndOrientation(body)[0])
    arm = Arm(floor_world, "jaw")
    jaw = ParallelJaw(arm)
    jaw.set_opening(0.068)
    arm.set_q(arm.solve_ik(down(centre + [0.0, 0.0, 0.08])))
    arm.move_linear(down(centre), speed_m_s=0.05)
    gap = jaw.close()
    assert gap == pytest.approx(m.extents_m[0], abs=0.003)
    z0 = z_of(floor_world, body)
    arm.move_linear(down(centre + [0.0, 0.0, 0.2]), speed_m_s=0.2, on_step=jaw.hold)
    assert z_of(floor_world, body) - z0 > 0.18


def test_the_open_jaw_lets_go_of_a_part_that_only_friction_keeps_on_a_finger(floor_world):
    # closing axis 75 degrees from horizontal: once the fingers open, the box lies on the lower
    # finger's face, a 15 degree slope that the fingers' gripping friction (1.2) holds it on (checked:
    # it stays 23 cm up); at the release only geometry may keep a part on a finger
    arm, jaw, body, gap = grip_box(floor_world, down([0.40, 0.0, 0.25]) @ make_T(rot_x(np.radians(75))), 120)
    assert gap == pytest.approx(0.04, abs=0.003)
    assert z_of(floor_world, body) > 0.2  # gripped
    jaw.release(body)
    assert z_of(floor_world, body) < 0.05  # slid off the open finger to the floor
    info = floor_world.p.getDynamicsInfo(arm.body, arm.finger_joints[0])
    assert info[1] == pytest.approx(1.2)  # the fingers grip again afterwards


def test_the_release_starts_from_no_contact_made_while_gripping(floor_world, monkeypatch):
    # a contact made while gripping can keep its friction in Bullet: one surviving from the grip
    # kept a sleeve_long and a c_clamp hanging on an open, frictionless finger in pick scenes
    arm, jaw, body, _ = grip_box(floor_world, down([0.40, 0.0, 0.25]), 60)
    assert len(floor_world.p.getContactPoints(arm.body, body)) > 0  # squeezed
    step, seen = floor_world.step, []

    def step_and_look(n=1):
        for _ in range(n):
            step(1)
            seen.append(len(floor_world.p.getContactPoints(arm.body, body)))
    monkeypatch.setattr(floor_world, "step", step_and_look)
    jaw.release(body)
    assert seen[0] == 0
    assert z_of(floor_world, body) < 0.05
