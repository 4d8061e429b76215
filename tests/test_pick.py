"""Picking end to end: plan + execute in physics + judge, and the pick session."""
import json

import numpy as np
import pytest

from cell import pick_execution
from cell.arm import Arm
from cell.bin import BinSpec, spawn_bin
from cell.clutter import settle
from cell.part_body import spawn_part
from cell.part_catalog import get_part
from cell.pick_execution import (FREE_CLEARANCE_M, Motion, PickMotions, T_world_body, _check_physics, clear_of,
                                 execute_pick, free_prefix, riding_on)
from cell.se3 import make_T
from cell.sleeping import contact_bodies
from cell.world import World
from perception.object_model import from_part
from planner.collision_scene import CollisionScene, EstimatedPart
from planner.pick_planner import PickPlanner, PlanCandidate
from scenarios.pick_judge import CAUSES, PickFacts, judge
from scenarios.pick_session import PARK_Q_RAD, grasp_errors


def lone_pick(name: str, offset_m=(0.0, 0.0, 0.0), check_free_prefix: bool = False, bystander_offset_m=None,
              freeze_beyond_m=None, sleep_until_touched: bool = True):
    """Pick one part lying alone in the bin, planning on its true pose shifted by ``offset_m``;
    ``check_free_prefix`` also checks where the kinematic part of the approach ends. With
    ``bystander_offset_m`` a cap the planner does not know of is held still that far from the
    target's centre when the pick starts; returns (report, judgement, how far the cap fell, m)."""
    spec = BinSpec()
    with World() as w:
        bodies = spawn_bin(w, spec)
        m = get_part(name)
        body = spawn_part(w, m, make_T(t=[0.42, 0.0, m.extents_m[2] / 2 + 0.002]))
        settle(w, [body])
        arm = Arm(w, "suction")
        arm.set_q(PARK_Q_RAD)
        T_true = T_world_body(w, body)
        T_est = make_T(T_true[:3, :3], T_true[:3, 3] + np.asarray(offset_m))
        others = []
        if bystander_offset_m is not None:
            others = [spawn_part(w, get_part("round_cap"), make_T(t=T_true[:3, 3] + np.asarray(bystander_offset_m)))]
            z_before = T_world_body(w, others[0])[2, 3]
        planner = PickPlanner(spec.depth_m, spec.T_world_tray, PARK_Q_RAD)
        try:
            plan, _ = planner.plan([PlanCandidate(0, m, T_est, 1.0)], CollisionScene(spec, [EstimatedPart(0, m, T_est)]),
                                   ("suction",), PARK_Q_RAD)
        finally:
            planner.close()
        assert plan is not None
        mot = lambda j: Motion(j.times_s, j.q_rad, j.qd_rad_s)
        if check_free_prefix:
            approach = mot(plan.approach)
            arm.set_q(plan.to_pregrasp.q_rad[-1])
            k = free_prefix(w, arm, approach, [bodies.bin_id, body])
            assert 0 < k < len(approach.times_s) - 1  # the start is in free space, the end is contact
            assert clear_of(w, arm.body, [bodies.bin_id, body], FREE_CLEARANCE_M)
            arm.set_q(approach.q_rad[k + 1])
            assert not clear_of(w, arm.body, [bodies.bin_id, body], FREE_CLEARANCE_M)
            arm.set_q(PARK_Q_RAD)
        rep = execute_pick(w, arm, PickMotions("suction", mot(plan.to_pregrasp), mot(plan.approach), mot(plan.lift),
                                               mot(plan.transfer)), body, [body, *others], bodies.bin_id, spec,
                           park_q=PARK_Q_RAD, freeze_beyond_m=freeze_beyond_m, sleep_until_touched=sleep_until_touched)
        gerr, aerr = grasp_errors(plan, T_est, T_true, from_part(1, m))
        facts = PickFacts(planned=True, fault=rep.fault, target_in_tray=rep.target_in_tray,
                          robot_bin_contact=rep.robot_bin_contact, load_bin_contact=rep.load_bin_contact,
                          grasp_point_error_m=gerr, axis_error_deg=aerr, tool="suction", grasp_state=rep.grasp_state,
                          diameter_m=m.diameter_m, adds_m=float(np.linalg.norm(offset_m)), re_deg=0.0)
        fell_m = z_before - T_world_body(w, others[0])[2, 3] if others else None
        return rep, judge(facts), fell_m


def test_lone_suction_pick_succeeds():
    rep, (ok, cause), _ = lone_pick("gearbox_housing", check_free_prefix=True)
    assert rep.grasp_state == "sealed" and rep.target_in_tray and rep.target_on_tool_after_lift
    assert ok and cause == ""
    # the approach ran kinematically until near contact, and the lift left the bin behind in physics
    assert rep.approach_teleported_s > 0.2 and rep.lift_clear_after_s is not None


