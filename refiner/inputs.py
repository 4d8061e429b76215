"""From one scene's observation and its candidates to the refiners' batched inputs.

A :class:`SceneObservation` is the observed cloud (camera frame) with normals, confidence and colour,
plus the bin's pose and size. :func:`candidate_batch` crops it around every candidate and gathers
the model points, giving :class:`refiner.features.CandidateInputs` and the bin-context vectors.
"""
from __future__ import annotations

import dataclasses
import functools

import numpy as np
import torch
from scipy.spatial import cKDTree

from cell.bin import ZONES, BinSpec, wall_distances_m, zone_of
from refiner.crop import cloud_tree, crop_points
from refiner.features import CandidateInputs

CROP_POINTS = 128
"""Observed points per candidate crop."""
MODEL_POINTS = 256
"""Model points per candidate, taken evenly from the model's surface samples that face the camera at
the candidate pose (an observed point can only lie on those): twice the density of 512 points
over the whole surface, at the cost of 256."""
LOSS_POINTS = 128
"""Model points over the whole surface for the training loss's ADD-S."""
CONTEXT_FEATURES = 12
"""wall distances (4), height above floor, camera distance, local occupancy, zone one-hot (5)."""
OUTSIDE_SEGMENT = 0.05
"""A cropped point outside the candidate's segment keeps this share of its confidence: the segment
says whose points they are, and a segmenter's boundary errors make it a strong hint, not a cut."""


@dataclasses.dataclass(frozen=True)
class SceneObservation:
    points_cam: np.ndarray
    """(N, 3) metres."""
    normals_cam: np.ndarray
    """(N, 3) unit normals (zero where unknown)."""
    confidence: np.ndarray
    """(N,) in [0, 1]."""
    rgb: np.ndarray
    """(N, 3) uint8."""
    T_cam_bin: np.ndarray
    """(4, 4) pose of the bin frame (inner floor centre) in the camera frame."""
    bin_size_m: tuple
    """(inner length, inner width, depth)."""
    pixels: np.ndarray | None = None
    """(N, 2) image (row, col) of each point, when known."""

    @functools.cached_property
    def tree_cam(self) -> cKDTree:
        """KD-tree of ``points_cam`` (built on first use, shared by every crop of this observation)."""
        return cloud_tree(np.asarray(self.points_cam, float))

    @functools.cached_property
    def floor_trees_xy(self) -> tuple[cKDTree, cKDTree]:
        """2-D KD-trees over the bin-frame (x, y) of all points and of those above the floor (> 5 mm)."""
        T_bin_cam = np.linalg.inv(self.T_cam_bin)
        p_bin = (T_bin_cam[:3, :3] @ np.asarray(self.points_cam, float).T).T + T_bin_cam[:3, 3]
        return cloud_tree(p_bin[:, :2]), cloud_tree(p_bin[p_bin[:, 2] > 0.005, :2])


def bin_context(obs: SceneObservation, T_cam_part: np.ndarray, radius_m: float = 0.05) -> np.ndarray:
    """(B, CONTEXT_FEATURES) context per candidate: where it sits in the bin and how crowded it is."""
    L, W, D = obs.bin_size_m
    T_bin_cam = np.linalg.inv(obs.T_cam_bin)
    c_bin = (T_bin_cam[:3, :3] @ T_cam_part[:, :3, 3].T).T + T_bin_cam[:3, 3]
    spec = BinSpec(inner_length_m=L, inner_width_m=W, depth_m=D)
    walls = wall_distances_m(spec, c_bin) / np.array([L, L, W, W])
    height = c_bin[:, 2:3] / D
    cam_dist = np.linalg.norm(T_cam_part[:, :3, 3], axis=1, keepdims=True)
    all_xy, raised_xy = obs.floor_trees_xy
    near = all_xy.query_ball_point(c_bin[:, :2], radius_m, return_length=True)
    occupied = raised_xy.query_ball_point(c_bin[:, :2], radius_m, return_length=True)
    occ = (np.asarray(occupied, float) / np.maximum(near, 1)).reshape(-1, 1)
    onehot = np.eye(len(ZONES))[[ZONES.index(z) for z in zone_of(spec, c_bin)]].reshape(-1, len(ZONES))
    return np.hstack([walls, height, cam_dist, occ, onehot]).astype(np.float32)


def even_subset(index: np.ndarray, n: int) -> np.ndarray:
    """``n`` entries of ``index`` spread evenly over it (all of them, in order, when it has at most n)."""
    return index if len(index) <= n else index[np.linspace(0, len(index) - 1, n).astype(int)]


