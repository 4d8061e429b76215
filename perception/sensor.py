"""Depth-sensor model: what a structured-light / stereo RGB-D camera does to a clean render.

Applied in this order to metric depth (metres, 0 = no return):
1. lateral noise: every pixel samples depth at a position jittered by N(0, lateral_noise_px);
2. axial noise: N(0, sigma_z) with sigma_z(z, theta) = base + quadratic * (z - 0.4 m)^2 + an
   incidence term (the Kinect model of Nguyen et al. 2012), scaled up on dark material;
3. flying pixels: at depth discontinuities a pixel may take a depth between foreground and
   background;
4. dropout: on steep incidence (ramping from ``incidence_dropout_start_deg`` to
   ``incidence_dropout_full_deg``), on specular material (in correlated blobs), in random holes, and a
   global fraction of the pixels (the paper's 0-40 % sweep), in blobs ``dropout_blob_px`` across (a
   real sensor loses depth in patches, not in single pixels) or, at 0, pixel by pixel.
Each surviving pixel gets a confidence in [0, 1] from its incidence angle, its local isolation
(share of neighbours at a consistent depth) and its material.
"""
from __future__ import annotations

import dataclasses
import itertools
import warnings

import cv2
import numpy as np

from perception.camera import Intrinsics, depth_normals, pixel_rays

MATERIAL_CODES = {"matte": 0, "dark": 1, "specular": 2}
MATERIAL_CONFIDENCE = np.array([1.0, 0.85, 0.6])
"""Confidence factor per material code."""


@dataclasses.dataclass(frozen=True)
class SensorParams:
    """Sensor-model parameters (every one is a scenario key under [sensor])."""

    clean: bool = False
    """True turns every effect off: depth is the exact render, confidence 1."""
    axial_noise_base_mm: float = 0.6
    """Axial noise sigma at the reference range 0.4 m, mm."""
    axial_noise_quadratic_mm: float = 1.9
    """Growth of the axial sigma with (range - 0.4 m)^2, mm per m^2."""
    lateral_noise_px: float = 0.4
    """Sigma of the lateral (image-plane) jitter of depth samples, pixels."""
    dark_noise_factor: float = 1.8
    """Axial noise multiplier on dark material."""
    incidence_dropout_start_deg: float = 65.0
    """Incidence angle at which dropout starts."""
    incidence_dropout_full_deg: float = 85.0
    """Incidence angle at which every pixel drops out."""
    specular_dropout: float = 0.25
    """Share of specular-material pixels lost, in blobs."""
    flying_pixel_prob: float = 0.5
    """Chance that a pixel on a depth edge becomes a flying pixel."""
    edge_threshold_mm: float = 8.0
    """Depth jump between neighbours that counts as an edge, mm."""
    holes_per_mpx: float = 25.0
    """Mean number of random holes per million pixels."""
    hole_radius_px: float = 4.0
    """Mean hole radius, pixels."""
    global_dropout: float = 0.0
    """Share of all pixels dropped, [0, 0.4] in the paper's sweep."""
    dropout_blob_px: float = 8.0
    """Correlation length (Gaussian sigma, pixels) of the global dropout's blobs; 0 drops each pixel
    independently. 8 px is about 8 mm at the dense bin's range: patches about 2 cm across, the size
    of a part's face."""


@dataclasses.dataclass(frozen=True)
class Observation:
    """A sensor frame: noisy depth, RGB, per-pixel confidence, and which effect dropped which pixel."""

    rgb: np.ndarray
    """(H, W, 3) uint8."""
    depth_m: np.ndarray
    """(H, W) float32 noisy depth, 0 = no return."""
    confidence: np.ndarray
    """(H, W) float32 in [0, 1]; 0 where depth is 0."""
    dropped: np.ndarray
    """(H, W) bool: a return existed in the clean render but the sensor lost it."""


def axial_sigma_m(z_m: np.ndarray, incidence_rad: np.ndarray, params: SensorParams) -> np.ndarray:
    """Axial depth-noise sigma, metres, for ranges (m) and incidence angles (rad)."""
    theta = np.clip(incidence_rad, 0.0, np.radians(80.0))  # the model is fitted up to about 70-80 degrees
    base = params.axial_noise_base_mm + params.axial_noise_quadratic_mm * (z_m - 0.4) ** 2
    return 1e-3 * (base + 0.1 * theta ** 2 / (np.pi / 2 - theta) ** 2)


