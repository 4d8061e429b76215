"""What the robot believes is around it, as FCL objects: the bin, the tray, a table under them, the
parts at their *estimated* poses, and the observed cloud as voxels wherever no estimate explains it.

One obstacle manager is built per target part (the target itself, and the cloud it explains, are
left out: the tool must touch it). FCL has no margin, so clearance comes from a distance query.
"""
from __future__ import annotations

import dataclasses
import functools

import fcl
import numpy as np
from scipy.spatial import cKDTree

from cell.bin import BinSpec, container_boxes_world, wall_distances_m
from cell.part_model import PartModel
from cell.se3 import inv_T, make_T, transform_points
from planner.robot_model import convex_geometry, set_pose

VOXEL_M = 0.008
"""Edge of a cloud voxel."""
EXPLAINED_M = 0.006
"""A cloud point within this distance of an estimated part's surface is explained by it."""
WALL_PAD_M = 0.005
"""The bin, tray and table are padded by this much: FCL has no margin, the arm tracks within a few mm."""
OWNED_M = 0.009
"""Unexplained points this close to an estimate without a segment may be its own (its pose is off):
they are left out of the obstacles when that estimate is the target. Larger radii hid neighbours
lying on the target."""
EDGE_OWNED_M = 0.004
"""The same for an estimate with a segment, for its own points the segment's eroded edge lost; the
points inside a segment belong to its estimate, whatever their distance."""
TABLE_TOP_M = -0.011
"""World z of the table top the bin and tray stand on (just under the bin floor slab)."""
RESTING_GAP_M = 0.004
"""Surfaces this close count as touching for :meth:`CollisionScene.resting_on` (the estimated
surfaces are sampled about 5 mm apart)."""
RETREAT_WALL_CLEAR_M = 0.01
"""A lift's back-out keeps the load this far from the bin walls (or no closer than it started)."""


@dataclasses.dataclass(frozen=True)
class EstimatedPart:
    """A part where the robot believes it is."""

    key: int
    """Candidate index (or any unique id)."""
    model: PartModel
    T_world_part: np.ndarray


def convex_object(vertices: np.ndarray, faces: np.ndarray, T_world: np.ndarray) -> fcl.CollisionObject:
    """An FCL convex object from a convex piece's vertices and triangles, placed at ``T_world``."""
    obj = fcl.CollisionObject(convex_geometry(vertices, faces))
    set_pose(obj, T_world)
    return obj


def _box_object(half: np.ndarray, centre: np.ndarray) -> fcl.CollisionObject:
    obj = fcl.CollisionObject(fcl.Box(*(2 * half)))
    set_pose(obj, make_T(t=centre))
    return obj


