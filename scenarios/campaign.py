"""Pick campaigns: scenes x refiners, run by a local process pool or Ray, stored in a run store.

Scene ``k`` of a campaign with seed ``S`` is built from ``scene_seed(S, k)`` and everything in a
pick session is seeded from it (a scenario with a sweep runs those scenes at every level), so the results are the same for any number of workers and either
backend; every refiner of a comparison sees the same scenes (paired). Finished scenes are skipped
on a re-run. Only this process writes the store, one transaction per finished scene.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import multiprocessing
import statistics
import time
from collections import Counter
from pathlib import Path

from scenarios.memory_allocator import keep_freed_blocks
from scenarios.run_store import RunStore
from scenarios.seeds import scene_seed
from scenarios.spec import Scenario, load_scenario

log = logging.getLogger(__name__)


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
        """What identifies the campaign in its store (the scenario by name and content hash; not by
        the path of its file, so that a store resumes from another checkout or directory)."""
        content = {k: v for k, v in dataclasses.asdict(s).items() if k != "source"}
        blob = json.dumps(content, sort_keys=True, default=str).encode()
        return {"scenario": s.name, "scenario_sha256": hashlib.sha256(blob).hexdigest()[:16],
                "refiners": list(self.refiners), "scenes": self.scenes, "seed": self.seed, "tool": self.tool,
                "max_picks": self.max_picks, "sweep": s.sweep.parameter or None,
                "sweep_values": list(s.sweep.values)}


def _run_scene(job: tuple) -> tuple[str, int, dict, float]:
    scenario, refiner_name, scene_id, scenes, seed, tool, max_picks = job
    from scenarios.live_refiner import pick_refiner
    from scenarios.pick_session import pick_scene

    keep_freed_blocks()  # a worker process of the pool or of Ray starts without the CLI's setting
    t0 = time.perf_counter()
    value, level = load_scenario(scenario).sweep_levels()[scene_id // scenes]
    record = pick_scene(level, scene_seed(seed, scene_id % scenes), pick_refiner(refiner_name), tool, max_picks)
    record["sweep_value"] = value
    return refiner_name, scene_id, record, time.perf_counter() - t0


BACKENDS = ("local", "ray")


class BackendError(RuntimeError):
    """A campaign backend that cannot run here (unknown, or Ray not installed / not reachable)."""


def _ray_results(jobs: list, workers: int, address: str | None):
    """Yield :func:`_run_scene` results of ``jobs`` computed by Ray tasks, as they finish."""
    try:
        import ray
    except ImportError:
        raise BackendError("the ray backend needs Ray: pip install -e '.[ray]'") from None
    started = not ray.is_initialized()
    if started:
        try:
            ray.init(address=address, num_cpus=None if address else max(1, workers), include_dashboard=False,
                     log_to_driver=False, configure_logging=False)
        except (ConnectionError, RuntimeError, ValueError) as e:
            raise BackendError(f"cannot start or reach Ray at {address or 'a new local instance'}: {e}") from None
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(_run_scene)
        pending = [task.remote(job) for job in jobs]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            yield ray.get(ready[0])
    finally:
        if started:
            ray.shutdown()


def run_campaign(spec: CampaignSpec, out_dir: Path, workers: int = 1, progress=None, backend: str = "local",
                 ray_address: str | None = None) -> RunStore:
    """Run every (refiner, scene) not yet in ``out_dir``'s store on ``backend`` ('local' process
    pool of ``workers``, or 'ray': a new local Ray instance of ``workers`` CPUs, or the cluster at
    ``ray_address``); returns the open store."""
    if backend not in BACKENDS:
        raise BackendError(f"unknown backend {backend!r}; use one of {', '.join(BACKENDS)}")
    from scenarios.live_refiner import pick_refiner

    s = load_scenario(spec.scenario)
    for name in spec.refiners:  # fail on an unknown refiner or missing weights before any work
        pick_refiner(name)
    store = RunStore(out_dir, spec.config(s))
    done = store.done()
    others = sorted(set(store.scene_code_versions()) - {store.writer_code_version})
    if others:
        log.warning("resuming a campaign whose finished scenes were picked by code version %s, with code version %s: "
                    "every scene keeps the version that picked it and the report lists them", ", ".join(others),
                    store.writer_code_version)
    # scene id = level x scenes + k: every level re-uses the piles' seeds (paired across levels too)
    jobs = [(spec.scenario, r, k, spec.scenes, spec.seed, spec.tool, spec.max_picks)
            for k in range(spec.scenes * len(s.sweep_levels())) for r in spec.refiners if (r, k) not in done]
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

    if backend == "ray" and jobs:
        for result in _ray_results(jobs, workers, ray_address):
            store_result(result)
    elif workers <= 1 or len(jobs) <= 1:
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
