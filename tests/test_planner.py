"""Grasps, collision model, planning IK, OMPL paths timed with ruckig."""
import numpy as np
import pytest

from cell.arm_urdf import ToolGeometry
from cell.bin import BinSpec
from cell.part_catalog import get_part
from cell.part_model import build_part_model
from cell.part_pieces import box
from cell.se3 import make_T, rot_x
from planner.collision_scene import CollisionScene, EstimatedPart, in_collision
from planner.pick_planner import PickPlanner, PlanCandidate
from planner.plan_params import PlanParams
from planner.grasps import part_grasps
from planner.joint_paths import CHECK_RESOLUTION, plan_joint_path
from planner.robot_model import RobotModel, joint_limits
from planner.trajectories import JointLimits, time_path

G = ToolGeometry()


def down(xyz):
    return make_T(rot_x(np.pi), xyz)


@pytest.fixture(scope="module")
def suction_robot():
    r = RobotModel("suction")
    yield r
    r.close()


def plain_box(extents_mm):
    e = np.array(extents_mm) / 1000
    return build_part_model(f"test_box_{'x'.join(map(str, extents_mm))}", "test", "matte", False, box(e), 2700.0,
                            [], [], (0.5, 0.5, 0.5, 1.0), {"builder": "test_box", "extents": list(e)})


def test_suction_grasps_avoid_edges_and_holes():
    m = get_part("gearbox_housing")
    grasps = part_grasps(m, "suction")
    assert grasps
    r_rim = 0.9 * G.cup_radius_m
    top = [g for g in grasps if g.T_part_tcp[2, 2] < -0.99]  # cup pointing down onto the top face
    assert top
    half = m.mesh.bounds[1, :2]
    for g in top:  # the whole rim lies on the face: centre at least a rim radius from its edges
        assert np.all(np.abs(g.T_part_tcp[:2, 3]) <= half - r_rim + 0.0015)
    # a tube: its end faces are rings narrower than the cup and the bore is a hole, its side is curved
    assert part_grasps(get_part("sleeve_short"), "suction") == []
    again = part_grasps(m, "suction")  # from this process's memory of the disk cache: equal, and a new list
    assert again is not grasps and [(g.quality, g.T_part_tcp.tolist()) for g in again] == \
        [(g.quality, g.T_part_tcp.tolist()) for g in grasps]
    again.clear()
    assert len(part_grasps(m, "suction")) == len(grasps)


def test_a_seal_offset_keeps_the_cup_that_much_further_inside_the_flat_face():
    m = plain_box((60, 40, 20))
    offset = 0.004
    plain, robust = part_grasps(m, "suction"), part_grasps(m, "suction", seal_offset_m=offset)
    assert robust and len(robust) < len(plain)
    half, r_rim = m.mesh.bounds[1, :2], 0.9 * G.cup_radius_m
    top = lambda gs: np.array([g.T_part_tcp[:2, 3] for g in gs if g.T_part_tcp[2, 2] < -0.99])
    # a grasp point must sit the offset further from the edges of the top face (less a sample's slack)
    assert np.all(np.abs(top(robust)) <= half - r_rim - offset + 0.0015)
    assert np.any(np.abs(top(plain)) > half - r_rim - offset + 0.0015)  # without it, grasps reach nearer
    jaw_poses = lambda gs: [g.T_part_tcp.tolist() for g in gs]
    assert jaw_poses(part_grasps(m, "jaw", seal_offset_m=offset)) == jaw_poses(part_grasps(m, "jaw"))
    with pytest.raises(ValueError, match="seal offset"):
        part_grasps(m, "suction", seal_offset_m=-0.001)


def test_antipodal_grasps_on_a_box():
    m = plain_box((40, 30, 20))
    grasps = part_grasps(m, "jaw")
    assert len(grasps) > 8
    # contacts on opposite faces: width = one box dimension (+ PyBullet's collision margin on each side)
    widths = np.array([g.width_m for g in grasps])
    assert np.all(np.min(np.abs(widths[:, None] - np.array([0.040, 0.030, 0.020])[None]), axis=1) < 0.003)
    for g in grasps:  # closing axis along a box axis, approach perpendicular to it
        y, z = g.T_part_tcp[:3, 1], g.T_part_tcp[:3, 2]
        assert np.max(np.abs(y)) > 0.99 and abs(y @ z) < 1e-6


