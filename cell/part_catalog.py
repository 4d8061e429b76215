"""The catalog of 18 procedural part categories in 7 families, looked up by name.

Each category is a builder from named parameters (millimetres in the parameter names, metres in
the geometry) to convex pieces, plus its family, material, density and BOP-style symmetries.
Three categories are held out of training: ``hex_cap``, ``pipe_clamp`` and ``lever``.
"""
from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

from cell import part_pieces as pc
from cell.part_model import PartModel, build_part_model
from cell.symmetry import AXES, discrete_generators, group_closure

MM = 1e-3
STEEL, ALUMINIUM, PLASTIC = 7850.0, 2700.0, 1200.0


class UnknownPart(KeyError):
    """A part name that is not in the catalog; lists the available names."""

    def __init__(self, name: str, available: list[str]):
        self.name, self.available = name, available
        super().__init__(f"unknown part {name!r}; available: {', '.join(available)}")

    def __str__(self) -> str:
        return self.args[0]


@dataclasses.dataclass(frozen=True)
class PartDef:
    """How to build one category: builder, default parameters, and annotations."""

    name: str
    family: str
    builder: Callable[..., list]
    params: dict
    material: str
    density_kg_m3: float
    rgba: tuple
    discrete: tuple = ()
    """Generators as (axis, fold), e.g. (('z', 2),)."""
    continuous: tuple = ()
    """Axes of continuous symmetry, e.g. ('z',)."""
    held_out: bool = False


# -- builders (parameters in mm) -------------------------------------------------------------------
def l_bracket(leg_a_mm, leg_b_mm, width_mm, thickness_mm):
    a, b, w, t = (v * MM for v in (leg_a_mm, leg_b_mm, width_mm, thickness_mm))
    return pc.box([a, w, t], [a / 2, 0, t / 2]) + pc.box([t, w, b - t], [t / 2, 0, t + (b - t) / 2])


def z_bracket(flange_mm, web_mm, width_mm, thickness_mm):
    f, h, w, t = (v * MM for v in (flange_mm, web_mm, width_mm, thickness_mm))
    return (pc.box([f, w, t], [-f / 2 + t / 2, 0, -h / 2 + t / 2])
            + pc.box([t, w, h - 2 * t], [0, 0, 0])
            + pc.box([f, w, t], [f / 2 - t / 2, 0, h / 2 - t / 2]))


def u_bracket(base_mm, wall_mm, width_mm, thickness_mm):
    b, h, w, t = (v * MM for v in (base_mm, wall_mm, width_mm, thickness_mm))
    return (pc.box([b, w, t], [0, 0, t / 2])
            + pc.box([t, w, h - t], [-b / 2 + t / 2, 0, t + (h - t) / 2])
            + pc.box([t, w, h - t], [b / 2 - t / 2, 0, t + (h - t) / 2]))


def sleeve(outer_radius_mm, inner_radius_mm, length_mm):
    return pc.annulus(inner_radius_mm * MM, outer_radius_mm * MM, length_mm * MM)


def flanged_sleeve(outer_radius_mm, inner_radius_mm, length_mm, flange_radius_mm, flange_mm):
    ri, ro, L, rf, tf = (v * MM for v in (inner_radius_mm, outer_radius_mm, length_mm, flange_radius_mm, flange_mm))
    # the flange ring reaches 1 mm into the tube wall and its wedges are turned half a facet: overlapping
    # pieces union cleanly, coincident faces do not
    return pc.annulus(ri, ro, L, z0_m=0.0) + pc.annulus(ro - 0.001, rf, tf, z0_m=0.0, angle_start_rad=np.pi / pc.SECTIONS)


def round_cap(radius_mm, height_mm, wall_mm):
    r, h, t = (v * MM for v in (radius_mm, height_mm, wall_mm))
    return pc.cylinder(r, t, [0, 0, t / 2]) + pc.annulus(r - t, r, h - t, z0_m=t)


