"""Per-point features, confidence-weighted soft correspondences (Eq. 2) and robust pooled statistics.

Inputs per candidate b (all in the candidate frame, metres): K cropped observed points with their
normals, sensor confidence and colour, and Q model points with normals. Outputs a fixed-length
vector per candidate for the network head. Everything is batched over candidates; the temperature
tau is a tensor so that it can be learned.

Eq. 2 as printed multiplies numerator and denominator by the same c_i, which cancels; the
reliability therefore weights point i in the pooled statistics instead (the design's
"confidence-weighted correspondence"), while the softmax over model points j gives the soft
neighbourhood alpha_ij = softmax_j(-||p_i - q_j||^2 / tau^2). The weight of point i is its sensor
confidence times its agreement with the model, exp(-(d_i / tau)^2) with d_i its distance to the
nearest model point: even at the true pose, often more than half of a dense pile's crop is
neighbours, bin and floor, which unweighted pooled statistics average in. The
``waveletkan-no-soft-corr`` ablation (hard neighbours, unweighted pooling) measures what it is
worth: see the README's refiner table.
"""
from __future__ import annotations

import dataclasses

import torch

POINT_FEATURES = 13
"""normalised xyz (3), normal (3), confidence, colour residual, nearest-model distance, corr. residual (3), |residual|."""
POOLED_FEATURES = 2 * POINT_FEATURES + 10 + 18


@dataclasses.dataclass(frozen=True)
class CandidateInputs:
    """Everything the feature extractor needs for B candidates (candidate frame)."""

    points: torch.Tensor
    """(B, K, 3) observed points."""
    valid: torch.Tensor
    """(B, K) bool."""
    normals: torch.Tensor
    """(B, K, 3) observed normals."""
    confidence: torch.Tensor
    """(B, K) sensor confidence in [0, 1]."""
    rgb: torch.Tensor
    """(B, K, 3) colour in [0, 1]."""
    model_points: torch.Tensor
    """(B, Q, 3) model surface points."""
    model_normals: torch.Tensor
    """(B, Q, 3)."""
    radius_m: torch.Tensor
    """(B,) half the model diameter, for normalisation."""
    camera_local: torch.Tensor
    """(B, 3) the camera centre in the candidate frame (-R^T t)."""


def soft_correspondences(p: torch.Tensor, q: torch.Tensor, tau_m: torch.Tensor, hard: bool = False):
    """(alpha (B, K, Q), target (B, K, 3), nearest distance (B, K)) for points p (B, K, 3), q (B, Q, 3).

    ``hard`` replaces the softmax by the nearest neighbour (the no-soft-correspondence ablation).
    """
    d2 = torch.cdist(p, q).pow(2)
    if hard:
        alpha = torch.nn.functional.one_hot(d2.argmin(dim=-1), q.shape[1]).to(p.dtype)
    else:
        alpha = torch.softmax(-d2 / tau_m.pow(2), dim=-1)
    return alpha, alpha @ q, d2.min(dim=-1).values.clamp_min(0).sqrt()


def inlier_weight(d_m: torch.Tensor, tau_m: torch.Tensor) -> torch.Tensor:
    """Geometric agreement exp(-(d / tau)^2) of observed points d_m (metres) from the model surface."""
    return torch.exp(-(d_m / tau_m).pow(2))


