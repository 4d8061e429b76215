"""Training samples (cropped, featurisable candidates with their targets) and the training loop."""
from __future__ import annotations

import logging
import time

import numpy as np
import torch

from refiner.features import CandidateInputs
from refiner.inputs import SceneObservation, candidate_batch, loss_points
from refiner.loss import LossWeights, closest_symmetric_gt, refinement_loss
from refiner.networks import RefinerNet
from refiner.se3_update import apply_local_update

log = logging.getLogger(__name__)
INPUT_FIELDS = ("points", "valid", "normals", "confidence", "rgb", "model_points", "model_normals", "radius_m",
                "camera_local")


def make_samples(obs: SceneObservation, T0: np.ndarray, T_gt: np.ndarray, models, seed: int = 0,
                 segments=None) -> dict:
    """Tensors for B candidates of one scene: the candidate inputs, context, T0, the symmetric target and
    the model points of the ADD-S loss (B, LOSS_POINTS, 3); ``segments``: each candidate's (H, W)
    image segment or None (see :func:`refiner.inputs.candidate_batch`)."""
    inputs, context = candidate_batch(obs, T0, models, seed=seed, segments=segments)
    T0_t = torch.as_tensor(T0, dtype=torch.float32)
    syms = [torch.as_tensor(m.discrete if m.axis is None else m.symmetries, dtype=torch.float32) for m in models]
    T_gt_sym = closest_symmetric_gt(T0_t, torch.as_tensor(T_gt, dtype=torch.float32), syms)
    out = {f: getattr(inputs, f) for f in INPUT_FIELDS}
    per_part = {id(m): loss_points(m) for m in models}  # once per part
    adds_points = torch.tensor(np.array([per_part[id(m)] for m in models]).reshape(len(models), -1, 3), dtype=torch.float32)
    out.update(context=context, T0=T0_t, T_gt=T_gt_sym, adds_points=adds_points)
    return out


def concat_samples(parts: list[dict]) -> dict:
    """One sample dict from many (along the candidate axis)."""
    return {k: torch.cat([p[k] for p in parts]) for k in parts[0]}


def _inputs(data: dict, idx) -> CandidateInputs:
    return CandidateInputs(**{f: data[f][idx] for f in INPUT_FIELDS})


def train(net: RefinerNet, data: dict, epochs: int = 30, batch: int = 256, lr: float = 3e-3, seed: int = 0,
          weights: LossWeights = LossWeights(), progress=None) -> list[dict]:
    """AdamW with cosine decay over ``epochs``; returns per-epoch mean loss terms.

    A last batch of a single candidate is left out of its epoch (batch normalisation needs two;
    the next epoch's shuffle takes it in again); fewer than two candidates is a ValueError."""
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    n = data["T0"].shape[0]
    if n < 2:
        raise ValueError(f"training needs at least 2 candidates, got {n}")
    if epochs < 1:
        raise ValueError(f"training needs at least 1 epoch, got {epochs}")
    starts = [s for s in range(0, n, batch) if n - s > 1]
    n_used = sum(min(batch, n - s) for s in starts)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=epochs * len(starts), pct_start=0.1)
    history = []
    net.train()
    for epoch in range(epochs):
        perm = torch.randperm(n, generator=gen)
        totals, t0 = {}, time.perf_counter()
        for start in starts:
            idx = perm[start:start + batch]
            xi, conf = net(_inputs(data, idx), data["context"][idx])
            T_ref = apply_local_update(data["T0"][idx], xi)
            loss, terms = refinement_loss(net, T_ref, conf, data["T_gt"][idx], data["adds_points"][idx], weights,
                                          scale_reg=net.cfg.scale_reg)
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 5.0)
            opt.step()
            sched.step()
            terms["loss"] = loss.item()
            for k, v in terms.items():
                totals[k] = totals.get(k, 0.0) + v * len(idx) / n_used
        totals["epoch_s"] = time.perf_counter() - t0
        history.append(totals)
        log.info("epoch %d: %s", epoch, {k: round(v, 5) for k, v in totals.items()})
        if progress is not None:
            progress.update(1)
            progress.set_postfix(loss=f"{totals['loss']:.3f}", adds_mm=f"{totals['adds'] * 1000:.2f}")
    net.eval()
    return history


@torch.no_grad()
def refine_samples(net: RefinerNet, data: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(refined poses (B, 4, 4), confidence (B,), residual magnitude |xi| (B, 2): translation m, rotation rad)."""
    xi, conf = net(_inputs(data, slice(None)), data["context"])
    T = apply_local_update(data["T0"], xi)
    mag = torch.stack([xi[:, :3].norm(dim=1), xi[:, 3:].norm(dim=1)], dim=1)
    return T, conf, mag
