"""Pick campaigns: scenes x refiners, run by a local process pool, stored in a run store.

Scene ``k`` of a campaign with seed ``S`` is built from ``scene_seed(S, k)`` and everything in a
pick session is seeded from it, so the results are the same for any number of workers; every
refiner of a comparison sees the same scenes (paired). Finished scenes are skipped on a re-run.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import multiprocessing
import statistics
import time
from collections import Counter
from pathlib import Path

from scenarios.run_store import RunStore
from scenarios.seeds import scene_seed
from scenarios.spec import Scenario, load_scenario


@dataclasses.dataclass(frozen=True)
class CampaignSpec:
    scenario: str
    """Bundled name or TOML path."""
    refiners: tuple[str, ...]
    scenes: int
    seed: int
    tool: str = "auto"
    max_picks: int | None = None
    """Picks per scene at most (None: until the bin is empty or the session stops)."""

    def config(self, s: Scenario) -> dict:
        """What identifies the campaign in its store (the scenario by name and content hash)."""
        blob = json.dumps(dataclasses.asdict(s), sort_keys=True, default=str).encode()
        return {"scenario": s.name, "scenario_sha256": hashlib.sha256(blob).hexdigest()[:16],
                "refiners": list(self.refiners), "scenes": self.scenes, "seed": self.seed, "tool": self.tool,
                "max_picks": self.max_picks}


def _run_scene(job: tuple) -> tuple[str, int, dict, float]:
    scenario, refiner_name, scene_id, seed, tool, max_picks = job
    from scenarios.live_refiner import pick_refiner
    from scenarios.pick_session import pick_scene

    t0 = time.perf_counter()
    record = pick_scene(load_scenario(scenario), scene_seed(seed, scene_id), pick_refiner(refiner_name), tool, max_picks)
    return refiner_name, scene_id, record, time.perf_counter() - t0


def run_campaign(spec: CampaignSpec, out_dir: Path, workers: int = 1, progress=None) -> RunStore:
    """Run every (refiner, scene) not yet in ``out_dir``'s store; returns the open store."""
    from scenarios.live_refiner import pick_refiner

    s = load_scenario(spec.scenario)
    for name in spec.refiners:  # fail on an unknown refiner or missing weights before any work
        pick_refiner(name)
    store = RunStore(out_dir, spec.config(s))
    done = store.done()
    jobs = [(spec.scenario, r, k, spec.seed, spec.tool, spec.max_picks)
            for k in range(spec.scenes) for r in spec.refiners if (r, k) not in done]
    if progress is not None:
        progress.update(len(done))
    picks = successes = 0

    def store_result(result):
        nonlocal picks, successes
        refiner, scene_id, record, seconds = result
        store.write_scene(refiner, scene_id, record, seconds)
        picks += len(record["picks"])
        successes += sum(p["success"] for p in record["picks"])
        if progress is not None:
            progress.set_postfix(picks=picks, success=f"{successes / max(picks, 1):.0%}")
            progress.update(1)

    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            store_result(_run_scene(job))
    else:
        with multiprocessing.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
            for result in pool.imap_unordered(_run_scene, jobs):
                store_result(result)
    return store


def summary_rows(picks: list[dict]) -> list[dict]:
    """Per refiner: scenes, picks, success share, median refined te / re, the three main causes."""
    out = []
    for refiner in sorted({p["refiner"] for p in picks}):
        mine = [p for p in picks if p["refiner"] == refiner]
        ok = sum(p["success"] for p in mine)
        causes = Counter(p["cause"] for p in mine if not p["success"]).most_common(3)
        out.append({"refiner": refiner, "scenes": len({p["scene_id"] for p in mine}), "picks": len(mine),
                    "success": ok / len(mine) if mine else 0.0,
                    "te_mm_median": statistics.median(p["te_mm"] for p in mine) if mine else float("nan"),
                    "re_deg_median": statistics.median(p["re_deg"] for p in mine) if mine else float("nan"),
                    "causes": ", ".join(f"{c} {n}" for c, n in causes)})
    return out
