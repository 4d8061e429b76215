"""Scenario specs: TOML files parsed into typed, strictly validated dataclasses.

Every key has a type, a documented meaning and an allowed range; an unknown key, a wrong type or an
out-of-range value raises :class:`ScenarioError` naming the file, the key, the value and what is
allowed. Lengths are in mm and angles in degrees here (as a user writes them); :mod:`scenarios.scene`
converts to metres and radians.
"""
from __future__ import annotations

import dataclasses
import json
import tomllib
import typing
from pathlib import Path

from cell.part_catalog import PART_NAMES, HELD_OUT
from perception.proposals import DetectorParams
from perception.sensor import SensorParams

FILES_DIR = Path(__file__).parent / "files"
MIX_GROUPS = {"all": list(PART_NAMES), "seen": [n for n in PART_NAMES if n not in HELD_OUT],
              "held-out": list(HELD_OUT)}


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message names file, key, value and what is allowed."""


def _f(default, doc: str, lo=None, hi=None, choices=None):
    return dataclasses.field(default=default, metadata={"doc": doc, "range": (lo, hi), "choices": choices})


@dataclasses.dataclass(frozen=True)
class BinSection:
    inner_length_mm: float = _f(320.0, "inner size front to rear", 100, 800)
    inner_width_mm: float = _f(240.0, "inner size left to right", 100, 600)
    depth_mm: float = _f(200.0, "inner wall height (bin depth)", 80, 360)
    wall_thickness_mm: float = _f(10.0, "wall and floor thickness", 2, 40)


@dataclasses.dataclass(frozen=True)
class PartsSection:
    mix: tuple = _f(("seen",), "part names, or the groups 'seen', 'held-out', 'all'")
    weights: tuple = _f((), "relative draw weight per entry of the expanded mix (empty: uniform)")
    count: int = _f(0, "number of parts to drop (0: use fill_ratio)", 0, 150)
    fill_ratio: float = _f(0.0, "target top-down floor occupancy (0: use count)", 0.0, 0.95)
    max_parts: int = _f(90, "most parts dropped when filling to fill_ratio", 1, 150)
    custom_meshes: tuple = _f((), "your own watertight meshes (STL/OBJ/PLY, mm, relative to this file), "
                                  "added to the mix as parts named by file stem")


@dataclasses.dataclass(frozen=True)
class CameraSection:
    width_px: int = _f(640, "image width", 64, 1920)
    height_px: int = _f(480, "image height", 48, 1080)
    fov_deg: float = _f(50.0, "vertical field of view", 15, 100)
    distance_mm: float = _f(800.0, "distance from the camera to the bin floor centre", 250, 2500)
    tilt_deg: float = _f(20.0, "tilt of the viewing axis from vertical", 0, 60)
    azimuth_deg: float = _f(180.0, "side the camera leans from (0 = rear, 180 = robot side)", -360, 360)


@dataclasses.dataclass(frozen=True)
class SensorSection:
    """The sensor model's keys; names and defaults are :class:`perception.sensor.SensorParams`'."""

    clean: bool = _f(SensorParams.clean, "turn every sensor effect off")
    axial_noise_base_mm: float = _f(SensorParams.axial_noise_base_mm, "axial noise sigma at 0.4 m", 0, 20)
    axial_noise_quadratic_mm: float = _f(SensorParams.axial_noise_quadratic_mm,
                                         "growth of axial sigma per (m - 0.4)^2", 0, 50)
    lateral_noise_px: float = _f(SensorParams.lateral_noise_px, "sigma of lateral jitter", 0, 5)
    dark_noise_factor: float = _f(SensorParams.dark_noise_factor, "axial noise multiplier on dark material", 1, 10)
    incidence_dropout_start_deg: float = _f(SensorParams.incidence_dropout_start_deg,
                                            "incidence where dropout starts", 0, 90)
    incidence_dropout_full_deg: float = _f(SensorParams.incidence_dropout_full_deg,
                                           "incidence where every pixel drops", 0, 90)
    specular_dropout: float = _f(SensorParams.specular_dropout, "share of specular pixels lost", 0, 1)
    flying_pixel_prob: float = _f(SensorParams.flying_pixel_prob, "chance an edge pixel flies", 0, 1)
    edge_threshold_mm: float = _f(SensorParams.edge_threshold_mm, "depth jump that counts as an edge", 0.5, 200)
    holes_per_mpx: float = _f(SensorParams.holes_per_mpx, "random holes per million pixels", 0, 2000)
    hole_radius_px: float = _f(SensorParams.hole_radius_px, "mean hole radius", 0.5, 100)
    global_dropout: float = _f(SensorParams.global_dropout, "share of all pixels dropped", 0, 0.6)
    dropout_blob_px: float = _f(SensorParams.dropout_blob_px,
                                "size (Gaussian sigma) of the global dropout's blobs; 0 = pixel by pixel", 0, 50)


PROPOSAL_SOURCES = ("detector", "template", "perturbed")


@dataclasses.dataclass(frozen=True)
class DetectorSection:
    """The proposal source and the detector's keys; names and defaults (all but ``source``) are
    :class:`perception.proposals.DetectorParams`'."""

    source: str = _f("detector", "where the pick cell's coarse poses come from: 'detector' (segment + "
                                 "registration), 'template' (segment + template views) or 'perturbed' (ground "
                                 "truth + a heavy-tailed error, the detector.perturbed_* keys)", choices=PROPOSAL_SOURCES)
    erosion_px: int = _f(DetectorParams.erosion_px, "largest boundary erosion of a detected mask", 0, 20)
    leak_prob: float = _f(DetectorParams.leak_prob, "chance a mask leaks into a touching neighbour or the bin", 0, 1)
    leak_px: int = _f(DetectorParams.leak_px, "reach of a leak beyond the mask boundary", 1, 60)
    merge_prob: float = _f(DetectorParams.merge_prob, "chance an instance is merged with a touching neighbour", 0, 1)
    miss_prob: float = _f(DetectorParams.miss_prob, "chance a visible instance is missed", 0, 1)
    min_visib_fract: float = _f(DetectorParams.min_visib_fract, "instances less visible than this are never detected",
                                0, 1)
    min_points: int = _f(DetectorParams.min_points, "segments with fewer depth points give no proposal", 3, 100000)
    max_candidates: int = _f(DetectorParams.max_candidates, "most proposals per image", 1, 1024)
    perturbed_lateral_mm: float = _f(DetectorParams.perturbed_lateral_mm,
                                     "'perturbed' source: Student-t scale of the error across the viewing ray", 0, 50)
    perturbed_axial_mm: float = _f(DetectorParams.perturbed_axial_mm,
                                   "'perturbed' source: Student-t scale of the error along the viewing ray", 0, 50)
    perturbed_rotation_deg: float = _f(DetectorParams.perturbed_rotation_deg,
                                       "'perturbed' source: Student-t scale of the rotation error about a random axis",
                                       0, 45)
    perturbed_dof: float = _f(DetectorParams.perturbed_dof,
                              "'perturbed' source: Student-t degrees of freedom (small: heavy tails)", 1, 1000)


