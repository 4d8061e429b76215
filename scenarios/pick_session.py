"""One scene picked until the bin is empty, no candidate passes, or too many failures in a row.

Every pick re-images the bin (the arm parked out of the camera's view), proposes with the detector
(segments unchanged since the last image are refined from their remembered pose,
:mod:`perception.segment_memory`), refines with the chosen refiner, plans (grasps, FCL, IK, OMPL,
ruckig) and executes in physics; the
judge names the outcome. When no candidate passes, the bin is shaken (:mod:`cell.bin_shake`) and
imaged again, up to ``MAX_SHAKES`` times before the pick is given up as a planning rejection.
The seed fixes the pile and, through per-pick streams, the sensor noise, the detector's
segmentation failures and the planner's sampling.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from cell import pose_metrics as pm
from cell.arm import Arm
from cell.bin import inside_inner_volume, zone_of
from cell.bin_shake import shake_bin
from cell.clutter import SettleParams, settle
from cell.occupancy import occupancy
from cell.part_catalog import get_part
from cell.pick_execution import Motion, PickMotions, T_world_body, body_position, execute_pick
from cell.se3 import inv_T, transform_points
from cell.sleeping import settle_sleeping
from perception.object_model import from_part
from perception.proposal_sources import proposal_rounds
from perception.segment_memory import SegmentMemory
from perception.proposals import Frame, GTInstance
from perception.sensor import MATERIAL_CODES, apply_sensor
from perception.visibility import visible_fractions
from planner.collision_scene import CollisionScene, EstimatedPart
from planner.pick_planner import PickPlanner, PlanCandidate
from planner.plan_params import PlanParams
from scenarios.bop_export import obj_id
from scenarios.live_refiner import LiveRefiner
from scenarios.pick_judge import PickFacts, judge
from scenarios.refine_data import observation_from_arrays
from scenarios.scene import Scene, build_scene, detector_params, sensor_params
from scenarios.spec import Scenario

PARK_Q_RAD = np.array([-1.2, -0.6, -0.9, 0.0, 1.5, 0.0])
"""The arm swung to the side away from the tray, out of the camera's view while imaging."""
TOOLS = {"suction": ("suction",), "jaw": ("jaw",), "auto": ("suction", "jaw")}
MAX_CONSECUTIVE_FAILURES = 3
MAX_SHAKES = 2
"""Shakes of the bin in a row without a pick attempt in between (parts against a wall or in a
corner, where no grasp is free, are thrown off it; a pick attempt starts the count again)."""
SETTLE_RADIUS_M = 0.10
"""After a pick, the parts this close to where it was taken settle again; the rest stay frozen."""
PICK_SEGMENTS = (10, 20, 40, 64)
"""Segments the detector registers per pick (the largest first): the first count, and the next one
whenever no grasp on those passes (a dense pile's largest segments are often all blocked); what is
not estimated stays in the cloud as obstacle voxels."""


@dataclasses.dataclass
class PickRecord:
    """One pick attempt (the row a campaign stores)."""

    pick_index: int
    part: str
    family: str
    zone: str
    occupancy: float
    tool: str
    success: bool
    cause: str
    te_mm: float
    re_deg: float
    adds_mm: float
    coarse_te_mm: float
    coarse_re_deg: float
    confidence: float
    seconds: dict
    """Wall time per stage: render, propose, refine, plan, execute (execute includes re-settling and
    the shakes of the bin before this pick; the stages of the images before a shake are counted too)."""
    facts: dict
    execute_phases: dict = dataclasses.field(default_factory=dict)
    """Wall time of the execution phases: free, grasp, lift, transfer (incl. release), settle."""
    parts_woken: int = 0
    """How many times during the grasp and lift a sleeping part was woken by a touch (see
    :class:`cell.sleeping.SleepingParts`); 0 when nothing was executed."""
    candidate: int = -1
    """Index into the frame's candidates of the one picked (or rejected)."""


def _frame_truth(scene: Scene, bodies: list[int], seg: np.ndarray) -> list[GTInstance]:
    """Ground-truth instances of the parts still in the bin, from the clean segmentation."""
    names = {p.body_id: p.name for p in scene.pile.parts}
    Tw = {b: T_world_body(scene.world, b) for b in bodies}
    vis = visible_fractions(seg, [(b, get_part(names[b]), Tw[b]) for b in bodies], scene.camera.T_world_cam,
                            scene.camera.intrinsics)
    T_cam_world = inv_T(scene.camera.T_world_cam)
    return [GTInstance(obj_id(names[b]), T_cam_world @ Tw[b], seg == b, float(v["visib_fract"]))
            for b, v in zip(bodies, vis)]


