"""Bin occupancy: the share of the inner floor covered by parts seen from straight above.

Each posed convex piece projects onto the floor as a convex polygon; their union is rasterised on a
grid (2 mm by default). This is the "visible-bin occupancy" of the paper, independent of any camera.
"""
from __future__ import annotations

import cv2
import numpy as np

from cell.bin import BinSpec
from cell.part_model import PartModel
from cell.se3 import transform_points

CELL_M = 0.002


def footprint_mask(spec: BinSpec, parts: list[tuple[PartModel, np.ndarray]], cell_m: float = CELL_M) -> np.ndarray:
    """(rows, cols) uint8 mask over the inner floor; 1 where a part lies above. Rows run along x.

    ``parts`` holds (model, T_bin_part) pairs.
    """
    rows = int(round(spec.inner_length_m / cell_m))
    cols = int(round(spec.inner_width_m / cell_m))
    mask = np.zeros((rows, cols), np.uint8)
    origin = np.array([-spec.inner_length_m / 2, -spec.inner_width_m / 2])
    for model, T in parts:
        for piece in model.pieces:
            xy = transform_points(T, piece.vertices)[:, :2]
            rc = (xy - origin) / cell_m - 0.5  # cell (i, j) has its centre at (i, j)
            hull = cv2.convexHull(rc[:, ::-1].astype(np.float32))[:, 0].astype(np.float64)  # (col, row)
            inner = _shrink_convex(hull, 0.5)
            if inner is not None:
                cv2.fillConvexPoly(mask, np.round(inner * 16).astype(np.int32), 1, shift=4)
    return mask


def _shrink_convex(poly: np.ndarray, d: float) -> np.ndarray | None:
    """Offset a convex (K, 2) polygon inward by ``d``; None if it vanishes.

    OpenCV fills every pixel the outline touches; shrinking by half a pixel makes the fill count
    the cells whose centres lie inside, so areas come out unbiased.
    """
    K = len(poly)
    if K < 3:
        return None
    nxt = np.r_[1:K, 0]  # the next vertex (what np.roll(., -1) gives), by index: roll is slow
    prev = np.r_[K - 1, 0:K - 1]  # the edge before each vertex
    area2 = np.sum(poly[:, 0] * poly[nxt, 1] - poly[nxt, 0] * poly[:, 1])
    sign = 1.0 if area2 > 0 else -1.0
    edges = poly[nxt] - poly
    normals = sign * np.column_stack([edges[:, 1], -edges[:, 0]]) / np.maximum(np.linalg.norm(edges, axis=1), 1e-12)[:, None]
    # inward normal is -normals; each edge line moves by d inward: n . x = n . p - d
    n = -normals
    c = np.sum(n * poly, axis=1) + d
    A = np.stack([n[prev], n], axis=1)  # (K, 2, 2): the two offset lines meeting at each vertex
    ok = np.abs(np.linalg.det(A)) >= 1e-12
    if ok.sum() < 3:
        return None
    out = np.linalg.solve(A[ok], np.stack([c[prev], c], axis=1)[ok][..., None])[..., 0]
    nxt = np.r_[1:len(out), 0]
    area_out = np.sum(out[:, 0] * out[nxt, 1] - out[nxt, 0] * out[:, 1])
    return out if np.sign(area_out) == np.sign(area2) and abs(area_out) > 1e-9 else None


def occupancy(spec: BinSpec, parts: list[tuple[PartModel, np.ndarray]], cell_m: float = CELL_M) -> float:
    """Share of the inner floor area covered from above, in [0, 1]."""
    return float(footprint_mask(spec, parts, cell_m).mean())


def mean_footprint_m2(model: PartModel, rng: np.random.Generator, samples: int = 16) -> float:
    """Mean area covered by one part lying in a random orientation (for fill-ratio planning)."""
    from scipy.spatial.transform import Rotation

    probe = BinSpec(inner_length_m=2 * model.diameter_m + 0.01, inner_width_m=2 * model.diameter_m + 0.01)
    areas = []
    for R in Rotation.random(samples, random_state=rng).as_matrix():
        T = np.eye(4)
        T[:3, :3] = R
        areas.append(occupancy(probe, [(model, T)], cell_m=0.001) * probe.floor_area_m2)
    return float(np.mean(areas))
