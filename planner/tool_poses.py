"""World TCP poses of placed grasps: moving along the approach, the suction cup's yaw, and screening
out near-duplicate poses."""
from __future__ import annotations

import numpy as np

from cell.se3 import make_T, rot_z


def yaw_to_world_x(T_world_tcp: np.ndarray) -> np.ndarray:
    """The suction TCP rotated about its axis so its x axis points along world +x as far as possible."""
    R = T_world_tcp[:3, :3]
    z = R[:, 2]
    x = np.array([1.0, 0.0, 0.0]) - z[0] * z
    norm = np.sqrt(x @ x)  # what np.linalg.norm computes for a vector, without its checks
    if norm < 1e-6:
        return T_world_tcp
    x /= norm
    a = np.arctan2(x @ R[:, 1], x @ R[:, 0])
    return T_world_tcp @ make_T(rot_z(a))


def distinct_poses(placed: list[tuple], min_dist_m: float = 0.003, min_cos: float = 0.98,
              seen: list | None = None) -> list[tuple]:
    """``placed`` (best first; world TCP pose last) without near-duplicate tool poses: within
    ``min_dist_m`` and with approach and closing axes (either sign) within ``arccos(min_cos)`` of a
    kept one or of one of the poses ``seen`` (4, 4) before."""
    before = [np.asarray(T) for T in seen or ()]
    ref = np.empty((len(before) + len(placed), 4, 4))  # poses a new one is compared with: seen, then kept
    n = len(before)
    if n:
        ref[:n] = before
    kept: list[tuple] = []
    for item in placed:
        T = item[-1]
        K = ref[:n]
        same = ((np.linalg.norm(K[:, :3, 3] - T[:3, 3], axis=1) < min_dist_m) & (K[:, :3, 2] @ T[:3, 2] > min_cos)
                & (np.abs(K[:, :3, 1] @ T[:3, 1]) > min_cos))
        if not same.any():
            kept.append(item)
            ref[n] = T
            n += 1
    return kept


def along_z(T: np.ndarray, d_m: float) -> np.ndarray:
    """``T`` moved by ``d_m`` along its own z axis."""
    return T @ make_T(t=[0.0, 0.0, d_m])