def _material_map(scene: Scene, seg: np.ndarray) -> np.ndarray:
    out = np.where(seg >= 0, MATERIAL_CODES["matte"], -1)
    for p in scene.pile.parts:
        out[seg == p.body_id] = MATERIAL_CODES[get_part(p.name).material]
    return out


def grasp_errors(plan, T_world_est: np.ndarray, T_world_gt: np.ndarray, model) -> tuple[float, float]:
    """(grasp point error m, approach axis error deg) of the planned grasp on the real part, against
    the closest symmetric equivalent of the ground truth."""
    c_part, z_part = plan.grasp.T_part_tcp[:3, 3], plan.grasp.T_part_tcp[:3, 2]
    p_w, z_w = transform_points(T_world_est, c_part[None])[0], T_world_est[:3, :3] @ z_part
    best = (np.inf, np.inf)
    for S in model.symmetries:
        T = T_world_gt @ S
        c = transform_points(inv_T(T), p_w[None])[0]
        z = T[:3, :3].T @ z_w
        e = (float(np.linalg.norm(c - c_part)), float(np.degrees(np.arccos(np.clip(z @ z_part, -1, 1)))))
        best = min(best, e)
    return best


def pick_scene(s: Scenario, seed: int, refiner: LiveRefiner, tool: str = "auto", max_picks: int | None = None,
               on_pick=None, keep_images: bool = False) -> dict:
    """Pick one scene; returns the JSON-able record (picks, and every candidate at every stage)."""
    if tool not in TOOLS:
        raise ValueError(f"unknown tool {tool!r}; available: {', '.join(TOOLS)}")
    scene = build_scene(s, seed)
    try:
        return _pick_loop(scene, s, seed, refiner, tool, max_picks, on_pick, keep_images)
    finally:
        scene.close()


