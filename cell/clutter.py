"""Clutter: drop a part mix into the bin, settle it, and record the pile.

Parts start on a grid of cells above the bin (no initial overlap), with uniformly random
orientations, and fall in waves. Settling is judged by displacement over a window, not velocity
(faceted parts report small velocities while at rest), with a timeout. Parts that end outside the
bin are removed and recorded as escaped. A quiet window can end on a pile that has not found its
rest, so :func:`rest_after_respawn` also checks the recorded pile the way every scene spawns it.
"""
from __future__ import annotations

import dataclasses
import logging

import numpy as np
from scipy.spatial.transform import Rotation

from cell.bin import BinSpec, inside_inner_volume, spawn_bin, zone_of
from cell.occupancy import mean_footprint_m2, occupancy
from cell.part_body import spawn_part
from cell.part_catalog import get_part
from cell.part_model import PartModel
from cell.se3 import T_from_pos_quat, inv_T, make_T, rotation_angle_rad
from cell.world import World

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class SettleParams:
    """When a pile counts as settled."""

    window_s: float = 0.1
    """Displacement is measured over windows of this length."""
    max_translation_m: float = 5e-4
    """Largest movement of any part over one window."""
    max_rotation_rad: float = 0.005
    """Largest rotation of any part over one window."""
    timeout_s: float = 5.0
    """Give up (and report unsettled) after this much simulated time."""
    rest_probe_s: float = 2.0
    """The respawn rest check (:func:`rest_after_respawn`): simulated time with nothing touching the pile."""
    rest_max_move_m: float = 5e-4
    """Largest move of any part over the probe for the pile to count as at rest."""
    rest_rounds: int = 8
    """Probes at most; after a failed one the pile settles on and is recorded again."""


@dataclasses.dataclass(frozen=True)
class SettleReport:
    """How settling went."""

    settled: bool
    sim_time_s: float
    steps: int
    moving_parts: int = 0
    """Parts still over the tolerance in the last window (0 when settled); a few jittering parts in a
    dense pile are a contact-solver artefact, reported rather than hidden."""


@dataclasses.dataclass(frozen=True)
class PlacedPart:
    """One part resting in the bin."""

    body_id: int
    name: str
    T_world_part: np.ndarray
    """4x4 ground-truth pose (model frame = centre of mass)."""
    zone: str
    """Bin zone of the part's centre."""


@dataclasses.dataclass(frozen=True)
class Pile:
    """The settled pile: parts, escaped parts, occupancy and settling reports."""

    parts: tuple[PlacedPart, ...]
    escaped: tuple[str, ...]
    """Names of parts that left the bin and were removed."""
    occupancy: float
    """Share of the inner floor covered from above, [0, 1]."""
    settle: tuple[SettleReport, ...]
    """One report per wave, then one per failed rest probe."""
    rest_moves_m: tuple[float, ...] = ()
    """Largest move of any part in each respawn rest probe, metres (empty when not checked)."""


def body_poses(world: World, body_ids) -> np.ndarray:
    """(N, 4, 4) world poses of bodies."""
    out = []
    for b in body_ids:
        pos, quat = world.p.getBasePositionAndOrientation(b)
        out.append(T_from_pos_quat(pos, quat))
    return np.array(out).reshape(-1, 4, 4)


def settle(world: World, body_ids, params: SettleParams = SettleParams()) -> SettleReport:
    """Step until no body moves more than the tolerance over a window, or the timeout."""
    dt = world.settings.time_step_s
    window = max(1, int(round(params.window_s / dt)))
    limit = int(round(params.timeout_s / dt))
    steps = 0
    prev = body_poses(world, body_ids)
    while steps < limit:
        world.step(window)
        steps += window
        now = body_poses(world, body_ids)
        if not np.all(np.isfinite(now)):
            raise FloatingPointError("physics produced a non-finite pose while settling")
        dt_m = np.linalg.norm(now[:, :3, 3] - prev[:, :3, 3], axis=1) if len(now) else np.zeros(0)
        dr = np.array([rotation_angle_rad(a[:3, :3], b[:3, :3]) for a, b in zip(now, prev)])
        moving = int(np.count_nonzero((dt_m >= params.max_translation_m) | (dr >= params.max_rotation_rad)))
        if moving == 0:
            return SettleReport(True, steps * dt, steps)
        prev = now
    log.warning("pile not settled after %.1f s: %d parts still moving", steps * dt, moving)
    return SettleReport(False, steps * dt, steps, moving)