def hex_cap(apothem_mm, height_mm, wall_mm):
    a, h, t = (v * MM for v in (apothem_mm, height_mm, wall_mm))
    return pc.prism(pc.regular_polygon(6, a), t, 0.0) + pc.regular_polygon_ring(6, a - t, a, h - t, t)


def c_clip(outer_radius_mm, inner_radius_mm, thickness_mm, gap_deg):
    gap = np.radians(gap_deg)
    return pc.annulus(inner_radius_mm * MM, outer_radius_mm * MM, thickness_mm * MM,
                      angle_start_rad=gap / 2, angle_span_rad=2 * np.pi - gap)


def w_clip(span_mm, height_mm, wire_mm, thickness_mm):
    s, h, d, t = (v * MM for v in (span_mm, height_mm, wire_mm, thickness_mm))
    xs = np.linspace(-s / 2, s / 2, 5)
    ys = np.array([h / 2, -h / 2, h / 2, -h / 2, h / 2])
    pieces = []
    for k in range(4):
        pieces += pc.tilted_bar([xs[k], ys[k]], [xs[k + 1], ys[k + 1]], d, t)
    return pieces


def box_housing(length_mm, width_mm, height_mm, wall_mm):
    L, W, H, t = (v * MM for v in (length_mm, width_mm, height_mm, wall_mm))
    return (pc.box([L, W, t], [0, 0, t / 2])
            + pc.box([L, t, H - t], [0, W / 2 - t / 2, t + (H - t) / 2])
            + pc.box([L, t, H - t], [0, -W / 2 + t / 2, t + (H - t) / 2])
            + pc.box([t, W - 2 * t, H - t], [L / 2 - t / 2, 0, t + (H - t) / 2])
            + pc.box([t, W - 2 * t, H - t], [-L / 2 + t / 2, 0, t + (H - t) / 2]))


def motor_housing(radius_mm, length_mm, boss_radius_mm, boss_mm):
    r, L, rb, lb = (v * MM for v in (radius_mm, length_mm, boss_radius_mm, boss_mm))
    return pc.cylinder(r, L, [0, 0, L / 2]) + pc.cylinder(rb, lb, [0, 0, L + lb / 2])


def gearbox_housing(length_mm, width_mm, height_mm, boss_radius_mm, boss_mm):
    L, W, H, rb, lb = (v * MM for v in (length_mm, width_mm, height_mm, boss_radius_mm, boss_mm))
    return pc.box([L, W, H], [0, 0, H / 2]) + pc.cylinder(rb, lb, [L / 4, W / 2 + lb / 2, H * 0.6], axis="y")


def pipe_clamp(inner_radius_mm, thickness_mm, width_mm, tab_mm):
    ri, t, w, tab = (v * MM for v in (inner_radius_mm, thickness_mm, width_mm, tab_mm))
    arch = pc.annulus(ri, ri + t, w, angle_start_rad=0.0, angle_span_rad=np.pi, axis="y")
    x_tab = ri + t + tab / 2 - t / 2
    return arch + pc.box([tab + t, w, t], [x_tab, 0, -t / 2]) + pc.box([tab + t, w, t], [-x_tab, 0, -t / 2])


def c_clamp(height_mm, reach_mm, bar_mm, screw_radius_mm):
    h, r, b, rs = (v * MM for v in (height_mm, reach_mm, bar_mm, screw_radius_mm))
    return (pc.box([b, b, h], [0, 0, 0])
            + pc.box([r, b, b], [b / 2 + r / 2, 0, h / 2 - b / 2])
            + pc.box([r * 0.7, b, b], [b / 2 + r * 0.35, 0, -h / 2 + b / 2])
            + pc.cylinder(rs, h * 0.45, [b / 2 + r - rs, 0, h / 2 - b - h * 0.225], axis="z"))


def stepped_block(length_mm, width_mm, height_mm, step_mm, boss_radius_mm):
    L, W, H, s, rb = (v * MM for v in (length_mm, width_mm, height_mm, step_mm, boss_radius_mm))
    return (pc.box([L, W, H - s], [0, 0, (H - s) / 2])
            + pc.box([L * 0.55, W, s], [-L * 0.225, 0, H - s / 2])
            + pc.cylinder(rb, s, [L * 0.25, W * 0.15, H - s / 2]))