CONFIDENCE_MODES = ("refiner", "refiner_x_score")


@dataclasses.dataclass(frozen=True)
class PlannerSection:
    confidence: str = _f("refiner", "what the planner ranks candidates by: 'refiner' (the refiner's confidence) or "
                                    "'refiner_x_score' (times the proposal's score, the detector's evidence that the "
                                    "pose is in the right basin); 'none' ranks by the score and 'oracle' by 1 either way",
                         choices=CONFIDENCE_MODES)
    seal_offset_mm: float = _f(3.0, "suction grasps must also seal with the cup this far off the grasp point (both ways "
                                    "along both axes of the cup face): a margin for the pose error; 0 tests the point only", 0, 10)
    lift_retreat_mm: float = _f(0.0, "the lift first backs out this far along the approach axis (less where the load "
                                     "would come within 10 mm of a bin wall), then rises straight up; 0: straight up",
                                0, 150)


@dataclasses.dataclass(frozen=True)
class ExecutionSection:
    freeze_beyond_mm: float = _f(0.0, "parts whose centre lies farther than this from the target are held static while it "
                                      "is grasped and lifted: faster, but a frozen part cannot be pushed aside, so picks "
                                      "among wedged parts fail more (the README's Picking measures 100 mm); 0: every part "
                                      "is simulated", 0, 2000)
    sleep_until_touched: bool = _f(True, "during the grasp and lift the other parts sleep (are static) until the arm or "
                                         "a part faster than 2 cm/s touches them (slower pushes meet a wall), and sleep "
                                         "again after 0.1 s at rest; the settle after a pick simulates only what moves "
                                         "(the README's Picking measures the speed-up); false: every part is simulated "
                                         "from the start")


