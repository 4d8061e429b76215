"""One scene: a scenario and a seed become a settled pile in a World, a render and an observation.

The seed is split (numpy SeedSequence) into independent streams for the pile and the sensor, so a
change of sensor parameters never changes the pile.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from cell.bin import BinBodies, BinSpec, spawn_bin
from cell.clutter import Pile, SettleParams, respawn_pile
from cell.mesh_import import part_from_mesh_file
from cell.part_catalog import get_part, is_registered, register_part
from cell.se3 import inv_T
from cell.world import World
from perception.camera import Camera, Intrinsics, RGBD, mount_pose
from perception.proposals import DetectorParams
from perception.sensor import MATERIAL_CODES, Observation, SensorParams, apply_sensor
from perception.visibility import visible_fractions
from scenarios.pile_cache import settled_pile
from scenarios.spec import Scenario

MM = 1e-3


def bin_spec(s: Scenario) -> BinSpec:
    """The cell's BinSpec (metres) from a scenario."""
    b = s.bin
    return BinSpec(inner_length_m=b.inner_length_mm * MM, inner_width_m=b.inner_width_mm * MM,
                   depth_m=b.depth_mm * MM, wall_thickness_m=b.wall_thickness_mm * MM)


def sensor_params(s: Scenario) -> SensorParams:
    """The perception SensorParams from a scenario (same field names)."""
    return SensorParams(**dataclasses.asdict(s.sensor))


def detector_params(s: Scenario, **overrides) -> DetectorParams:
    """The perception DetectorParams from a scenario (same field names; ``detector.source`` picks the
    proposal source, it is not a parameter of it)."""
    return DetectorParams(**{k: v for k, v in dataclasses.asdict(s.detector).items() if k != "source"}, **overrides)


def camera_setup(s: Scenario, spec: BinSpec) -> tuple[Intrinsics, np.ndarray]:
    """(intrinsics, T_world_cam) of the scenario's camera, aimed at the bin floor centre."""
    c = s.camera
    far = c.distance_mm * MM + 1.0
    intr = Intrinsics(c.width_px, c.height_px, c.fov_deg, near_m=0.1, far_m=far)
    return intr, mount_pose(spec.center_world_m, c.distance_mm * MM, c.tilt_deg, c.azimuth_deg)


@dataclasses.dataclass
class Scene:
    """A built scene; owns its World (close it, or use the scene as a context manager)."""

    scenario: Scenario
    seed: int
    world: World
    bin: BinSpec
    bodies: BinBodies
    pile: Pile
    camera: Camera
    clean: RGBD
    """Noise-free render (ground truth)."""
    observation: Observation
    """What the sensor delivers."""
    visibility: list[dict]
    """Per part of ``pile.parts``: px_count_all, px_count_visib, visib_fract."""

    def close(self) -> None:
        self.world.close()

    def __enter__(self) -> "Scene":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def material_map(self) -> np.ndarray:
        """(H, W) material codes per pixel of the clean render (-1 background; bin and tray matte)."""
        lut = {p.body_id: MATERIAL_CODES[get_part(p.name).material] for p in self.pile.parts}
        seg = self.clean.seg
        out = np.where(seg >= 0, MATERIAL_CODES["matte"], -1)
        for body, code in lut.items():
            out[seg == body] = code
        return out

    def T_cam_part(self) -> np.ndarray:
        """(N, 4, 4) ground-truth part poses in the camera frame, in ``pile.parts`` order."""
        T_cam_world = inv_T(self.camera.T_world_cam)
        return np.array([T_cam_world @ p.T_world_part for p in self.pile.parts]).reshape(-1, 4, 4)


def register_custom_parts(s: Scenario) -> None:
    """Convex-decompose (cached) and register the scenario's own mesh files as parts."""
    for path in s.custom_mesh_paths():
        if not is_registered(path.stem):
            register_part(part_from_mesh_file(path, path.stem))


def seed_streams(seed: int) -> tuple[np.random.SeedSequence, np.random.SeedSequence]:
    """(pile, sensor) streams of a scene seed: independent, so sensor settings never change the pile."""
    pile_seq, sensor_seq = np.random.SeedSequence(seed).spawn(2)
    return pile_seq, sensor_seq


def build_scene(s: Scenario, seed: int, settle_params: SettleParams = SettleParams()) -> Scene:
    """Build, settle, render and observe one scene of scenario ``s`` with ``seed``.

    The settled pile comes from :func:`scenarios.pile_cache.settled_pile` (simulated once per seed)
    and is spawned at rest in a fresh World."""
    pile_seq, sensor_seq = seed_streams(seed)
    spec = bin_spec(s)
    register_custom_parts(s)
    settled = settled_pile(s, spec, seed, np.random.default_rng(pile_seq), settle_params)
    world = World()
    try:
        bodies = spawn_bin(world, spec)
        pile = respawn_pile(world, settled)
        intr, T_world_cam = camera_setup(s, spec)
        camera = Camera(world, intr, T_world_cam)
        clean = camera.render()
        vis = visible_fractions(clean.seg, [(p.body_id, get_part(p.name), p.T_world_part) for p in pile.parts],
                                T_world_cam, intr)
        scene = Scene(s, seed, world, spec, bodies, pile, camera, clean, None, vis)  # type: ignore[arg-type]
        scene.observation = apply_sensor(clean.rgb, clean.depth_m, scene.material_map(), intr,
                                         sensor_params(s), np.random.default_rng(sensor_seq))
        return scene
    except BaseException:
        world.close()
        raise
