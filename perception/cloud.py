"""Point clouds from observations, with per-point confidence, colour and ground-truth labels."""
from __future__ import annotations

import dataclasses

import numpy as np

from cell.se3 import transform_points
from perception.camera import Intrinsics, backproject
from perception.sensor import Observation


@dataclasses.dataclass(frozen=True)
class PointCloud:
    """An observed cloud; row i of every array describes point i."""

    points_cam: np.ndarray
    """(N, 3) metres, camera frame (OpenCV axes)."""
    points_world: np.ndarray
    """(N, 3) metres, world frame."""
    rgb: np.ndarray
    """(N, 3) uint8."""
    confidence: np.ndarray
    """(N,) float32 in [0, 1]."""
    pixels: np.ndarray
    """(N, 2) int (row, col) in the image."""
    body: np.ndarray
    """(N,) int body id each point came from in the clean render (-1: none); ground truth, for
    evaluation only, never for estimation."""


def cloud_from_observation(obs: Observation, seg_clean: np.ndarray, intrinsics: Intrinsics,
                           T_world_cam: np.ndarray, stride: int = 1) -> PointCloud:
    """Back-project every ``stride``-th pixel with a return into a PointCloud."""
    mask = np.zeros(obs.depth_m.shape, bool)
    mask[::stride, ::stride] = True
    pts, px = backproject(obs.depth_m, intrinsics, mask)
    r, c = px[:, 0], px[:, 1]
    return PointCloud(points_cam=pts, points_world=transform_points(T_world_cam, pts), rgb=obs.rgb[r, c],
                      confidence=obs.confidence[r, c], pixels=px, body=seg_clean[r, c].astype(np.int64))
