"""The bin (five static boxes), its five named zones, and the tray beside it.

Bin frame: origin at the centre of the inner floor surface, z up, x from the front (the robot side)
to the rear, y to the left as seen from the robot. World = bin frame translated by
``BinSpec.center_world_m`` (the robot base is at the world origin, facing +x).

Zones partition the inner floor (and everything above it):
``center``: |x| <= L/4 and |y| <= W/4 (a quarter of the floor); outside it, by the signs of x and y,
``front_left`` (x < 0, y >= 0), ``front_right`` (x < 0, y < 0), ``rear_left`` (x >= 0, y >= 0) and
``rear_right`` (x >= 0, y < 0), each 3/16 of the floor.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from cell.se3 import make_T
from cell.world import World

ZONES = ("center", "front_left", "front_right", "rear_left", "rear_right")


@dataclasses.dataclass(frozen=True)
class BinSpec:
    """Bin geometry, metres."""

    inner_length_m: float = 0.32
    """Inner size along x (front to rear)."""
    inner_width_m: float = 0.24
    """Inner size along y."""
    depth_m: float = 0.20
    """Inner wall height above the floor (the bin depth, 0.08-0.36 m)."""
    wall_thickness_m: float = 0.01
    """Thickness of walls and floor."""
    center_world_m: tuple = (0.42, 0.0, 0.0)
    """World position of the inner floor centre."""
    tray_offset_m: tuple = (0.0, 0.30, 0.0)
    """Tray inner-floor centre relative to the bin's, metres (world axes)."""
    tray_inner_m: tuple = (0.20, 0.16, 0.04)
    """Tray inner length, width and wall height."""

    @property
    def T_world_bin(self) -> np.ndarray:
        """4x4 pose of the bin frame in the world."""
        return make_T(t=np.asarray(self.center_world_m, float))

    @property
    def T_world_tray(self) -> np.ndarray:
        """4x4 pose of the tray frame (inner floor centre) in the world."""
        return make_T(t=np.asarray(self.center_world_m, float) + np.asarray(self.tray_offset_m, float))

    @property
    def floor_area_m2(self) -> float:
        return self.inner_length_m * self.inner_width_m


def zone_of(spec: BinSpec, p_bin_m: np.ndarray) -> np.ndarray:
    """Zone names of (N, 3) or (N, 2) points in the bin frame, as an (N,) array of str."""
    p = np.atleast_2d(p_bin_m)
    x, y = p[:, 0], p[:, 1]
    center = (np.abs(x) <= spec.inner_length_m / 4) & (np.abs(y) <= spec.inner_width_m / 4)
    front, left = x < 0, y >= 0
    out = np.where(front, np.where(left, "front_left", "front_right"), np.where(left, "rear_left", "rear_right"))
    return np.where(center, "center", out).astype(object)


def inside_inner_volume(spec: BinSpec, p_bin_m: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
    """(N,) bool: points within the inner box of the bin (floor to wall top), grown by ``margin_m``."""
    p = np.atleast_2d(p_bin_m)
    return ((np.abs(p[:, 0]) <= spec.inner_length_m / 2 + margin_m)
            & (np.abs(p[:, 1]) <= spec.inner_width_m / 2 + margin_m)
            & (p[:, 2] >= -margin_m) & (p[:, 2] <= spec.depth_m + margin_m))


def wall_distances_m(spec: BinSpec, p_bin_m: np.ndarray) -> np.ndarray:
    """(N, 4) distances of points to the front, rear, right and left inner walls, metres."""
    p = np.atleast_2d(p_bin_m)
    L2, W2 = spec.inner_length_m / 2, spec.inner_width_m / 2
    return np.column_stack([p[:, 0] + L2, L2 - p[:, 0], p[:, 1] + W2, W2 - p[:, 1]])


def _open_box_boxes(length, width, height, t):
    """(half_extents, centre) of floor and four walls of an open box whose inner floor is at z = 0."""
    return [
        ((length / 2 + t, width / 2 + t, t / 2), (0.0, 0.0, -t / 2)),
        ((t / 2, width / 2 + t, height / 2), (-(length / 2 + t / 2), 0.0, height / 2)),
        ((t / 2, width / 2 + t, height / 2), (length / 2 + t / 2, 0.0, height / 2)),
        ((length / 2, t / 2, height / 2), (0.0, -(width / 2 + t / 2), height / 2)),
        ((length / 2, t / 2, height / 2), (0.0, width / 2 + t / 2, height / 2)),
    ]


def container_boxes_world(spec: BinSpec) -> list[tuple[np.ndarray, np.ndarray]]:
    """(half_extents, centre) in world metres of every slab of the bin and the tray (floor and walls)."""
    t = spec.wall_thickness_m
    out = []
    for size, T in ((( spec.inner_length_m, spec.inner_width_m, spec.depth_m), spec.T_world_bin),
                    (spec.tray_inner_m, spec.T_world_tray)):
        for half, c in _open_box_boxes(*size, t):
            out.append((np.array(half, float), T[:3, 3] + np.array(c, float)))
    return out


def _spawn_open_box(world: World, boxes, position, rgba) -> int:
    p = world.p
    half = [list(h) for h, _ in boxes]
    centres = [list(c) for _, c in boxes]
    col = p.createCollisionShapeArray([p.GEOM_BOX] * len(boxes), halfExtents=half, collisionFramePositions=centres)
    vis = p.createVisualShapeArray([p.GEOM_BOX] * len(boxes), halfExtents=half, visualFramePositions=centres,
                                   rgbaColors=[list(rgba)] * len(boxes))
    body = p.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=col, baseVisualShapeIndex=vis,
                             basePosition=list(position))
    world.set_dynamics_defaults(body)
    return body


@dataclasses.dataclass(frozen=True)
class BinBodies:
    """PyBullet ids of the bin and the tray."""

    bin_id: int
    tray_id: int


def spawn_bin(world: World, spec: BinSpec) -> BinBodies:
    """Create the static bin and tray bodies in the world."""
    t = spec.wall_thickness_m
    bin_id = _spawn_open_box(world, _open_box_boxes(spec.inner_length_m, spec.inner_width_m, spec.depth_m, t),
                             spec.center_world_m, (0.25, 0.35, 0.55, 1.0))
    tl, tw, th = spec.tray_inner_m
    tray_id = _spawn_open_box(world, _open_box_boxes(tl, tw, th, t), spec.T_world_tray[:3, 3],
                              (0.55, 0.55, 0.5, 1.0))
    return BinBodies(bin_id=bin_id, tray_id=tray_id)


def inside_tray(spec: BinSpec, p_world_m: np.ndarray) -> np.ndarray:
    """(N,) bool: world points above the tray's inner floor and within its walls (up to 5 cm above)."""
    p = np.atleast_2d(p_world_m) - spec.T_world_tray[:3, 3]
    tl, tw, th = spec.tray_inner_m
    return (np.abs(p[:, 0]) <= tl / 2) & (np.abs(p[:, 1]) <= tw / 2) & (p[:, 2] >= -0.005) & (p[:, 2] <= th + 0.05)
