"""Success and the one cause of each failed pick, decided from measured facts in a fixed order.

A pick succeeds only when the intended part left the bin and rests in the tray. Otherwise the first
rule that holds names the cause:

1. ``sim_fault``: the physics produced a non-finite state or a body faster than 10 m/s, or the part
   left both the bin and the tray while the tool held neither it nor another part and it was not on
   the tool when the lift ended (it flew off the pile; one carried out on a wrongly taken part is
   that part's failure, and one hooked on the closed fingers a slip: rule 5).
2. ``planning_rejection``: no candidate had a collision-free, reachable grasp and path (no motion).
3. ``wall_contact``: the arm or tool touched the bin during approach, grasp or lift, or the held
   part caught on a wall while being lifted out.
4. The refined pose was wrong where it matters (the grasp point on the real part is more than
   ``GRASP_TOL_M`` from where the planner put it, or the approach axis is off by more than
   ``AXIS_TOL_DEG``, each against the closest symmetric equivalent); then, by what was observed:
   - ``mask_leakage``: the candidate's segment took in more than 10 % of pixels of other objects;
   - ``symmetry_ambiguity``: the pose matches the part's surface (ADD-S below 10 % of the
     diameter) but not its orientation (re above 15 degrees): a near-symmetry flipped it;
   - ``depth_holes``: more than 25 % of the part's visible pixels had no depth return;
   - ``residual_occlusion``: less than 70 % of the part was visible;
   (none of these: fall through to the stage rule).
5. Stage: a different part was taken -> ``mask_leakage`` if the segment leaked, else
   ``residual_occlusion`` (a neighbour the estimate did not separate); the cup found no seal ->
   ``vacuum_leakage``; the jaw closed on nothing, or the part was lost in lift or transfer, or it
   was released but did not stay in the tray -> ``gripper_slip``.
"""
from __future__ import annotations

import dataclasses

CAUSES = ("residual_occlusion", "depth_holes", "symmetry_ambiguity", "wall_contact", "gripper_slip",
          "mask_leakage", "planning_rejection", "vacuum_leakage", "sim_fault")
GRASP_TOL_M = 0.005
AXIS_TOL_DEG = 10.0
LEAK_SHARE = 0.10
HOLE_SHARE = 0.25
VISIBLE_MIN = 0.70


@dataclasses.dataclass(frozen=True)
class PickFacts:
    """What was measured about one pick attempt."""

    planned: bool
    fault: str = ""
    target_in_tray: bool = False
    target_left_cell: bool = False
    robot_bin_contact: bool = False
    load_bin_contact: bool = False
    grasp_point_error_m: float = 0.0
    axis_error_deg: float = 0.0
    adds_m: float = 0.0
    re_deg: float = 0.0
    diameter_m: float = 1.0
    leak_share: float = 0.0
    hole_share: float = 0.0
    visib_fract: float = 1.0
    tool: str = "suction"
    grasp_state: str = "none"
    grasped_other: bool = False
    grasped_target: bool = False
    target_on_tool: bool = False
    """The tool held or touched the target when the lift ended."""
    lost_in: str = ""


def judge(f: PickFacts) -> tuple[bool, str]:
    """(success, cause); cause is '' on success, else exactly one of :data:`CAUSES`."""
    if f.fault or (f.target_left_cell and not (f.grasped_target or f.grasped_other or f.target_on_tool)):
        return False, "sim_fault"
    if not f.planned:
        return False, "planning_rejection"
    if f.target_in_tray:
        return True, ""
    if f.robot_bin_contact or f.load_bin_contact:
        return False, "wall_contact"
    if f.grasp_point_error_m > GRASP_TOL_M or f.axis_error_deg > AXIS_TOL_DEG:
        if f.leak_share > LEAK_SHARE:
            return False, "mask_leakage"
        if f.adds_m < 0.1 * f.diameter_m and f.re_deg > 15.0:
            return False, "symmetry_ambiguity"
        if f.hole_share > HOLE_SHARE:
            return False, "depth_holes"
        if f.visib_fract < VISIBLE_MIN:
            return False, "residual_occlusion"
    if f.grasped_other:
        return False, "mask_leakage" if f.leak_share > LEAK_SHARE else "residual_occlusion"
    if f.tool == "suction" and f.grasp_state != "sealed":
        return False, "vacuum_leakage"
    return False, "gripper_slip"
