"""Grasp synthesis per part model: suction points on flat patches and antipodal jaw grasps.

Both are found by casting rays against the part's own collision shape (its convex pieces) in a
private PyBullet client, so a grasp passes here exactly when the cell's physical seal or finger
contacts would find the same surface. Results are cached on disk by the model's content hash and
the tool geometry.

A grasp is the TCP pose in the part frame, ``T_part_tcp``: for suction the TCP is the cup face
centre with z pointing into the surface; for the jaw the TCP is between the fingers, z is the
approach direction and y the closing axis.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json

import numpy as np

from cell.arm_urdf import ToolGeometry
from cell.cache import cache_dir
from cell.part_body import spawn_part
from cell.part_model import PartModel
from cell.se3 import cross3, make_T
from cell.symmetry import rotation_T
from cell.tools import JawParams, SuctionParams
from cell.world import PhysicsSettings, World

GRAVITY_M_S2 = 9.81
LIFT_ACCEL_M_S2 = 3.0
"""Vertical acceleration the grip must withstand on top of gravity."""
TORQUE_ARM_FRACTION = 0.5
"""The cup resists a moment of vacuum force x cup radius x this fraction."""
FRICTION_COEFF = 0.4
"""Finger-part friction assumed for the antipodal cone (conservative: the cell uses about 0.5-1.2)."""
SEAL_MARGIN = 0.6
"""The planner accepts a patch only within this share of the cup's flatness tolerance: the cell's
own seal test, cast a little differently and after a real approach, must still pass."""
COLLISION_MARGIN_TOL_M = 0.0025
"""PyBullet's convex shapes carry a collision margin of about 1 mm: rays hit that far outside the mesh."""
CACHE_VERSION = 4


@dataclasses.dataclass(frozen=True)
class Grasp:
    """One grasp of one part model."""

    tool: str
    """'suction' or 'jaw'."""
    T_part_tcp: np.ndarray
    """(4, 4) TCP pose in the part frame at the grasp, metres."""
    quality: float
    """In [0, 1]: seal flatness and torque margin (suction), cone alignment and COM offset (jaw)."""
    width_m: float = 0.0
    """Jaw: distance between the two contacts (0 for suction)."""


def _ray_hits(p, body, starts, ends):
    """(N,) hit body ids, (N,) hit fractions, (N, 3) hit points, (N, 3) normals."""
    out = []
    for k in range(0, len(starts), 8000):
        out += p.rayTestBatch(starts[k:k + 8000].tolist(), ends[k:k + 8000].tolist())
    ids = np.array([h[0] for h in out])
    frac = np.array([h[2] for h in out])
    pts = np.array([h[3] for h in out], float).reshape(-1, 3)
    nrm = np.array([h[4] for h in out], float).reshape(-1, 3)
    return ids, frac, pts, nrm


def _surface_samples(model: PartModel, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) points and outward unit normals, drawn uniformly over the surface (deterministic)."""
    pts, face = model.sample_surface_faces(n, np.random.default_rng(seed))
    return pts, model.mesh.face_normals[face]


def _frame_z(z: np.ndarray, x_hint: np.ndarray) -> np.ndarray:
    """3x3 rotation whose z column is ``z`` and x column is as close as possible to ``x_hint``."""
    z = z / np.linalg.norm(z)
    x = x_hint - (x_hint @ z) * z
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, [1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


SEAL_SHIFT_DIRECTIONS = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
"""Where a seal margin moves the rim ring: along the cup face's x and y axes, both ways (cup frame)."""


