"""Grasp selection and motion planning for one pick.

For the best candidates (by refined confidence) and each allowed tool, the part's grasps are placed
at the refined pose and screened with the tool alone in FCL: the tool must be free at the grasp
(a jaw's open fingers must straddle the part), at the pre-grasp and along the straight approach;
the approach clearance comes from a distance query. Screened grasps are ranked by
``w_conf * confidence + w_quality * quality + w_clear * clearance`` with clearance weighted most, as
the paper's planner prefers clearance over a slightly higher score. The best few get full plans:
IK (planning client), Cartesian approach and lift lines, OMPL paths to the pre-grasp and from the
lift to the tray (carrying the part), all timed with ruckig.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from cell.arm_urdf import ToolGeometry
from cell.bin import BinSpec
from cell.part_model import PartModel
from cell.se3 import inv_T, make_T, rot_x, transform_points
from planner.collision_scene import (CollisionScene, clearance_m, in_collision, object_in_collision,
                                     wall_safe_retreat_m)
from planner.grasps import Grasp, jaw_approaches, part_grasps, turned_by_symmetry
from planner.joint_paths import plan_joint_path
from planner.plan_params import PlanParams
from planner.robot_model import RobotModel, jaw_closing_object, joint_limits
from planner.tool_poses import along_z, distinct_poses, yaw_to_world_x
from planner.trajectories import JointLimits, JointTrajectory, time_line, time_path


AVOID_RADIUS_M = 0.01


@dataclasses.dataclass(frozen=True)
class PlanCandidate:
    """A refined candidate as the planner sees it."""

    key: int
    model: PartModel
    T_world_part: np.ndarray
    confidence: float


@dataclasses.dataclass
class GraspCheck:
    """The planner's verdict on one grasp of one candidate."""

    key: int
    tool: str
    grasp_index: int
    ok: bool
    reason: str
    """'screened' (passed the tool-only checks, not planned further), 'ok' (planned), or the first
    failed check: grasp_collision, finger_collision (the nearly closed fingers overlap the target
    beside the contacts), pregrasp_collision, approach_collision (tool only); ik,
    arm_collision, arm_approach_ik/jump/collision, arm_lift_ik/jump/collision, path, transfer (full
    plan)."""
    clearance_m: float = float("nan")
    score: float = float("nan")
    T_world_tcp: np.ndarray | None = None
    """The screened tool pose (before a jaw's back-off)."""
    pinches: bool = False
    """A jaw grasp with another estimated part between its open fingers (see ``PlanParams.pinch_penalty``)."""
    carries: bool = False
    """Another estimated part lies on the target from above (see ``PlanParams.carry_penalty``)."""


@dataclasses.dataclass
class PickPlan:
    """Everything the cell needs to execute a pick, as plain arrays."""

    key: int
    tool: str
    grasp: Grasp
    T_world_tcp: np.ndarray
    """Grasp TCP pose at the refined part pose (before the suction press)."""
    to_pregrasp: JointTrajectory
    approach: JointTrajectory
    lift: JointTrajectory
    transfer: JointTrajectory
    opening_m: float
    """Jaw opening for the approach (0 for suction)."""
    clearance_m: float
    score: float
    timings_s: dict