def _pick_loop(scene: Scene, s: Scenario, seed: int, refiner: LiveRefiner, tool: str, max_picks, on_pick,
               keep_images: bool) -> dict:
    world, spec = scene.world, scene.bin
    names = {p.body_id: p.name for p in scene.pile.parts}
    remaining = [p.body_id for p in scene.pile.parts]
    objs = {obj_id(n): from_part(obj_id(n), get_part(n)) for n in set(names.values())}
    arm = Arm(world, TOOLS[tool][0])
    arm.set_q(PARK_Q_RAD)
    planner = PickPlanner(spec.T_world_bin[2, 3] + spec.depth_m, spec.T_world_tray, PARK_Q_RAD,
                          params=PlanParams(seal_offset_m=s.planner.seal_offset_mm * 1e-3,
                                            retreat_m=s.planner.lift_retreat_mm * 1e-3))
    T_world_cam, K = scene.camera.T_world_cam, scene.camera.intrinsics.K
    record = {"scenario": s.name, "seed": seed, "refiner": refiner.name, "tool": tool, "parts": len(remaining),
              "picks": [], "frames": [],
              "escaped": list(scene.pile.escaped)}
    failures, k, shakes = 0, 0, 0
    shaken_s: dict[str, float] = {}  # stage seconds of the images before a shake, counted in the pick after it
    avoid: dict[str, np.ndarray] = {}
    memory = SegmentMemory()  # the detector refines what did not change since the last image
    try:
        while remaining and failures < MAX_CONSECUTIVE_FAILURES and (max_picks is None or k < max_picks):
            # an image after a shake (same pick index) has streams of its own; without one, as ever
            entropy = [seed, k, shakes] if shakes else [seed, k]
            sensor_seq, det_seq, plan_seq = np.random.SeedSequence(entropy).spawn(3)
            plan_seed = int(plan_seq.generate_state(1)[0])
            sec = {}
            t0 = time.perf_counter()
            clean = scene.camera.render()
            obs = apply_sensor(clean.rgb, clean.depth_m, _material_map(scene, clean.seg), scene.camera.intrinsics,
                               sensor_params(s), np.random.default_rng(sensor_seq))
            gts = _frame_truth(scene, remaining, clean.seg)
            sec["render"] = time.perf_counter() - t0
            frame = Frame(seed, k, obs.depth_m.astype(float), K, tuple(gts))
            sobs = observation_from_arrays(obs.depth_m.astype(float), K, obs.confidence, obs.rgb,
                                           inv_T(T_world_cam), spec.T_world_bin, (spec.inner_length_m, spec.inner_width_m, spec.depth_m))
            sec.update(propose=0.0, refine=0.0, plan=0.0)
            recalled_before = memory.recalled
            rounds = proposal_rounds(s.detector.source, frame, objs, detector_params(s), np.random.default_rng(det_seq),
                                     PICK_SEGMENTS, memory)
            while True:
                t0 = time.perf_counter()
                more = next(rounds, None)
                sec["propose"] += time.perf_counter() - t0
                if more is None:
                    break
                props = more
                T0 = np.array([p.T_cam_part for p in props]).reshape(-1, 4, 4)
                Tg = np.array([gts[p.gt_index].T_cam_part for p in props]).reshape(-1, 4, 4)
                T_ref, conf, dt_refine = refiner.refine(sobs, T0, [objs[p.obj_id] for p in props], Tg,
                                                        np.array([p.score for p in props]), [p.mask for p in props])
                sec["refine"] += dt_refine
                t0 = time.perf_counter()
                est = [EstimatedPart(i, get_part(objs[p.obj_id].name), T_world_cam @ T_ref[i]) for i, p in enumerate(props)]
                cscene = CollisionScene(spec, est, transform_points(T_world_cam, sobs.points_cam),
                                        _segment_of_points(props, sobs.pixels))
                rank = planning_confidence(s.planner.confidence, refiner.name, conf, [p.score for p in props])
                cands = [PlanCandidate(i, e.model, e.T_world_part, float(rank[i])) for i, e in enumerate(est)]
                plan, checks = planner.plan(cands, cscene, TOOLS[tool], PARK_Q_RAD,
                                            seed=plan_seed, avoid=avoid)
                sec["plan"] += time.perf_counter() - t0
                if plan is not None:
                    break
            wide = plan is None and bool(props)
            if wide:  # nothing passed on any segment: once more with the wider limits
                t0 = time.perf_counter()
                plan, wide_checks = planner.plan(cands, cscene, TOOLS[tool], PARK_Q_RAD,
                                                 seed=plan_seed, avoid=avoid, wide=True,
                                                 tried=checks)
                checks = checks + wide_checks
                sec["plan"] += time.perf_counter() - t0
            cand_rows = _candidate_rows(props, gts, objs, T0, T_ref, conf, checks)
            frame_row = {"pick_index": k, "candidates": cand_rows,
                         "segments_refined_from_memory": memory.recalled - recalled_before,
                         "wide_screening": wide, "shaken": False}
            record["frames"].append(frame_row)
            key = plan.key if plan is not None else (int(np.argmax(rank)) if len(conf) else -1)
            if key < 0:
                break  # nothing detected at all: the scene ends without an attempt
            if plan is None and shakes < MAX_SHAKES:  # nothing is reachable: shake the bin, image again
                frame_row["shaken"] = True
                t0 = time.perf_counter()
                before = len(remaining)
                remaining = _shake(scene, remaining)
                frame_row.update(shake_s=time.perf_counter() - t0, shake_lost=before - len(remaining))
                for stage, s_ in {**sec, "execute": frame_row["shake_s"]}.items():
                    shaken_s[stage] = shaken_s.get(stage, 0.0) + s_
                shakes += 1
                avoid = {}  # the grasps that failed were on parts that have moved
                continue
            prop = props[key]
            body = remaining[prop.gt_index]
            model = objs[prop.obj_id]
            rep = None
            t0 = time.perf_counter()
            if plan is not None:
                if arm.tool != plan.tool:  # tool change
                    world.p.removeBody(arm.body)
                    arm = Arm(world, plan.tool)
                mot = lambda j: Motion(j.times_s, j.q_rad, j.qd_rad_s)
                rep = execute_pick(world, arm, PickMotions(plan.tool, mot(plan.to_pregrasp), mot(plan.approach),
                                                           mot(plan.lift), mot(plan.transfer), plan.opening_m),
                                   body, remaining, scene.bodies.bin_id, spec, park_q=PARK_Q_RAD,
                                   freeze_beyond_m=s.execution.freeze_beyond_mm * 1e-3 or None,
                                   sleep_until_touched=s.execution.sleep_until_touched)
            facts = _facts(plan, rep, prop, gts[prop.gt_index], model, T_world_cam @ T_ref[key],
                           T_world_cam @ gts[prop.gt_index].T_cam_part, obs.depth_m, body)
            ok, cause = judge(facts)
            occupancy_before = _occupancy(scene, remaining)
            t1 = time.perf_counter()
            remaining = _tidy(scene, remaining, (T_world_cam @ gts[prop.gt_index].T_cam_part)[:3, 3],
                              s.execution.sleep_until_touched)
            phases = {**(rep.seconds if rep is not None else {}), "settle": time.perf_counter() - t1}
            sec["execute"] = time.perf_counter() - t0
            sec = {stage: s_ + shaken_s.pop(stage, 0.0) for stage, s_ in sec.items()}
            row = cand_rows[key]
            p_bin = transform_points(inv_T(spec.T_world_bin), (T_world_cam @ gts[prop.gt_index].T_cam_part)[None, :3, 3])
            rec = PickRecord(k, model.name, model.family, str(zone_of(spec, p_bin)[0]), occupancy_before,
                             plan.tool if plan else TOOLS[tool][0], ok, cause, row["refined"]["te_mm"],
                             row["refined"]["re_deg"], row["refined"]["adds_mm"], row["coarse"]["te_mm"],
                             row["coarse"]["re_deg"], float(conf[key]), sec, dataclasses.asdict(facts), phases,
                             rep.parts_woken if rep is not None else 0, int(key))
            record["picks"].append(dataclasses.asdict(rec))
            if on_pick is not None:
                on_pick(rec, plan, (clean.rgb, T0[key], T_ref[key], model) if keep_images else None)
            if prop.mask is not None:
                memory.forget(prop.mask)
            failures = 0 if ok else failures + 1
            shakes = 0
            if plan is not None and not ok:
                avoid[plan.tool] = np.vstack([avoid.get(plan.tool, np.zeros((0, 3))), plan.T_world_tcp[None, :3, 3]])
            k += 1
            if plan is None:
                break
    finally:
        planner.close()
    record["shakes"] = sum(f["shaken"] for f in record["frames"])
    return record


