"""Candidate crops: the observed points inside an oriented box around each coarse pose, vectorised.

All candidates of a scene are cropped in one pass: points (N, 3) and poses (B, 4, 4) give (B, K)
indices into the cloud, a (B, K) validity mask and the (B, K, 3) points in each candidate's frame.
"""
from __future__ import annotations

import dataclasses

import torch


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
    return torch.einsum("bji,bnj->bni", R, points_cam[None] - t[:, None])


def crop_points(points_cam: torch.Tensor, T_cam_part: torch.Tensor, half_extent_m: torch.Tensor, k: int,
                margin_m: float = 0.01, generator: torch.Generator | None = None) -> Crops:
    """Up to ``k`` random observed points per candidate inside its box |p_local| <= half_extent + margin.

    points_cam (N, 3); T_cam_part (B, 4, 4); half_extent_m (B, 3), the model's half extents.
    """
    local = to_local(points_cam, T_cam_part)
    inside = (local.abs() <= (half_extent_m[:, None] + margin_m)).all(dim=-1)  # (B, N)
    key = torch.rand(inside.shape, generator=generator, dtype=points_cam.dtype)
    key = torch.where(inside, key, torch.full_like(key, -1.0))
    kk = min(k, points_cam.shape[0])
    top, index = torch.topk(key, kk, dim=1)
    valid = top >= 0
    pts = torch.gather(local, 1, index[..., None].expand(-1, -1, 3)) * valid[..., None]
    if kk < k:  # fewer cloud points than k: pad
        pad = k - kk
        index = torch.cat([index, index.new_zeros(index.shape[0], pad)], 1)
        valid = torch.cat([valid, valid.new_zeros(valid.shape[0], pad)], 1)
        pts = torch.cat([pts, pts.new_zeros(pts.shape[0], pad, 3)], 1)
    return Crops(index, valid, pts)
