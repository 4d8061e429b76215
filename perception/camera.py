"""Pinhole RGB-D camera rendered with PyBullet's TinyRenderer.

Camera frame: OpenCV convention (x right, y down, z forward), as in BOP. ``T_world_cam`` maps camera
coordinates into the world. Intrinsics follow TinyRenderer's pixel placement (PLATFORM-NOTES):
``fx = fy = (H/2) / tan(fov_v/2)``, ``cx = W/2``, ``cy = H/2 - 1``; with the common "+0.5 pixel
centre" convention back-projection is off by millimetres at oblique views.
"""
from __future__ import annotations

import dataclasses
import functools

import cv2
import numpy as np

from cell.se3 import cross3, inv_T, look_at_T
from cell.world import World

GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])
"""Maps OpenCV camera axes to OpenGL camera axes (y up, looking along -z)."""


@dataclasses.dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics for a ``width_px`` x ``height_px`` image with vertical field of view."""

    width_px: int = 640
    height_px: int = 480
    fov_v_deg: float = 50.0
    near_m: float = 0.1
    far_m: float = 3.0

    @property
    def fy_px(self) -> float:
        return (self.height_px / 2) / np.tan(np.radians(self.fov_v_deg) / 2)

    @property
    def K(self) -> np.ndarray:
        """(3, 3) camera matrix."""
        f = self.fy_px
        return np.array([[f, 0.0, self.width_px / 2], [0.0, f, self.height_px / 2 - 1.0], [0.0, 0.0, 1.0]])

    @staticmethod
    def from_focal(width_px: int, height_px: int, f_px: float, **kw) -> "Intrinsics":
        """Intrinsics from a focal length in pixels (square pixels; TinyRenderer fixes the centre)."""
        return Intrinsics(width_px, height_px, float(np.degrees(2 * np.arctan(height_px / 2 / f_px))), **kw)


@dataclasses.dataclass(frozen=True)
class RGBD:
    """One rendered frame."""

    rgb: np.ndarray
    """(H, W, 3) uint8."""
    depth_m: np.ndarray
    """(H, W) float32 metric depth along the optical axis; 0 where nothing was hit or dropped."""
    seg: np.ndarray
    """(H, W) int32 body id per pixel, -1 for background."""


def mount_pose(target_world_m, distance_m: float, tilt_deg: float, azimuth_deg: float) -> np.ndarray:
    """T_world_cam for a camera ``distance_m`` from ``target``, tilted ``tilt_deg`` from vertical.

    The camera sits on the side given by ``azimuth_deg`` (0 = +x, 90 = +y) and looks at the target;
    image "up" points away from the robot (+x) when looking straight down.
    """
    t, a = np.radians(tilt_deg), np.radians(azimuth_deg)
    direction = np.array([np.sin(t) * np.cos(a), np.sin(t) * np.sin(a), np.cos(t)])
    eye = np.asarray(target_world_m, float) + distance_m * direction
    return look_at_T(eye, target_world_m, up_hint=np.array([1.0, 0.0, 0.0]) if tilt_deg < 1 else np.array([0.0, 0.0, 1.0]))


class Camera:
    """A camera in a World at a fixed mount pose."""

    def __init__(self, world: World, intrinsics: Intrinsics, T_world_cam: np.ndarray):
        self.world = world
        self.intrinsics = intrinsics
        self.T_world_cam = np.asarray(T_world_cam, float)

    def _matrices(self):
        i = self.intrinsics
        view = inv_T(self.T_world_cam @ GL_FROM_CV)
        proj = self.world.p.computeProjectionMatrixFOV(i.fov_v_deg, i.width_px / i.height_px, i.near_m, i.far_m)
        return view.T.ravel().tolist(), proj

    def render(self) -> RGBD:
        """Render RGB, metric depth and instance segmentation (TinyRenderer, no shadows)."""
        i = self.intrinsics
        view, proj = self._matrices()
        p = self.world.p
        _, _, rgba, depth_buf, seg = p.getCameraImage(
            i.width_px, i.height_px, viewMatrix=view, projectionMatrix=proj,
            renderer=p.ER_TINY_RENDERER, shadow=0, flags=p.ER_NO_SEGMENTATION_MASK * 0,
        )
        rgba = np.asarray(rgba, np.uint8).reshape(i.height_px, i.width_px, 4)
        d = np.asarray(depth_buf, np.float64).reshape(i.height_px, i.width_px)
        z = i.far_m * i.near_m / (i.far_m - (i.far_m - i.near_m) * d)
        seg = np.asarray(seg, np.int64).reshape(i.height_px, i.width_px)
        z[seg < 0] = 0.0
        return RGBD(rgb=rgba[..., :3].copy(), depth_m=z.astype(np.float32), seg=seg.astype(np.int32))


def pixel_rays(intrinsics: Intrinsics) -> np.ndarray:
    """(H, W, 3) camera-frame directions with z = 1 for every pixel."""
    return rays_from_K(intrinsics.K, intrinsics.height_px, intrinsics.width_px)


def rays_from_K(K: np.ndarray, height_px: int, width_px: int) -> np.ndarray:
    """(H, W, 3) camera-frame directions with z = 1 for every pixel of a (3, 3) camera matrix
    (read-only: one array per camera, computed once)."""
    return _rays(tuple(np.asarray(K, float).ravel()), height_px, width_px)


@functools.lru_cache(maxsize=8)
def _rays(K_flat: tuple, height_px: int, width_px: int) -> np.ndarray:
    fx, _, cx, _, fy, cy = K_flat[:6]
    v, u = np.mgrid[0:height_px, 0:width_px].astype(np.float64)
    rays = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], axis=-1)
    rays.flags.writeable = False
    return rays


def depth_normals(depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W, 3) unit surface normals from an organised depth map (central differences), camera frame.

    Oriented towards the camera; zero on the image border, next to a pixel without return, or where
    the surface is degenerate. The neighbours are gathered by slicing the back-projected image.
    """
    H, W = depth_m.shape
    P = rays_from_K(K, H, W) * depth_m[..., None]
    valid = depth_m > 0
    inner = (slice(1, -1), slice(1, -1))
    ok = valid[inner] & valid[1:-1, 2:] & valid[1:-1, :-2] & valid[2:, 1:-1] & valid[:-2, 1:-1]
    n = np.zeros((H, W, 3))
    n[inner] = _unit_normals(P[inner], P[1:-1, 2:], P[1:-1, :-2], P[2:, 1:-1], P[:-2, 1:-1], ok)
    return n