def test_tool_inside_a_wall_collides_and_above_the_bin_does_not(suction_robot):
    spec = BinSpec()
    scene = CollisionScene(spec, [])
    obstacles = scene.obstacles()
    wall_x = spec.center_world_m[0] + spec.inner_length_m / 2 + spec.wall_thickness_m / 2
    suction_robot.place_tool(down([wall_x, 0.0, spec.depth_m - 0.02]))
    assert in_collision(suction_robot.tool_manager, obstacles)
    suction_robot.place_tool(down([spec.center_world_m[0], 0.0, spec.depth_m + 0.10]))
    assert not in_collision(suction_robot.tool_manager, obstacles)


def test_tool_touching_an_estimated_part_collides(suction_robot):
    spec = BinSpec()
    m = get_part("gearbox_housing")
    T = make_T(t=[0.42, 0.0, m.extents_m[2] / 2])
    scene = CollisionScene(spec, [EstimatedPart(0, m, T)])
    suction_robot.place_tool(down([0.42, 0.0, m.extents_m[2] - 0.005]))
    assert in_collision(suction_robot.tool_manager, scene.obstacles())
    assert not in_collision(suction_robot.tool_manager, scene.obstacles(exclude_key=0))


def test_planning_ik_round_trip(suction_robot):
    for xyz in ([0.42, 0.0, 0.05], [0.35, 0.08, 0.12], [0.52, -0.08, 0.02]):
        T = down(xyz)
        q = suction_robot.solve_ik(T, q_seed=suction_robot.arm.q())
        assert q is not None
        assert np.all(q >= suction_robot.lower_rad - 1e-6) and np.all(q <= suction_robot.upper_rad + 1e-6)
        T_got = suction_robot.fk_tcp(q)
        assert np.linalg.norm(T_got[:3, 3] - T[:3, 3]) < 1e-3


def test_ik_finds_a_steep_approach_whose_plain_solutions_break_the_joint_limits(suction_robot):
    from scipy.spatial.transform import Rotation
    from scenarios.pick_session import PARK_Q_RAD
    # a suction pre-grasp tilted 48 degrees over the bin (dense seed 7), seen from the parked arm
    T = make_T(Rotation.from_rotvec([2.5677, 0.2067, 1.0301]).as_matrix(), [0.3814, 0.0237, 0.1345])
    q = suction_robot.solve_ik(T, PARK_Q_RAD)
    assert q is not None
    lo, hi = joint_limits(suction_robot)  # the planning bounds: the +-360 degree joints within +-180
    assert np.all(q >= lo - 1e-6) and np.all(q <= hi + 1e-6)
    T_got = suction_robot.fk_tcp(q)
    assert np.linalg.norm(T_got[:3, 3] - T[:3, 3]) < 5e-4


def test_ompl_path_timed_by_ruckig_is_collision_free_and_within_limits(suction_robot):
    spec = BinSpec()
    m = get_part("box_housing")
    parts = [EstimatedPart(k, m, make_T(t=[0.36 + 0.06 * k, 0.02 * k, m.extents_m[2] / 2])) for k in range(3)]
    obstacles = CollisionScene(spec, parts).obstacles()
    robot = suction_robot

    def valid(q):
        robot.place(q)
        return not in_collision(robot.manager, obstacles)

    q_start = np.array([-1.2, -0.6, -0.9, 0.0, 1.5, 0.0])
    q_goal = robot.solve_ik(down([0.40, -0.06, 0.03]), q_seed=q_start)
    assert q_goal is not None and valid(q_start) and valid(q_goal)
    lo, hi = joint_limits(robot)
    path = plan_joint_path(q_start, q_goal, valid, lo, hi, seed=3)
    assert path is not None
    assert np.allclose(path[0], q_start) and np.allclose(path[-1], q_goal)
    limits = JointLimits.xarm6()
    traj = time_path(path, limits, dt_s=1 / 500)
    assert all(valid(q) for q in traj.q_rad)
    assert np.all(np.abs(traj.qd_rad_s) <= limits.velocity_rad_s + 1e-6)
    acc = np.diff(traj.qd_rad_s, axis=0) / np.diff(traj.times_s)[:, None]
    assert np.all(np.abs(acc) <= limits.acceleration_rad_s2 * 1.05)
    assert np.allclose(traj.q_rad[-1], q_goal, atol=1e-6)
    # same seed, same path
    again = plan_joint_path(q_start, q_goal, valid, lo, hi, seed=3)
    assert np.allclose(again, path)


