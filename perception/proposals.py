"""Coarse 6-DoF pose proposals: the data types and the registry of proposal sources.

A source turns one :class:`Frame` (depth, intrinsics, and the ground-truth instances that seed or
perturb it) into up to ``max_candidates`` :class:`Proposal` s. Sources are looked up by name.
"""
from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

REPROPOSAL_TE_M = 0.020
REPROPOSAL_RE_RAD = np.radians(12.0)
"""Errors above 20 mm or 12 degrees are re-proposal cases, not refinement cases (the paper's clip)."""


@dataclasses.dataclass(frozen=True)
class GTInstance:
    """A ground-truth object instance in a frame."""

    obj_id: int
    T_cam_part: np.ndarray
    """(4, 4) metres."""
    mask_visib: np.ndarray
    """(H, W) bool visible mask."""
    visib_fract: float


@dataclasses.dataclass(frozen=True)
class Frame:
    """One image of a scene: sensor depth, camera, and the ground truth."""

    scene_id: int
    im_id: int
    depth_m: np.ndarray
    """(H, W) float, 0 = no return."""
    K: np.ndarray
    """(3, 3) intrinsics."""
    gt: tuple[GTInstance, ...]


@dataclasses.dataclass(frozen=True)
class Proposal:
    """One coarse pose hypothesis."""

    obj_id: int
    T_cam_part: np.ndarray
    """(4, 4) coarse pose, metres."""
    score: float
    """Source's confidence in [0, 1]."""
    gt_index: int
    """Index into ``Frame.gt`` of the instance that seeded it (for evaluation only)."""
    mask: np.ndarray | None = None
    """(H, W) bool segment the pose was estimated from (None for sources without one)."""
    leaked: bool = False
    """The segment includes pixels of a neighbour or the bin."""
    time_s: float = 0.0


@dataclasses.dataclass(frozen=True)
class DetectorParams:
    """How the detector's segmentation fails (rates per instance) and how many candidates it keeps."""

    erosion_px: int = 2
    """Largest boundary erosion of a mask, pixels (drawn uniformly from 0..erosion_px)."""
    leak_prob: float = 0.25
    """Chance that a mask leaks into a touching neighbour or the bin wall."""
    leak_px: int = 7
    """How far a leak reaches beyond the mask boundary, pixels."""
    merge_prob: float = 0.05
    """Chance that an instance is merged with a touching neighbour."""
    miss_prob: float = 0.05
    """Chance that a (sufficiently visible) instance is missed."""
    min_visib_fract: float = 0.15
    """Instances less visible than this are never detected."""
    min_points: int = 60
    """Segments with fewer valid depth points yield no proposal."""
    max_candidates: int = 64
    """Most proposals per image (the paper's 64)."""
    max_segments: int = 0
    """Register only this many segments, the largest first (0: all); a picking cell needs the
    most visible parts, and what is not estimated stays in the cloud as an obstacle."""
    perturbed_lateral_mm: float = 4.0
    """``perturbed`` source: Student-t scale of the error across the viewing ray (camera x, y), mm."""
    perturbed_axial_mm: float = 6.0
    """``perturbed`` source: Student-t scale of the error along the viewing ray (camera z), mm."""
    perturbed_rotation_deg: float = 4.0
    """``perturbed`` source: Student-t scale of the rotation angle about a random axis, degrees."""
    perturbed_dof: float = 3.0
    """``perturbed`` source: degrees of freedom of the Student-t errors (small: heavy tails)."""


SourceFn = Callable[..., list[Proposal]]
SOURCES: dict[str, SourceFn] = {}


class UnknownSource(KeyError):
    def __init__(self, name: str):
        super().__init__(f"unknown proposal source {name!r}; available: {', '.join(sorted(SOURCES))}")

    def __str__(self) -> str:
        return self.args[0]


def register_source(name: str):
    """Decorator: make a proposal function available under ``name``."""
    def deco(fn: SourceFn) -> SourceFn:
        SOURCES[name] = fn
        return fn
    return deco


def get_source(name: str) -> SourceFn:
    """The proposal function registered as ``name``."""
    from perception import proposal_sources  # noqa: F401  (registers the built-in sources)

    if name not in SOURCES:
        raise UnknownSource(name)
    return SOURCES[name]