def test_suction_pick_offset_onto_an_edge_fails_with_vacuum_leakage():
    # the housing is 48 x 34 mm: 3 cm off, the cup lands over its edge
    rep, (ok, cause), _ = lone_pick("gearbox_housing", offset_m=(0.03, 0.0, 0.0))
    assert not rep.target_in_tray and rep.grasp_state != "sealed" and not rep.target_on_tool_after_lift
    assert not ok and cause == "vacuum_leakage"


def test_every_part_is_simulated_during_the_pick_unless_frozen_beyond_a_radius_by_choice():
    # a cap 12 cm from the target, 6 cm up: simulated, it falls while the target is grasped and lifted
    # (frozen far parts were walls that jammed wedged picks); frozen beyond 10 cm it stays where it was
    offset = (0.10, 0.0, 0.066)
    rep, (ok, _), fell_m = lone_pick("gearbox_housing", bystander_offset_m=offset)
    assert ok and fell_m > 0.03
    rep, (ok, _), fell_m = lone_pick("gearbox_housing", bystander_offset_m=offset, freeze_beyond_m=0.10)
    assert ok and fell_m == 0.0


def test_a_part_resting_beside_the_target_sleeps_until_the_lifted_target_touches_it():
    # the housing is 48 x 42 x 28 mm, the cap 48 mm across and 18 mm high: beside it on the floor
    # they touch, 10 cm away nothing reaches the cap
    rep, (ok, _), _ = lone_pick("gearbox_housing", bystander_offset_m=(0.0485, 0.0, -0.005))
    assert ok and rep.parts_woken >= 1
    rep, (ok, _), _ = lone_pick("gearbox_housing", bystander_offset_m=(0.10, 0.0, -0.005))
    assert ok and rep.parts_woken == 0


def test_the_awake_cell_puts_no_woken_part_back_to_sleep_before_the_lift_is_clear(monkeypatch):
    made = []

    class Recorded(pick_execution.SleepingParts):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            made.append(self)

    monkeypatch.setattr(pick_execution, "SleepingParts", Recorded)
    for sleeping in (True, False):
        rep, (ok, _), _ = lone_pick("gearbox_housing", bystander_offset_m=(0.0485, 0.0, -0.005),
                                    sleep_until_touched=sleeping)
        assert ok
    assert made[0].resleep_steps > 0 and made[0].keep_awake and made[1].resleep_steps is None


def test_the_parts_riding_on_the_carried_one_are_found_through_one_another():
    # the transfer freezes the pile but not these: a rider frozen in mid-air is a wall in the tool's path
    spec = BinSpec()
    with World() as w:
        bin_id = spawn_bin(w, spec).bin_id
        T_bin = spec.T_world_bin
        block = spawn_part(w, get_part("stepped_block"), T_bin @ make_T(t=[0.0, 0.0, 0.014]))
        clip = spawn_part(w, get_part("c_clip"), T_bin @ make_T(t=[0.0, 0.0, 0.031]))
        cap = spawn_part(w, get_part("hex_cap"), T_bin @ make_T(t=[0.0, 0.0, 0.045]))
        apart = spawn_part(w, get_part("c_clip"), T_bin @ make_T(t=[0.12, 0.0, 0.004]))
        settle(w, [block, clip, cap, apart])
        parts = [block, clip, cap, apart]
        assert block not in contact_bodies(w, cap) and bin_id in contact_bodies(w, block)
        assert riding_on(w, block, parts) == {clip, cap}  # the cap through the clip; never the bin
        assert riding_on(w, apart, parts) == set()