def test_grasps_of_a_part_lying_on_its_side_turn_about_its_axis_to_approach_from_above():
    from cell.se3 import rot_y
    from planner.grasps import turned_by_symmetry
    from planner.tool_poses import distinct_poses

    model = get_part("motor_housing")  # a cylinder: continuous symmetry about z
    R_world_part = rot_y(np.pi / 2) @ rot_x(0.3)  # lying on its side
    jaw = part_grasps(model, "jaw")
    turned = turned_by_symmetry(jaw, model, R_world_part)
    y_z = lambda gs: np.array([abs((R_world_part @ g.T_part_tcp[:3, 1])[2]) for g in gs])
    assert np.median(y_z(turned)) < 0.1 < np.median(y_z(jaw))  # closing axes horizontal after the turn
    for g, t in zip(jaw, turned):  # a turn about the axis: the same grasp on the same shape
        assert abs(np.linalg.norm(g.T_part_tcp[:2, 3]) - np.linalg.norm(t.T_part_tcp[:2, 3])) < 1e-9
    cup = turned_by_symmetry(part_grasps(model, "suction"), model, R_world_part)
    assert all(abs((R_world_part @ g.T_part_tcp[:3, 2])[2]) < 0.05 for g in cup)  # end faces stay vertical
    box_model = plain_box((40, 30, 20))
    assert all(np.array_equal(a.T_part_tcp, b.T_part_tcp) for a, b in
               zip(turned_by_symmetry(part_grasps(box_model, "jaw"), box_model, R_world_part), part_grasps(box_model, "jaw")))
    placed = [(1.0, 0, None, make_T(t=[0, 0, 0])), (0.9, 1, None, make_T(t=[0.001, 0, 0])),
              (0.8, 2, None, make_T(rot_x(np.pi), [0.001, 0, 0])), (0.7, 3, None, make_T(t=[0.01, 0, 0]))]
    assert [p[1] for p in distinct_poses(placed)] == [0, 2, 3]  # near-duplicate pose dropped, flipped approach kept


def test_a_thin_part_on_the_floor_is_gripped_as_deep_as_the_floor_allows():
    spec = BinSpec()
    m = plain_box((50, 24, 6))
    T = make_T(t=[0.42, 0.0, 0.003])  # lying on the bin floor (z = 0)
    planner = PickPlanner(spec.depth_m, spec.T_world_tray, np.zeros(6))
    try:
        scene = CollisionScene(spec, [EstimatedPart(0, m, T)])
        out = planner.screen(PlanCandidate(0, m, T, 1.0), "jaw", scene, scene.obstacles(exclude_key=0))
    finally:
        planner.close()
    tip_beyond_tcp_m = G.jaw_extension_m + G.palm_size_m[2] + G.finger_size_m[2] - G.T_flange_tcp_z_m("jaw")
    fingertips_z = [T_tcp[2, 3] - tip_beyond_tcp_m for _, check, T_tcp, _, _ in out if check.ok and T_tcp[2, 2] < -0.99]
    assert fingertips_z, "no vertical jaw grasp passed the screening"
    assert 0.0 < min(fingertips_z) and max(fingertips_z) <= 0.0011  # 1 mm steps: each as deep as the floor allows


def test_paths_do_not_depend_on_how_fast_the_machine_checks_states():
    import time

    def wall(q):  # a 6-D box with a slab in the way: RRTConnect needs several iterations
        return not (abs(q[0]) < 0.3 and q[1] < 0.8)

    def slow_wall(q):
        time.sleep(1e-4)
        return wall(q)

    lo, hi = -np.full(6, 1.0), np.full(6, 1.0)
    a, b = np.array([-0.8, 0, 0, 0, 0, 0]), np.array([0.8, 0, 0, 0, 0, 0])
    fast = plan_joint_path(a, b, wall, lo, hi, seed=5)
    slow = plan_joint_path(a, b, slow_wall, lo, hi, seed=5)
    assert fast is not None and np.array_equal(fast, slow)
    assert plan_joint_path(a, b, lambda q: abs(q[0]) > 0.3, lo, hi, seed=5, iterations=3) is None  # no way through