class CollisionScene:
    """Obstacles in the world frame, metres."""

    def __init__(self, spec: BinSpec, parts: list[EstimatedPart], cloud_world_m: np.ndarray | None = None,
                 cloud_segment: np.ndarray | None = None):
        """``cloud_segment`` (N,): the key of the estimate whose segment holds each cloud point, -1 for
        none (without it, points are assigned to estimates by distance alone)."""
        self.spec = spec
        pad = np.array([WALL_PAD_M, WALL_PAD_M, 0.0])  # walls grow sideways; floors stay where the parts lie
        self.static = [_box_object(h + pad, c) for h, c in container_boxes_world(spec)]
        self.static.append(_box_object(np.array([1.5, 1.5, 0.05]), np.array([0.0, 0.0, TABLE_TOP_M - 0.05])))
        self.parts = {e.key: e for e in parts}
        self.part_objects = {e.key: [convex_object(pc.vertices, pc.faces, e.T_world_part) for pc in e.model.pieces]
                             for e in parts}
        self._surface = {e.key: transform_points(e.T_world_part, e.model.sample_surface(400, np.random.default_rng(0)))
                         for e in parts}
        self.voxels_m, self.voxel_owner = self._unexplained_voxels(cloud_world_m, cloud_segment)
        self._managers: dict = {}  # the scene never changes: each manager is built once
        self._resting: dict[int, list[int]] = {}  # and each answer of resting_on found once

    def _unexplained_voxels(self, cloud: np.ndarray | None, segment: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """(V, 3) voxel centres of cloud points no estimate explains, and (V,) the key of the estimate
        the points may belong to (-1: none), so a target's own stray points can be skipped: the
        estimate whose segment holds them, else the nearest estimate within ``OWNED_M`` (no segment)
        or ``EDGE_OWNED_M`` (with a segment)."""
        if cloud is None or len(cloud) == 0:
            return np.zeros((0, 3)), np.zeros(0, int)
        segment = np.full(len(cloud), -1) if segment is None else np.asarray(segment, int)
        p_bin = transform_points(inv_T(self.spec.T_world_bin), cloud)
        s = self.spec
        inside = (np.abs(p_bin[:, 0]) < s.inner_length_m / 2 - 0.004) & (np.abs(p_bin[:, 1]) < s.inner_width_m / 2 - 0.004) \
            & (p_bin[:, 2] > 0.004)
        pts, seg = cloud[inside], segment[inside]
        keys = np.array(list(self._surface), int)
        if len(keys) and len(pts):
            surf = np.vstack([self._surface[k] for k in keys])
            owner = np.repeat(keys, [len(self._surface[k]) for k in keys])
            d, i = cKDTree(surf).query(pts)
            far = d > EXPLAINED_M
            pts, d, near, seg = pts[far], d[far], owner[i[far]], seg[far]
            segmented = np.isin(near, np.unique(segment[segment >= 0]))
            near = np.where(seg >= 0, seg, np.where(d < np.where(segmented, EDGE_OWNED_M, OWNED_M), near, -1))
        else:
            near = seg
        if not len(pts):
            return np.zeros((0, 3)), np.zeros(0, int)
        cells, idx = np.unique(np.floor(pts / VOXEL_M).astype(int), axis=0, return_index=True)
        return (cells + 0.5) * VOXEL_M, near[idx]

    @functools.cached_property
    def _voxel_objects(self) -> list[fcl.CollisionObject]:
        """One FCL box per voxel, built on first use and shared by every obstacle manager (static)."""
        return [_box_object(np.full(3, VOXEL_M / 2), c) for c in self.voxels_m]

    def obstacles(self, exclude_key: int | None = None, include_parts: bool = True,
                  include_static: bool = True, include_cloud: bool = True) -> fcl.DynamicAABBTreeCollisionManager:
        """A manager of every obstacle except part ``exclude_key`` and the voxels it explains
        (the ``include_*`` switches leave out the other parts, the bin with tray and table, or the
        cloud's voxels)."""
        key = ("obstacles", exclude_key, include_parts, include_static, include_cloud)
        if key not in self._managers:
            self._managers[key] = self._build_obstacles(exclude_key, include_parts, include_static, include_cloud)
        return self._managers[key]

    def _build_obstacles(self, exclude_key: int | None, include_parts: bool, include_static: bool,
                         include_cloud: bool) -> fcl.DynamicAABBTreeCollisionManager:
        objs = list(self.static) if include_static else []
        if include_parts:
            for k, o in self.part_objects.items():
                if k != exclude_key:
                    objs += o
        if include_cloud:
            objs += [o for o, owner in zip(self._voxel_objects, self.voxel_owner)
                     if exclude_key is None or owner != exclude_key]
        m = fcl.DynamicAABBTreeCollisionManager()
        m.registerObjects(objs)
        m.setup()
        return m

    def resting_on(self, key: int, gap_m: float = RESTING_GAP_M) -> list[int]:
        """Keys of the other estimated parts that lie on part ``key`` from above: their surface comes
        within ``gap_m`` of its surface only above its centre, and their own centre lies higher than
        every such contact (a part resting on or leaning against the top of ``key``, which a lift of
        ``key`` would carry or drag along; parts side by side on the floor touch it lower down).
        Estimated surfaces only (400 samples per part, world z up)."""
        if key not in self._resting:
            own, T_key = self._surface[key], self.parts[key].T_world_part
            tree = cKDTree(own)
            reach = float(np.max(np.linalg.norm(own - T_key[:3, 3], axis=1))) + gap_m
            out = []
            for k, e in self.parts.items():
                if k == key or np.linalg.norm(e.T_world_part[:3, 3] - T_key[:3, 3]) > reach + e.model.diameter_m / 2:
                    continue
                pts = self._surface[k]
                touch = pts[tree.query(pts, distance_upper_bound=gap_m)[0] <= gap_m]
                if len(touch) and touch[:, 2].min() > T_key[2, 3] and e.T_world_part[2, 3] > touch[:, 2].max():
                    out.append(k)
            self._resting[key] = out
        return self._resting[key]

    def target_manager(self, key: int) -> fcl.DynamicAABBTreeCollisionManager:
        """A manager holding only the estimated pieces of part ``key``."""
        if ("target", key) not in self._managers:
            m = fcl.DynamicAABBTreeCollisionManager()
            m.registerObjects(list(self.part_objects[key]))
            m.setup()
            self._managers[("target", key)] = m
        return self._managers[("target", key)]


def in_collision(a: fcl.DynamicAABBTreeCollisionManager, b: fcl.DynamicAABBTreeCollisionManager) -> bool:
    """Whether any object of manager ``a`` touches any of ``b``."""
    data = fcl.CollisionData()
    a.collide(b, data, fcl.defaultCollisionCallback)
    return bool(data.result.is_collision)


def object_in_collision(obj: fcl.CollisionObject, b: fcl.DynamicAABBTreeCollisionManager) -> bool:
    """Whether one object touches any object of manager ``b``."""
    data = fcl.CollisionData()
    b.collide(obj, data, fcl.defaultCollisionCallback)
    return bool(data.result.is_collision)


def clearance_m(a: fcl.DynamicAABBTreeCollisionManager, b: fcl.DynamicAABBTreeCollisionManager) -> float:
    """Smallest distance between the objects of ``a`` and ``b`` (<= 0 when touching)."""
    data = fcl.DistanceData()
    a.distance(b, data, fcl.defaultDistanceCallback)
    return float(data.result.min_distance)


def wall_safe_retreat_m(spec: BinSpec, load_world_m: np.ndarray, back_world: np.ndarray, longest_m: float,
                        clear_m: float = RETREAT_WALL_CLEAR_M) -> float:
    """How far a load's (N, 3) world points may move along the unit world direction ``back_world``:
    ``longest_m``, else half of it, else 0, the first that brings no point closer to the bin's inner
    walls than ``clear_m`` (or than it already was, where that is closer). Each wall distance is
    linear along the move, so its end is where it is smallest."""
    T_bin_world = np.linalg.inv(spec.T_world_bin)
    start = wall_distances_m(spec, transform_points(T_bin_world, load_world_m)).min()
    for d in (longest_m, longest_m / 2):
        end = wall_distances_m(spec, transform_points(T_bin_world, load_world_m + d * back_world)).min()
        if end >= min(start, clear_m):
            return d
    return 0.0
