"""Pictures a person can check: the chosen grasp drawn on the camera image, on the coarse pose
(left) and on the refined pose (right), with the part's model points in each pose."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from cell.se3 import transform_points


def _project(K: np.ndarray, p_cam: np.ndarray) -> np.ndarray:
    uv = p_cam @ K.T
    return uv[:, :2] / np.maximum(uv[:, 2:3], 1e-9)


def draw_grasp(rgb: np.ndarray, K: np.ndarray, T_cam_part: np.ndarray, model_points_m: np.ndarray,
               T_part_tcp: np.ndarray, colour) -> np.ndarray:
    """BGR image with the model points (dots), the grasp point (circle) and approach axis (line)."""
    img = np.ascontiguousarray(rgb[:, :, ::-1]).copy()
    for u, v in _project(K, transform_points(T_cam_part, model_points_m[::3])).astype(int):
        if 0 <= v < img.shape[0] and 0 <= u < img.shape[1]:
            img[v, u] = colour
    T_cam_tcp = T_cam_part @ T_part_tcp
    a, b = _project(K, np.array([T_cam_tcp[:3, 3], T_cam_tcp[:3, 3] - 0.04 * T_cam_tcp[:3, 2]])).astype(int)
    cv2.circle(img, tuple(int(x) for x in a), 5, colour, 2)
    cv2.line(img, tuple(int(x) for x in a), tuple(int(x) for x in b), colour, 2)
    return img


def write_pick_image(path: Path, rgb: np.ndarray, K: np.ndarray, T0_cam: np.ndarray, T_ref_cam: np.ndarray,
                     model_points_m: np.ndarray, T_part_tcp: np.ndarray, caption: str) -> Path:
    """Write the before | after picture of one pick as PNG."""
    left = draw_grasp(rgb, K, T0_cam, model_points_m, T_part_tcp, (0, 0, 255))
    right = draw_grasp(rgb, K, T_ref_cam, model_points_m, T_part_tcp, (0, 200, 0))
    img = np.hstack([left, right])
    cv2.putText(img, "coarse", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 255), 2)
    cv2.putText(img, "refined", (left.shape[1] + 8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 200, 0), 2)
    cv2.putText(img, caption, (8, img.shape[0] - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), img)
    return path