def test_a_free_straight_segment_is_the_path_and_a_blocked_one_is_planned_around():
    lo, hi = -np.full(6, 1.0), np.full(6, 1.0)
    a, b = np.array([-0.8, 0, 0, 0, 0, 0]), np.array([0.8, 0, 0, 0, 0, 0])
    checked = []
    free = plan_joint_path(a, b, lambda q: checked.append(q) or True, lo, hi)
    assert np.array_equal(free, np.array([a, b]))
    step = CHECK_RESOLUTION * np.linalg.norm(hi - lo)  # OMPL's resolution is a share of the space's extent
    assert len(checked) < 1.2 * np.linalg.norm(b - a) / step + 10  # checked once along the segment, not searched

    def wall(q):
        return not (abs(q[0]) < 0.3 and q[1] < 0.8)
    path = plan_joint_path(a, b, wall, lo, hi, seed=5)
    assert path is not None and len(path) > 2
    for p, q in zip(path[:-1], path[1:]):  # every segment free at a resolution finer than OMPL's
        assert all(wall(p + s * (q - p)) for s in np.linspace(0, 1, 400))


def test_cloud_points_in_the_target_segment_are_its_own_and_a_close_neighbour_is_an_obstacle():
    spec = BinSpec()
    m = plain_box((40, 30, 20))
    T = make_T(t=[0.42, 0.0, 0.010])
    # two unexplained clusters 7 mm above the box top (beyond the 6 mm an estimate explains)
    xs, ys = np.meshgrid(np.linspace(-0.004, 0.004, 3), np.linspace(-0.004, 0.004, 3))
    patch = np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, 0.027)])
    cloud = np.vstack([patch + [0.405, 0.0, 0.0], patch + [0.435, 0.0, 0.0]])
    segment = np.r_[np.zeros(9, int), np.full(9, -1)]  # the first cluster lies in the target's segment
    with_segments = CollisionScene(spec, [EstimatedPart(0, m, T)], cloud, segment)
    assert set(with_segments.voxel_owner.tolist()) == {0, -1}
    owned = with_segments.voxels_m[with_segments.voxel_owner == 0]
    assert np.all(owned[:, 0] < 0.42) and np.all(with_segments.voxels_m[with_segments.voxel_owner == -1][:, 0] > 0.42)
    by_distance = CollisionScene(spec, [EstimatedPart(0, m, T)], cloud)  # no segments: both are within 9 mm
    assert set(by_distance.voxel_owner.tolist()) == {0}


def test_a_part_against_a_wall_is_planned_by_the_wider_fallback_screening():
    from scenarios.pick_session import PARK_Q_RAD
    spec = BinSpec()
    m = plain_box((60, 20, 20))
    T = spec.T_world_bin @ make_T(t=[0.0, -(spec.inner_width_m / 2 - 0.004 - 0.010), 0.010])  # 4 mm from the wall
    planner = PickPlanner(spec.T_world_bin[2, 3] + spec.depth_m, spec.T_world_tray, PARK_Q_RAD)
    try:
        scene = CollisionScene(spec, [EstimatedPart(0, m, T)])
        cand = PlanCandidate(0, m, T, 1.0)
        plan, checks = planner.plan([cand], scene, ("jaw",), PARK_Q_RAD)
        assert plan is None and checks and not any(c.ok for c in checks)
        wide, wide_checks = planner.plan([cand], scene, ("jaw",), PARK_Q_RAD, wide=True, tried=checks)
    finally:
        planner.close()
    assert wide is not None and len(wide_checks) > len(checks)
    for c in wide_checks:  # the tool poses screened before are not screened again
        for old in checks:
            same = np.linalg.norm(c.T_world_tcp[:3, 3] - old.T_world_tcp[:3, 3]) < 0.003 and \
                c.T_world_tcp[:3, 2] @ old.T_world_tcp[:3, 2] > 0.98 and abs(c.T_world_tcp[:3, 1] @ old.T_world_tcp[:3, 1]) > 0.98
            assert not same