@dataclasses.dataclass(frozen=True)
class SweepSection:
    parameter: str = _f("", "a numeric scenario key swept by a campaign, e.g. 'parts.fill_ratio' (occupancy), "
                            "'bin.depth_mm', 'sensor.global_dropout', 'detector.min_visib_fract' (visibility), "
                            "'detector.perturbed_rotation_deg' (the perturbed source's error), 'detector.source' (the "
                            "proposal source) or 'planner.confidence' (what the planner ranks by)")
    values: tuple = _f((), "the levels; each is checked like the key itself")


@dataclasses.dataclass(frozen=True)
class Scenario:
    name: str = _f("unnamed", "scenario name")
    description: str = _f("", "one line shown by 'binpick scenarios'")
    bin: BinSection = dataclasses.field(default_factory=BinSection, metadata={"doc": "bin geometry"})
    parts: PartsSection = dataclasses.field(default_factory=PartsSection, metadata={"doc": "part mix"})
    camera: CameraSection = dataclasses.field(default_factory=CameraSection, metadata={"doc": "camera"})
    sensor: SensorSection = dataclasses.field(default_factory=SensorSection, metadata={"doc": "sensor model"})
    detector: DetectorSection = dataclasses.field(default_factory=DetectorSection,
                                                  metadata={"doc": "the proposal source and how the detector's "
                                                                   "segmentation fails"})
    planner: PlannerSection = dataclasses.field(default_factory=PlannerSection,
                                                metadata={"doc": "how the pick planner chooses among candidates"})
    execution: ExecutionSection = dataclasses.field(default_factory=ExecutionSection,
                                                    metadata={"doc": "how a pick is simulated"})
    sweep: SweepSection = dataclasses.field(default_factory=SweepSection,
                                            metadata={"doc": "one parameter a campaign runs at every level"})
    source: str = _f("<defaults>", "file the scenario came from")

    def custom_mesh_paths(self) -> list[Path]:
        """Absolute paths of ``parts.custom_meshes`` (relative entries are taken from the file's folder)."""
        base = Path(self.source).parent if self.source != "<defaults>" else Path.cwd()
        return [(base / p).resolve() for p in self.parts.custom_meshes]

    def sweep_levels(self) -> list[tuple[float | str | None, "Scenario"]]:
        """(value, scenario at that value) per sweep level; [(None, self)] without a sweep. Values of
        numeric keys are floats, of 'detector.source' and 'planner.confidence' strings."""
        if not self.sweep.parameter:
            return [(None, self)]
        section, key = self.sweep.parameter.split(".")
        kind = type(getattr(getattr(self, section), key))
        out = []
        for v in self.sweep.values:
            sub = dataclasses.replace(getattr(self, section), **{key: kind(v)})
            out.append((v if kind is str else float(v), dataclasses.replace(self, **{section: sub}, sweep=SweepSection())))
        return out

    def expanded_mix(self) -> list[str]:
        """Part names of the mix, groups expanded, duplicates removed, order kept."""
        names: list[str] = [Path(p).stem for p in self.parts.custom_meshes]
        for entry in self.parts.mix:
            for n in MIX_GROUPS.get(entry, [entry]):
                if n not in names:
                    names.append(n)
        return names