def _ring_seals(p, body, centres: np.ndarray, R: np.ndarray, ring: np.ndarray, flat_tol_m: float,
                cos_min: float) -> tuple[np.ndarray, np.ndarray]:
    """(seals (N,) bool, spread (N,) m) of a rim ring (K, 3), cup frame, at cup poses (R (N, 3, 3), the
    z column into the surface, and centres (N, 3), part frame): every ray of the ring hits the part,
    the hits lie within ``flat_tol_m`` of each other along the cup axis, and every surface normal
    there is within arccos(``cos_min``) of it."""
    rim = centres[:, None, :] + np.einsum("nij,kj->nki", R, ring)             # (N, K, 3)
    back = 0.02
    starts = rim - back * R[:, None, :, 2]
    ends = rim + back * R[:, None, :, 2]
    ids, frac, _, hn = _ray_hits(p, body, starts.reshape(-1, 3), ends.reshape(-1, 3))
    K = len(ring)
    ids, frac, hn = ids.reshape(-1, K), frac.reshape(-1, K), hn.reshape(-1, K, 3)
    d = (frac * 2 * back) - back
    spread = d.max(axis=1) - d.min(axis=1)
    cos_n = -np.einsum("nkj,nj->nk", hn, R[:, :, 2])
    return (ids == body).all(axis=1) & (spread <= flat_tol_m) & (cos_n >= cos_min).all(axis=1), spread


def suction_grasps(model: PartModel, p, body, geometry: ToolGeometry, params: SuctionParams,
                   n_samples: int = 600, offset_m: float = 0.0) -> list[Grasp]:
    """Cup poses on flat patches: a rim ring of rays must all hit the part within SEAL_MARGIN of the
    flatness and normal tolerances of the cell's seal test, and the part's weight must be held (force
    and torque). With ``offset_m`` > 0 the ring must also seal moved that far along each of
    SEAL_SHIFT_DIRECTIONS: a margin for a cup that lands off the planned point by a pose error of that size."""
    pts, nrm = _surface_samples(model, n_samples, seed=1)
    r = geometry.cup_radius_m * 0.9
    ang = np.linspace(0, 2 * np.pi, params.rim_points, endpoint=False)
    ring = np.column_stack([r * np.cos(ang), r * np.sin(ang), np.zeros_like(ang)])
    weight_n = model.mass_kg * (GRAVITY_M_S2 + LIFT_ACCEL_M_S2)
    if weight_n > params.vacuum_force_n:
        return []
    R = np.array([_frame_z(-n, np.array([1.0, 0.0, 0.0])) for n in nrm])  # cup z into the surface
    tol_m = SEAL_MARGIN * params.flatness_tol_m
    cos_min = np.cos(np.radians(SEAL_MARGIN * params.normal_tol_deg))
    ok, spread = _ring_seals(p, body, pts, R, ring, tol_m, cos_min)
    if offset_m > 0:
        for direction in SEAL_SHIFT_DIRECTIONS:
            ok &= _ring_seals(p, body, pts, R, ring + offset_m * direction, tol_m, cos_min)[0]
    # the cup axis hangs vertical while lifting: the weight acts along it, offset by the COM's
    # distance from the axis line
    lever_m = np.linalg.norm(np.cross(-pts, R[:, :, 2]), axis=1)
    capacity = params.vacuum_force_n * geometry.cup_radius_m * TORQUE_ARM_FRACTION
    moment = model.mass_kg * GRAVITY_M_S2 * lever_m
    ok &= moment <= capacity
    quality = (1 - spread / tol_m) * 0.5 + (1 - moment / capacity) * 0.5
    return [Grasp("suction", make_T(R[i], pts[i]), float(np.clip(quality[i], 0, 1))) for i in np.flatnonzero(ok)]


