"""From one scene's observation and its candidates to the refiners' batched inputs.

A :class:`SceneObservation` is the observed cloud (camera frame) with normals, confidence and colour,
plus the bin's pose and size. :func:`candidate_batch` crops it around every candidate and gathers
the model points, giving :class:`refiner.features.CandidateInputs` and the bin-context vectors.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import torch

from cell.bin import ZONES, BinSpec, wall_distances_m, zone_of
from refiner.crop import crop_points
from refiner.features import CandidateInputs

CONTEXT_FEATURES = 12
"""wall distances (4), height above floor, camera distance, local occupancy, zone one-hot (5)."""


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


def bin_context(obs: SceneObservation, T_cam_part: np.ndarray, radius_m: float = 0.05) -> np.ndarray:
    """(B, CONTEXT_FEATURES) context per candidate: where it sits in the bin and how crowded it is."""
    L, W, D = obs.bin_size_m
    T_bin_cam = np.linalg.inv(obs.T_cam_bin)
    c_bin = (T_bin_cam[:3, :3] @ T_cam_part[:, :3, 3].T).T + T_bin_cam[:3, 3]
    spec = BinSpec(inner_length_m=L, inner_width_m=W, depth_m=D)
    walls = wall_distances_m(spec, c_bin) / np.array([L, L, W, W])
    height = c_bin[:, 2:3] / D
    cam_dist = np.linalg.norm(T_cam_part[:, :3, 3], axis=1, keepdims=True)
    p_bin = (T_bin_cam[:3, :3] @ obs.points_cam.T).T + T_bin_cam[:3, 3]
    d_xy = np.linalg.norm(p_bin[None, :, :2] - c_bin[:, None, :2], axis=-1)
    near = d_xy < radius_m
    occupied = near & (p_bin[None, :, 2] > 0.005)
    occ = occupied.sum(1, keepdims=True) / np.maximum(near.sum(1, keepdims=True), 1)
    onehot = np.eye(len(ZONES))[[ZONES.index(z) for z in zone_of(spec, c_bin)]].reshape(-1, len(ZONES))
    return np.hstack([walls, height, cam_dist, occ, onehot]).astype(np.float32)


def candidate_batch(obs: SceneObservation, T_cam_part: np.ndarray, models, k: int = 128, q: int = 128,
                    seed: int = 0) -> tuple[CandidateInputs, torch.Tensor]:
    """(CandidateInputs, context (B, CONTEXT_FEATURES)) for candidates (B, 4, 4) of ``models`` (B list)."""
    gen = torch.Generator().manual_seed(seed)
    T = torch.as_tensor(T_cam_part, dtype=torch.float32)
    pts = torch.as_tensor(obs.points_cam, dtype=torch.float32)
    half = torch.tensor(np.array([np.ptp(m.points_m, axis=0) / 2 for m in models]), dtype=torch.float32)
    crops = crop_points(pts, T, half, k, generator=gen)
    R = T[:, :3, :3]
    idx = crops.index
    nrm_cam = torch.as_tensor(obs.normals_cam, dtype=torch.float32)[idx]  # (B, K, 3)
    normals = torch.einsum("bji,bkj->bki", R, nrm_cam) * crops.valid[..., None]
    conf = torch.as_tensor(obs.confidence, dtype=torch.float32)[idx] * crops.valid
    rgb = torch.as_tensor(obs.rgb, dtype=torch.float32)[idx] / 255.0
    mq, mn = [], []
    for m in models:
        sel = np.linspace(0, len(m.points_m) - 1, q).astype(int)
        mq.append(m.points_m[sel])
        mn.append(m.normals[sel])
    cam_local = -torch.einsum("bji,bj->bi", R, T[:, :3, 3])
    inputs = CandidateInputs(
        points=crops.points_local, valid=crops.valid, normals=normals, confidence=conf, rgb=rgb,
        model_points=torch.tensor(np.array(mq), dtype=torch.float32),
        model_normals=torch.tensor(np.array(mn), dtype=torch.float32),
        radius_m=torch.tensor([m.diameter_m / 2 for m in models], dtype=torch.float32), camera_local=cam_local)
    return inputs, torch.from_numpy(bin_context(obs, np.asarray(T_cam_part)))
