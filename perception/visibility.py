"""Visible fractions of parts: visible pixels in a clean segmentation over the unoccluded silhouette.

The unoccluded silhouette of a part is the union of the image projections of its convex pieces
(each projects to a convex polygon), so no extra render is needed.
"""
from __future__ import annotations

import cv2
import numpy as np

from cell.part_model import PartModel
from cell.se3 import inv_T, transform_points
from perception.camera import Intrinsics


def silhouette_mask(model: PartModel, T_cam_part: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """(H, W) bool: pixels the part would cover if nothing occluded it (clipped to the image)."""
    K = intrinsics.K
    mask = np.zeros((intrinsics.height_px, intrinsics.width_px), np.uint8)
    for piece in model.pieces:
        p = transform_points(T_cam_part, piece.vertices)
        if np.any(p[:, 2] <= 1e-3):
            continue
        uv = (p[:, :2] / p[:, 2:3]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
        hull = cv2.convexHull(uv.astype(np.float32))
        cv2.fillConvexPoly(mask, np.round(hull).astype(np.int32), 1)
    return mask.astype(bool)


def visible_fractions(seg: np.ndarray, parts, T_world_cam: np.ndarray, intrinsics: Intrinsics) -> list[dict]:
    """Per part: ``px_count_all``, ``px_count_visib`` and ``visib_fract`` (BOP's names).

    ``parts`` holds (body_id, model, T_world_part) triples; ``seg`` is a clean segmentation.
    """
    T_cam_world = inv_T(T_world_cam)
    # (body id + 1) -> visible pixels (background is -1), long enough for every part asked about
    pixels_of = np.bincount(seg.ravel() + 1, minlength=max((b for b, _, _ in parts), default=-1) + 2)
    out = []
    for body, model, T_world_part in parts:
        sil = silhouette_mask(model, T_cam_world @ T_world_part, intrinsics)
        visib = int(pixels_of[body + 1])
        total = max(int(np.count_nonzero(sil)), visib)
        out.append({"px_count_all": total, "px_count_visib": visib,
                    "visib_fract": float(visib / total) if total else 0.0})
    return out