def jaw_grasps(model: PartModel, p, body, geometry: ToolGeometry, n_samples: int = 400,
               approaches: int = 1) -> list[Grasp]:
    """Antipodal pairs on the outermost surfaces along a closing line, within the jaw stroke and the
    friction cone, each with ``approaches`` approach directions about the closing axis (the planner
    turns the approach about that axis to suit the part's pose: see :func:`jaw_approaches`)."""
    pts, nrm = _surface_samples(model, n_samples, seed=2)
    reach = geometry.max_opening_m + 0.02
    # the near contact must be the outermost surface on its side, the far contact on the other
    ids_a, frac_a, hit_a, _ = _ray_hits(p, body, pts + reach * nrm, pts - 1e-4 * nrm)
    ids_b, _, hit_b, n_b = _ray_hits(p, body, pts - reach * nrm, pts)
    near_ok = (ids_a == body) & (np.linalg.norm(hit_a - pts, axis=1) < COLLISION_MARGIN_TOL_M)
    width = np.linalg.norm(hit_b - pts, axis=1)
    axis = (hit_b - pts) / np.maximum(width, 1e-9)[:, None]
    cone = np.cos(np.arctan(FRICTION_COEFF))
    cos_a, cos_b = -(nrm * axis).sum(1), (n_b * axis).sum(1)
    ok = near_ok & (ids_b == body) & (width > 0.004) & (width < geometry.max_opening_m - 0.012) & \
         (cos_a >= cone) & (cos_b >= cone)
    out = []
    for i in np.flatnonzero(ok):
        centre = 0.5 * (pts[i] + hit_b[i])
        q = float(0.5 * (min(cos_a[i], cos_b[i]) - cone) / (1 - cone) + 0.5 * np.exp(-np.linalg.norm(centre) / 0.02))
        y = axis[i]
        x0 = _frame_z(y, np.array([1.0, 0.0, 0.0]))[:, 0]
        for k in range(approaches):
            a = 2 * np.pi * k / approaches
            z = np.cos(a) * x0 + np.sin(a) * np.cross(y, x0)
            R = np.column_stack([np.cross(y, z), y, z])
            out.append(Grasp("jaw", make_T(R, centre), q, float(width[i])))
    return out


def _dedupe(grasps: list[Grasp], min_dist_m: float, limit: int) -> list[Grasp]:
    """Best-first, dropping grasps whose TCP is within ``min_dist_m`` of a kept one with the same z."""
    kept: list[Grasp] = []
    for g in sorted(grasps, key=lambda g: -g.quality):
        if all(np.linalg.norm(g.T_part_tcp[:3, 3] - k.T_part_tcp[:3, 3]) >= min_dist_m
               or g.T_part_tcp[:3, 2] @ k.T_part_tcp[:3, 2] < 0.9 for k in kept):
            kept.append(g)
        if len(kept) >= limit:
            break
    return kept


def _cache_key(model: PartModel, tool: str, geometry: ToolGeometry, seal_offset_m: float = 0.0) -> str:
    extra = [round(seal_offset_m, 9)] if seal_offset_m else []  # the keys without an offset stay as they were
    blob = json.dumps([CACHE_VERSION, model.content_hash, tool, dataclasses.asdict(geometry),
                       dataclasses.asdict(SuctionParams()), dataclasses.asdict(JawParams()), *extra], default=float)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


_LOADED: dict = {}
"""Grasp lists read from the disk cache in this process, by file (the planner asks for a part's grasps
for every candidate of every image)."""


