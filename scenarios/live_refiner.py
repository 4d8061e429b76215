"""Pose refiners for live frames of a pick session, looked up by name.

``none`` keeps the coarse pose (confidence = the proposal's score); ``oracle`` replaces it by the
ground truth of the instance the proposal came from (the upper bound a perfect refiner reaches);
``icp`` is the robust point-to-plane ICP baseline (:mod:`refiner.icp`);
every learned refiner (:data:`refiner.registry.LEARNED`) runs its network on the candidates of the
frame as one batch, from the shipped weights ``refiner/weights/NAME.pt`` or a given checkpoint;
``NAME+icp`` runs ICP from that network's poses.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from refiner.registry import LEARNED, POLISHED, UnknownRefiner, learned_base

PICK_REFINERS = ("none", "oracle", "icp", *LEARNED, *POLISHED)


class LiveRefiner:
    """Refines (B, 4, 4) camera-frame candidate poses of one frame."""

    def __init__(self, name: str, checkpoint: Path | None = None):
        self.name, self.net, self.fn = name, None, None
        if name not in ("none", "oracle") or checkpoint is not None:
            from scenarios.refiner_jobs import checkpoint_refiner_name, dataset_refiner

            self.fn, self.net, self.meta = dataset_refiner(name, checkpoint)
            if name == "checkpoint":  # the checkpoint's own network
                self.name = checkpoint_refiner_name(self.meta, checkpoint)

    def refine(self, obs, T0_cam: np.ndarray, models: list, T_gt_cam: np.ndarray, scores: np.ndarray,
               segments=None) -> tuple[np.ndarray, np.ndarray, float]:
        """(refined poses (B, 4, 4), confidence (B,), wall-clock seconds of the batch); ``segments``: the
        (H, W) bool mask each candidate was proposed from, or None."""
        t0 = time.perf_counter()
        if len(T0_cam) == 0:
            return T0_cam.reshape(0, 4, 4), np.zeros(0), 0.0
        if self.name == "none":
            T, conf = T0_cam.copy(), np.asarray(scores, float)
        elif self.name == "oracle":
            T, conf = T_gt_cam.copy(), np.ones(len(T0_cam))
        else:
            T, conf, _ = self.fn(obs, T0_cam, models, segments)
        return T, conf, time.perf_counter() - t0


def pick_refiner(name: str | None, checkpoint: Path | None = None) -> LiveRefiner:
    """The refiner registered as ``name`` for pick sessions (None: the network of ``checkpoint``, or
    ``none`` without one); UnknownRefiner lists the valid names, CheckpointError refuses a
    checkpoint for a refiner without weights."""
    if name is None:
        name = "checkpoint" if checkpoint is not None else "none"
    elif name not in PICK_REFINERS:
        raise UnknownRefiner(name, PICK_REFINERS)
    return LiveRefiner(name, checkpoint)


def available_refiners() -> list[str]:
    """Names usable right now: ``none``, ``oracle``, ``icp`` and every learned refiner with shipped
    weights, alone and as ``NAME+icp``."""
    from refiner.checkpoint import shipped_weights

    return ["none", "oracle", "icp"] + [n for n in (*LEARNED, *POLISHED) if shipped_weights(learned_base(n)).exists()]
