"""Benchmarks that print JSON: medians over repeated runs, wall-clock seconds."""
from __future__ import annotations

import statistics
import time

from scenarios.scene import build_scene
from scenarios.seeds import scene_seed
from scenarios.spec import load_scenario


def bench_scene(scenario: str = "dense", repeats: int = 3, seed: int = 0) -> dict:
    """Median wall time to build + settle + render + observe a scene, of the render alone, and of one
    physics step of the settled pile."""
    s = load_scenario(scenario)
    total, render, parts, steps, step_ms = [], [], [], [], []
    for k in range(repeats):
        t0 = time.perf_counter()
        with build_scene(s, scene_seed(seed, k)) as scene:
            total.append(time.perf_counter() - t0)
            t1 = time.perf_counter()
            scene.camera.render()
            render.append(time.perf_counter() - t1)
            parts.append(len(scene.pile.parts))
            t2 = time.perf_counter()
            scene.world.step(24)
            step_ms.append((time.perf_counter() - t2) / 24 * 1000)
            steps.append(sum(r.steps for r in scene.pile.settle))
    return {
        "scenario": s.name, "repeats": repeats,
        "scene_build_settle_render_s_median": statistics.median(total),
        "render_s_median": statistics.median(render),
        "parts_median": statistics.median(parts),
        "settle_steps_median": statistics.median(steps),
        "step_ms_resting_pile_median": statistics.median(step_ms),
        "resolution_px": [s.camera.width_px, s.camera.height_px],
    }