def test_judge_gives_exactly_one_cause_in_a_fixed_order():
    assert judge(PickFacts(planned=True, target_in_tray=True)) == (True, "")
    assert judge(PickFacts(planned=False)) == (False, "planning_rejection")
    assert judge(PickFacts(planned=True, fault="body 3 moves at 40 m/s", target_in_tray=True)) == (False, "sim_fault")
    assert judge(PickFacts(planned=True, robot_bin_contact=True, grasp_state="sealed")) == (False, "wall_contact")
    wrong = dict(planned=True, grasp_point_error_m=0.02, grasp_state="rim_miss", diameter_m=0.05)
    assert judge(PickFacts(**wrong, leak_share=0.3)) == (False, "mask_leakage")
    assert judge(PickFacts(**wrong, adds_m=0.002, re_deg=90.0)) == (False, "symmetry_ambiguity")
    assert judge(PickFacts(**wrong, adds_m=0.02, hole_share=0.4)) == (False, "depth_holes")
    assert judge(PickFacts(**wrong, adds_m=0.02, visib_fract=0.4)) == (False, "residual_occlusion")
    assert judge(PickFacts(**wrong, adds_m=0.02)) == (False, "vacuum_leakage")
    assert judge(PickFacts(planned=True, tool="jaw", grasp_state="closed", lost_in="lift")) == (False, "gripper_slip")
    # dropped on the way to the tray: a slip; thrown out of the pile untouched: a physics fault
    assert judge(PickFacts(planned=True, grasp_state="sealed", grasped_target=True, lost_in="transfer",
                           target_left_cell=True)) == (False, "gripper_slip")
    assert judge(PickFacts(planned=True, grasp_state="rim_miss", target_left_cell=True)) == (False, "sim_fault")
    # carried out of the cell on the neighbour the jaw took instead: that neighbour's failure, not physics
    assert judge(PickFacts(planned=True, tool="jaw", grasp_state="closed", grasped_other=True, lost_in="transfer",
                           target_left_cell=True)) == (False, "residual_occlusion")
    assert judge(PickFacts(planned=True, grasp_state="sealed", grasped_other=True)) == (False, "residual_occlusion")
    # a thin clip hooked on the closed fingers, carried out of the cell on them: a slip, not physics
    assert judge(PickFacts(planned=True, tool="jaw", grasp_state="empty", target_on_tool=True,
                           target_left_cell=True)) == (False, "gripper_slip")
    assert judge(PickFacts(planned=True, tool="jaw", grasp_state="empty", target_left_cell=True)) == (False, "sim_fault")


def test_physics_blow_up_is_detected(world):
    m = get_part("box_housing")
    body = spawn_part(world, m, make_T(t=[0.0, 0.0, 0.1]))
    assert _check_physics(world, [body]) == ""
    world.p.resetBaseVelocity(body, [0.0, 0.0, 40.0])
    assert "m/s" in _check_physics(world, [body])


@pytest.fixture(scope="module")
def sparse_picks():
    from scenarios.live_refiner import pick_refiner
    from scenarios.pick_session import pick_scene
    from scenarios.spec import load_scenario

    s = load_scenario("sparse")
    return [pick_scene(s, 1, pick_refiner("oracle"), "auto", max_picks=2) for _ in range(2)]


def test_pick_session_records_every_pick_with_one_known_cause(sparse_picks):
    rec = sparse_picks[0]
    assert len(rec["picks"]) == 2
    for p in rec["picks"]:
        assert p["success"] == (p["cause"] == "")
        assert p["success"] or p["cause"] in CAUSES
        assert p["zone"] in ("center", "front_left", "front_right", "rear_left", "rear_right")
        assert set(p["seconds"]) == {"render", "propose", "refine", "plan", "execute"}
        assert p["te_mm"] < 1e-6  # oracle
    assert 0.1 < rec["picks"][0]["occupancy"] < 0.5  # sparse: 12 parts cover about a fifth of the floor
    for f in rec["frames"]:
        assert f["candidates"] and all({"coarse", "refined", "checks"} <= set(c) for c in f["candidates"])
        assert f["wide_screening"] is False  # both picks planned with the usual screening
    json.dumps(rec)


def test_pick_session_is_deterministic(sparse_picks):
    a, b = sparse_picks
    strip = lambda r: [{k: v for k, v in p.items() if k not in ("seconds", "execute_phases")} for p in r["picks"]]
    assert strip(a) == strip(b)


def test_pick_cli_rejects_unknown_refiner_and_tool(capsys):
    from scenarios.cli import main

    assert main(["pick", "sparse", "--refiner", "nope"]) == 2
    assert "oracle" in capsys.readouterr().err
    assert main(["pick", "sparse", "--tool", "hammer"]) == 2
    assert "suction, jaw, auto" in capsys.readouterr().err


