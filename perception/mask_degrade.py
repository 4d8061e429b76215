"""Segmentation as real instance segmenters get it wrong: masks seeded from ground truth, degraded.

Failures, each at a rate from :class:`perception.proposals.DetectorParams`: boundary erosion, leakage
into the touching neighbour or the bin (structured outliers in the crop), merged instances (two
touching parts in one mask) and missed instances (always when barely visible).
"""
from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from perception.proposals import DetectorParams, GTInstance


@dataclasses.dataclass(frozen=True)
class Segment:
    """A detected instance mask."""

    gt_index: int
    """The instance it was seeded from."""
    mask: np.ndarray
    """(H, W) bool."""
    leaked: bool
    """It includes pixels of another instance or of the bin."""
    merged_with: int = -1
    """Index of the instance merged into it (-1: none)."""


def _disk(r: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def instance_map(gt: tuple[GTInstance, ...], shape) -> np.ndarray:
    """(H, W) int: index of the visible instance at each pixel, -1 elsewhere."""
    out = np.full(shape, -1, np.int32)
    for k, g in enumerate(gt):
        out[g.mask_visib] = k
    return out


def degrade_masks(gt: tuple[GTInstance, ...], depth_m: np.ndarray, params: DetectorParams,
                  rng: np.random.Generator) -> list[Segment]:
    """Detected segments for the instances of one frame, in ground-truth order."""
    inst = instance_map(gt, depth_m.shape)
    scene_px = depth_m > 0
    segments, absorbed = [], set()
    for k, g in enumerate(gt):
        if k in absorbed or g.visib_fract < params.min_visib_fract or rng.random() < params.miss_prob:
            continue
        mask = g.mask_visib.copy()
        ring = cv2.dilate(mask.astype(np.uint8), _disk(3)).astype(bool) & ~mask
        neighbours = sorted(set(inst[ring].tolist()) - {-1, k})
        merged = -1
        if neighbours and rng.random() < params.merge_prob:
            merged = int(rng.choice(neighbours))
            mask |= gt[merged].mask_visib
            absorbed.add(merged)
        e = int(rng.integers(0, params.erosion_px + 1))
        if e > 0:
            eroded = cv2.erode(mask.astype(np.uint8), _disk(e)).astype(bool)
            mask = eroded if eroded.sum() > 0.3 * mask.sum() else mask
        leaked = False
        if rng.random() < params.leak_prob:
            reach = cv2.dilate(mask.astype(np.uint8), _disk(params.leak_px)).astype(bool) & ~mask & scene_px
            others = inst[reach]
            targets = sorted(set(others.tolist()) - {k, merged})
            if targets:
                pick = int(rng.choice(targets))  # -1 is the bin (wall or floor)
                # a leak is a contiguous bite of the target near the boundary, not the whole reach
                side = reach & (inst == pick)
                seed_px = np.argwhere(side)[rng.integers(0, side.sum())]
                blob = np.zeros_like(side, np.uint8)
                cv2.circle(blob, (int(seed_px[1]), int(seed_px[0])), int(params.leak_px * 1.5), 1, -1)
                add = side & blob.astype(bool)
                leaked = bool(add.any())
                mask = mask | add
        segments.append(Segment(k, mask, leaked, merged))
    return segments


def instance_segments(segments: list[Segment]) -> dict[int, Segment]:
    """The segment holding each detected instance, by ground-truth index (a merged instance's is
    the segment it was merged into; missed instances are absent)."""
    out = {s.merged_with: s for s in segments if s.merged_with >= 0}
    out.update({s.gt_index: s for s in segments})
    return out
