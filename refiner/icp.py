"""The ICP baseline: point-to-plane ICP with a robust Huber kernel, on the refiners' inputs.

Library: scipy (``scipy.optimize.least_squares`` with ``loss='huber'`` for the robust solve,
``scipy.spatial.cKDTree`` for correspondences) — already a dependency, well kept, and it gives the
robust kernel and a trust-region solver without hand-written Gauss-Newton. (Open3D would be the
usual choice but is not among the project's dependencies.) Tuned for parts of 2-8 cm: Huber scale
2 mm, correspondences from 20 mm down to 4 mm over 8 re-association rounds, the closest 95 % kept.

Each candidate's observed points (those of its image segment, when it has one) are cropped in an
oriented box around T0 and expressed in the candidate frame, as for the learned refiners; ICP finds the model-frame motion S that maps them
onto the model surface, and the refined pose is T0 S^-1.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

HUBER_SCALE_M = 0.002
CORRESPONDENCE_SCHEDULE_M = (0.02, 0.015, 0.01, 0.008, 0.006, 0.005, 0.004, 0.004)
"""Largest point-to-model distance of a correspondence, per re-association round (coarse to fine)."""
MAX_POINTS = 400
TRIM = 0.95
"""Each round keeps the closest 95 % of the correspondences. The schedule's distance gate and the
Huber kernel already discount clutter, and deeper trimming fitted worse: 0.8 (the baseline before
the twenty-ninth session) left te / re medians of 6.92 mm / 1.89 degrees on perturbed proposals
where 0.95 leaves 4.05 mm / 1.78 (5 dense scenes of seed 100, see the README), and partly occluded
thin parts turned less far back (tests/test_icp.py)."""
MAX_STEP_M, MAX_STEP_RAD = 0.02, np.radians(15.0)
"""A correction larger than this is a divergence: the candidate keeps T0, with confidence 0."""


def _crop_local(points_cam: np.ndarray, T0: np.ndarray, half_m: np.ndarray, margin_m: float = 0.01) -> np.ndarray:
    local = (points_cam - T0[:3, 3]) @ T0[:3, :3]
    keep = np.all(np.abs(local) <= half_m + margin_m, axis=1)
    local = local[keep]
    if len(local) > MAX_POINTS:  # deterministic even subsample
        local = local[np.linspace(0, len(local) - 1, MAX_POINTS).astype(int)]
    return local


def icp_one(points_cam: np.ndarray, T0: np.ndarray, model_points: np.ndarray, model_normals: np.ndarray
            ) -> tuple[np.ndarray, float, float]:
    """(refined T (4, 4), confidence in [0, 1], residual rms m) of one candidate."""
    half = np.ptp(model_points, axis=0) / 2
    p = _crop_local(points_cam, T0, half)
    if len(p) < 10:
        return T0.copy(), 0.0, float("inf")
    tree = cKDTree(model_points)
    cam_local = -T0[:3, :3].T @ T0[:3, 3]  # the camera in the candidate frame
    x = np.zeros(6)  # rotation vector, translation: S = [R(x[:3]) | x[3:]] in the model frame
    rms = float("inf")
    for max_d in CORRESPONDENCE_SCHEDULE_M:
        R = Rotation.from_rotvec(x[:3]).as_matrix()
        moved = p @ R.T + x[3:]
        cam = R @ cam_local + x[3:]
        facing = np.flatnonzero(np.einsum("ij,ij->i", model_normals, cam - model_points) > 0)
        if len(facing) < 10:
            break
        d, j = cKDTree(model_points[facing]).query(moved)
        i = facing[j]
        pair = (d < max_d) & (d <= np.quantile(d, TRIM))
        if pair.sum() < 10:
            break
        src, q, n = p[pair], model_points[i[pair]], model_normals[i[pair]]

        def residual(v):
            return np.einsum("ij,ij->i", n, src @ Rotation.from_rotvec(v[:3]).as_matrix().T + v[3:] - q)

        x = least_squares(residual, x, loss="huber", f_scale=HUBER_SCALE_M, max_nfev=20).x
        rms = float(np.sqrt(np.mean(residual(x) ** 2)))
    if np.linalg.norm(x[3:]) > MAX_STEP_M or np.linalg.norm(x[:3]) > MAX_STEP_RAD:
        return T0.copy(), 0.0, rms
    S = np.eye(4)
    S[:3, :3], S[:3, 3] = Rotation.from_rotvec(x[:3]).as_matrix(), x[3:]
    moved = p @ S[:3, :3].T + S[:3, 3]
    inliers = float(np.mean(tree.query(moved)[0] < 0.003))
    conf = inliers * float(np.exp(-rms / HUBER_SCALE_M)) if np.isfinite(rms) else 0.0
    return T0 @ np.linalg.inv(S), conf, rms


def icp_refine(points_cam: np.ndarray, T0_cam: np.ndarray, models, keep=None) -> tuple[np.ndarray, np.ndarray]:
    """(refined poses (B, 4, 4), confidence (B,)) for candidates (B, 4, 4) of ``models`` (ObjectModels);
    ``keep[b]`` ((N,) bool or None): the points candidate b may use (its segment), all when None."""
    out, conf = [], []
    for b, (T0, m) in enumerate(zip(T0_cam, models)):
        mine = points_cam if keep is None or keep[b] is None else points_cam[keep[b]]
        T, c, _ = icp_one(mine, T0, m.points_m, m.normals)
        out.append(T)
        conf.append(c)
    return np.array(out).reshape(-1, 4, 4), np.array(conf)
