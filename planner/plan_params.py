"""The pick planner's tunables: stand-offs, screening limits, ranking weights, speeds (metres,
seconds, degrees where named)."""
from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class PlanParams:
    pregrasp_m: float = 0.07
    """Stand-off along the approach axis before the straight approach."""
    press_m: float = 0.001
    """Suction: how far past the estimated surface the cup is driven (keeps the rim in contact)."""
    lift_clear_m: float = 0.04
    """The lift ends this far above the bin rim plus the part's diameter."""
    retreat_m: float = 0.0
    """The lift first backs out this far along the approach axis (less if that reaches the lift's
    height or brings the load near a bin wall), then rises straight up; 0: straight up. The
    scenarios' ``planner.lift_retreat_mm``, 0 by default: 70 mm picked no more in the dense bin."""
    max_tilt_deg: float = 45.0
    """Largest angle between the approach axis and straight down."""
    jaw_tilts_deg: tuple = (0.0, 25.0, -25.0)
    """A jaw grasp is tried approaching as near vertical as its closing axis allows and tilted by
    these angles about that axis (see planner.grasps.jaw_approaches)."""
    grasps_per_candidate: int = 12
    wide_max_tilt_deg: float = 60.0
    wide_jaw_tilts_deg: tuple = (0.0, 25.0, -25.0, 45.0, -45.0, 60.0, -60.0)
    wide_grasps_per_candidate: int = 36
    """When no grasp of the usual screening gives a plan on any candidate, the pick session screens
    them once more with these wider limits (more grasps, steeper approaches: a part against a wall or
    in a corner is often reachable only tilted away from it); tool poses already tried are skipped."""
    finger_clearance_m: float = 0.003
    finger_depth_margin_m: float = 0.002
    """A jaw grasp passes only if its fingers, ``finger_clearance_m`` short of each contact (a flat
    finger on a contact face tilted within the friction cone still clears it) and this much deeper
    than planned (the physics' convex shapes carry a collision margin of about 1 mm), clear the
    whole target."""
    pinch_penalty: float = 1.0
    """Subtracted from the score of a jaw grasp with another estimated part between its open
    fingers, which the fingers would squeeze along with the target or take instead of it: such a
    grasp is tried only after every one without (scores lie in [0, 1]). Not a veto: in a dense pile
    it is often the only jaw grasp left, and refusing it ended scenes that picked on before."""
    carry_penalty: float = 1.0
    """Subtracted from the score of every grasp of a target that another estimated part lies on
    (:meth:`planner.collision_scene.CollisionScene.resting_on`): lifting it lifts or drags that part
    along, whose weight then shifts as the transfer accelerates (in the tenth session's dense runs
    with true poses, suction grips lost in the transfer carried a second part through the whole
    lift). Such targets are taken after the free ones, as a cell picks the top of a pile first. In
    the eleventh session's 22 table runs it changed the part taken in 3 runs, with no net gain."""
    seal_offset_m: float = 0.003
    """Suction grasps must also seal with the cup this far off the grasp point (+-x, +-y of the cup
    face; :func:`planner.grasps.suction_grasps`), a margin for the pose error; 0: at the point only.
    The default, 3 mm, is the scenarios' (``planner.seal_offset_mm``)."""
    candidates: int = 64
    full_plans: int = 12
    full_plans_per_candidate: int = 4
    ik_misses: int = 48
    """Grasps whose pre-grasp gets no IK solution (out of reach or of the joint limits; 10-50 ms
    each) do not count against the two limits above, up to this many per plan: they had used up a
    dense frame's plans while other grasps waited."""
    clearance_cap_m: float = 0.02
    w_conf: float = 0.3
    w_quality: float = 0.2
    w_clear: float = 0.5
    line_speed_m_s: float = 0.10
    """Approach speed (contact at the end)."""
    lift_speed_m_s: float = 0.30
    line_accel_m_s2: float = 1.5
    line_jerk_m_s3: float = 15.0
    jaw_backoffs_m: tuple = tuple(np.arange(0.0, 0.0095, 0.001))
    """A jaw grasp sits at the first of these distances back along the approach where the fingertips
    clear what lies under the part (1 mm steps: a thin part on the floor is gripped as deep as it can be)."""
    path_iterations: int = 200
    """RRTConnect iterations per path before the grasp is given up (see planner.joint_paths)."""
    release_above_m: float = 0.05
    """Release with the part's lowest point this high above the tray floor."""
    carry_limit_scale: float = 0.5
    """The transfer, carrying the part, runs at this share of the joint limits (less slip)."""