def depth_normals_at(depth_m: np.ndarray, K: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """(N, 3) :func:`depth_normals` at the (N, 2) (row, col) ``pixels`` only (the same values)."""
    H, W = depth_m.shape
    r, c = np.asarray(pixels, int).T
    inner = (c > 0) & (c < W - 1) & (r > 0) & (r < H - 1)

    def point(rr, cc):
        rr, cc = np.clip(rr, 0, H - 1), np.clip(cc, 0, W - 1)
        ray = np.stack([(cc.astype(np.float64) - K[0, 2]) / K[0, 0], (rr.astype(np.float64) - K[1, 2]) / K[1, 1],
                        np.ones(len(rr))], axis=-1)
        return ray * depth_m[rr, cc][:, None], depth_m[rr, cc] > 0

    p, valid = point(r, c)
    (right, vr), (left, vl), (down, vd), (up, vu) = point(r, c + 1), point(r, c - 1), point(r + 1, c), point(r - 1, c)
    return _unit_normals(p, right, left, down, up, inner & valid & vr & vl & vd & vu)


def _unit_normals(p, right, left, down, up, ok) -> np.ndarray:
    """(..., 3) unit normals, towards the camera, of the surface through the back-projected points
    ``p`` (..., 3) from their right, left, lower and upper neighbours' points: the cross product of
    the differences; zero where not ``ok`` (...) or degenerate."""
    n = cross3(right - left, down - up)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    n = np.where(ok[..., None] & (norm > 1e-12), n / np.maximum(norm, 1e-12), 0.0)
    n[np.sum(n * p, axis=-1) > 0] *= -1
    return n


def smoothed_depth_normals(depth_m: np.ndarray, K: np.ndarray, diameter_px: int = 7, sigma_m: float = 0.004,
                           pixels: np.ndarray | None = None) -> np.ndarray:
    """(H, W, 3) :func:`depth_normals` of the depth after an edge-preserving bilateral filter (OpenCV;
    ``diameter_px`` neighbourhood, depths more than a few ``sigma_m`` apart do not mix), so the sensor's
    per-pixel noise does not turn each normal: on dense piles at the true poses a median 11 degrees
    from the model's normals, against 34 for the raw depth's one-pixel central differences. With
    ``pixels`` (N, 2) (row, col): the (N, 3) normals there only (:func:`depth_normals_at`)."""
    smooth = cv2.bilateralFilter(depth_m.astype(np.float32), diameter_px, sigma_m, diameter_px)
    smooth = np.where(depth_m > 0, smooth, 0.0)
    return depth_normals(smooth, K) if pixels is None else depth_normals_at(smooth, K, pixels)


def backproject_K(depth_m: np.ndarray, K: np.ndarray, mask: np.ndarray | None = None):
    """Camera-frame points (N, 3) of pixels with depth > 0 (inside ``mask``), and their (N, 2) (row, col)."""
    valid = depth_m > 0
    if mask is not None:
        valid &= mask
    rows, cols = np.nonzero(valid)
    z = depth_m[rows, cols].astype(np.float64)
    x = (cols - K[0, 2]) / K[0, 0] * z
    y = (rows - K[1, 2]) / K[1, 1] * z
    return np.column_stack([x, y, z]), np.column_stack([rows, cols])


def backproject(depth_m: np.ndarray, intrinsics: Intrinsics, mask: np.ndarray | None = None):
    """Camera-frame points (N, 3) of valid pixels and their (N, 2) integer (row, col).

    Pixels with depth 0 (no return) are skipped, as are pixels outside ``mask`` when given.
    """
    return backproject_K(depth_m, intrinsics.K, mask)
