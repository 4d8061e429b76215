"""Running a proposal source over a BOP dataset, deterministically per scene."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from perception.object_model import load_bop_models
from perception.proposals import get_source
from scenarios.bop_read import load_frames, scene_dirs, scene_meta, stored_detector_params
from scenarios.bop_results import Estimate, write_results
from scenarios.proposal_segments import write_segments
from scenarios.seeds import scene_seed


def propose_dataset(dataset: Path, source: str, seed: int = 0, progress=None,
                    models: dict | None = None) -> tuple[Path, list[Estimate]]:
    """Propose for every image of ``dataset``; writes ``dataset/proposals/SOURCE.csv`` and, for a
    source with segments, their masks beside it (:mod:`scenarios.proposal_segments`).

    ``models`` (the dataset's ObjectModels) are loaded when not given."""
    fn = get_source(source)
    models = load_bop_models(dataset) if models is None else models
    estimates, masks = [], []
    for d in scene_dirs(dataset):
        params = stored_detector_params(scene_meta(d))
        for frame in load_frames(d):
            rng = np.random.default_rng(scene_seed(seed, frame.scene_id * 1000 + frame.im_id))
            t0 = time.perf_counter()
            props = fn(frame, models, params, rng)
            dt = time.perf_counter() - t0
            estimates += [Estimate(frame.scene_id, frame.im_id, p.obj_id, p.score, p.T_cam_part, dt, 0) for p in props]
            masks += [p.mask for p in props]
        if progress is not None:
            progress.update(1)
    out = Path(dataset) / "proposals" / f"{source}.csv"
    write_results(out, estimates)
    write_segments(out, masks)
    return out, estimates