def lever(length_mm, bar_mm, hub_radius_mm, tip_radius_mm, thickness_mm):
    L, b, rh, rt, t = (v * MM for v in (length_mm, bar_mm, hub_radius_mm, tip_radius_mm, thickness_mm))
    # bar and tip sit flush with the hub's underside, so the lever has no 180-degree flip symmetry
    return (pc.box([L, b, t * 0.6], [0, 0, -t * 0.2])
            + pc.cylinder(rh, t, [-L / 2, 0, 0]) + pc.cylinder(rt, t * 0.6, [L / 2, 0, -t * 0.2]))


def offset_flange(radius_mm, thickness_mm, boss_radius_mm, boss_mm, offset_mm):
    r, t, rb, lb, o = (v * MM for v in (radius_mm, thickness_mm, boss_radius_mm, boss_mm, offset_mm))
    return pc.cylinder(r, t, [0, 0, t / 2]) + pc.cylinder(rb, lb, [o, 0, t + lb / 2])


GREY, DARK, STEEL_RGBA = (0.70, 0.70, 0.72, 1), (0.18, 0.18, 0.2, 1), (0.85, 0.86, 0.9, 1)

DEFS: dict[str, PartDef] = {d.name: d for d in [
    PartDef("l_bracket", "brackets", l_bracket, dict(leg_a_mm=60, leg_b_mm=35, width_mm=30, thickness_mm=4),
            "matte", ALUMINIUM, (0.80, 0.55, 0.25, 1)),
    PartDef("z_bracket", "brackets", z_bracket, dict(flange_mm=30, web_mm=40, width_mm=28, thickness_mm=4),
            "matte", ALUMINIUM, (0.30, 0.60, 0.85, 1), discrete=(("y", 2),)),
    PartDef("u_bracket", "brackets", u_bracket, dict(base_mm=50, wall_mm=30, width_mm=26, thickness_mm=4),
            "matte", ALUMINIUM, (0.55, 0.80, 0.35, 1), discrete=(("z", 2),)),
    PartDef("sleeve_short", "sleeves", sleeve, dict(outer_radius_mm=15, inner_radius_mm=10, length_mm=22),
            "specular", STEEL, STEEL_RGBA, discrete=(("x", 2),), continuous=("z",)),
    PartDef("sleeve_long", "sleeves", sleeve, dict(outer_radius_mm=11, inner_radius_mm=7, length_mm=60),
            "specular", STEEL, (0.75, 0.78, 0.82, 1), discrete=(("x", 2),), continuous=("z",)),
    PartDef("flanged_sleeve", "sleeves", flanged_sleeve,
            dict(outer_radius_mm=12, inner_radius_mm=8, length_mm=35, flange_radius_mm=20, flange_mm=4),
            "specular", STEEL, (0.65, 0.68, 0.72, 1), continuous=("z",)),
    PartDef("round_cap", "caps", round_cap, dict(radius_mm=24, height_mm=18, wall_mm=3),
            "matte", PLASTIC, (0.85, 0.25, 0.25, 1), continuous=("z",)),
    PartDef("hex_cap", "caps", hex_cap, dict(apothem_mm=20, height_mm=16, wall_mm=3),
            "matte", PLASTIC, (0.90, 0.75, 0.20, 1), discrete=(("z", 6),), held_out=True),
    PartDef("c_clip", "clips", c_clip, dict(outer_radius_mm=18, inner_radius_mm=13, thickness_mm=5, gap_deg=70),
            "dark", STEEL, DARK, discrete=(("x", 2),)),
    PartDef("w_clip", "clips", w_clip, dict(span_mm=56, height_mm=22, wire_mm=5, thickness_mm=6),
            "dark", STEEL, (0.25, 0.22, 0.30, 1), discrete=(("y", 2),)),
    PartDef("box_housing", "housings", box_housing, dict(length_mm=56, width_mm=38, height_mm=26, wall_mm=3),
            "dark", ALUMINIUM, (0.22, 0.25, 0.28, 1), discrete=(("z", 2),)),
    PartDef("motor_housing", "housings", motor_housing,
            dict(radius_mm=18, length_mm=38, boss_radius_mm=6, boss_mm=8),
            "matte", ALUMINIUM, GREY, continuous=("z",)),
    PartDef("gearbox_housing", "housings", gearbox_housing,
            dict(length_mm=48, width_mm=34, height_mm=28, boss_radius_mm=8, boss_mm=8),
            "matte", ALUMINIUM, (0.45, 0.50, 0.60, 1)),
    PartDef("pipe_clamp", "clamps", pipe_clamp, dict(inner_radius_mm=15, thickness_mm=4, width_mm=22, tab_mm=14),
            "specular", STEEL, (0.80, 0.80, 0.85, 1), discrete=(("z", 2),), held_out=True),
    PartDef("c_clamp", "clamps", c_clamp, dict(height_mm=56, reach_mm=34, bar_mm=9, screw_radius_mm=4),
            "dark", STEEL, (0.35, 0.20, 0.15, 1)),
    PartDef("stepped_block", "machined", stepped_block,
            dict(length_mm=50, width_mm=32, height_mm=26, step_mm=9, boss_radius_mm=6),
            "matte", ALUMINIUM, (0.60, 0.62, 0.55, 1)),
    PartDef("lever", "machined", lever, dict(length_mm=64, bar_mm=12, hub_radius_mm=11, tip_radius_mm=7,
                                             thickness_mm=10),
            "matte", ALUMINIUM, (0.40, 0.70, 0.70, 1), held_out=True),
    PartDef("offset_flange", "machined", offset_flange,
            dict(radius_mm=24, thickness_mm=6, boss_radius_mm=9, boss_mm=14, offset_mm=9),
            "specular", STEEL, (0.70, 0.72, 0.78, 1)),
]}

