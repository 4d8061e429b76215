"""Refining one scene's candidates with a learned refiner: passes, the instance-swap safeguard, timings.

One pass = crop the observation around every candidate, compute features, run the network and
apply the bounded local update (Eq. 4). A second pass (``passes=2``) re-crops around the refined
poses and refines again, the paper's optional second pass.

Instance-swap safeguard: a correction may slide a candidate onto a touching neighbour. After the
last pass the refined pose's correspondence statistics are compared with the coarse pose's; the
refinement is rejected (the coarse pose is kept, confidence 0) when the trimmed correspondence
residual grows by more than ``swap_residual_ratio`` (default 1: any growth) while the model-side
coverage does not improve, i.e. the update moved the candidate to points it explains worse than
where it started. Measured on the detector proposals of 20 dense scenes (waveletkan, with the
format-1 weights of the earlier inputs): tolerance 1.5
rejected 8 % and left median te at 2.92 mm (coarse 2.19); tolerance 1.0 rejected 46 % (mostly
converged fits the net would have moved) and gave 2.32 mm; on the perturbed proposals it rejected
15 % and changed nothing (6.37 mm either way).
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np
import torch

from cell import pose_metrics as pm
from refiner.inputs import SceneObservation, candidate_batch
from refiner.se3_update import apply_local_update

TRIMMED_RESIDUAL = -25
"""Index in the pooled vector of the trimmed mean |correspondence residual| (radius units)."""
COVERAGE = -19
"""Index in the pooled vector of the model-side coverage."""
DEFAULT_PASSES = 1


@dataclasses.dataclass(frozen=True)
class RefineOutput:
    T_cam_part: np.ndarray
    """(B, 4, 4) refined poses, metres."""
    confidence: np.ndarray
    """(B,) in [0, 1]."""
    residual: np.ndarray
    """(B, 2) applied correction: translation (m), rotation (rad)."""
    rejected: np.ndarray
    """(B,) bool: the instance-swap safeguard kept the coarse pose."""
    seconds: dict
    """Wall-clock seconds per stage: crop, features, network (summed over passes)."""


def _stats(pooled: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    return pooled[:, TRIMMED_RESIDUAL], pooled[:, COVERAGE]


@torch.no_grad()
def refine_scene(net, obs: SceneObservation, T0_cam: np.ndarray, models: list, passes: int = DEFAULT_PASSES,
                 swap_residual_ratio: float = 1.0, seed: int = 0, segments=None) -> RefineOutput:
    """Refine candidates (B, 4, 4) of ``models`` (B) observed in ``obs``; deterministic per ``seed``.
    ``segments`` (B list of (H, W) bool masks or None) reach the inputs only of a network trained
    with them (``net.cfg.segments``)."""
    if passes < 1:
        raise ValueError(f"refinement needs at least 1 pass, not {passes}")
    if not getattr(getattr(net, "cfg", None), "segments", False):
        segments = None
    sec = {"crop": 0.0, "features": 0.0, "network": 0.0}
    T0 = torch.as_tensor(np.asarray(T0_cam), dtype=torch.float32)
    T, first, conf = T0, None, None
    for k in range(passes + 1):
        t = time.perf_counter()
        inputs, context = candidate_batch(obs, T.double().numpy(), models, seed=seed, with_context=k < passes,
                                          segments=segments)
        sec["crop"] += time.perf_counter() - t
        t = time.perf_counter()
        if k == passes:  # the last crop only checks the safeguard
            last = net.swap_statistics(inputs)
            sec["features"] += time.perf_counter() - t
            break
        feats = net.features(inputs, context)
        sec["features"] += time.perf_counter() - t
        if first is None:
            first = _stats(feats["pooled"])
        t = time.perf_counter()
        xi, conf = net.head(feats)
        T = apply_local_update(T, xi)
        sec["network"] += time.perf_counter() - t
    res0, cov0 = first
    res1, cov1 = last
    rejected = (res1 > swap_residual_ratio * res0 + 1e-3) & (cov1 <= cov0)
    rejected |= ~torch.isfinite(T).flatten(1).all(dim=1) | ~torch.isfinite(conf)  # never return a NaN pose
    T = torch.where(rejected[:, None, None], T0, T)
    conf = torch.where(rejected, torch.zeros_like(conf), conf.nan_to_num(0.0))
    T_out, T_in = T.double().numpy(), T0.double().numpy()
    return RefineOutput(T_out, conf.double().numpy(), applied_correction(T_in, T_out), rejected.numpy(), sec)


def applied_correction(T0: np.ndarray, T: np.ndarray) -> np.ndarray:
    """(B, 2) size of the change from T0 to T (B, 4, 4): translation (m), rotation angle (rad)."""
    return np.column_stack([pm.te(T, T0), pm.re(T, T0)])