class PickPlanner:
    """Plans picks for an xArm6 at the world origin over one bin."""

    def __init__(self, bin_top_z_m: float, T_world_place: np.ndarray, home_q_rad: np.ndarray,
                 geometry: ToolGeometry = ToolGeometry(), params: PlanParams = PlanParams(),
                 limits: JointLimits = JointLimits.xarm6()):
        self.bin_top_z_m, self.T_world_place = bin_top_z_m, T_world_place
        self.home_q_rad = np.asarray(home_q_rad, float)
        self.geometry, self.params, self.limits = geometry, params, limits
        self._robots: dict[str, RobotModel] = {}

    def robot(self, tool: str) -> RobotModel:
        if tool not in self._robots:
            self._robots[tool] = RobotModel(tool, self.geometry)
        return self._robots[tool]

    def close(self) -> None:
        for r in self._robots.values():
            r.close()
        self._robots.clear()

    # -- screening ------------------------------------------------------------------------------
    def screen(self, cand: PlanCandidate, tool: str, scene: CollisionScene, obstacles,
               avoid_m: np.ndarray | None = None, wide: bool = False, skip: list | None = None) -> list[tuple]:
        """[(score, GraspCheck, T_world_tcp, grasp, opening)] for the candidate's grasps with ``tool``;
        grasps within ``AVOID_RADIUS_M`` of an ``avoid_m`` (K, 3) world point are skipped, and so are
        tool poses that duplicate one in ``skip`` (world TCP poses screened before). ``wide`` uses the
        wider limits of the fallback screening (see :class:`PlanParams`)."""
        P, robot = self.params, self.robot(tool)
        target = scene.target_manager(cand.key)
        neighbours = scene.obstacles(cand.key, include_static=False, include_cloud=False) if tool == "jaw" else None
        carries = bool(scene.resting_on(cand.key))
        max_tilt, tilts, limit = ((P.wide_max_tilt_deg, P.wide_jaw_tilts_deg, P.wide_grasps_per_candidate) if wide
                                  else (P.max_tilt_deg, P.jaw_tilts_deg, P.grasps_per_candidate))
        out, cos_tilt = [], np.cos(np.radians(max_tilt))
        grasps = turned_by_symmetry(part_grasps(cand.model, tool, self.geometry, P.seal_offset_m), cand.model,
                                    cand.T_world_part[:3, :3])
        placed = []
        for i, g in enumerate(grasps):
            T0 = cand.T_world_part @ g.T_part_tcp
            if avoid_m is not None and len(avoid_m) and np.min(np.linalg.norm(avoid_m - T0[:3, 3], axis=1)) < AVOID_RADIUS_M:
                continue
            for T in ([yaw_to_world_x(T0)] if tool == "suction" else jaw_approaches(T0, tilts)):
                if -T[2, 2] >= cos_tilt:
                    placed.append((g.quality * (-T[2, 2]), i, g, T))
        placed.sort(key=lambda x: -x[0])
        for _, i, g, T in distinct_poses(placed, seen=skip)[:limit]:
            opening = min(g.width_m + 0.02, self.geometry.max_opening_m) if tool == "jaw" else 0.0
            robot.set_opening(opening)
            check = GraspCheck(cand.key, tool, i, False, "screened", T_world_tcp=T, carries=carries)
            free, fingers_hit = False, False
            for back in ((0.002,) if tool == "suction" else P.jaw_backoffs_m):
                T_back = along_z(T, -back)
                robot.place_tool(T_back)
                if in_collision(robot.tool_manager, target) or in_collision(robot.tool_manager, obstacles):
                    continue
                if tool == "jaw" and self._fingers_hit_target(robot, T_back, g, target):
                    fingers_hit = True
                    continue
                free = True
                T = T if tool == "suction" else T_back
                break
            if not free:
                check.reason = "finger_collision" if fingers_hit else "grasp_collision"
            else:
                ok = True
                for d in np.linspace(P.pregrasp_m, 0.01, 7):
                    robot.place_tool(along_z(T, -d))
                    if in_collision(robot.tool_manager, obstacles) or (d == P.pregrasp_m and in_collision(robot.tool_manager, target)):
                        check.reason = "pregrasp_collision" if d == P.pregrasp_m else "approach_collision"
                        ok = False
                        break
                if ok:
                    robot.place_tool(along_z(T, -0.01))
                    check.clearance_m = min(clearance_m(robot.tool_manager, obstacles), P.clearance_cap_m)
                    check.ok = True
                    check.pinches = tool == "jaw" and self._pinches_neighbour(T, opening, neighbours)
                    check.score = (P.w_conf * cand.confidence + P.w_quality * g.quality
                                   + P.w_clear * max(check.clearance_m, 0.0) / P.clearance_cap_m
                                   - (P.pinch_penalty if check.pinches else 0.0)
                                   - (P.carry_penalty if carries else 0.0))
            out.append((check.score if check.ok else -1.0, check, T, g, opening))
        return out

    def _fingers_hit_target(self, robot: RobotModel, T_world_tcp: np.ndarray, g: Grasp, target) -> bool:
        """Whether a jaw's fingers, nearly closed (``finger_clearance_m`` short of each contact) and
        ``finger_depth_margin_m`` deeper along the approach, would overlap the target anywhere: the
        part has material beside or under the contacts (a base under the gripped post) that the
        closing fingertips would land on."""
        opening = robot.opening_m
        robot.set_opening(g.width_m + 2 * self.params.finger_clearance_m)
        robot.place_tool(along_z(T_world_tcp, self.params.finger_depth_margin_m))
        hit = in_collision(robot.tool_manager, target)
        robot.set_opening(opening)
        return hit

    def _pinches_neighbour(self, T_world_tcp: np.ndarray, opening_m: float, neighbours) -> bool:
        """Whether another estimated part lies between a jaw's open fingers at this pose (the fingers
        would close on it along with the target, or on it alone). The cloud's voxels are left out:
        flying pixels float beside a part's silhouette, and counting them refused sparse grasps
        (when this was still a veto) that had succeeded."""
        return object_in_collision(jaw_closing_object(self.geometry, opening_m, T_world_tcp), neighbours)

    # -- full plan ------------------------------------------------------------------------------
    def _line(self, robot: RobotModel, poses: list[np.ndarray], q_seed: np.ndarray, is_valid,
              speed_m_s: float) -> tuple[JointTrajectory | None, str]:
        """(timed straight TCP lines through ``poses`` (4x4, one orientation), each rest to rest,
        'ok') with every sample IK'd and checked, or (None, 'ik' | 'jump' | 'collision'). Lines
        under 1 mm are skipped, unless there is only one."""
        P = self.params
        out, q = None, q_seed
        for T_a, T_b in zip(poses[:-1], poses[1:]):
            length = float(np.linalg.norm(T_b[:3, 3] - T_a[:3, 3]))
            if length < 1e-3 and len(poses) > 2:
                continue
            t, s = time_line(length, speed_m_s, P.line_accel_m_s2, P.line_jerk_m_s3)
            keep = np.unique(np.concatenate([np.arange(0, len(t), 3), [len(t) - 1]]))
            qs = []
            for k in keep:
                T = T_a.copy()
                T[:3, 3] = (1 - s[k]) * T_a[:3, 3] + s[k] * T_b[:3, 3]
                q = robot.solve_ik(T, q, restarts=0 if qs or out is not None else 3)
                if q is None:
                    return None, "ik"
                if qs and np.max(np.abs(q - qs[-1])) > 0.3:
                    return None, "jump"
                if not is_valid(q):
                    return None, "collision"
                qs.append(q)
            qs, tk = np.array(qs), t[keep]
            line = JointTrajectory(tk, qs, np.gradient(qs, tk, axis=0) if len(tk) > 1 else np.zeros_like(qs))
            out = line if out is None else out.then(line)
        return out, "ok"

    def _lift(self, robot: RobotModel, T_grasp: np.ndarray, z_lift: float, cand: PlanCandidate, spec: BinSpec,
              q_seed: np.ndarray, is_valid) -> tuple[JointTrajectory | None, str]:
        """Back along the approach axis by up to ``retreat_m`` (as far as the bin walls allow, see
        :func:`wall_safe_retreat_m`), then straight up to the world height ``z_lift`` (m); returns
        as :meth:`_line`."""
        P = self.params
        rise_per_m = -T_grasp[2, 2]  # height gained per metre backed out along the approach axis
        longest_m = min(P.retreat_m, (z_lift - T_grasp[2, 3]) / max(rise_per_m, 1e-6))
        load = transform_points(cand.T_world_part, np.vstack([pc.vertices for pc in cand.model.pieces]))
        T_back = along_z(T_grasp, -wall_safe_retreat_m(spec, load, -T_grasp[:3, 2], longest_m))
        T_lift = T_back.copy()
        T_lift[2, 3] = z_lift
        return self._line(robot, [T_grasp, T_back, T_lift], q_seed, is_valid, P.lift_speed_m_s)

    def full_plan(self, cand: PlanCandidate, tool: str, T: np.ndarray, g: Grasp, opening: float,
                  scene: CollisionScene, obstacles, q_start: np.ndarray, seed: int) -> tuple[PickPlan | None, str]:
        P, robot = self.params, self.robot(tool)
        timings = {}
        t0 = time.perf_counter()
        robot.detach()
        robot.set_opening(opening)
        everything = scene.obstacles(exclude_key=None)

        def valid_all(q):
            robot.place(q)
            return not in_collision(robot.manager, everything)

        def valid_open(q):  # near the target: everything but the target
            robot.place(q)
            return not in_collision(robot.manager, obstacles)

        T_grasp = along_z(T, P.press_m) if tool == "suction" else T
        T_pre = along_z(T, -P.pregrasp_m)
        q_pre = robot.solve_ik(T_pre, q_start)
        if q_pre is None:
            return None, "ik"
        if not valid_all(q_pre):
            return None, "arm_collision"
        approach, why = self._line(robot, [T_pre, T_grasp], q_pre, valid_open, P.line_speed_m_s)
        if approach is None:
            return None, f"arm_approach_{why}"
        timings["ik_s"] = time.perf_counter() - t0
        z_lift = max(T[2, 3] + P.pregrasp_m, self.bin_top_z_m + cand.model.diameter_m + P.lift_clear_m)
        lift, why = self._lift(robot, T_grasp, z_lift, cand, scene.spec, approach.q_rad[-1], valid_open)
        if lift is None:
            return None, f"arm_lift_{why}"
        t1 = time.perf_counter()
        lo, hi = joint_limits(robot)
        path = plan_joint_path(q_start, q_pre, valid_all, lo, hi, seed=seed, iterations=P.path_iterations)
        if path is None:
            return None, "path"
        # transfer carrying the part (at its believed pose in the cup); the target is now the load
        robot.attach(list(cand.model.pieces), inv_T(T_grasp) @ cand.T_world_part)
        # the part hangs at most one diameter below the cup
        T_place = make_T(rot_x(np.pi), self.T_world_place[:3, 3] + [0.0, 0.0, cand.model.diameter_m + P.release_above_m])
        q_place = robot.solve_ik(T_place, lift.q_rad[-1])
        transfer_path = None
        if q_place is not None:
            transfer_path = plan_joint_path(lift.q_rad[-1], q_place, valid_open, lo, hi, seed=seed + 1,
                                            iterations=P.path_iterations)
        robot.detach()
        if transfer_path is None:
            return None, "transfer"
        timings["paths_s"] = time.perf_counter() - t1
        t2 = time.perf_counter()
        to_pre = time_path(path, self.limits)
        L = self.limits
        carry = JointLimits(L.velocity_rad_s * P.carry_limit_scale, L.acceleration_rad_s2 * P.carry_limit_scale,
                            L.jerk_rad_s3 * P.carry_limit_scale)
        transfer = time_path(transfer_path, carry)
        timings["time_s"] = time.perf_counter() - t2
        return PickPlan(cand.key, tool, g, T, to_pre, approach, lift, transfer, opening, float("nan"),
                        float("nan"), timings), "ok"

    def plan(self, candidates: list[PlanCandidate], scene: CollisionScene, tools: tuple[str, ...],
             q_start: np.ndarray, seed: int = 0, avoid: dict | None = None, wide: bool = False,
             tried: list[GraspCheck] | None = None) -> tuple[PickPlan | None, list[GraspCheck]]:
        """The best executable pick over candidates and tools, and every grasp check made.

        ``avoid`` maps a tool to (K, 3) world points of grasps that failed before (a cell does not
        retry the same grasp on a part that did not move). ``wide`` screens with the fallback's wider
        limits (see :class:`PlanParams`), skipping the tool poses of the checks ``tried`` already."""
        P = self.params
        ranked, checks = [], []
        for cand in sorted(candidates, key=lambda c: -c.confidence)[: P.candidates]:
            obstacles = scene.obstacles(exclude_key=cand.key)
            for tool in tools:
                skip = [c.T_world_tcp for c in tried or () if c.key == cand.key and c.tool == tool]
                for score, check, T, g, opening in self.screen(cand, tool, scene, obstacles, (avoid or {}).get(tool),
                                                               wide, skip):
                    checks.append(check)
                    if check.ok:
                        ranked.append((score, len(ranked), cand, tool, T, g, opening, check, obstacles))
        ranked.sort(key=lambda r: (-r[0], r[1]))
        tries: dict[int, int] = {}
        ik_misses = 0
        for score, _, cand, tool, T, g, opening, check, obstacles in ranked:
            if sum(tries.values()) >= P.full_plans or ik_misses >= P.ik_misses:
                break
            if tries.get(cand.key, 0) >= P.full_plans_per_candidate:
                continue
            plan, reason = self.full_plan(cand, tool, T, g, opening, scene, obstacles, q_start, seed)
            check.reason = reason
            if reason == "ik":
                ik_misses += 1
            else:
                tries[cand.key] = tries.get(cand.key, 0) + 1
            if plan is not None:
                plan.clearance_m, plan.score = check.clearance_m, score
                return plan, checks
            check.ok = False
        return None, checks
