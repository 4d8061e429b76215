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
    hulls = []
    for model, T in parts:
        for piece in model.pieces:
            xy = transform_points(T, piece.vertices)[:, :2]
            rc = (xy - origin) / cell_m - 0.5  # cell (i, j) has its centre at (i, j)
            hulls.append(cv2.convexHull(rc[:, ::-1].astype(np.float32))[:, 0].astype(np.float64))  # (col, row)
    for inner in _shrink_convex_all(hulls, 0.5):
        if inner is not None:
            cv2.fillConvexPoly(mask, np.round(inner * 16).astype(np.int32), 1, shift=4)
    return mask


def _shrink_convex(poly: np.ndarray, d: float) -> np.ndarray | None:
    """Offset a convex (K, 2) polygon inward by ``d``; None if it vanishes.

    OpenCV fills every pixel the outline touches; shrinking by half a pixel makes the fill count
    the cells whose centres lie inside, so areas come out unbiased.
    """
    return _shrink_convex_all([poly], d)[0]


def _shrink_convex_all(polys: list[np.ndarray], d: float) -> list[np.ndarray | None]:
    """:func:`_shrink_convex` of each convex (K_i, 2) polygon, all in one pass of array operations
    (a pile has hundreds of convex pieces; per polygon the calls cost more than the arithmetic)."""
    out: list[np.ndarray | None] = [None] * len(polys)
    use = [i for i, p in enumerate(polys) if len(p) >= 3]
    if not use:
        return out
    poly = np.concatenate([polys[i] for i in use])
    sizes = np.array([len(polys[i]) for i in use])
    nxt, prev, starts = _cyclic_neighbours(sizes)
    area2 = np.add.reduceat(poly[:, 0] * poly[nxt, 1] - poly[nxt, 0] * poly[:, 1], starts)
    sign = np.where(area2 > 0, 1.0, -1.0)
    edges = poly[nxt] - poly
    normals = np.repeat(sign, sizes)[:, None] * np.column_stack([edges[:, 1], -edges[:, 0]]) \
        / np.maximum(np.linalg.norm(edges, axis=1), 1e-12)[:, None]
    # inward normal is -normals; each edge line moves by d inward: n . x = n . p - d
    n = -normals
    c = np.sum(n * poly, axis=1) + d
    A = np.stack([n[prev], n], axis=1)  # (K, 2, 2): the two offset lines meeting at each vertex
    ok = np.abs(np.linalg.det(A)) >= 1e-12
    piece = np.repeat(np.arange(len(use)), sizes)
    corners_of = np.bincount(piece[ok], minlength=len(use))
    kept = np.flatnonzero(corners_of >= 3)
    ok &= (corners_of >= 3)[piece]
    if not len(kept):
        return out
    corners = np.linalg.solve(A[ok], np.stack([c[prev], c], axis=1)[ok][..., None])[..., 0]
    nxt2, _, starts2 = _cyclic_neighbours(corners_of[kept])
    area_out = np.add.reduceat(corners[:, 0] * corners[nxt2, 1] - corners[nxt2, 0] * corners[:, 1], starts2)
    for k, a_out, inner in zip(kept, area_out, np.split(corners, starts2[1:])):
        if np.sign(a_out) == np.sign(area2[k]) and abs(a_out) > 1e-9:
            out[use[k]] = inner
    return out


def _cyclic_neighbours(sizes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(next, previous, first) row indices of polygons of (P,) ``sizes`` vertices stacked in one
    array: each vertex's successor and predecessor within its own polygon, each polygon's first row."""
    starts = np.r_[0, np.cumsum(sizes)[:-1]]
    base = np.repeat(starts, sizes)
    local = np.arange(len(base)) - base
    size = np.repeat(sizes, sizes)
    return base + (local + 1) % size, base + (local - 1) % size, starts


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
