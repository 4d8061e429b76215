"""Pose of a part from its observed segment: principal axes, a multi-hypothesis search, trimmed ICP.

The segment's principal axes are matched to the model's under all 24 axis permutations (a partial
view makes PCA ambiguous) and the best orientations of a template match are added; each hypothesis
is refined by a few trimmed point-to-plane ICP steps against the model points that face the camera,
and the best-scoring pose wins. Leaked points, partial views, noise and the few iterations make its
errors those of a real coarse estimator.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from cell.se3 import cross3
from cell.symmetry import axis_permutation_rotations
from perception.object_model import ObjectModel

AXIS_ROTATIONS = axis_permutation_rotations()
SCORE_CAP_M = 0.005
"""Per-point distance cap in the hypothesis score (robust to leaked points)."""
FREE_SPACE_PENALTY_M = 0.01
"""Score penalty for a pose all of whose visible points the sensor saw through (render-and-compare)."""
_EYE6 = np.eye(6)


@dataclasses.dataclass(frozen=True)
class RegistrationParams:
    max_points: int = 300
    """Segment points used (random subsample)."""
    model_points: int = 1500
    """Model surface points used (a sparser model gives a coarser, faster estimator)."""
    template_hypotheses: int = 8
    """Extra hypotheses: the best orientations of a 720-view template match, beside the 24 principal-axis ones."""
    coarse_iterations: int = 3
    """ICP steps for every hypothesis."""
    fine_iterations: int = 10
    """ICP steps for the best ``keep`` hypotheses."""
    keep: int = 6
    trim: float = 0.9
    """Share of correspondences kept (smallest distances)."""


def principal_frame(points: np.ndarray) -> np.ndarray:
    """(3, 3) right-handed principal axes of (N, 3) points, largest variance first (columns)."""
    c = points - points.mean(axis=0)
    _, vecs = np.linalg.eigh(c.T @ c)
    E = vecs[:, ::-1]
    if np.linalg.det(E) < 0:
        E[:, 2] *= -1
    return E


def _visible(model: ObjectModel, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(points, normals) of the model, camera frame, that face the camera under pose (R, t)."""
    p = model.points_m @ R.T + t
    n = model.normals @ R.T
    facing = np.einsum("ij,ij->i", n, p) < 0
    return (p[facing], n[facing]) if np.count_nonzero(facing) >= 20 else (p, n)


def quantile_linear(x: np.ndarray, q: float) -> float:
    """``np.quantile(x, q)`` of a 1-D float array (the default "linear" method, the same arithmetic)
    from a partial sort of the two neighbouring order statistics, without its general machinery
    (it costs more than the partition for the few hundred distances of an ICP step)."""
    n = len(x)
    virtual = (n - 1) * q
    if virtual >= n - 1:
        return float(np.max(x))
    if virtual < 0:
        return float(np.min(x))
    k = int(np.floor(virtual))
    part = np.partition(x, (k, k + 1))
    a, b, gamma = float(part[k]), float(part[k + 1]), virtual - k
    diff = b - a
    return b - diff * (1 - gamma) if gamma >= 0.5 else a + diff * gamma