def seen_model_points_batch(models: list, camera_local: np.ndarray, q: int) -> tuple[np.ndarray, np.ndarray]:
    """(points (B, q, 3), normals (B, q, 3)) of each of ``models`` (B) for its camera
    ``camera_local`` (B, 3), part frame: evenly among the surface samples facing it, filled up with
    the others when fewer face it (fewer than q when a model has fewer samples); the facing test
    runs once for all candidates of a part."""
    sel: list = [None] * len(models)
    groups: dict[int, list[int]] = {}
    for b, m in enumerate(models):
        groups.setdefault(id(m), []).append(b)
    for rows in groups.values():
        m = models[rows[0]]
        d = (camera_local[rows][:, None, :] - m.points_m[None]) * m.normals[None]
        facing = d[..., 0] + d[..., 1] + d[..., 2] > 0  # numpy's sum over a length-3 axis, written out
        for b, f in zip(rows, facing):
            s = even_subset(np.flatnonzero(f), q)
            if len(s) < q:
                s = np.concatenate([s, even_subset(np.flatnonzero(~f), q - len(s))])
            sel[b] = s
    if not models:
        return np.zeros((0, q, 3)), np.zeros((0, q, 3))
    return (np.stack([m.points_m[s] for m, s in zip(models, sel)]),
            np.stack([m.normals[s] for m, s in zip(models, sel)]))


def loss_points(m) -> np.ndarray:
    """(LOSS_POINTS, 3) model points spread over the whole surface (for ADD-S)."""
    return m.points_m[even_subset(np.arange(len(m.points_m)), LOSS_POINTS)]


def in_segment(obs: SceneObservation, mask: np.ndarray, index: np.ndarray | None = None) -> np.ndarray:
    """(N,) bool: which cloud points (or the points ``index`` (...) of it) lie in the (H, W) image mask."""
    if obs.pixels is None:
        raise ValueError("segments need the image pixel of every cloud point (SceneObservation.pixels)")
    px = obs.pixels if index is None else obs.pixels[index]
    return mask[px[..., 0], px[..., 1]]


def segment_weights(obs: SceneObservation, index: np.ndarray, segments) -> np.ndarray:
    """(B, K) weights of the cropped points ``index`` (B, K): 1 inside candidate b's segment
    (``segments[b]``, an (H, W) bool mask) or when it has none (None), OUTSIDE_SEGMENT elsewhere."""
    w = np.ones(index.shape, np.float32)
    for b, mask in enumerate(segments):
        if mask is not None:
            w[b] = np.where(in_segment(obs, mask, index[b]), 1.0, OUTSIDE_SEGMENT)
    return w


def candidate_batch(obs: SceneObservation, T_cam_part: np.ndarray, models, k: int = CROP_POINTS, q: int = MODEL_POINTS,
                    seed: int = 0, with_context: bool = True, segments=None) -> tuple[CandidateInputs, torch.Tensor]:
    """(CandidateInputs, context (B, CONTEXT_FEATURES)) for candidates (B, 4, 4) of ``models`` (B list);
    ``with_context=False`` leaves the context zero (for a pass that needs only the correspondences).
    ``segments`` (B list of (H, W) bool masks or None): the image segment each candidate was
    proposed from; points outside it keep OUTSIDE_SEGMENT of their confidence."""
    gen = torch.Generator().manual_seed(seed)
    T = torch.as_tensor(T_cam_part, dtype=torch.float32)
    pts = torch.as_tensor(obs.points_cam, dtype=torch.float32)
    half = torch.tensor(np.array([m.half_extent_m for m in models]).reshape(-1, 3), dtype=torch.float32)
    crops = crop_points(pts, T, half, k, generator=gen, tree=obs.tree_cam)
    R = T[:, :3, :3]
    idx = crops.index
    nrm_cam = torch.as_tensor(obs.normals_cam, dtype=torch.float32)[idx]  # (B, K, 3)
    normals = torch.einsum("bji,bkj->bki", R, nrm_cam) * crops.valid[..., None]
    conf = torch.as_tensor(obs.confidence, dtype=torch.float32)[idx] * crops.valid
    if segments is not None:
        conf = conf * torch.from_numpy(segment_weights(obs, idx.numpy(), segments))
    rgb = torch.as_tensor(obs.rgb, dtype=torch.float32)[idx] / 255.0
    cam_local = -torch.einsum("bji,bj->bi", R, T[:, :3, 3])
    seen_points, seen_normals = seen_model_points_batch(models, cam_local.double().numpy(), q)
    inputs = CandidateInputs(
        points=crops.points_local, valid=crops.valid, normals=normals, confidence=conf, rgb=rgb,
        model_points=torch.tensor(seen_points, dtype=torch.float32),
        model_normals=torch.tensor(seen_normals, dtype=torch.float32),
        radius_m=torch.tensor([m.diameter_m / 2 for m in models], dtype=torch.float32), camera_local=cam_local)
    if not with_context:
        return inputs, torch.zeros(len(models), CONTEXT_FEATURES)
    return inputs, torch.from_numpy(bin_context(obs, np.asarray(T_cam_part)))