def test_pick_cli_writes_the_record_and_pictures(tmp_path, capsys):
    from scenarios.cli import main

    assert main(["pick", "sparse", "--seed", "1", "--refiner", "none", "--max-picks", "1", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("pick  0") and "picks succeeded" in out
    rec = json.loads((tmp_path / "pick_record.json").read_text())
    assert len(rec["picks"]) == 1 and rec["refiner"] == "none"
    if rec["picks"][0]["cause"] != "planning_rejection":
        assert (tmp_path / "pick_00.png").stat().st_size > 10_000


def test_more_segments_are_registered_when_no_grasp_on_the_largest_passes(monkeypatch):
    """A dense pile's largest segments are often all blocked: the session asks for more, and the
    first ones' estimates stay what they were."""
    from planner.pick_planner import PickPlanner
    from scenarios import pick_session
    from scenarios.live_refiner import pick_refiner
    from scenarios.spec import load_scenario

    rounds = []
    real_plan = PickPlanner.plan

    def plan_needing_more_than_four(self, candidates, *args, **kwargs):
        rounds.append([c.T_world_part.copy() for c in candidates])
        if len(candidates) <= 4:
            return None, []
        return real_plan(self, candidates, *args, **kwargs)

    monkeypatch.setattr(pick_session, "PICK_SEGMENTS", (4, 8, 64))
    monkeypatch.setattr(PickPlanner, "plan", plan_needing_more_than_four)
    rec = pick_session.pick_scene(load_scenario("sparse"), 1, pick_refiner("oracle"), "auto", max_picks=1)
    assert [len(r) for r in rounds] == [4, 8]
    assert all(any(np.array_equal(a, b) for b in rounds[1]) for a in rounds[0])  # oracle poses: the same parts
    assert rec["picks"][0]["cause"] != "planning_rejection" and len(rec["frames"][0]["candidates"]) == 8


def test_the_bin_is_shaken_when_nothing_is_reachable_and_the_pick_goes_on(monkeypatch, tmp_path):
    """No plan on the first image: the bin is shaken, imaged again at the same pick index and
    picked; a session that finds nothing even after MAX_SHAKES shakes ends with a planning rejection.
    The run store keeps the frames that were picked from."""
    from planner.pick_planner import PickPlanner
    from scenarios import pick_session
    from scenarios.live_refiner import pick_refiner
    from scenarios.run_store import RunStore
    from scenarios.spec import load_scenario

    real_plan, shaken = PickPlanner.plan, []
    real_shake = pick_session.shake_bin
    monkeypatch.setattr(pick_session, "shake_bin", lambda *a, **k: shaken.append(1) or real_shake(*a, **k))
    monkeypatch.setattr(PickPlanner, "plan", lambda self, *a, **k: (None, []) if not shaken else real_plan(self, *a, **k))
    s = load_scenario("sparse")
    rec = pick_session.pick_scene(s, 1, pick_refiner("oracle"), "auto", max_picks=1)
    assert rec["shakes"] == 1 and [f["shaken"] for f in rec["frames"]] == [True, False]
    assert [f["pick_index"] for f in rec["frames"]] == [0, 0] and rec["frames"][0]["shake_s"] > 0
    assert len(rec["picks"]) == 1 and rec["picks"][0]["cause"] != "planning_rejection"
    store = RunStore(tmp_path)
    store.write_scene("oracle", 0, rec, 1.0)
    assert [p["pick_index"] for p in store.picks()] == [0]
    store.close()

    monkeypatch.setattr(PickPlanner, "plan", lambda self, *a, **k: (None, []))
    rec = pick_session.pick_scene(s, 1, pick_refiner("oracle"), "auto")
    assert rec["shakes"] == pick_session.MAX_SHAKES and len(rec["frames"]) == pick_session.MAX_SHAKES + 1
    assert [p["cause"] for p in rec["picks"]] == ["planning_rejection"]


def test_the_planner_ranks_by_the_confidence_the_scenario_names(monkeypatch):
    """``planner.confidence = "refiner_x_score"``: the refiner's confidence times the proposal's score
    reaches the planner; the record keeps both factors."""
    import dataclasses

    from planner.pick_planner import PickPlanner
    from scenarios import pick_session
    from scenarios.live_refiner import pick_refiner
    from scenarios.spec import PlannerSection, load_scenario

    seen = []

    def reject_all(self, candidates, *args, **kwargs):
        seen.append([c.confidence for c in candidates])
        return None, []

    monkeypatch.setattr(PickPlanner, "plan", reject_all)
    monkeypatch.setattr(pick_session, "MAX_SHAKES", 0)  # one image, then the pick is a planning rejection
    s = dataclasses.replace(load_scenario("sparse"), planner=PlannerSection(confidence="refiner_x_score"))
    rec = pick_session.pick_scene(s, 1, pick_refiner("icp"), "auto", max_picks=1)
    rows = rec["frames"][0]["candidates"]
    conf = np.array([r["refined"]["confidence"] for r in rows])
    score = np.array([r["coarse"]["score"] for r in rows])
    assert len(rec["frames"]) == 1 and rec["picks"][0]["cause"] == "planning_rejection"
    assert len(rows) == len(seen[-1]) > 0 and conf.std() > 0 and score.std() > 0
    np.testing.assert_allclose(seen[-1], conf * score, rtol=1e-6)


def test_none_and_oracle_rank_the_same_in_both_confidence_modes():
    from scenarios.pick_session import planning_confidence

    conf, score = np.array([0.9, 0.2, 0.5]), np.array([0.3, 0.8, 0.6])
    for name in ("none", "oracle"):
        assert np.array_equal(planning_confidence("refiner_x_score", name, conf, score), conf)
    assert np.array_equal(planning_confidence("refiner", "waveletkan", conf, score), conf)
    np.testing.assert_allclose(planning_confidence("refiner_x_score", "waveletkan", conf, score), conf * score)
