"""Benchmarks that print JSON: medians over repeated runs, wall-clock seconds."""
from __future__ import annotations

import statistics
import time

from scenarios.scene import build_scene
from scenarios.seeds import scene_seed
from scenarios.spec import load_scenario


def bench_scene(scenario: str = "dense", repeats: int = 3, seed: int = 0) -> dict:
    """Median wall time to simulate a scene's pile (drop, settle and the respawn rest check,
    bypassing the pile cache; how many rest probes it took, and the largest move in the last), to build
    the scene from the settled pile (spawn + render + observe, what every later use of the seed
    costs), of the render alone, and of one physics step of the settled pile."""
    import numpy as np

    from scenarios.pile_cache import simulate_pile
    from scenarios.scene import bin_spec, seed_streams

    s = load_scenario(scenario)
    simulate, build, render, parts, steps, step_ms, probes, moves = [], [], [], [], [], [], [], []
    for k in range(repeats):
        seed_k = scene_seed(seed, k)
        t0 = time.perf_counter()
        pile = simulate_pile(s, bin_spec(s), np.random.default_rng(seed_streams(seed_k)[0]))
        simulate.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        with build_scene(s, seed_k) as scene:
            build.append(time.perf_counter() - t0)
            t1 = time.perf_counter()
            scene.camera.render()
            render.append(time.perf_counter() - t1)
            parts.append(len(scene.pile.parts))
            t2 = time.perf_counter()
            scene.world.step(24)
            step_ms.append((time.perf_counter() - t2) / 24 * 1000)
            steps.append(sum(r.steps for r in pile.settle))
            probes.append(len(pile.rest_moves_m))
            moves.extend(pile.rest_moves_m[-1:])
    return {
        "scenario": s.name, "repeats": repeats,
        "pile_simulation_s_median": statistics.median(simulate),
        "scene_build_from_settled_pile_s_median": statistics.median(build),
        "render_s_median": statistics.median(render),
        "parts_median": statistics.median(parts),
        "settle_steps_median": statistics.median(steps),
        "rest_probes_median": statistics.median(probes),
        "rest_last_probe_move_mm_max": max(moves) * 1000 if moves else None,
        "step_ms_resting_pile_median": statistics.median(step_ms),
        "resolution_px": [s.camera.width_px, s.camera.height_px],
    }


def _phase_medians(rows: list[dict]) -> dict:
    """{tool: {phase: median wall seconds}} over the picks' ``execute_phases`` (free motion, grasp,
    lift, transfer, settle; a pick that stopped early has fewer)."""
    phases: dict = {}
    for r in rows:
        for phase, s in (r.get("execute_phases") or {}).items():
            phases.setdefault(r["tool"], {}).setdefault(phase, []).append(s)
    return {tool: {ph: statistics.median(v) for ph, v in sorted(d.items())} for tool, d in sorted(phases.items())}


def bench_pick(scenario: str = "dense", picks: int = 10, seed: int = 0, refiner: str = "oracle") -> dict:
    """Median wall time per pick and per stage over ``picks`` picks (scenes of ``scenario`` from
    ``seed`` on, as many as needed), per tool the median of each phase of the execute stage, the
    median count of sleeping parts woken per pick, picks per minute on this process's one core, and
    the median wall time of a whole scene session (build + settle + every pick)."""
    from scenarios.live_refiner import pick_refiner
    from scenarios.pick_session import pick_scene

    s = load_scenario(scenario)
    ref = pick_refiner(refiner)
    rows, scene_s, k = [], [], 0
    while len(rows) < picks:
        t0 = time.perf_counter()
        rec = pick_scene(s, scene_seed(seed, k), ref, "auto", max_picks=picks - len(rows))
        scene_s.append(time.perf_counter() - t0)
        rows += rec["picks"]
        k += 1
        if not rec["picks"]:
            break
    per_pick = [sum(r["seconds"].values()) for r in rows]
    stages = sorted({st for r in rows for st in r["seconds"]})
    med = statistics.median(per_pick) if per_pick else float("nan")
    return {
        "scenario": s.name, "refiner": refiner, "picks": len(rows), "scenes": k,
        "pick_s_median": med,
        "stage_s_median": {st: statistics.median(r["seconds"].get(st, 0.0) for r in rows) for st in stages},
        "execute_phase_s_median": _phase_medians(rows),
        "parts_woken_median": statistics.median(r["parts_woken"] for r in rows) if rows else 0,
        "picks_per_minute_one_core": 60.0 / med if per_pick else 0.0,
        "scene_session_s_median": statistics.median(scene_s) if scene_s else float("nan"),
        "success_share": sum(r["success"] for r in rows) / max(len(rows), 1),
    }
