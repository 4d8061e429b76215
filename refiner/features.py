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
nearest model point, times the agreement of its observed normal with the normal of the model
surface it corresponds to (the paper's "normal stability"): even at the true pose, often more
than half of a dense pile's crop is neighbours, bin and floor, which unweighted pooled statistics
average in, and a neighbour's surface that passes near the model seldom has the model's normal
there. The ``waveletkan-no-soft-corr`` ablation (hard neighbours, unweighted pooling) measures
what it is worth: see the README's refiner table.

Only model points that face the camera at the candidate pose take part in the correspondences: an
observed point lies on a surface the camera sees, and on thin parts (brackets, clips) the nearest
model point is otherwise often on the far face, whose plane is a wall-thickness away. How much the
model side matters (a one-off check on one dense scene, 45 perturbed candidates at 7.4 mm / 3.3
degrees, 12 point-to-plane steps on 128 crop points of the true instance alone, an oracle mask):
128 model points over the whole surface left 4.0 mm / 7.1 degrees, the facing ones among them 2.3
mm / 3.8 degrees, the facing ones among 512 (about 256, as used here) 2.0 mm / 2.0 degrees.
"""
from __future__ import annotations

import dataclasses
from typing import NamedTuple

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
    """(B, Q, 3) model surface points, those facing the camera first (:func:`refiner.inputs.seen_model_points_batch`)."""
    model_normals: torch.Tensor
    """(B, Q, 3)."""
    radius_m: torch.Tensor
    """(B,) half the model diameter, for normalisation."""
    camera_local: torch.Tensor
    """(B, 3) the camera centre in the candidate frame (-R^T t)."""


UNSEEN_M2 = 1.0
"""Squared distance (m^2) added to model points that cannot be seen, so no correspondence picks them."""
COVER_M = 0.003
"""A model point with an observed point this close (metres) counts as covered (the model-side coverage)."""
NORMAL_SIGMA = 0.1
"""Normal agreement exp(-(1 - n_obs . n_model) / sigma): 1 when parallel, 0.22 at 32 degrees, 0.007 at 60."""


def facing_camera(c: "CandidateInputs") -> torch.Tensor:
    """(B, Q) bool: model points whose outward normal faces the camera at the candidate pose."""
    return ((c.camera_local[:, None] - c.model_points) * c.model_normals).sum(-1) > 0


class Correspondences(NamedTuple):
    """Soft correspondences of K observed points against Q model points, per candidate."""

    alpha: torch.Tensor
    """(B, K, Q) weights, each row summing to one."""
    target: torch.Tensor
    """(B, K, 3) the corresponding model position, sum_j alpha_ij q_j."""
    target_normal: torch.Tensor
    """(B, K, 3) sum_j alpha_ij n_j (not normalised; zero when no normals are given)."""
    nearest_m: torch.Tensor
    """(B, K) distance to the nearest (seen) model point, metres."""
    covered: torch.Tensor
    """(B, Q) bool: (seen) model point j has a valid observed point within COVER_M."""
    seen: torch.Tensor
    """(B, Q) bool: the model points that took part (all when no ``seen`` mask was given)."""


def soft_correspondences(p: torch.Tensor, q: torch.Tensor, tau_m: torch.Tensor, hard: bool = False,
                         seen: torch.Tensor | None = None, q_normals: torch.Tensor | None = None,
                         valid: torch.Tensor | None = None) -> Correspondences:
    """Eq. 2's soft neighbourhood for points p (B, K, 3) against model points q (B, Q, 3) and normals
    q_normals (B, Q, 3); ``seen`` (B, Q) bool restricts it to those model points, ``valid`` (B, K)
    bool says which observed points count for the coverage (all when None), ``hard`` replaces the
    softmax by the nearest neighbour (the no-soft-correspondence ablation).

    The distances carry no gradient (only tau is learned here); softmax_j(-|p_i - q_j|^2 / tau^2)
    does not depend on |p_i|^2, so the logits are built from |q_j|^2 - 2 p_i . q_j in one product.
    """
    with torch.no_grad():
        q2 = q.pow(2).sum(-1)
        if seen is not None:
            q2 = q2 + (~seen).to(q.dtype) * UNSEEN_M2
        partial = torch.baddbmm(q2[:, None, :], p, q.transpose(1, 2), alpha=-2.0)  # |q|^2 - 2 p.q
        p2 = p.pow(2).sum(-1, keepdim=True)
        # a model point is covered when its nearest valid observed point is within COVER_M: the
        # squared distances partial + p2 (m^2; UNSEEN_M2 more to unseen model points), an invalid
        # point's p2 set to infinity so that it never counts (a (B, K, 1) mask, not a (B, K, Q) one)
        p2_counted = p2 if valid is None else torch.where(valid[..., None], p2, float("inf"))
        covered = (partial + p2_counted).amin(dim=1) < COVER_M ** 2
        # rounding x + p2 is monotone in x, so this is the row minimum of partial + p2, bit for bit
        nearest_m = (partial.amin(dim=-1) + p2[..., 0]).clamp_min_(0.0).sqrt_()
    if hard:
        alpha = torch.nn.functional.one_hot((partial + p2).clamp_min_(0.0).argmin(dim=-1), q.shape[1]).to(p.dtype)
    else:
        alpha = torch.softmax(partial * (-1.0 / tau_m.pow(2)), dim=-1)
    qn = torch.cat([q, q_normals if q_normals is not None else torch.zeros_like(q)], dim=-1)
    target = alpha @ qn
    seen = torch.ones(q.shape[:2], dtype=torch.bool) if seen is None else seen
    return Correspondences(alpha, target[..., :3], target[..., 3:], nearest_m, covered, seen)


def inlier_weight(d_m: torch.Tensor, tau_m: torch.Tensor) -> torch.Tensor:
    """Geometric agreement exp(-(d / tau)^2) of observed points d_m (metres) from the model surface."""
    return torch.exp(-(d_m / tau_m).pow(2))


def weighted_mean(x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """(B, C) mean of x (B, K, C) over its K points, weighted by w (B, K); 0 where the weights sum to 0."""
    return (x * w[..., None]).sum(1) / w.sum(1, keepdim=True).clamp_min(1e-6)


def normal_agreement(normals: torch.Tensor, corr: Correspondences) -> torch.Tensor:
    """(B, K) in [0, 1]: how well each observed normal (B, K, 3) matches its corresponding model normal."""
    n_model = torch.nn.functional.normalize(corr.target_normal, dim=-1)
    return torch.exp(-(1 - (normals * n_model).sum(-1)).clamp_min(0) / NORMAL_SIGMA)


def point_features(c: CandidateInputs, tau_m: torch.Tensor, hard: bool = False) -> tuple[torch.Tensor, Correspondences]:
    """(per-point features (B, K, POINT_FEATURES), zero where not valid; the correspondences)."""
    r = c.radius_m[:, None, None]
    corr = soft_correspondences(c.points, c.model_points, tau_m, hard, seen=facing_camera(c), q_normals=c.model_normals,
                                valid=c.valid)
    resid = corr.target - c.points
    colour_med = weighted_mean(c.rgb, c.valid.to(c.rgb.dtype))
    colour_res = (c.rgb - colour_med[:, None]).norm(dim=-1, keepdim=True)
    f = torch.cat([c.points / r, c.normals, c.confidence[..., None], colour_res, corr.nearest_m[..., None] / r,
                   resid / r, resid.norm(dim=-1, keepdim=True) / r], dim=-1)
    return f * c.valid[..., None], corr


def pooling_weights(c: CandidateInputs, corr: Correspondences, tau_m: torch.Tensor,
                    confidence_weighted: bool = True) -> torch.Tensor:
    """(B, K) weight of each cropped point in the pooled statistics: 0 where not valid; with
    ``confidence_weighted``, its sensor confidence x geometric x normal agreement (else 1)."""
    w = c.valid.to(c.points.dtype)
    if confidence_weighted:
        w = w * c.confidence * inlier_weight(corr.nearest_m, tau_m) * normal_agreement(c.normals, corr)
    return w


def trimmed_correspondence(f: torch.Tensor, w: torch.Tensor, valid: torch.Tensor):
    """(q80 (B, 1), trimming weights (B, K), trimmed means (B, 4)) of the per-point features f
    (B, K, POINT_FEATURES) and pooling weights w (B, K): the points at or below the 80th percentile
    of |residual| keep their weight; the means are of the residual (3) and its norm, radius units."""
    res = f[..., -1]  # |residual| / radius
    q80 = torch.nanquantile(torch.where(valid, res, torch.full_like(res, float("nan"))), 0.8, dim=1,
                            keepdim=True).nan_to_num(0.0)
    trim_w = w * (res <= q80).to(f.dtype)
    return q80, trim_w, weighted_mean(f[..., 9:13], trim_w)


def model_coverage(corr: Correspondences, dtype: torch.dtype) -> torch.Tensor:
    """(B, 1) the share of camera-facing model points with a valid observed point within COVER_M."""
    facing = corr.seen.to(dtype)  # the camera-facing model points (point_features' mask)
    return (corr.covered.to(dtype) * facing).sum(1, keepdim=True) / facing.sum(1, keepdim=True).clamp_min(1.0)


def swap_statistics(c: CandidateInputs, tau_m: torch.Tensor, hard: bool = False,
                    confidence_weighted: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """(trimmed mean |residual| (B,), model coverage (B,)): the two pooled features the
    instance-swap safeguard compares, equal to those of :func:`pooled_features`, without the rest."""
    f, corr = point_features(c, tau_m, hard)
    _, _, trimmed = trimmed_correspondence(f, pooling_weights(c, corr, tau_m, confidence_weighted), c.valid)
    return trimmed[:, 3], model_coverage(corr, f.dtype)[:, 0]


def pooled_features(c: CandidateInputs, tau_m: torch.Tensor, hard: bool = False,
                    confidence_weighted: bool = True, point_f: tuple | None = None,
                    weights: torch.Tensor | None = None) -> torch.Tensor:
    """(B, POOLED_FEATURES): weighted means and deviations, trimmed and high-percentile residuals,
    support, model-side coverage, and the point-to-plane normal equations of the correspondences.

    ``point_f`` / ``weights``: :func:`point_features` and :func:`pooling_weights` of ``c`` when already computed."""
    f, corr = point_features(c, tau_m, hard) if point_f is None else point_f
    w = pooling_weights(c, corr, tau_m, confidence_weighted) if weights is None else weights
    mean = weighted_mean(f, w)
    std = weighted_mean((f - mean[:, None]).pow(2), w).clamp_min(1e-12).sqrt()
    big = torch.full_like(f[..., -1], float("nan"))
    q80, trim_w, trimmed = trimmed_correspondence(f, w, c.valid)
    q90 = torch.nanquantile(torch.where(c.valid, f[..., -1], big), 0.9, dim=1).nan_to_num(0.0)
    near = torch.where(c.valid, f[..., 8], big)
    near90 = torch.nanquantile(near, 0.9, dim=1).nan_to_num(0.0)
    support = c.valid.to(f.dtype).mean(1, keepdim=True)
    mean_conf = weighted_mean(c.confidence[..., None], c.valid.to(f.dtype))
    coverage = model_coverage(corr, f.dtype)
    # the point-to-plane normal equations of the soft correspondences, for the local update
    # [Exp(w) | d] that moves the model onto the observation: J_i = [q_i x n_i, n_i] (q_i ~ p_i),
    # e_i = (p_i - q_i) . n_i, in radius units; b = sum w J e, JtJ, and one damped Gauss-Newton step
    # on the model's normals, exact where the observed ones are noisy
    p_n = c.points / c.radius_m[:, None, None]
    n_model = torch.nn.functional.normalize(corr.target_normal, dim=-1)
    e = -(f[..., 9:12] * n_model).sum(-1)
    J = torch.cat([torch.cross(p_n, n_model, dim=-1), n_model], dim=-1)
    b_gn = weighted_mean(J * e[..., None], trim_w)
    JtJ = torch.einsum("bki,bkj,bk->bij", J, J, trim_w) / trim_w.sum(1).clamp_min(1e-6)[:, None, None]
    damp = 1e-2 * JtJ.diagonal(dim1=1, dim2=2).mean(-1).clamp_min(1e-6)[:, None, None] * torch.eye(6)
    step = torch.linalg.solve(JtJ + damp, b_gn[..., None])[..., 0]  # one damped Gauss-Newton step
    return torch.cat([mean, std, trimmed, q80, q90[:, None], near90[:, None], support, mean_conf, coverage,
                      b_gn, JtJ.diagonal(dim1=1, dim2=2), step], dim=1)
