"""SE(3) helpers on 4x4 homogeneous matrices.

Convention: ``T_a_b`` maps coordinates in frame b into frame a (``T_a_b @ p_b = p_a``).
Quaternions follow PyBullet's (x, y, z, w) order unless a name says ``wxyz``.
Units: metres and radians.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def make_T(R: np.ndarray | None = None, t: np.ndarray | None = None) -> np.ndarray:
    """4x4 transform from a (3, 3) rotation and a (3,) translation (identity where None)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = t
    return T


def inv_T(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid (..., 4, 4) transform."""
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def T_from_pos_quat(pos_m, quat_xyzw) -> np.ndarray:
    """4x4 transform from a position (3,) in metres and a PyBullet quaternion (x, y, z, w).

    Written out (not scipy's Rotation), and built from one nested list: this runs in the planner's
    validity checker, where element-wise assignment cost more than the arithmetic."""
    x, y, z, w = quat_xyzw
    n = x * x + y * y + z * z + w * w
    s = 2.0 / n if n > 0 else 0.0
    px, py, pz = pos_m
    return np.array([[1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w), px],
                     [s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w), py],
                     [s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y), pz],
                     [0.0, 0.0, 0.0, 1.0]], dtype=float)


def pos_quat_from_T(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(position (3,), quaternion (x, y, z, w)) of a 4x4 transform."""
    return T[:3, 3].copy(), Rotation.from_matrix(T[:3, :3]).as_quat()


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross products of 3-vectors (..., 3): the same products and differences as ``np.cross`` (so
    the same bits), without its axis handling, which costs more than the arithmetic for one vector
    or the few hundred rows of an ICP step."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def transform_points(T_a_b: np.ndarray, p_b: np.ndarray) -> np.ndarray:
    """Map (N, 3) points in frame b into frame a."""
    return p_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]


def rot_x(angle_rad: float) -> np.ndarray:
    """(3, 3) rotation about x."""
    return Rotation.from_rotvec([angle_rad, 0.0, 0.0]).as_matrix()


def rot_y(angle_rad: float) -> np.ndarray:
    """(3, 3) rotation about y."""
    return Rotation.from_rotvec([0.0, angle_rad, 0.0]).as_matrix()


def rot_z(angle_rad: float) -> np.ndarray:
    """(3, 3) rotation about z."""
    return Rotation.from_rotvec([0.0, 0.0, angle_rad]).as_matrix()


def rotation_angle_rad(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Geodesic angle between two (3, 3) rotations, in radians."""
    c = (np.trace(R_a @ R_b.T) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def look_at_T(eye_m: np.ndarray, target_m: np.ndarray, up_hint: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """T_world_cam of an OpenCV-style camera (x right, y down, z forward) at ``eye`` looking at ``target``.

    ``up_hint`` is the world direction that should appear up in the image; if it is parallel to the
    viewing direction, world +x is used instead.
    """
    z = np.asarray(target_m, float) - np.asarray(eye_m, float)
    z /= np.linalg.norm(z)
    up = np.asarray(up_hint, float)
    if abs(np.dot(up, z)) > 0.999:
        up = np.array([1.0, 0.0, 0.0])
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_T(np.stack([x, y, z], axis=1), np.asarray(eye_m, float))
