"""The built-in proposal sources: ``detector``, ``template`` and ``perturbed``.

``detector`` and ``template`` estimate poses from the observed depth inside degraded segments
(:mod:`perception.mask_degrade`); ``perturbed`` draws calibrated errors around the ground truth, for
training and controlled sweeps. Each returns at most ``params.max_candidates`` proposals, best
score first.
"""
from __future__ import annotations

import dataclasses
import itertools
import time
from typing import Iterator

import numpy as np
from scipy.spatial.transform import Rotation

from perception.camera import backproject_K
from perception.mask_degrade import degrade_masks, instance_segments
from perception.object_model import ObjectModel
from perception.proposals import DetectorParams, Frame, Proposal, get_source, register_source
from perception.registration import refine_from, register
from perception.segment_memory import SegmentMemory
from perception.template_match import TEMPLATE_GRID, match_template


def _fit_score(residual_m: float, n_points: int) -> float:
    """Confidence in [0, 1] from the fit residual and the support of the segment."""
    return float(np.exp(-residual_m / 0.002) * min(1.0, n_points / 300.0))


def _segment_stream(frame: Frame, models: dict[int, ObjectModel], params: DetectorParams,
                    rng: np.random.Generator, estimate, memory: SegmentMemory | None = None) -> Iterator[Proposal | None]:
    """One proposal per degraded segment (None where it has too few points), the largest segment
    first when ``params.max_segments`` is set, in ground-truth order otherwise; lazily, so a caller
    can stop after any number of segments. With a ``memory`` (registration only), an unchanged
    segment is refined from its remembered pose."""
    segments = degrade_masks(frame.gt, frame.depth_m, params, rng)
    if params.max_segments > 0:
        segments = sorted(segments, key=lambda s: -int(s.mask.sum()))[: params.max_segments]
    for seg in segments:
        t0 = time.perf_counter()
        pts, _ = backproject_K(frame.depth_m, frame.K, seg.mask)
        if len(pts) < params.min_points:
            yield None
            continue
        obj = frame.gt[seg.gt_index].obj_id
        T, residual = _estimate(estimate, pts, models[obj], rng, frame, obj, seg.mask, memory)
        yield Proposal(obj, T, _fit_score(residual, len(pts)), seg.gt_index, seg.mask, seg.leaked,
                       time.perf_counter() - t0)


TRACKED_SCORE_RATIO = 1.5
"""A pose refined from memory is kept when its fit score is at most this times the remembered one's
(plus 0.5 mm); otherwise the segment is registered from scratch."""


def _estimate(estimate, pts, model, rng, frame: Frame, obj: int, mask, memory: SegmentMemory | None):
    """(T_cam_part, fit score m) of one segment ((N, 3) points, (H, W) mask): from ``memory`` when
    it holds this segment unchanged and the refined fit holds up, else by ``estimate``."""
    if memory is None:
        return estimate(pts, model, rng, frame)
    hit = memory.recall(obj, mask, frame.depth_m)
    tracked = hit is not None
    if tracked:
        T, residual = refine_from(pts, model, hit.T_cam_part, rng, frame.depth_m, frame.K)
        tracked = residual <= TRACKED_SCORE_RATIO * hit.residual_m + 5e-4
    if not tracked:
        T, residual = estimate(pts, model, rng, frame)
    memory.store(obj, mask, frame.depth_m, T, residual, replaces=hit, recalled=tracked)
    return T, residual


def _best_first(props: list[Proposal], params: DetectorParams) -> list[Proposal]:
    return sorted(props, key=lambda p: -p.score)[: params.max_candidates]


def _every_segment(frame: Frame, models: dict[int, ObjectModel], params: DetectorParams, rng: np.random.Generator,
                   estimate) -> list[Proposal]:
    return _best_first([p for p in _segment_stream(frame, models, params, rng, estimate) if p is not None], params)


def _registered(pts, model, rng, frame):
    return register(pts, model, rng, frame.depth_m, frame.K)


def _template_matched(pts, model, rng, frame):
    return match_template(pts, model, TEMPLATE_GRID, rng)


SEGMENT_ESTIMATORS = {"detector": _registered, "template": _template_matched}
"""The sources that estimate one pose per segment, and how."""


