"""The training objective (Eq. 5) on refined poses, symmetric parts aligned to the closest equivalent.

L = l_t |t - t_gt|_1 + l_r d_R(R, R_gt) + l_a ADD-S + l_c BCE(c, c_target) + l_s Omega(s)

The ground truth is first replaced by its symmetric equivalent closest to the *coarse* pose (BOP
symmetries, identity first), so that the target never asks the net to turn a sleeve by 90 degrees
into an indistinguishable pose. The confidence target is 1 when the refined pose is within
``good_m`` (ADD-S), falling linearly to 0 at 4 x ``good_m``.
"""
from __future__ import annotations

import dataclasses

import torch
from torch.nn import functional as F

from refiner.wavelet_kan import scale_regulariser


@dataclasses.dataclass(frozen=True)
class LossWeights:
    translation: float = 1.0 / 0.005
    """Per metre of L1 translation error (so 5 mm ~ 1)."""
    rotation: float = 1.0 / 0.05
    """Per radian of geodesic error (so about 3 degrees ~ 1)."""
    adds: float = 1.0 / 0.005
    confidence: float = 0.2
    scale: float = 0.05
    good_m: float = 0.003


def closest_symmetric_gt(T0: torch.Tensor, T_gt: torch.Tensor, syms: list[torch.Tensor]) -> torch.Tensor:
    """(B, 4, 4) per candidate the equivalent T_gt S closest in rotation to the coarse T0; syms: B of (S, 4, 4)."""
    out = []
    for t0, tg, S in zip(T0, T_gt, syms):
        cand = tg[None] @ S
        tr = torch.einsum("ij,sij->s", t0[:3, :3], cand[:, :3, :3])
        out.append(cand[tr.argmax()])
    return torch.stack(out)


def geodesic(Ra: torch.Tensor, Rb: torch.Tensor) -> torch.Tensor:
    """(B,) rotation angle between (B, 3, 3) rotations, radians (clamped for stable gradients)."""
    tr = torch.einsum("bij,bij->b", Ra, Rb)
    return torch.acos(((tr - 1) / 2).clamp(-1 + 1e-6, 1 - 1e-6))


def adds_loss(T: torch.Tensor, T_gt: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """(B,) ADD-S (Eq. 6) for model points (B, Q, 3)."""
    est = points @ T[:, :3, :3].transpose(1, 2) + T[:, None, :3, 3]
    gt = points @ T_gt[:, :3, :3].transpose(1, 2) + T_gt[:, None, :3, 3]
    return torch.cdist(gt, est).min(dim=-1).values.mean(-1)


def refinement_loss(net, T_refined: torch.Tensor, confidence: torch.Tensor, T_gt_sym: torch.Tensor,
                    model_points: torch.Tensor, w: LossWeights = LossWeights(), scale_reg: bool = True):
    """(total loss, dict of its terms) for a batch; T_gt_sym from :func:`closest_symmetric_gt`;
    model_points (B, Q, 3) over the whole surface, for ADD-S (its cost grows with Q^2)."""
    lt = (T_refined[:, :3, 3] - T_gt_sym[:, :3, 3]).abs().sum(-1)
    lr = geodesic(T_refined[:, :3, :3], T_gt_sym[:, :3, :3])
    la = adds_loss(T_refined, T_gt_sym, model_points)
    target = (1 - (la.detach() - w.good_m) / (3 * w.good_m)).clamp(0, 1)
    lc = F.binary_cross_entropy(confidence.clamp(1e-6, 1 - 1e-6), target)
    ls = scale_regulariser(net) if scale_reg else torch.zeros(())
    total = (w.translation * lt + w.rotation * lr + w.adds * la).mean() + w.confidence * lc + w.scale * ls
    return total, {"t": lt.mean().item(), "r": lr.mean().item(), "adds": la.mean().item(), "conf": lc.item(),
                   "scale": float(ls.detach())}
