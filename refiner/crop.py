"""Candidate crops: the observed points inside an oriented box around each coarse pose, vectorised.

All candidates of a scene are cropped together: points (N, 3) and poses (B, 4, 4) give (B, K)
indices into the cloud, a (B, K) validity mask and the (B, K, 3) points in each candidate's frame.
A KD-tree of the cloud (scipy's cKDTree, built once per observation) finds each box's neighbourhood.
"""
from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import torch
from scipy.spatial import cKDTree


def cloud_tree(points: np.ndarray) -> cKDTree:
    """KD-tree of a cloud (N, D) for exact ball and nearest queries: sliding-midpoint splits, which
    build in about half the time of the default median splits and answer the same queries."""
    return cKDTree(points, balanced_tree=False, compact_nodes=False)


@dataclasses.dataclass(frozen=True)
class Crops:
    """K observed points per candidate, in the candidate (part) frame."""

    index: torch.Tensor
    """(B, K) long indices into the cloud (arbitrary where not valid)."""
    valid: torch.Tensor
    """(B, K) bool."""
    points_local: torch.Tensor
    """(B, K, 3) metres, candidate frame; zero where not valid."""


def crop_points(points_cam: torch.Tensor, T_cam_part: torch.Tensor, half_extent_m: torch.Tensor, k: int,
                margin_m: float = 0.01, generator: torch.Generator | None = None, tree: cKDTree | None = None) -> Crops:
    """Up to ``k`` random observed points per candidate inside its box |p_local| <= half_extent + margin.

    points_cam (N, 3); T_cam_part (B, 4, 4); half_extent_m (B, 3), the model's half extents; ``tree``
    a KD-tree of ``points_cam`` (built here when not given; pass it to crop one cloud many times).
    Only the points in the ball around each box are transformed, all balls in one product, so the
    cost follows the crops' size, not B x N. A candidate with more than ``k`` points in its box
    keeps a random ``k`` of them (one ``randperm`` per such candidate, in candidate order).
    """
    B = T_cam_part.shape[0]
    box = half_extent_m + margin_m
    index = torch.zeros(B, k, dtype=torch.long)
    valid = torch.zeros(B, k, dtype=torch.bool)
    pts = torch.zeros(B, k, 3, dtype=points_cam.dtype)
    if B == 0:
        return Crops(index, valid, pts)
    if tree is None:
        tree = cloud_tree(points_cam.double().numpy())
    near = tree.query_ball_point(T_cam_part[:, :3, 3].double().numpy(),
                                 box.norm(dim=1).double().numpy() + 1e-9, return_sorted=True)
    sizes = np.fromiter((len(c) for c in near), np.int64, B)
    flat = torch.from_numpy(np.fromiter(itertools.chain.from_iterable(near), np.int64, int(sizes.sum())))
    owner = torch.from_numpy(np.repeat(np.arange(B), sizes))
    R = T_cam_part[:, :3, :3].contiguous().index_select(0, owner)
    t = T_cam_part[:, :3, 3].contiguous().index_select(0, owner)
    local = torch.einsum("mi,mij->mj", points_cam.index_select(0, flat) - t, R)  # R^T (p - t), row-wise
    inside = (local.abs() <= box.index_select(0, owner)).all(dim=-1)
    flat, owner, local = flat[inside], owner[inside], local[inside]
    counts = np.bincount(owner.numpy(), minlength=B)
    starts = np.cumsum(counts) - counts
    kept = np.minimum(counts, k)
    out_starts = np.cumsum(kept) - kept
    rows = np.repeat(np.arange(B), kept)
    cols = np.arange(int(kept.sum())) - np.repeat(out_starts, kept)
    src = np.repeat(starts, kept) + cols
    for b in np.flatnonzero(counts > k):  # in candidate order: the generator's draws are the crops'
        src[out_starts[b]:out_starts[b] + k] = starts[b] + torch.randperm(int(counts[b]), generator=generator)[:k].numpy()
    rows, cols, src = torch.from_numpy(rows), torch.from_numpy(cols), torch.from_numpy(src)
    index[rows, cols], valid[rows, cols], pts[rows, cols] = flat[src], True, local[src]
    return Crops(index, valid, pts)