def incidence_angle_rad(depth_m: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """(H, W) angle between the viewing ray and the surface normal estimated from depth, radians."""
    n = depth_normals(depth_m, intrinsics.K)
    rays = pixel_rays(intrinsics)
    cos = np.abs(np.sum(n * rays, axis=-1)) / np.linalg.norm(rays, axis=-1)
    out = np.arccos(np.clip(cos, 0.0, 1.0))
    out[np.all(n == 0, axis=-1)] = 0.0
    return out


def apply_sensor(rgb: np.ndarray, depth_m: np.ndarray, material: np.ndarray, intrinsics: Intrinsics,
                 params: SensorParams, rng: np.random.Generator) -> Observation:
    """Apply the sensor model to a clean render.

    ``material`` is an (H, W) int map of :data:`MATERIAL_CODES` (-1 for background, the bin counts
    as matte). Returns a new Observation; inputs are not modified.
    """
    valid0 = depth_m > 0
    if params.clean:
        conf = valid0.astype(np.float32)
        return Observation(rgb.copy(), depth_m.astype(np.float32).copy(), conf, np.zeros_like(valid0))
    H, W = depth_m.shape
    z = depth_m.astype(np.float64)
    theta = incidence_angle_rad(z, intrinsics)

    # 1. lateral jitter: resample at perturbed pixel positions (nearest, so edges stay sharp)
    if params.lateral_noise_px > 0:
        v, u = np.mgrid[0:H, 0:W].astype(np.float32)
        du = rng.normal(0.0, params.lateral_noise_px, (H, W)).astype(np.float32)
        dv = rng.normal(0.0, params.lateral_noise_px, (H, W)).astype(np.float32)
        z = cv2.remap(z, u + du, v + dv, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
        material = cv2.remap(material.astype(np.float32), u + du, v + dv, cv2.INTER_NEAREST,
                             borderMode=cv2.BORDER_REPLICATE).astype(np.int64)
        theta = cv2.remap(theta.astype(np.float32), u + du, v + dv, cv2.INTER_NEAREST,
                          borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
    valid = z > 0

    # 2. axial noise
    sigma = axial_sigma_m(z, theta, params) * np.where(material == MATERIAL_CODES["dark"], params.dark_noise_factor, 1.0)
    z = np.where(valid, z + rng.normal(0.0, 1.0, (H, W)) * sigma, 0.0)

    # 3. flying pixels at depth edges
    edge, z_near, z_far = _depth_edges(z, valid, params.edge_threshold_mm * 1e-3)
    fly = edge & (rng.random((H, W)) < params.flying_pixel_prob)
    z = np.where(fly, z_near + rng.random((H, W)) * (z_far - z_near), z)

    # 4. dropout
    drop = np.zeros((H, W), bool)
    a0, a1 = np.radians(params.incidence_dropout_start_deg), np.radians(params.incidence_dropout_full_deg)
    p_inc = np.clip((theta - a0) / max(a1 - a0, 1e-6), 0.0, 1.0)
    drop |= rng.random((H, W)) < p_inc
    if params.specular_dropout > 0:
        spec = material == MATERIAL_CODES["specular"]
        drop |= _blobs(rng, spec, params.specular_dropout, 3.0)
    drop |= _holes(H, W, params, rng)
    if params.global_dropout > 0:
        drop |= _blobs(rng, np.ones((H, W), bool), params.global_dropout, params.dropout_blob_px)
    z = np.where(drop, 0.0, z)
    valid = z > 0

    conf = _confidence(z, valid, theta, material, a1, params)
    noisy_rgb = np.clip(rgb.astype(np.int16) + rng.normal(0, 2.0, rgb.shape).round().astype(np.int16), 0, 255)
    return Observation(noisy_rgb.astype(np.uint8), z.astype(np.float32), conf.astype(np.float32), valid0 & ~valid)


def _depth_edges(z: np.ndarray, valid: np.ndarray, threshold_m: float):
    """(edge mask, nearest neighbour depth, farthest neighbour depth) over the 4-neighbourhood."""
    big = np.where(valid, z, np.nan)
    pad = np.pad(big, 1, mode="edge")
    neigh = np.stack([pad[:-2, 1:-1], pad[2:, 1:-1], pad[1:-1, :-2], pad[1:-1, 2:], big])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN neighbourhoods (no return) are expected
        z_near = np.nanmin(neigh, axis=0)
        z_far = np.nanmax(neigh, axis=0)
    edge = valid & np.isfinite(z_near) & (z_far - z_near > threshold_m)
    return edge, np.nan_to_num(z_near), np.nan_to_num(z_far)


def _blobs(rng: np.random.Generator, where: np.ndarray, share: float, sigma_px: float) -> np.ndarray:
    """(H, W) bool: ``share`` of the pixels in ``where`` (H, W) bool, in blobs of Gaussian correlation
    length ``sigma_px`` (a blurred uniform field above its quantile); independent pixels at 0."""
    field = rng.random(where.shape)  # drawn in every case, so later draws do not depend on ``where``
    if sigma_px <= 0:
        return where & (field < share)
    if not where.any():
        return np.zeros(where.shape, bool)
    blobs = cv2.GaussianBlur(field.astype(np.float32), (0, 0), sigma_px)
    return where & (blobs >= np.quantile(blobs[where], 1.0 - share))


def _holes(H: int, W: int, params: SensorParams, rng: np.random.Generator) -> np.ndarray:
    mask = np.zeros((H, W), np.uint8)
    for _ in range(rng.poisson(params.holes_per_mpx * H * W / 1e6)):
        c = (int(rng.integers(0, W)), int(rng.integers(0, H)))
        axes = tuple(int(max(1, round(a))) for a in rng.exponential(params.hole_radius_px, 2))
        cv2.ellipse(mask, c, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    return mask.astype(bool)


def _confidence(z, valid, theta, material, full_rad, params: SensorParams) -> np.ndarray:
    """Per-pixel confidence: incidence x local consistency x material, in [0, 1]."""
    c_full = np.cos(full_rad)
    inc = np.clip((np.cos(theta) - c_full) / (1.0 - c_full), 0.0, 1.0)
    tol = 3 * axial_sigma_m(np.where(valid, z, 0.4), theta, params) + 2e-3
    # neighbours without a return (and beyond the border) are infinitely far: never consistent
    zp = np.pad(np.where(valid, z, np.inf), 2, mode="constant", constant_values=np.inf)
    H, W = z.shape
    consistent = np.zeros(z.shape, np.uint8)
    for dv, du in itertools.product(range(-2, 3), repeat=2):
        if dv or du:
            consistent += np.abs(zp[2 + dv:2 + dv + H, 2 + du:2 + du + W] - z) < tol
    isolation = consistent / 24.0  # the 5 x 5 neighbourhood's 24 others
    mat = MATERIAL_CONFIDENCE[np.clip(material, 0, 2)]
    return np.where(valid, np.clip(inc * isolation * mat, 0.0, 1.0), 0.0)