def test_a_jaw_grasp_with_a_neighbour_between_its_open_fingers_is_ranked_last():
    spec = BinSpec()
    target, plate = plain_box((40, 20, 20)), plain_box((30, 4, 10))
    T = make_T(t=[0.42, 0.0, 0.010])
    T_plate = make_T(t=[0.42, 0.013, 0.005])  # 3 mm beside the target's +y face, inside the jaw's 10 mm gap

    def screened(parts):
        planner = PickPlanner(spec.depth_m, spec.T_world_tray, np.zeros(6))
        try:
            scene = CollisionScene(spec, parts)
            rows = planner.screen(PlanCandidate(0, target, T, 1.0), "jaw", scene, scene.obstacles(exclude_key=0))
        finally:
            planner.close()
        vertical = [(check, T_tcp) for _, check, T_tcp, _, _ in rows if T_tcp[2, 2] < -0.99 and check.ok]
        across_y = [c for c, T_tcp in vertical if abs(T_tcp[1, 1]) > 0.99]
        across_x = [c for c, T_tcp in vertical if abs(T_tcp[0, 1]) > 0.99]
        return across_y, across_x

    alone_y, alone_x = screened([EstimatedPart(0, target, T)])
    assert alone_y and alone_x and not any(c.pinches for c in alone_y + alone_x)
    pinched_y, beside_x = screened([EstimatedPart(0, target, T), EstimatedPart(1, plate, T_plate)])
    assert pinched_y and all(c.pinches for c in pinched_y)  # the fingers would close on the plate too
    clean_x = [c for c in beside_x if not c.pinches]  # closing along x near the centre, the plate is outside their path
    assert clean_x
    assert max(c.score for c in pinched_y + beside_x if c.pinches) < 0 <= min(c.score for c in clean_x)


def test_jaw_fingertips_do_not_close_onto_a_ledge_of_the_gripped_part():
    # a 20 mm post on a 30 mm base: the open fingers (40 mm) clear the base, the closed ones would not
    post_on_base = build_part_model("test_post_on_base", "test", "matte", False,
                                    box((0.03, 0.03, 0.01), (0, 0, 0.005)) + box((0.02, 0.02, 0.03), (0, 0, 0.025)),
                                    2700.0, [], [], (0.5, 0.5, 0.5, 1.0), {"builder": "test_post_on_base"})
    spec = BinSpec()
    T = make_T(t=[0.42, 0.0, -post_on_base.mesh.bounds[0, 2]])  # standing on the floor (z = 0)
    base_top_z = 0.01
    tip_beyond_tcp_m = G.jaw_extension_m + G.palm_size_m[2] + G.finger_size_m[2] - G.T_flange_tcp_z_m("jaw")

    def vertical_tips(planner):
        scene = CollisionScene(spec, [EstimatedPart(0, post_on_base, T)])
        rows = planner.screen(PlanCandidate(0, post_on_base, T, 1.0), "jaw", scene, scene.obstacles(exclude_key=0))
        return [(T_tcp[2, 3] - tip_beyond_tcp_m, check.reason) for _, check, T_tcp, g, _ in rows
                if T_tcp[2, 2] < -0.99 and g.width_m < 0.025]

    planner = PickPlanner(spec.depth_m, spec.T_world_tray, np.zeros(6))
    try:
        checked = vertical_tips(planner)
        planner._fingers_hit_target = lambda *a: False
        unchecked = vertical_tips(planner)
    finally:
        planner.close()
    assert checked and all(tip > base_top_z + 0.002 for tip, reason in checked if reason == "screened")
    assert any(reason == "screened" for _, reason in checked)
    assert any(tip < base_top_z for tip, reason in unchecked if reason == "screened")  # what the check prevents