def _type_name(t) -> str:
    return {float: "a number", int: "an integer", bool: "true or false", str: "a string",
            tuple: "a list"}.get(t, str(t))


def _check_value(where: str, key: str, value, field: dataclasses.Field, ftype):
    lo, hi = field.metadata.get("range", (None, None))
    if ftype is bool:
        ok = isinstance(value, bool)
    elif ftype is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif ftype is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
    elif ftype is str:
        ok = isinstance(value, str)
    elif ftype is tuple:
        ok = isinstance(value, list)
        value = tuple(value) if ok else value
    else:
        ok = False
    if not ok:
        raise ScenarioError(f"{where}: {key} = {value!r} has the wrong type; expected {_type_name(ftype)}")
    if lo is not None and not (lo <= value <= hi):
        raise ScenarioError(f"{where}: {key} = {value!r} is out of range; allowed {lo} to {hi}")
    choices = field.metadata.get("choices")
    if choices and value not in choices:
        raise ScenarioError(f"{where}: {key} = {value!r} is not allowed; choose one of {', '.join(choices)}")
    return value


def _build(cls, table: dict, where: str, prefix: str):
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if not (cls is Scenario and f.name == "source")}
    kwargs = {}
    for key, value in table.items():
        full = f"{prefix}{key}"
        if key not in fields:
            raise ScenarioError(f"{where}: unknown key {full!r}; allowed keys here: {', '.join(fields)}")
        ftype = hints[key]
        if dataclasses.is_dataclass(ftype):
            if not isinstance(value, dict):
                raise ScenarioError(f"{where}: {full} must be a table [{full}]")
            kwargs[key] = _build(ftype, value, where, f"{full}.")
        else:
            kwargs[key] = _check_value(where, full, value, fields[key], ftype)
    return cls(**kwargs)