def _wmean(x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    return (x * w[..., None]).sum(1) / w.sum(1, keepdim=True).clamp_min(1e-6)


def point_features(c: CandidateInputs, tau_m: torch.Tensor, hard: bool = False) -> torch.Tensor:
    """(B, K, POINT_FEATURES) per-point features (zero where not valid)."""
    r = c.radius_m[:, None, None]
    _, target, nearest = soft_correspondences(c.points, c.model_points, tau_m, hard)
    resid = target - c.points
    colour_med = _wmean(c.rgb, c.valid.to(c.rgb.dtype))
    colour_res = (c.rgb - colour_med[:, None]).norm(dim=-1, keepdim=True)
    f = torch.cat([c.points / r, c.normals, c.confidence[..., None], colour_res, nearest[..., None] / r,
                   resid / r, resid.norm(dim=-1, keepdim=True) / r], dim=-1)
    return f * c.valid[..., None]


def pooled_features(c: CandidateInputs, tau_m: torch.Tensor, hard: bool = False,
                    confidence_weighted: bool = True, point_f: torch.Tensor | None = None) -> torch.Tensor:
    """(B, POOLED_FEATURES): weighted means and deviations, trimmed and high-percentile residuals,
    support, model-side coverage, and the point-to-plane normal equations of the correspondences.

    ``point_f``: :func:`point_features` of ``c`` when already computed."""
    f = point_features(c, tau_m, hard) if point_f is None else point_f
    w = c.valid.to(f.dtype)
    if confidence_weighted:
        near_m = f[..., 8] * c.radius_m[:, None]
        w = w * c.confidence * inlier_weight(near_m, tau_m)
    mean = _wmean(f, w)
    std = _wmean((f - mean[:, None]).pow(2), w).clamp_min(1e-12).sqrt()
    res = f[..., -1]  # |residual| / radius
    big = torch.full_like(res, float("nan"))
    res_valid = torch.where(c.valid, res, big)
    q80 = torch.nanquantile(res_valid, 0.8, dim=1, keepdim=True).nan_to_num(0.0)
    q90 = torch.nanquantile(res_valid, 0.9, dim=1).nan_to_num(0.0)
    near = torch.where(c.valid, f[..., 8], big)
    near90 = torch.nanquantile(near, 0.9, dim=1).nan_to_num(0.0)
    trim_w = w * (res <= q80).to(f.dtype)
    trimmed = _wmean(f[..., 9:13], trim_w)
    support = c.valid.to(f.dtype).mean(1, keepdim=True)
    mean_conf = _wmean(c.confidence[..., None], c.valid.to(f.dtype))
    # model side: the share of camera-facing model points with an observed point within 3 mm
    d_mo = torch.cdist(c.model_points, c.points) + (~c.valid[:, None, :]) * 1e3
    to_cam = c.camera_local[:, None] - c.model_points
    facing = ((to_cam * c.model_normals).sum(-1) > 0).to(f.dtype)
    covered = (d_mo.min(dim=-1).values < 0.003).to(f.dtype)
    coverage = (covered * facing).sum(1, keepdim=True) / facing.sum(1, keepdim=True).clamp_min(1.0)
    # the point-to-plane normal equations of the soft correspondences, for the local update
    # [Exp(w) | d] that moves the model onto the observation: J_i = [q_i x n_i, n_i] (q_i ~ p_i),
    # e_i = (p_i - q_i) . n_i, in radius units; b = sum w J e, JtJ, and one damped Gauss-Newton step
    p_n = c.points / c.radius_m[:, None, None]
    e = -(f[..., 9:12] * c.normals).sum(-1)
    J = torch.cat([torch.cross(p_n, c.normals, dim=-1), c.normals], dim=-1)
    b_gn = _wmean(J * e[..., None], trim_w)
    JtJ = torch.einsum("bki,bkj,bk->bij", J, J, trim_w) / trim_w.sum(1).clamp_min(1e-6)[:, None, None]
    damp = 1e-2 * JtJ.diagonal(dim1=1, dim2=2).mean(-1).clamp_min(1e-6)[:, None, None] * torch.eye(6)
    step = torch.linalg.solve(JtJ + damp, b_gn[..., None])[..., 0]  # one damped Gauss-Newton step
    return torch.cat([mean, std, trimmed, q80, q90[:, None], near90[:, None], support, mean_conf, coverage,
                      b_gn, JtJ.diagonal(dim1=1, dim2=2), step], dim=1)