@register_source("detector")
def detector(frame: Frame, models: dict[int, ObjectModel], params: DetectorParams,
             rng: np.random.Generator) -> list[Proposal]:
    """Degraded instance masks, each registered to its part model (principal axes + ICP)."""
    return _every_segment(frame, models, params, rng, _registered)


@register_source("template")
def template(frame: Frame, models: dict[int, ObjectModel], params: DetectorParams,
             rng: np.random.Generator) -> list[Proposal]:
    """Degraded instance masks, each matched against 720 model views at grid orientations."""
    return _every_segment(frame, models, params, rng, _template_matched)


def proposal_rounds(source: str, frame: Frame, models: dict[int, ObjectModel], params: DetectorParams,
                    rng: np.random.Generator, segment_counts: tuple[int, ...],
                    memory: SegmentMemory | None = None) -> Iterator[list[Proposal]]:
    """The proposals of ``source`` after estimating the largest ``segment_counts[0]`` segments, then
    ``segment_counts[1]``, ..., each round reusing the segments already estimated: round k equals one
    call with ``max_segments = segment_counts[k]`` (without a ``memory``). Ends early when the
    segments run out; a source without segments gives one round. ``memory`` (the ``detector`` only)
    carries registrations from one image of a pick session to the next."""
    if source not in SEGMENT_ESTIMATORS:
        yield get_source(source)(frame, models, params, rng)
        return
    stream = _segment_stream(frame, models, dataclasses.replace(params, max_segments=max(segment_counts)), rng,
                             SEGMENT_ESTIMATORS[source], memory if source == "detector" else None)
    done, seen = [], 0
    for n in segment_counts:
        for p in itertools.islice(stream, n - seen):
            seen += 1
            if p is not None:
                done.append(p)
        yield _best_first(done, params)
        if seen < n:
            return


@dataclasses.dataclass(frozen=True)
class PerturbParams:
    """Heavy-tailed, anisotropic errors of the ``perturbed`` source (Student-t scales, SI units)."""

    lateral_sigma_m: float
    """Scale of the error across the viewing ray (camera x, y)."""
    axial_sigma_m: float
    """Scale of the error along the viewing ray (camera z): depth is the least certain."""
    rotation_sigma_rad: float
    """Scale of the rotation error angle, about a random axis through the part."""
    dof: float

    @classmethod
    def of(cls, params: DetectorParams) -> "PerturbParams":
        """The errors set by a detector's ``perturbed_*`` fields (mm and degrees)."""
        return cls(params.perturbed_lateral_mm / 1000.0, params.perturbed_axial_mm / 1000.0,
                   np.radians(params.perturbed_rotation_deg), params.perturbed_dof)

    def scaled(self, factor: float) -> "PerturbParams":
        """The same distribution with every scale times ``factor``."""
        return PerturbParams(self.lateral_sigma_m * factor, self.axial_sigma_m * factor,
                             self.rotation_sigma_rad * factor, self.dof)


@register_source("perturbed")
def perturbed(frame: Frame, models: dict[int, ObjectModel], params: DetectorParams, rng: np.random.Generator,
              perturb: PerturbParams | None = None) -> list[Proposal]:
    """Ground truth of every sufficiently visible instance plus a calibrated error (``perturb``, by
    default the one ``params`` sets), with the segment the detector's segmenter would give that
    instance (None where it misses it). The segments come from a generator spawned off ``rng``, so
    the poses are those drawn without them."""
    perturb = PerturbParams.of(params) if perturb is None else perturb
    segment_of = instance_segments(degrade_masks(frame.gt, frame.depth_m, params, rng.spawn(1)[0]))
    out = []
    for k, g in enumerate(frame.gt):
        if g.visib_fract < params.min_visib_fract:
            continue
        dt = rng.standard_t(perturb.dof, 3) * [perturb.lateral_sigma_m, perturb.lateral_sigma_m, perturb.axial_sigma_m]
        axis = rng.normal(size=3)
        angle = abs(rng.standard_t(perturb.dof)) * perturb.rotation_sigma_rad
        T = g.T_cam_part.copy()
        T[:3, :3] = T[:3, :3] @ Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()
        T[:3, 3] += dt
        seg = segment_of.get(k)
        out.append(Proposal(g.obj_id, T, float(rng.uniform(0.5, 1.0)), k, None if seg is None else seg.mask,
                            seg is not None and seg.leaked))
    return out[: params.max_candidates]