def part_grasps(model: PartModel, tool: str, geometry: ToolGeometry = ToolGeometry(),
                seal_offset_m: float = 0.0) -> list[Grasp]:
    """The grasps of ``model`` for ``tool`` ('suction' or 'jaw'), best first; cached on disk.
    ``seal_offset_m``: suction grasps must also seal with the cup that far off (see
    :func:`suction_grasps`); the jaw's grasps do not depend on it."""
    if tool not in ("suction", "jaw"):
        raise ValueError(f"unknown tool {tool!r}; available: suction, jaw")
    if seal_offset_m < 0:
        raise ValueError(f"a seal offset is a distance >= 0 m, not {seal_offset_m}")
    seal_offset_m = seal_offset_m if tool == "suction" else 0.0
    path = cache_dir("grasps") / f"{model.name}-{tool}-{_cache_key(model, tool, geometry, seal_offset_m)}.npz"
    if path in _LOADED:
        return list(_LOADED[path])
    if path.exists():
        with np.load(path) as z:
            _LOADED[path] = [Grasp(tool, T, float(q), float(w)) for T, q, w in zip(z["T"], z["quality"], z["width"])]
        return list(_LOADED[path])
    with World(PhysicsSettings(gravity_m_s2=0.0)) as world:
        body = spawn_part(world, model, np.eye(4))
        if tool == "suction":
            grasps = _dedupe(suction_grasps(model, world.p, body, geometry, SuctionParams(), offset_m=seal_offset_m),
                             0.004, 64)
        else:
            grasps = _dedupe(jaw_grasps(model, world.p, body, geometry), 0.003, 48)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, T=np.array([g.T_part_tcp for g in grasps]).reshape(-1, 4, 4),
             quality=np.array([g.quality for g in grasps]), width=np.array([g.width_m for g in grasps]))
    tmp.replace(path)
    return grasps


def jaw_approaches(T_world_tcp: np.ndarray, offsets_deg) -> list[np.ndarray]:
    """A jaw grasp turned about its closing axis (y) so that it approaches as close to straight down
    as the axis allows, and turned by ``offsets_deg`` (degrees; the planner passes
    ``PlanParams.jaw_tilts_deg`` or its wide set) from there; [] if the closing axis is vertical."""
    y = T_world_tcp[:3, 1]
    z = np.array([0.0, 0.0, -1.0]) + y[2] * y  # world down, minus its component along y
    if np.linalg.norm(z) < 0.2:
        return []
    z /= np.linalg.norm(z)
    a = np.radians(np.asarray(offsets_deg, float))[:, None]
    za = np.cos(a) * z + np.sin(a) * cross3(y, z)  # (k, 3) approach axes
    out = np.zeros((len(za), 4, 4))
    out[:, :3, 0], out[:, :3, 1], out[:, :3, 2] = cross3(y, za), y, za
    out[:, :3, 3], out[:, 3, 3] = T_world_tcp[:3, 3], 1.0
    return list(out)


def turned_by_symmetry(grasps: list[Grasp], model: PartModel, R_world_part: np.ndarray, steps: int = 36) -> list[Grasp]:
    """Grasps of a part with a continuous symmetry axis, each turned about that axis (the shape does
    not change) to where it suits the part's world orientation ``R_world_part`` best: a suction cup
    pointing straight down, a jaw's closing axis horizontal (so it can approach from above); among
    equally upright turns, the one whose grasp point lies highest on the part.
    Parts without a continuous axis get their grasps unchanged."""
    if not model.symmetries_continuous or not grasps:
        return grasps
    turns = np.stack([rotation_T(model.symmetries_continuous[0], 2 * np.pi * k / steps) for k in range(steps)])
    col = 2 if grasps[0].tool == "suction" else 1
    axes = np.stack([g.T_part_tcp[:3, col] for g in grasps])                   # (G, 3) part frame
    points = np.stack([g.T_part_tcp[:3, 3] for g in grasps])
    z_world = np.einsum("i,sij,gj->gs", R_world_part[2], turns[:, :3, :3], axes)  # world z of each turned axis
    height = np.einsum("i,sij,gj->gs", R_world_part[2], turns[:, :3, :3], points) / model.diameter_m
    upright = np.round(z_world if col == 2 else np.abs(z_world), 2)  # ~0.6 degree bins
    best = _first_by(upright, -height)
    return [dataclasses.replace(g, T_part_tcp=turns[k] @ g.T_part_tcp) for g, k in zip(grasps, best)]


def _first_by(primary: np.ndarray, secondary: np.ndarray) -> np.ndarray:
    """(G,) column index of each row's smallest ``primary``, ties broken by the smallest ``secondary``."""
    order = np.lexsort((secondary, primary), axis=-1)
    return order[:, 0]