def drop_slots(spec: BinSpec, cell_m: float, n: int, rng: np.random.Generator,
               start_height_m: float) -> np.ndarray:
    """(n, 3) bin-frame start positions on a grid of ``cell_m`` cells above the floor, in random order."""
    nx = max(1, int(spec.inner_length_m // cell_m))
    ny = max(1, int(spec.inner_width_m // cell_m))
    layers = int(np.ceil(n / (nx * ny)))
    xs = (np.arange(nx) - (nx - 1) / 2) * cell_m
    ys = (np.arange(ny) - (ny - 1) / 2) * cell_m
    slots = []
    for k in range(layers):
        layer = [(x, y, start_height_m + k * cell_m) for x in xs for y in ys]
        slots += [layer[i] for i in rng.permutation(len(layer))]
    return np.array(slots[:n])


def _drop_wave(world: World, spec: BinSpec, models: list[PartModel], rng: np.random.Generator,
               floor_clear_m: float, pile_top_m: float) -> list[int]:
    """Spawn ``models`` on a grid of cells whose lowest layer clears the pile top (bin-frame z)."""
    cell = max(m.diameter_m for m in models) * 1.05
    start = max(spec.depth_m * 0.3, floor_clear_m, pile_top_m + 0.01) + cell / 2
    slots = drop_slots(spec, cell, len(models), rng, start)
    rots = Rotation.random(len(models), random_state=rng).as_matrix()
    ids = []
    for m, slot, R in zip(models, slots, rots):
        jitter = rng.uniform(-0.1, 0.1, 2) * cell
        T_bin = make_T(R, [slot[0] + jitter[0], slot[1] + jitter[1], slot[2]])
        ids.append(spawn_part(world, m, spec.T_world_bin @ T_bin))
    return ids


def spawn_pile(world: World, spec: BinSpec, mix: list[str], rng: np.random.Generator,
               count: int | None = None, fill_ratio: float | None = None, max_parts: int = 80,
               weights: list[float] | None = None, settle_params: SettleParams = SettleParams(),
               wave_size: int = 40) -> Pile:
    """Drop parts drawn from ``mix`` into the bin until ``count`` parts or ``fill_ratio`` occupancy.

    Exactly one of ``count`` and ``fill_ratio`` must be given. With ``fill_ratio`` parts are added
    in waves, each sized from the mean footprint by a Poisson coverage model, until the occupancy
    reaches the target or ``max_parts`` have been dropped.
    """
    if (count is None) == (fill_ratio is None):
        raise ValueError("give exactly one of count and fill_ratio")
    models = {n: get_part(n) for n in mix}
    p = None if weights is None else np.asarray(weights, float) / np.sum(weights)
    body_names: dict[int, str] = {}
    reports, escaped = [], []
    footprint = None
    dropped = 0
    while True:
        if count is not None:
            n_wave = min(wave_size, count - dropped)
        else:
            occ = _occupancy_of(world, spec, body_names)
            if occ >= fill_ratio or dropped >= max_parts:
                break
            if footprint is None:
                footprint = np.mean([mean_footprint_m2(m, rng, 8) for m in models.values()])
            need = -spec.floor_area_m2 * (np.log(1 - fill_ratio) - np.log(1 - occ)) / footprint
            n_wave = int(np.clip(np.ceil(need), 1, min(wave_size, max_parts - dropped)))
        if n_wave <= 0:
            break
        names = list(rng.choice(mix, size=n_wave, p=p))
        ids = _drop_wave(world, spec, [models[n] for n in names], rng, floor_clear_m=0.02,
                         pile_top_m=_pile_top_m(world, spec, body_names))
        body_names.update(zip(ids, names))
        dropped += n_wave
        reports.append(settle(world, list(body_names), settle_params))
        escaped += _remove_escaped(world, spec, body_names)
        if count is not None and dropped >= count:
            break
    pile = _record(world, spec, body_names, tuple(escaped), tuple(reports))
    log.info("pile: %d parts, %d escaped, occupancy %.2f", len(pile.parts), len(escaped), pile.occupancy)
    return pile


def _record(world: World, spec: BinSpec, body_names: dict[int, str], escaped: tuple[str, ...],
            reports: tuple[SettleReport, ...]) -> Pile:
    """The pile as it lies now in ``world``, parts in body-id order."""
    T_bin_world = inv_T(spec.T_world_bin)
    ids = sorted(body_names)
    poses = body_poses(world, ids)
    zones = zone_of(spec, (T_bin_world @ poses)[:, :3, 3]) if ids else []
    parts = tuple(PlacedPart(b, body_names[b], T, str(z)) for b, T, z in zip(ids, poses, zones))
    return Pile(parts=parts, escaped=escaped, occupancy=_occupancy_of(world, spec, body_names), settle=reports)


def rest_after_respawn(spec: BinSpec, pile: Pile, params: SettleParams = SettleParams()) -> Pile:
    """``pile`` recorded again until it stays at rest when spawned anew, as every scene spawns it.

    A pile recorded mid-simulation rests partly on its contacts' solver state; spawned again at the
    same poses it starts without that state, and a part held only by it slides, or pops out of an
    overlap the old contacts held. Each round spawns the pile with its bin in a fresh World and
    simulates ``params.rest_probe_s`` with nothing touching it. When no part moves
    ``params.rest_max_move_m`` the pile is returned as it was spawned; otherwise it settles on from
    there and is recorded again, for at most ``params.rest_rounds`` probes (0: no check).
    """
    moves: list[float] = []
    if params.rest_rounds <= 0:
        return pile
    for _ in range(params.rest_rounds):
        with World() as world:
            spawn_bin(world, spec)
            spawned = respawn_pile(world, pile)
            body_names = {p.body_id: p.name for p in spawned.parts}
            before = body_poses(world, body_names)
            world.step(int(round(params.rest_probe_s / world.settings.time_step_s)))
            after = body_poses(world, body_names)
            if not np.all(np.isfinite(after)):
                raise FloatingPointError("physics produced a non-finite pose in the pile's rest probe")
            moves.append(float(np.linalg.norm(after[:, :3, 3] - before[:, :3, 3], axis=1).max(initial=0.0)))
            if moves[-1] < params.rest_max_move_m:
                return dataclasses.replace(pile, rest_moves_m=tuple(moves))
            report = settle(world, list(body_names), params)
            escaped = pile.escaped + tuple(_remove_escaped(world, spec, body_names))
            pile = _record(world, spec, body_names, escaped, pile.settle + (report,))
    log.warning("pile still moved %.1f mm in its last rest probe of %d", moves[-1] * 1000, len(moves))
    return dataclasses.replace(pile, rest_moves_m=tuple(moves))


def _pile_top_m(world: World, spec: BinSpec, body_names: dict[int, str]) -> float:
    """Highest point of any part above the bin floor (0 for an empty bin), metres."""
    if not body_names:
        return 0.0
    floor_z = spec.T_world_bin[2, 3]
    return max(world.p.getAABB(b)[1][2] for b in body_names) - floor_z


def _occupancy_of(world: World, spec: BinSpec, body_names: dict[int, str]) -> float:
    ids = list(body_names)
    T_bin_world = inv_T(spec.T_world_bin)
    poses = body_poses(world, ids)
    return occupancy(spec, [(get_part(body_names[b]), T_bin_world @ T) for b, T in zip(ids, poses)])


def _remove_escaped(world: World, spec: BinSpec, body_names: dict[int, str]) -> list[str]:
    """Remove bodies whose centre is outside the bin's inner volume; their names."""
    T_bin_world = inv_T(spec.T_world_bin)
    gone = []
    for b in list(body_names):
        pos, _ = world.p.getBasePositionAndOrientation(b)
        p_bin = (T_bin_world @ np.append(pos, 1.0))[:3]
        if not inside_inner_volume(spec, p_bin, margin_m=0.005)[0]:
            log.warning("part %s (body %d) escaped the bin at %s; removed", body_names[b], b, np.round(p_bin, 3))
            world.p.removeBody(b)
            gone.append(body_names.pop(b))
    return gone


def pile_to_json(pile: Pile) -> dict:
    """A JSON-able record of a pile (poses as nested lists; floats round-trip exactly)."""
    return {"parts": [{"body_id": p.body_id, "name": p.name, "T_world_part": p.T_world_part.tolist(), "zone": p.zone}
                      for p in pile.parts],
            "escaped": list(pile.escaped), "occupancy": pile.occupancy,
            "settle": [dataclasses.asdict(r) for r in pile.settle], "rest_moves_m": list(pile.rest_moves_m)}


def pile_from_json(d: dict) -> Pile:
    """The inverse of :func:`pile_to_json`."""
    parts = tuple(PlacedPart(int(p["body_id"]), str(p["name"]), np.array(p["T_world_part"], float), str(p["zone"]))
                  for p in d["parts"])
    return Pile(parts, tuple(d["escaped"]), float(d["occupancy"]), tuple(SettleReport(**r) for r in d["settle"]),
                tuple(float(m) for m in d.get("rest_moves_m", ())))


def respawn_pile(world: World, pile: Pile) -> Pile:
    """The pile's parts spawned at rest at their recorded poses, in recorded order; the same pile
    with the new body ids."""
    parts = tuple(dataclasses.replace(p, body_id=spawn_part(world, get_part(p.name), p.T_world_part))
                  for p in pile.parts)
    return dataclasses.replace(pile, parts=parts)
