"""Template registration: model views at discrete orientations matched to a segment.

A fixed grid of orientations (super-Fibonacci spiral on SO(3), Alexa 2022) is rendered as the model
points facing the viewing ray; each template is placed at the segment's centroid and scored by how
well the observed points explain it; the winner's translation is then refined while its rotation
stays on the grid. So template proposals carry small-angle rotation errors (the grid spacing) and
little translation error, unlike the detector's registration.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from perception.object_model import ObjectModel

_PHI = np.sqrt(2.0)
_PSI = 1.533751168755204288118041


def so3_grid(n: int) -> np.ndarray:
    """(n, 3, 3) near-uniform rotations (super-Fibonacci spiral)."""
    s = np.arange(n) + 0.5
    r, R = np.sqrt(s / n), np.sqrt(1.0 - s / n)
    a, b = 2 * np.pi * s / _PHI, 2 * np.pi * s / _PSI
    q_xyzw = np.column_stack([r * np.sin(a), r * np.cos(a), R * np.sin(b), R * np.cos(b)])
    return Rotation.from_quat(q_xyzw).as_matrix()


TEMPLATE_GRID = so3_grid(720)
"""The shared orientation grid (about 13 degrees between neighbours)."""


def _ray_alignment(direction: np.ndarray) -> np.ndarray:
    """Rotation taking the optical axis +z to ``direction``."""
    d = direction / np.linalg.norm(direction)
    v = np.cross([0.0, 0.0, 1.0], d)
    if np.linalg.norm(v) < 1e-9:
        return np.eye(3)
    return Rotation.from_rotvec(v / np.linalg.norm(v) * np.arccos(np.clip(d[2], -1, 1))).as_matrix()


def best_templates(segment_cam: np.ndarray, model: ObjectModel, grid: np.ndarray, rng: np.random.Generator,
                   k: int = 1, points_per_template: int = 120) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """The ``k`` best grid orientations for (N, 3) segment points: [(R_cam_part, t, score m)], best first.

    Each template (model points facing the viewing ray) is placed at the segment's centroid and scored
    by the mean distance of its points to the nearest observed point.
    """
    centroid = segment_cam.mean(axis=0)
    A = _ray_alignment(centroid)  # templates are seen along +z; turn them to look down this ray
    view = A @ [0.0, 0.0, 1.0]
    tree = cKDTree(segment_cam)
    sub = rng.choice(len(model.points_m), min(len(model.points_m), 4 * points_per_template), replace=False)
    pts, nrm = model.points_m[sub], model.normals[sub]
    R_all = A @ grid  # (G, 3, 3)
    facing = nrm @ np.einsum("gji,j->gi", R_all, view).T < 0  # (P, G): n . R^T view < 0
    # per template its first ``points_per_template`` facing points, in the order of ``sub``
    used = facing & (np.cumsum(facing, axis=0) <= points_per_template)
    count = used.sum(axis=0)
    ok = np.flatnonzero(count >= 10)
    if not len(ok):
        return []
    order = np.argsort(~used[:, ok], axis=0, kind="stable")[:points_per_template].T  # (G', k) point indices
    valid = np.arange(order.shape[1])[None] < count[ok][:, None]
    vis = np.einsum("gij,gkj->gki", R_all[ok], pts[order])  # (G', k, 3)
    t = centroid - (vis * valid[..., None]).sum(axis=1) / count[ok][:, None]
    dist = tree.query((vis + t[:, None]).reshape(-1, 3))[0].reshape(vis.shape[:2])
    score = (dist * valid).sum(axis=1) / count[ok]
    best = np.argsort(score, kind="stable")[:k]
    return [(R_all[ok[i]], t[i], float(score[i])) for i in best]


def match_template(segment_cam: np.ndarray, model: ObjectModel, grid: np.ndarray, rng: np.random.Generator,
                   refine_iterations: int = 4) -> tuple[np.ndarray, float]:
    """(T_cam_part, residual m) of the best grid orientation, its translation refined (rotation kept)."""
    seg = segment_cam if len(segment_cam) <= 400 else segment_cam[rng.choice(len(segment_cam), 400, replace=False)]
    R, t, _ = best_templates(seg, model, grid, rng, k=1)[0]
    view = _ray_alignment(seg.mean(axis=0)) @ [0.0, 0.0, 1.0]
    vis_all = model.points_m[(model.normals @ R.T) @ view < 0] @ R.T
    for _ in range(refine_iterations):
        d, idx = cKDTree(vis_all + t).query(seg)
        keep = d <= np.quantile(d, 0.8)
        t = t + np.mean(seg[keep] - (vis_all[idx[keep]] + t), axis=0)
    d, _ = cKDTree(vis_all + t).query(seg)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T, float(np.sort(d)[: int(0.8 * len(d))].mean())
