"""Pose-error metrics in the BOP conventions, batched, with naive references beside them.

Poses are (4, 4) or (B, 4, 4) ``T_cam_part`` transforms in metres; model points are (M, 3) in the
model frame. Symmetries are (S, 4, 4) transforms with the identity first
(:func:`cell.symmetry.symmetry_transforms`).

- te = ||t_e - t_g'|| with g' the symmetric equivalent of the ground truth closest in rotation
  (catalog models have their origin at the centre of mass, which every symmetry fixes: t_g' = t_g).
- re = min over S of arccos((tr(R_e (R_g R_S)^T) - 1) / 2): against the closest symmetric equivalent,
  exact for a continuous axis (see :func:`_closest_symmetry`).
- ADD = mean_x ||T_e x - T_g x||.
- ADD-S (Eq. 6) = mean_x min_x' ||T_g x - T_e x'||.
- MSSD = min over S of max_x ||T_e x - T_g S x||.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def _batch(T) -> np.ndarray:
    T = np.asarray(T, float)
    return T[None] if T.ndim == 2 else T


def _moved(T: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(B, M, 3) points x moved by each of B transforms."""
    return np.einsum("bij,mj->bmi", T[:, :3, :3], x) + T[:, None, :3, 3]


def _closest_symmetry(T_e: np.ndarray, T_g: np.ndarray, syms: np.ndarray | None, axis: np.ndarray | None):
    """(index of the discrete symmetry closest in rotation (B,), rotation error to it (B,), syms).

    With a continuous ``axis`` the error is exact: the closest rotation among R_g R_axis(theta) D is
    off by the angle between R_e D^T axis and R_g axis.
    """
    syms = np.eye(4)[None] if syms is None else np.asarray(syms, float)
    if axis is None:
        R_gs = np.einsum("bij,sjk->bsik", T_g[:, :3, :3], syms[:, :3, :3])  # (B, S, 3, 3)
        tr = np.einsum("bij,bsij->bs", T_e[:, :3, :3], R_gs)  # trace(R_e R_gs^T)
        ang = np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))
    else:
        a = np.asarray(axis, float) / np.linalg.norm(axis)
        a_e = np.einsum("bij,sj->bsi", T_e[:, :3, :3], syms[:, :3, :3].transpose(0, 2, 1) @ a)  # R_e D^T a
        a_g = np.einsum("bij,j->bi", T_g[:, :3, :3], a)[:, None]
        ang = np.arccos(np.clip(np.sum(a_e * a_g, axis=-1), -1.0, 1.0))
    return ang.argmin(axis=1), ang.min(axis=1), syms


def te(T_e, T_g, syms: np.ndarray | None = None, axis: np.ndarray | None = None) -> np.ndarray:
    """(B,) translation error against the rotationally closest symmetric equivalent, metres."""
    T_e, T_g = _batch(T_e), _batch(T_g)
    k, _, syms = _closest_symmetry(T_e, T_g, syms, axis)
    t_g = T_g[:, :3, 3] + np.einsum("bij,bj->bi", T_g[:, :3, :3], syms[k, :3, 3])
    return np.linalg.norm(T_e[:, :3, 3] - t_g, axis=1)


def re(T_e, T_g, syms: np.ndarray | None = None, axis: np.ndarray | None = None) -> np.ndarray:
    """(B,) rotation error against the closest symmetric equivalent, radians.

    ``syms`` are the discrete symmetries (identity first); ``axis`` a continuous symmetry axis, if any.
    """
    T_e, T_g = _batch(T_e), _batch(T_g)
    return _closest_symmetry(T_e, T_g, syms, axis)[1]


def add(T_e, T_g, x: np.ndarray) -> np.ndarray:
    """(B,) ADD, metres."""
    T_e, T_g = _batch(T_e), _batch(T_g)
    return np.linalg.norm(_moved(T_e, x) - _moved(T_g, x), axis=2).mean(axis=1)


def adds(T_e, T_g, x: np.ndarray) -> np.ndarray:
    """(B,) ADD-S (Eq. 6), metres: k-d tree nearest neighbours per candidate."""
    T_e, T_g = _batch(T_e), _batch(T_g)
    est, gt = _moved(T_e, x), _moved(T_g, x)
    return np.array([cKDTree(e).query(g)[0].mean() for e, g in zip(est, gt)])


def mssd(T_e, T_g, x: np.ndarray, syms: np.ndarray | None = None) -> np.ndarray:
    """(B,) MSSD, metres."""
    T_e, T_g = _batch(T_e), _batch(T_g)
    syms = np.eye(4)[None] if syms is None else np.asarray(syms, float)
    est = _moved(T_e, x)  # (B, M, 3)
    T_gs = np.einsum("bij,sjk->bsik", T_g, syms)  # (B, S, 4, 4)
    gt = np.einsum("bsij,mj->bsmi", T_gs[..., :3, :3], x) + T_gs[:, :, None, :3, 3]
    return np.linalg.norm(gt - est[:, None], axis=3).max(axis=2).min(axis=1)


# -- naive references (loops straight from the formulas; for tests) --------------------------------
def re_naive(T_e, T_g, syms) -> float:
    best = np.inf
    for S in syms:
        R = T_g[:3, :3] @ S[:3, :3]
        best = min(best, float(np.arccos(np.clip((np.trace(T_e[:3, :3] @ R.T) - 1) / 2, -1, 1))))
    return best


def add_naive(T_e, T_g, x) -> float:
    return float(np.mean([np.linalg.norm((T_e[:3, :3] @ p + T_e[:3, 3]) - (T_g[:3, :3] @ p + T_g[:3, 3])) for p in x]))


def adds_naive(T_e, T_g, x) -> float:
    est = [T_e[:3, :3] @ q + T_e[:3, 3] for q in x]
    total = 0.0
    for p in x:
        g = T_g[:3, :3] @ p + T_g[:3, 3]
        total += min(np.linalg.norm(g - e) for e in est)
    return total / len(x)


def mssd_naive(T_e, T_g, x, syms) -> float:
    best = np.inf
    for S in syms:
        T = T_g @ S
        worst = max(np.linalg.norm((T_e[:3, :3] @ p + T_e[:3, 3]) - (T[:3, :3] @ p + T[:3, 3])) for p in x)
        best = min(best, worst)
    return float(best)