def test_grasps_out_of_the_arms_reach_do_not_use_up_the_full_plans():
    from scenarios.pick_session import PARK_Q_RAD
    spec = BinSpec()
    m = plain_box((40, 30, 20))
    T_far = make_T(t=[1.2, 0.0, -0.001])  # on the table, beyond the xArm6's 0.7 m reach
    T_bin = spec.T_world_bin @ make_T(t=[0.0, 0.0, 0.010])
    planner = PickPlanner(spec.T_world_bin[2, 3] + spec.depth_m, spec.T_world_tray, PARK_Q_RAD,
                          # the margin at 0 keeps all the small box's cup points, more than the 4 full plans
                          params=PlanParams(full_plans=4, full_plans_per_candidate=4, seal_offset_m=0.0))
    try:
        scene = CollisionScene(spec, [EstimatedPart(0, m, T_far), EstimatedPart(1, m, T_bin)])
        cands = [PlanCandidate(0, m, T_far, 1.0), PlanCandidate(1, m, T_bin, 0.0)]
        plan, checks = planner.plan(cands, scene, ("suction",), PARK_Q_RAD)
    finally:
        planner.close()
    far_ik = [c for c in checks if c.key == 0 and c.reason == "ik"]
    assert len(far_ik) > 4  # every far grasp was tried first (higher confidence), more than the 4 full plans
    assert plan is not None and plan.key == 1


def test_a_part_lying_on_the_target_is_found_and_its_grasps_are_ranked_after_free_targets():
    spec = BinSpec()
    low, high, side = plain_box((60, 40, 20)), plain_box((40, 30, 10)), plain_box((40, 30, 40))
    T_low = make_T(t=[0.42, 0.0, 0.010])
    T_on = make_T(t=[0.42, 0.0, 0.0252])  # resting on its top face (the surfaces 0.2 mm apart)
    T_side = make_T(t=[0.42, 0.0505, 0.020])  # a taller part beside it on the floor
    on_top = CollisionScene(spec, [EstimatedPart(0, low, T_low), EstimatedPart(1, high, T_on)])
    assert on_top.resting_on(0) == [1] and on_top.resting_on(1) == []
    beside = CollisionScene(spec, [EstimatedPart(0, low, T_low), EstimatedPart(2, side, T_side)])
    assert beside.resting_on(0) == [] and beside.resting_on(2) == []
    planner = PickPlanner(spec.depth_m, spec.T_world_tray, np.zeros(6))
    try:
        rows = planner.screen(PlanCandidate(0, low, T_low, 1.0), "jaw", on_top, on_top.obstacles(exclude_key=0))
        free = planner.screen(PlanCandidate(1, high, T_on, 0.0), "suction", on_top, on_top.obstacles(exclude_key=1))
    finally:
        planner.close()
    carried = [c for _, c, _, _, _ in rows if c.ok]
    assert carried and all(c.carries for c in carried)
    assert max(c.score for c in carried) < 0 <= min(c.score for _, c, _, _, _ in free if c.ok)


def test_jaw_approaches_turn_about_the_closing_axis_from_the_most_downward_one():
    from scipy.spatial.transform import Rotation

    from planner.grasps import jaw_approaches

    R = Rotation.from_rotvec([0.3, -0.5, 0.2]).as_matrix()
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [0.4, 0.1, 0.2]
    tilts = (0.0, 15.0, -30.0)
    out = jaw_approaches(T, tilts)
    assert len(out) == 3
    for Ta, a in zip(out, tilts):
        assert np.allclose(Ta[:3, :3].T @ Ta[:3, :3], np.eye(3)) and np.linalg.det(Ta[:3, :3]) == pytest.approx(1.0)
        assert np.array_equal(Ta[:3, 1], R[:, 1]) and np.array_equal(Ta[:3, 3], T[:3, 3]) and Ta[3, 3] == 1.0
        assert np.degrees(np.arccos(np.clip(Ta[:3, 2] @ out[0][:3, 2], -1, 1))) == pytest.approx(abs(a), abs=1e-5)
    down = np.array([0.0, 0.0, -1.0])  # the untilted approach is world down, less its part along y
    assert np.allclose(out[0][:3, 2], (down - (down @ R[:, 1]) * R[:, 1]) / np.linalg.norm(down - (down @ R[:, 1]) * R[:, 1]))
    vertical = np.eye(4)[[0, 2, 1, 3]]  # closing axis along world z: no approach from above
    assert jaw_approaches(vertical, tilts) == []

