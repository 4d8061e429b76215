"""Convex pieces from which procedural parts are built.

Every function returns a list of convex ``trimesh.Trimesh`` pieces in metres. A part is the union
of its pieces (watertight, see :mod:`cell.part_catalog`), and the pieces themselves are its
collision geometry, so the convex decomposition is known from construction and needs no coacd.
"""
from __future__ import annotations

import numpy as np
import trimesh

from cell.se3 import make_T

SECTIONS = 16
"""Facets of a full circle; a 16-gon deviates from the circle by under 2 % of its radius."""


def _hull(points: np.ndarray) -> trimesh.Trimesh:
    return trimesh.convex.convex_hull(np.asarray(points, float))


def box(extents_m, center_m=(0.0, 0.0, 0.0), T: np.ndarray | None = None) -> list[trimesh.Trimesh]:
    """An axis-aligned box of ``extents_m`` (3,) centred at ``center_m``, optionally moved by ``T``."""
    m = trimesh.creation.box(extents=extents_m)
    m.apply_translation(center_m)
    if T is not None:
        m.apply_transform(T)
    return [m]


def cylinder(radius_m: float, height_m: float, center_m=(0.0, 0.0, 0.0), axis: str = "z",
             sections: int = SECTIONS) -> list[trimesh.Trimesh]:
    """A solid cylinder along ``axis`` ('x', 'y' or 'z') centred at ``center_m``."""
    m = trimesh.creation.cylinder(radius=radius_m, height=height_m, sections=sections)
    m.apply_transform(_axis_T(axis))
    m.apply_translation(center_m)
    return [m]


def prism(polygon_xy_m: np.ndarray, height_m: float, z0_m: float = 0.0) -> list[trimesh.Trimesh]:
    """A convex prism from a convex (K, 2) polygon, spanning z in [z0, z0 + height]."""
    poly = np.asarray(polygon_xy_m, float)
    lo = np.column_stack([poly, np.full(len(poly), z0_m)])
    hi = np.column_stack([poly, np.full(len(poly), z0_m + height_m)])
    return [_hull(np.vstack([lo, hi]))]


def annulus(r_in_m: float, r_out_m: float, height_m: float, z0_m: float | None = None,
            angle_start_rad: float = 0.0, angle_span_rad: float = 2 * np.pi,
            sections: int = SECTIONS, axis: str = "z", center_m=(0.0, 0.0, 0.0)) -> list[trimesh.Trimesh]:
    """A ring (or ring sector) around ``axis`` as convex wedge pieces, one per facet.

    ``z0_m`` is the bottom along the axis; None centres the ring on ``center_m``.
    """
    n = max(1, int(round(sections * angle_span_rad / (2 * np.pi))))
    z0 = -height_m / 2 if z0_m is None else z0_m
    angles = angle_start_rad + np.linspace(0.0, angle_span_rad, n + 1)
    unit = np.column_stack([np.cos(angles), np.sin(angles)])
    if np.isclose(angle_span_rad, 2 * np.pi):
        unit[-1] = unit[0]  # close the ring exactly, or neighbouring wedges share no vertices
    T = _axis_T(axis)
    T[:3, 3] = center_m
    pieces = []
    for k in range(n):
        c = unit[k:k + 2]
        poly = np.vstack([r_in_m * c, r_out_m * c[::-1]])
        piece = prism(poly, height_m, z0)[0]
        piece.apply_transform(T)
        pieces.append(piece)
    return pieces


def regular_polygon_ring(n_sides: int, apothem_in_m: float, apothem_out_m: float, height_m: float,
                         z0_m: float = 0.0) -> list[trimesh.Trimesh]:
    """Walls of a regular ``n_sides`` polygon tube, one convex trapezoid prism per side.

    The first side's outward normal points along +x.
    """
    half = np.pi / n_sides
    pieces = []
    for k in range(n_sides):
        mid = 2 * np.pi * k / n_sides
        corners = []
        for r_apo in (apothem_in_m, apothem_out_m):
            r_v = r_apo / np.cos(half)
            corners += [[r_v * np.cos(mid - half), r_v * np.sin(mid - half)],
                        [r_v * np.cos(mid + half), r_v * np.sin(mid + half)]]
        pieces += prism(np.array(corners), height_m, z0_m)
    return pieces


def regular_polygon(n_sides: int, apothem_m: float) -> np.ndarray:
    """(n, 2) vertices of a regular polygon whose first side's outward normal is +x."""
    half = np.pi / n_sides
    r_v = apothem_m / np.cos(half)
    a = 2 * np.pi * np.arange(n_sides) / n_sides - half
    return np.column_stack([r_v * np.cos(a), r_v * np.sin(a)])


def tilted_bar(p0_xy_m, p1_xy_m, width_m: float, height_m: float) -> list[trimesh.Trimesh]:
    """A bar of rectangular section from ``p0`` to ``p1`` in the xy-plane, centred on z = 0."""
    p0, p1 = np.asarray(p0_xy_m, float), np.asarray(p1_xy_m, float)
    d = p1 - p0
    length = float(np.linalg.norm(d))
    ang = np.arctan2(d[1], d[0])
    c, s = np.cos(ang), np.sin(ang)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    mid = (p0 + p1) / 2
    return box([length + width_m, width_m, height_m], T=make_T(R, [mid[0], mid[1], 0.0]))


def _axis_T(axis: str) -> np.ndarray:
    """Transform that turns a z-aligned primitive to lie along ``axis``."""
    if axis == "z":
        return np.eye(4)
    if axis == "x":
        return make_T(np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]))
    if axis == "y":
        return make_T(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]))
    raise ValueError(f"axis must be 'x', 'y' or 'z', not {axis!r}")