def _shake(scene: Scene, remaining: list[int]) -> list[int]:
    """Shake the bin under the parts (:mod:`cell.bin_shake`); the parts still in the bin after it."""
    try:
        shake_bin(scene.world, remaining, scene.bin.T_world_bin[:3, :3])
    except FloatingPointError:  # a blow-up: what broke is dropped below, the rest goes on
        pass
    return _in_bin(scene, remaining)


def _in_bin(scene: Scene, bodies: list[int]) -> list[int]:
    """The bodies still in the bin (centre within its inner volume grown by 2 cm, finite); the
    others (picked into the tray, lost, or blown up) are removed from the world."""
    keep = []
    for b in bodies:
        pos = body_position(scene.world, b)
        p_bin = transform_points(inv_T(scene.bin.T_world_bin), pos[None])
        if np.all(np.isfinite(pos)) and bool(inside_inner_volume(scene.bin, p_bin, margin_m=0.02)[0]):
            keep.append(b)
        else:
            scene.world.p.removeBody(b)
    return keep


def _segment_of_points(props, pixels: np.ndarray) -> np.ndarray:
    """(N,) index of the first proposal whose segment holds each cloud point ((N, 2) row, col), -1 for none."""
    out = np.full(len(pixels), -1)
    for i, p in enumerate(props):
        if p.mask is not None:
            out[(out < 0) & p.mask[pixels[:, 0], pixels[:, 1]]] = i
    return out


def _occupancy(scene: Scene, bodies: list[int]) -> float:
    """Floor occupancy of the parts still in the bin, [0, 1]."""
    names = {p.body_id: p.name for p in scene.pile.parts}
    T_bin_world = inv_T(scene.bin.T_world_bin)
    return float(occupancy(scene.bin, [(get_part(names[b]), T_bin_world @ T_world_body(scene.world, b)) for b in bodies]))


