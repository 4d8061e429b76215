"""Candidate crops: the observed points inside an oriented box around each coarse pose, vectorised.

All candidates of a scene are cropped together: points (N, 3) and poses (B, 4, 4) give (B, K)
indices into the cloud, a (B, K) validity mask and the (B, K, 3) points in each candidate's frame.
A KD-tree of the cloud (scipy's cKDTree, built once per observation) finds each box's neighbourhood.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import torch
from scipy.spatial import cKDTree


@dataclasses.dataclass(frozen=True)
class Crops:
    """K observed points per candidate, in the candidate (part) frame."""

    index: torch.Tensor
    """(B, K) long indices into the cloud (arbitrary where not valid)."""
    valid: torch.Tensor
    """(B, K) bool."""
    points_local: torch.Tensor
    """(B, K, 3) metres, candidate frame; zero where not valid."""


def to_local(points_cam: torch.Tensor, T_cam_part: torch.Tensor) -> torch.Tensor:
    """(B, N, 3) points expressed in each candidate frame: R^T (p - t)."""
    R, t = T_cam_part[:, :3, :3], T_cam_part[:, :3, 3]
    return (points_cam[None] - t[:, None]) @ R  # row vectors: (p - t) R = (R^T (p - t))^T


def crop_points(points_cam: torch.Tensor, T_cam_part: torch.Tensor, half_extent_m: torch.Tensor, k: int,
                margin_m: float = 0.01, generator: torch.Generator | None = None, tree: cKDTree | None = None) -> Crops:
    """Up to ``k`` random observed points per candidate inside its box |p_local| <= half_extent + margin.

    points_cam (N, 3); T_cam_part (B, 4, 4); half_extent_m (B, 3), the model's half extents; ``tree``
    a KD-tree of ``points_cam`` (built here when not given; pass it to crop one cloud many times).
    Only the points in the ball around each box are transformed, so the cost follows the crops'
    size, not B x N (a flat vectorised version over all candidates measured no faster).
    """
    B = T_cam_part.shape[0]
    box = half_extent_m + margin_m
    if tree is None:
        tree = cKDTree(points_cam.double().numpy())
    near = tree.query_ball_point(T_cam_part[:, :3, 3].double().numpy(), box.norm(dim=1).double().numpy() + 1e-9,
                                 return_sorted=True) if B else []
    index = torch.zeros(B, k, dtype=torch.long)
    valid = torch.zeros(B, k, dtype=torch.bool)
    pts = torch.zeros(B, k, 3, dtype=points_cam.dtype)
    for b, cand in enumerate(near):
        cand = torch.from_numpy(np.asarray(cand, dtype=np.int64))
        local = to_local(points_cam[cand], T_cam_part[b:b + 1])[0]
        inside = (local.abs() <= box[b]).all(dim=-1)
        sel, loc = cand[inside], local[inside]
        if len(sel) > k:
            keep = torch.randperm(len(sel), generator=generator)[:k]
            sel, loc = sel[keep], loc[keep]
        n = len(sel)
        index[b, :n], valid[b, :n], pts[b, :n] = sel, True, loc
    return Crops(index, valid, pts)
