"""The lift after the grasp: backing out along a tilted grasp's approach axis, kept off the bin walls."""
import numpy as np

from cell.bin import BinSpec
from cell.se3 import make_T, rot_x
from planner.collision_scene import wall_safe_retreat_m
from planner.pick_planner import PickPlanner, PlanCandidate
from planner.plan_params import PlanParams
from tests.test_planner import plain_box, suction_robot  # noqa: F401  (suction_robot is a fixture)


def test_a_tilted_grasp_backs_out_along_its_approach_axis_before_rising_straight_up(suction_robot):
    from scenarios.pick_session import PARK_Q_RAD
    spec = BinSpec()
    bin_top = spec.T_world_bin[2, 3] + spec.depth_m
    planner = PickPlanner(bin_top, spec.T_world_tray, PARK_Q_RAD, params=PlanParams(retreat_m=0.07))
    P, m = planner.params, plain_box((40, 40, 40))
    T_grasp = spec.T_world_bin @ make_T(rot_x(np.pi - np.radians(25)), [0.0, 0.0, 0.04])
    cand = PlanCandidate(0, m, spec.T_world_bin @ make_T(t=[0.0, 0.0, 0.02]), 1.0)
    q_grasp = suction_robot.solve_ik(T_grasp, PARK_Q_RAD)
    assert q_grasp is not None
    try:
        z_lift = bin_top + m.diameter_m + P.lift_clear_m
        lift, why = planner._lift(suction_robot, T_grasp, z_lift, cand, spec, q_grasp, lambda q: True)
        planner.params = PlanParams()  # the default: straight up
        straight, _ = planner._lift(suction_robot, T_grasp, z_lift, cand, spec, q_grasp, lambda q: True)
    finally:
        planner.close()
    assert lift is not None, why
    p0, axis = T_grasp[:3, 3], T_grasp[:3, 2]
    retreat = min(P.retreat_m, (z_lift - p0[2]) / -axis[2])
    corner = p0 - retreat * axis
    path = np.array([suction_robot.fk_tcp(q)[:3, 3] for q in lift.q_rad])
    assert np.allclose(path[-1], [corner[0], corner[1], z_lift], atol=1e-3)
    assert np.linalg.norm(path[-1][:2] - p0[:2]) > 0.9 * retreat * np.sin(np.radians(25))  # not straight up
    for p in path:  # every waypoint on the back-out segment or on the vertical above its end
        s = np.clip((p - p0) @ -axis, 0.0, retreat)
        off_back = np.linalg.norm(p - (p0 - s * axis))
        off_up = np.linalg.norm(p[:2] - corner[:2]) if p[2] >= corner[2] - 1e-3 else np.inf
        assert min(off_back, off_up) < 2e-3
    up = np.array([suction_robot.fk_tcp(q)[:3, 3] for q in straight.q_rad])
    assert np.allclose(up[:, :2], p0[:2], atol=1e-3) and abs(up[-1, 2] - z_lift) < 1e-3


def test_a_lift_backs_out_only_as_far_as_keeps_the_load_off_the_bin_walls():
    spec = BinSpec()
    W2 = spec.inner_width_m / 2
    cube = np.array([[x, y, z] for x in (-0.02, 0.02) for y in (-0.02, 0.02) for z in (0.0, 0.04)])
    load = cube + spec.T_world_bin[:3, 3] + [0.0, W2 - 0.02 - 0.015, 0.0]  # 15 mm from the left wall
    toward_wall = np.array([0.0, np.sin(np.radians(25)), np.cos(np.radians(25))])
    away = toward_wall * [1.0, -1.0, 1.0]
    assert wall_safe_retreat_m(spec, load, away, 0.07) == 0.07
    assert wall_safe_retreat_m(spec, load, toward_wall, 0.02) == 0.01  # 8.5 mm sideways: half of it keeps 10 mm
    assert wall_safe_retreat_m(spec, load, toward_wall, 0.07) == 0.0
    against = load + [0.0, 0.01, 0.0]  # 5 mm from the wall: may back out, never closer
    assert wall_safe_retreat_m(spec, against, away, 0.07) == 0.07
    assert wall_safe_retreat_m(spec, against, toward_wall, 0.07) == 0.0
