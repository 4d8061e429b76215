"""Parts from a user's own mesh file (STL, OBJ or PLY), convex-decomposed with coacd.

coacd takes 0.1-50 s per mesh, so its convex pieces are cached on disk under a key made of the
file's content hash and the decomposition settings; a second import of the same file is instant.
"""
from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path

import numpy as np
import trimesh

from cell.cache import cache_dir
from cell.part_model import MATERIALS, PartModel, build_part_model

log = logging.getLogger(__name__)

UNITS_TO_M = {"m": 1.0, "mm": 1e-3, "cm": 1e-2, "in": 0.0254}
SUFFIXES = (".stl", ".obj", ".ply")


def read_triangle_mesh(path: Path) -> trimesh.Trimesh:
    """The triangles of a mesh file, in the file's units; ValueError naming the file when it cannot
    be read or holds none."""
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as e:  # trimesh raises many kinds on a damaged file
        raise ValueError(f"{path}: cannot read mesh: {type(e).__name__}: {e}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{path}: no triangles in the file")
    return mesh


def _load_mesh(path: Path, units: str) -> trimesh.Trimesh:
    if path.suffix.lower() not in SUFFIXES:
        raise ValueError(f"{path}: unsupported mesh format {path.suffix!r}; use one of {', '.join(SUFFIXES)}")
    if units not in UNITS_TO_M:
        raise ValueError(f"unknown units {units!r}; use one of {', '.join(UNITS_TO_M)}")
    mesh = read_triangle_mesh(path)
    mesh.apply_scale(UNITS_TO_M[units])
    if not mesh.is_watertight:
        trimesh.repair.fill_holes(mesh)
    if not mesh.is_watertight:
        raise ValueError(f"{path}: mesh is not watertight (holes or non-manifold edges); close it first")
    return mesh


def convex_pieces(mesh: trimesh.Trimesh, key: str, threshold: float = 0.05) -> list[trimesh.Trimesh]:
    """coacd convex pieces of ``mesh`` (metres), cached under ``key``."""
    path = cache_dir("coacd") / f"{key}-{threshold:g}.npz"
    if path.exists():
        data = np.load(path)
        return [trimesh.Trimesh(data[f"v{i}"], data[f"f{i}"]) for i in range(int(data["n"]))]
    import coacd

    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(mesh.vertices, mesh.faces), threshold=threshold)
    pieces = [trimesh.Trimesh(np.asarray(v), np.asarray(f)) for v, f in parts]
    arrays = {"n": np.array(len(pieces))}
    for i, p in enumerate(pieces):
        arrays[f"v{i}"], arrays[f"f{i}"] = p.vertices, p.faces
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **arrays)
    tmp.replace(path)
    log.info("coacd: %d convex pieces for %s", len(pieces), key)
    return pieces


def part_from_mesh_file(path: str | Path, name: str, family: str = "custom", material: str = "matte",
                        density_kg_m3: float = 2700.0, units: str = "mm", threshold: float = 0.05,
                        rgba=(0.6, 0.6, 0.6, 1.0)) -> PartModel:
    """A PartModel from a watertight mesh file; no symmetries are assumed (annotate them yourself)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh file {path} does not exist")
    if material not in MATERIALS:
        raise ValueError(f"unknown material {material!r}; use one of {', '.join(MATERIALS)}")
    content = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    mesh = _load_mesh(path, units)
    pieces = convex_pieces(mesh, f"{content}-{units}", threshold)
    source = {"mesh_file": path.name, "sha256": content, "units": units, "coacd_threshold": threshold}
    return build_part_model(name=name, family=family, material=material, held_out=False, pieces=pieces,
                            density_kg_m3=density_kg_m3, symmetries_discrete=[], symmetries_continuous=[],
                            rgba=rgba, source=json.loads(json.dumps(source)), mesh=mesh)