def toml_value(v) -> str:
    """A default as a scenario file writes it: true / false, quoted strings, [lists], numbers."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (str, tuple)):
        return json.dumps(list(v) if isinstance(v, tuple) else v)
    return repr(v)


def scenario_keys() -> list[tuple[str, object, str, str]]:
    """(section.key, default, what is allowed, meaning) of every key a scenario file may set."""
    out = []
    hints = typing.get_type_hints(Scenario)
    for sec in dataclasses.fields(Scenario):
        if not dataclasses.is_dataclass(hints[sec.name]):
            if sec.name != "source":
                out.append((sec.name, sec.default, _type_name(hints[sec.name]), sec.metadata["doc"]))
            continue
        sub_hints = typing.get_type_hints(hints[sec.name])
        for f in dataclasses.fields(hints[sec.name]):
            lo, hi = f.metadata.get("range", (None, None))
            choices = f.metadata.get("choices")
            allowed = (f"one of {', '.join(choices)}" if choices else f"{lo} to {hi}" if lo is not None
                       else _type_name(sub_hints[f.name]))
            out.append((f"{sec.name}.{f.name}", f.default, allowed, f.metadata["doc"]))
    return out


def _validate(s: Scenario, where: str) -> None:
    known = set(PART_NAMES) | set(MIX_GROUPS)
    for n in s.parts.mix:
        if not isinstance(n, str) or n not in known:
            raise ScenarioError(f"{where}: parts.mix entry {n!r} is not a part or group; allowed: "
                                f"{', '.join(sorted(MIX_GROUPS))}, {', '.join(PART_NAMES)}")
    for path in s.custom_mesh_paths():
        if not path.is_file() or path.suffix.lower() not in (".stl", ".obj", ".ply"):
            raise ScenarioError(f"{where}: parts.custom_meshes entry {str(path)!r} is not an STL, OBJ or PLY file")
        if path.stem in PART_NAMES:
            raise ScenarioError(f"{where}: parts.custom_meshes entry {path.name!r} is named like the built-in "
                                f"part {path.stem!r}; rename the file")
    if not s.parts.mix and not s.parts.custom_meshes:
        raise ScenarioError(f"{where}: parts.mix is empty; name at least one part or group")
    if s.parts.weights and len(s.parts.weights) != len(s.expanded_mix()):
        raise ScenarioError(f"{where}: parts.weights has {len(s.parts.weights)} entries; the expanded mix has "
                            f"{len(s.expanded_mix())} ({', '.join(s.expanded_mix())})")
    if any(not isinstance(w, (int, float)) or w < 0 for w in s.parts.weights):
        raise ScenarioError(f"{where}: parts.weights = {list(s.parts.weights)!r}; allowed: numbers >= 0")
    if (s.parts.count > 0) == (s.parts.fill_ratio > 0):
        raise ScenarioError(f"{where}: set exactly one of parts.count (1-150) and parts.fill_ratio (0.05-0.95); "
                            f"got count = {s.parts.count}, fill_ratio = {s.parts.fill_ratio}")
    if 0 < s.parts.fill_ratio < 0.05:
        raise ScenarioError(f"{where}: parts.fill_ratio = {s.parts.fill_ratio} is out of range; allowed 0.05 to 0.95")
    _validate_sweep(s, where)
    if s.sensor.incidence_dropout_full_deg <= s.sensor.incidence_dropout_start_deg:
        raise ScenarioError(f"{where}: sensor.incidence_dropout_full_deg = {s.sensor.incidence_dropout_full_deg} "
                            f"must exceed sensor.incidence_dropout_start_deg = {s.sensor.incidence_dropout_start_deg}")


SWEEPABLE = ("bin", "parts", "camera", "sensor", "detector", "planner", "execution")


def _choice_keys() -> list[str]:
    """The sweepable SECTION.KEY names whose levels are strings (keys with a fixed set of choices)."""
    sections = typing.get_type_hints(Scenario)
    return [f"{name}.{f.name}" for name in SWEEPABLE for f in dataclasses.fields(sections[name]) if f.metadata.get("choices")]


def _validate_sweep(s: Scenario, where: str) -> None:
    sw = s.sweep
    if not sw.parameter and not sw.values:
        return
    section, _, key = sw.parameter.partition(".")
    sec = getattr(s, section, None) if section in SWEEPABLE else None
    fields = {f.name: f for f in dataclasses.fields(sec)} if sec is not None else {}
    hints = typing.get_type_hints(type(sec)) if sec is not None else {}
    if key not in fields or not (hints[key] in (int, float) or fields[key].metadata.get("choices")):
        *others, last = [repr(k) for k in _choice_keys()]
        raise ScenarioError(f"{where}: sweep.parameter = {sw.parameter!r} is not a numeric scenario key, "
                            f"{', '.join(others)} or {last}; use SECTION.KEY with SECTION one of "
                            f"{', '.join(SWEEPABLE)}, e.g. 'parts.fill_ratio'")
    if not sw.values:
        raise ScenarioError(f"{where}: sweep.values is empty; list the levels of {sw.parameter}")
    for v in sw.values:
        _check_value(where, f"sweep.values entry of {sw.parameter}", v, fields[key], hints[key])
    for v, level in s.sweep_levels():
        _validate(level, f"{where} (sweep level {sw.parameter} = {v})")


def parse_scenario(text: str, where: str = "<string>") -> Scenario:
    """Parse and validate scenario TOML text; ``where`` names the file in errors."""
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{where}: not valid TOML: {e}") from None
    s = _build(Scenario, table, where, "")
    s = dataclasses.replace(s, source=where)
    _validate(s, where)
    return s


def scenario_files() -> dict[str, Path]:
    """Bundled scenario files by name."""
    return {p.stem: p for p in sorted(FILES_DIR.glob("*.toml"))}


def load_scenario(name_or_path: str) -> Scenario:
    """A bundled scenario by name ('dense') or a scenario file by path."""
    bundled = scenario_files()
    path = bundled.get(name_or_path, Path(name_or_path))
    if not path.is_file():
        raise ScenarioError(f"no scenario {name_or_path!r}: not a file, and not one of the bundled "
                            f"scenarios ({', '.join(bundled)})")
    return parse_scenario(path.read_text(), str(path))