def _facts(plan, rep, prop, gt: GTInstance, model, T_world_est, T_world_gt, depth_m, body) -> PickFacts:
    visible = gt.mask_visib
    leak = float((prop.mask & ~visible).sum() / max(prop.mask.sum(), 1)) if prop.mask is not None else 0.0
    holes = float((depth_m[visible] <= 0).mean()) if visible.any() else 0.0
    T_cam_est = inv_T(T_world_gt) @ T_world_est  # only relative poses matter for the metrics
    adds = float(pm.adds(T_cam_est, np.eye(4), model.points_m)[0])
    re = float(np.degrees(pm.re(T_cam_est, np.eye(4), model.discrete, model.axis)[0]))
    base = dict(visib_fract=gt.visib_fract, leak_share=leak, hole_share=holes, adds_m=adds, re_deg=re,
                diameter_m=model.diameter_m)
    if plan is None:
        return PickFacts(planned=False, **base)
    gerr, aerr = grasp_errors(plan, T_world_est, T_world_gt, model)
    left = not rep.target_in_tray and not rep.target_in_bin
    return PickFacts(planned=True, fault=rep.fault, target_in_tray=rep.target_in_tray, target_left_cell=left,
                     robot_bin_contact=rep.robot_bin_contact, load_bin_contact=rep.load_bin_contact,
                     grasp_point_error_m=gerr, axis_error_deg=aerr, tool=plan.tool, grasp_state=rep.grasp_state,
                     grasped_other=rep.grasped_body >= 0 and rep.grasped_body != body,
                     grasped_target=rep.grasped_body == body, target_on_tool=rep.target_on_tool_after_lift,
                     lost_in=rep.lost_in, **base)


def planning_confidence(mode: str, refiner_name: str, confidence: np.ndarray, scores) -> np.ndarray:
    """(B,) what the planner ranks the candidates of a frame by (``planner.confidence``): the refiner's
    confidence (B,), or with ``refiner_x_score`` that times the proposals' scores (B,), the
    detector's evidence that a pose is in the right basin, which the refiners were not trained to
    judge (the README measures both). ``none``'s confidence is the score and ``oracle``'s is 1, so
    they rank the same in both modes."""
    confidence = np.asarray(confidence, float)
    if mode == "refiner" or refiner_name in ("none", "oracle"):
        return confidence
    return confidence * np.asarray(scores, float)


def _tidy(scene: Scene, remaining: list[int], centre_m: np.ndarray, sleeping: bool = True) -> list[int]:
    """Remove parts that are out of the bin (picked into the tray, or lost); let the pile settle
    again around ``centre_m`` (where the part was taken; the rest stays frozen meanwhile, and the
    parts near it at rest sleep until touched with ``sleeping``: :func:`cell.sleeping.settle_sleeping`)."""
    world = scene.world
    keep = _in_bin(scene, remaining)
    if keep:
        near = [b for b in keep if np.linalg.norm(body_position(world, b) - centre_m) <= SETTLE_RADIUS_M]
        try:
            with world.frozen([b for b in keep if b not in near]):
                (settle_sleeping if sleeping else settle)(world, near, SettleParams(timeout_s=0.6))
        except FloatingPointError:  # a blow-up (already judged sim_fault): drop what broke, go on
            keep = _in_bin(scene, keep)
    return keep


def _candidate_rows(props, gts, objs, T0, T_ref, conf, checks) -> list[dict]:
    """Every candidate of a frame at the coarse, refined and collision-check stages, with its errors."""
    rows = []
    for i, p in enumerate(props):
        m, g = objs[p.obj_id], gts[p.gt_index]

        def err(T):
            return {"te_mm": float(pm.te(T, g.T_cam_part, m.discrete, m.axis)[0] * 1e3),
                    "re_deg": float(np.degrees(pm.re(T, g.T_cam_part, m.discrete, m.axis)[0])),
                    "adds_mm": float(pm.adds(T, g.T_cam_part, m.points_m)[0] * 1e3)}
        mine = [c for c in checks if c.key == i]
        rows.append({"key": i, "part": m.name, "obj_id": p.obj_id, "gt_index": p.gt_index, "leaked": bool(p.leaked),
                     "coarse": {**err(T0[i]), "score": float(p.score)},
                     "refined": {**err(T_ref[i]), "confidence": float(conf[i])},
                     "checks": [{"tool": c.tool, "grasp": c.grasp_index, "reason": c.reason,
                                 "clearance_mm": None if np.isnan(c.clearance_m) else float(c.clearance_m * 1e3),
                                 "pinches": c.pinches, "carries": c.carries}
                                for c in mine]})
    return rows
