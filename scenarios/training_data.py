"""Training data for the learned refiners, generated from simulated scenes and cached on disk.

``binpick train --scenes N`` simulates N scenes of a training scenario (seen parts only), writes
them as a BOP dataset with the detector's proposals, and builds the training candidates from it.
Both steps are cached under ``$BINPICK_CACHE/training/``, keyed by the scenario file's content, the
scene count, the seed and :data:`VERSION`, so every model trained on the same data reuses them.
"""
from __future__ import annotations

import hashlib
import json
import logging
import shutil
from pathlib import Path

import torch

from cell.cache import cache_dir
from cell.part_catalog import HELD_OUT
from scenarios.spec import ScenarioError, load_scenario

VERSION = 3
"""Bump when the simulated dataset or its proposals change (3: the detector's segments beside its CSV)."""
SAMPLES_VERSION = 5
"""Bump when the candidate sampling or the stored refiner inputs change (3: 256 camera-facing model
points per candidate and the whole-surface points of the ADD-S loss; 4: smoothed observed normals;
5: crop points outside the candidate's segment down-weighted)."""
DEFAULT_SCENARIO = "training"
log = logging.getLogger(__name__)


def _key(scenario_file: str, scenes: int, seed: int) -> str:
    text = Path(scenario_file).read_text()
    return hashlib.sha256(json.dumps([text, scenes, seed, VERSION]).encode()).hexdigest()[:12]


def generated_dataset(scenario: str, scenes: int, seed: int, progress=None) -> Path:
    """A BOP dataset of ``scenes`` scenes of ``scenario`` with ``proposals/detector.csv``, cached.

    Scenes already on disk are kept (an interrupted generation resumes); a held-out part in the
    scenario is refused, since the refiners must never see those categories in training."""
    from scenarios.bop_export import write_models, write_scene
    from scenarios.propose import propose_dataset
    from scenarios.scene import build_scene
    from scenarios.seeds import scene_seed

    spec = load_scenario(scenario)
    held = sorted(set(spec.expanded_mix()) & set(HELD_OUT))
    if held:
        raise ScenarioError(f"training scenario {scenario!r} contains held-out parts {held}; "
                         f"use a scenario with mix = ['seen']")
    out = cache_dir("training") / f"{spec.name}-{_key(spec.source, scenes, seed)}"
    if (out / "DONE").exists():
        return out
    write_models(out)
    for k in range(scenes):
        if not (out / "test" / f"{k:06d}" / "scene_meta.json").exists():
            shutil.rmtree(out / "test" / f"{k:06d}", ignore_errors=True)
            with build_scene(spec, scene_seed(seed, k)) as scene:
                write_scene(scene, out, k, clean=False)
        if progress is not None:
            progress.update(1)
    propose_dataset(out, "detector", seed=seed)
    (out / "DONE").write_text(json.dumps({"scenario": scenario, "scenes": scenes, "seed": seed}))
    return out


def cached_training_set(datasets: list[Path], seed: int, progress=None) -> tuple[dict, dict]:
    """(samples, provenance) of :func:`scenarios.refiner_jobs.build_training_set`, cached next to
    the first dataset when that dataset is a generated one (``DONE`` marker)."""
    from scenarios.refiner_jobs import build_training_set

    first = Path(datasets[0])
    cacheable = len(datasets) == 1 and (first / "DONE").exists()
    path = first / f"samples-seed{seed}-v{SAMPLES_VERSION}.pt"
    if cacheable and path.exists():
        try:
            blob = torch.load(path, weights_only=False)
            return blob["data"], blob["provenance"]
        except Exception as e:  # a damaged cache file (torch raises many kinds): build it again
            log.warning("%s is not a readable candidate set (%s: %s); building it again", path, type(e).__name__, e)
    data, prov = build_training_set(datasets, seed=seed, progress=progress)
    if cacheable:
        tmp = path.with_suffix(".tmp")
        torch.save({"data": data, "provenance": prov}, tmp)
        tmp.replace(path)
    return data, prov
