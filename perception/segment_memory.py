"""Registrations remembered across the frames of one pick session (change detection).

After a pick most of the pile has not moved: a segment of the new image that covers nearly the same
pixels as one registered before (intersection over union at least ``iou_min``: the segmenter's
random erosion and leaks change a mask from image to image, and a part whose neighbour was taken
shows more of itself) with the same depth there (median change at most ``depth_tol_m``; the sensor
noise is drawn anew for every image) is the same surface, so its pose is refined from the
remembered one by a few ICP steps instead of searched for again
(:func:`perception.registration.refine_from`). A refined fit that scores clearly worse than the
remembered one is not trusted: the caller registers the segment from scratch.

Remembered entries stay until a later segment replaces them; an entry whose region changed simply
never matches again.
"""
from __future__ import annotations

import dataclasses

import numpy as np


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two (H, W) bool masks (0 when both are empty)."""
    n = int((a & b).sum())
    return n / max(1, int(a.sum()) + int(b.sum()) - n)


@dataclasses.dataclass(frozen=True)
class Remembered:
    obj_id: int
    mask: np.ndarray
    """(H, W) bool segment."""
    depth_m: np.ndarray
    """(n,) observed depth at the mask's pixels (row-major order), metres."""
    T_cam_part: np.ndarray
    """(4, 4) the registered pose, metres."""
    residual_m: float
    """The registration's fit score."""


class SegmentMemory:
    """What one pick session's detector registered, by segment; ``recalled`` / ``stored`` count use."""

    def __init__(self, iou_min: float = 0.6, depth_tol_m: float = 0.002):
        self.iou_min, self.depth_tol_m = iou_min, depth_tol_m
        self._entries: list[Remembered] = []
        self.recalled = 0
        self.stored = 0

    def recall(self, obj_id: int, mask: np.ndarray, depth_m: np.ndarray) -> Remembered | None:
        """The remembered registration of this segment ((H, W) mask of ``depth_m``), or None."""
        for r in self._entries:
            if r.obj_id != obj_id or iou(mask, r.mask) < self.iou_min:
                continue
            old = np.zeros(mask.shape)
            old[r.mask] = r.depth_m
            both = mask & r.mask & (depth_m > 0) & (old > 0)
            if both.any() and np.median(np.abs(depth_m[both] - old[both])) <= self.depth_tol_m:
                return r
        return None

    def forget(self, mask: np.ndarray) -> None:
        """Drop what overlaps (H, W) ``mask``: the region a pick touched (a failed pick's part is
        registered afresh, not tracked in the pose that failed)."""
        self._entries = [r for r in self._entries if not (r.mask & mask).any()]

    def store(self, obj_id: int, mask: np.ndarray, depth_m: np.ndarray, T_cam_part: np.ndarray, residual_m: float,
              replaces: Remembered | None = None, recalled: bool = False) -> None:
        """Remember a registration (in place of ``replaces``, the entry it was found from);
        ``recalled``: it was refined from memory, not registered from scratch."""
        self.recalled += int(recalled)
        # what this segment supersedes: the entry it was refined from, or older ones of the same surface
        self._entries = [r for r in self._entries
                         if r is not replaces and not (r.obj_id == obj_id and iou(mask, r.mask) >= 0.5)]
        self._entries.append(Remembered(obj_id, mask.copy(), depth_m[mask].copy(), np.array(T_cam_part), residual_m))
        self.stored += 1