PART_NAMES = tuple(DEFS)
HELD_OUT = tuple(n for n, d in DEFS.items() if d.held_out)
FAMILIES = tuple(sorted({d.family for d in DEFS.values()}))

_CACHE: dict[str, PartModel] = {}
_CUSTOM: dict[str, PartModel] = {}


def part_def(name: str) -> PartDef:
    """The definition of one category; raises :class:`UnknownPart` listing valid names."""
    try:
        return DEFS[name]
    except KeyError:
        raise UnknownPart(name, list(PART_NAMES) + sorted(_CUSTOM)) from None



def register_part(model: PartModel) -> None:
    """Add a user's part (e.g. from :func:`cell.mesh_import.part_from_mesh_file`) to the catalog."""
    if model.name in DEFS:
        raise ValueError(f"part name {model.name!r} is taken by a built-in category")
    _CUSTOM[model.name] = model


def is_registered(name: str) -> bool:
    """True for built-in categories and parts added with :func:`register_part`."""
    return name in DEFS or name in _CUSTOM


def get_part(name: str) -> PartModel:
    """The PartModel of a category (built once per process, then cached)."""
    if name in _CUSTOM:
        return _CUSTOM[name]
    if name not in _CACHE:
        d = part_def(name)
        gens = discrete_generators(list(d.discrete))
        _CACHE[name] = build_part_model(
            name=d.name, family=d.family, material=d.material, held_out=d.held_out,
            pieces=d.builder(**d.params), density_kg_m3=d.density_kg_m3,
            symmetries_discrete=group_closure(gens) if gens else [],
            symmetries_continuous=[AXES[a] for a in d.continuous], rgba=d.rgba,
            source={"builder": d.builder.__name__, "params": d.params, "version": 1},
        )
    return _CACHE[name]


def part_names(include_held_out: bool = True) -> list[str]:
    """Names of the built-in categories, optionally without the held-out three."""
    return [n for n in PART_NAMES if include_held_out or not DEFS[n].held_out]