def median(x: np.ndarray) -> float:
    """``np.median`` of a non-empty 1-D float array without NaNs (the same value), from a partial sort."""
    n = len(x)
    if n % 2:
        return float(np.partition(x, n // 2)[n // 2])
    part = np.partition(x, (n // 2 - 1, n // 2))
    return (float(part[n // 2 - 1]) + float(part[n // 2])) / 2


def point_to_plane_step(src: np.ndarray, normals: np.ndarray, dst: np.ndarray, weights: np.ndarray,
                        max_angle_rad: float = np.radians(10.0)):
    """(dR, dt) with ``dR @ src + dt`` closer to the planes through ``dst`` (all (N, 3), camera frame).

    One damped Gauss-Newton step of sum w ((x + w x x + d - dst) . n)^2, rotating about the centroid
    of ``src`` (well conditioned), the rotation step clamped to ``max_angle_rad``.
    """
    c = src.mean(axis=0)
    q = src - c
    sw = np.sqrt(weights)[:, None]
    A = np.empty((len(src), 6))
    A[:, :3], A[:, 3:] = cross3(q, normals) * sw, normals * sw
    b = -np.einsum("ij,ij->i", src - dst, normals) * sw[:, 0]
    H = A.T @ A
    x = np.linalg.solve(H + 1e-6 * np.trace(H) / 6 * _EYE6 + 1e-12 * _EYE6, A.T @ b)
    w = x[:3]
    ang = np.linalg.norm(w)
    if ang > max_angle_rad:
        w = w * max_angle_rad / ang
    dR = Rotation.from_rotvec(w).as_matrix()
    return dR, c + x[3:] - dR @ c


def free_space_violation(points_cam: np.ndarray, depth_m: np.ndarray, K: np.ndarray, tol_m: float = 0.004) -> float:
    """Share of (N, 3) model points that the sensor saw through: the observed surface lies behind them."""
    z = points_cam[:, 2]
    ok = z > 1e-3
    u = np.round(K[0, 0] * points_cam[ok, 0] / z[ok] + K[0, 2]).astype(int)
    v = np.round(K[1, 1] * points_cam[ok, 1] / z[ok] + K[1, 2]).astype(int)
    inside = (u >= 0) & (u < depth_m.shape[1]) & (v >= 0) & (v < depth_m.shape[0])
    if not inside.any():
        return 1.0
    d = depth_m[v[inside], u[inside]]
    seen = d > 0
    return float(np.count_nonzero(seen & (d > z[ok][inside] + tol_m)) / max(1, np.count_nonzero(seen)))


def _icp(seg: np.ndarray, tree_seg: cKDTree, model: ObjectModel, R, t, iterations: int, trim: float,
         depth_m: np.ndarray | None = None, K: np.ndarray | None = None):
    """Trimmed, Huber-weighted point-to-plane ICP from (R, t); returns (R, t, score in metres)."""
    for _ in range(iterations):
        vis, nrm = _visible(model, R, t)
        d, idx = cKDTree(vis).query(seg)
        keep = d <= quantile_linear(d, trim)
        scale = max(median(d[keep]), 5e-4)
        w = np.minimum(1.0, 1.5 * scale / np.maximum(d[keep], 1e-9))  # Huber
        dR, dt = point_to_plane_step(vis[idx[keep]], nrm[idx[keep]], seg[keep], w)
        R, t = dR @ R, dR @ t + dt
    vis, _ = _visible(model, R, t)
    d, _ = cKDTree(vis).query(seg)
    d_back, _ = tree_seg.query(vis)
    # score every point, capped: trimming would discard the small features that tell a flip apart
    score = float(np.minimum(d, SCORE_CAP_M).mean() + 0.25 * median(np.minimum(d_back, SCORE_CAP_M)))
    if depth_m is not None:
        score += FREE_SPACE_PENALTY_M * free_space_violation(vis, depth_m, K)
    return R, t, score


def _prepared(segment_cam: np.ndarray, model: ObjectModel, rng: np.random.Generator, params: RegistrationParams):
    """(model thinned to ``params.model_points``, segment subsampled to ``params.max_points``)."""
    if len(model.points_m) > params.model_points:
        keep = np.linspace(0, len(model.points_m) - 1, params.model_points).astype(int)
        model = dataclasses.replace(model, points_m=model.points_m[keep], normals=model.normals[keep])
    seg = segment_cam
    if len(seg) > params.max_points:
        seg = seg[rng.choice(len(seg), params.max_points, replace=False)]
    return model, seg


def refine_from(segment_cam: np.ndarray, model: ObjectModel, T_cam_part: np.ndarray, rng: np.random.Generator,
                depth_m: np.ndarray | None = None, K: np.ndarray | None = None,
                params: RegistrationParams = RegistrationParams()) -> tuple[np.ndarray, float]:
    """(T_cam_part (4, 4), fit score m): only the fine ICP steps of :func:`register`, from a known
    (4, 4) pose (a segment registered in an earlier image, see :mod:`perception.segment_memory`)."""
    model, seg = _prepared(segment_cam, model, rng, params)
    R, t, score = _icp(seg, cKDTree(seg), model, T_cam_part[:3, :3], T_cam_part[:3, 3], params.fine_iterations,
                       params.trim, depth_m, K)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T, score


def register(segment_cam: np.ndarray, model: ObjectModel, rng: np.random.Generator,
             depth_m: np.ndarray | None = None, K: np.ndarray | None = None,
             params: RegistrationParams = RegistrationParams()) -> tuple[np.ndarray, float]:
    """(T_cam_part (4, 4), fit score in metres) of a model to (N, 3) segment points (camera frame).

    With the frame's depth and K, hypotheses that the sensor saw through are penalised.
    """
    model, seg = _prepared(segment_cam, model, rng, params)
    tree_seg = cKDTree(seg)
    E_s = principal_frame(seg)
    E_m = principal_frame(model.points_m)
    centroid = seg.mean(axis=0)
    from perception.template_match import TEMPLATE_GRID, best_templates

    starts = []
    for F in AXIS_ROTATIONS:
        R = E_s @ F @ E_m.T
        t0 = centroid - R @ model.points_m.mean(axis=0)
        vis, _ = _visible(model, R, t0)
        starts.append((R, centroid - (vis.mean(axis=0) - t0)))  # visible side's centroid on the segment's
    if params.template_hypotheses:
        starts += [(R, t) for R, t, _ in best_templates(seg, model, TEMPLATE_GRID, rng, params.template_hypotheses)]
    hyps = [_icp(seg, tree_seg, model, R, t, params.coarse_iterations, params.trim, depth_m, K) for R, t in starts]
    hyps.sort(key=lambda h: h[2])
    best = min((_icp(seg, tree_seg, model, R, t, params.fine_iterations, params.trim, depth_m, K)
                for R, t, _ in hyps[: params.keep]), key=lambda h: h[2])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = best[0], best[1]
    return T, best[2]
