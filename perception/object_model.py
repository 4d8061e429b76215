"""ObjectModel: what perception and evaluation need of a part (surface samples, symmetries).

Built from a catalog PartModel or from a BOP dataset's ``models/obj_NNNNNN.ply`` (mm) and
``models_info.json``, so that datasets written by other tools can be scored too.
"""
from __future__ import annotations

import dataclasses
import functools
import json
from pathlib import Path

import numpy as np

from cell.symmetry import symmetry_transforms


@dataclasses.dataclass(frozen=True, eq=False)
class ObjectModel:
    """A rigid object's surface sample in metres, model frame."""

    obj_id: int
    name: str
    family: str
    points_m: np.ndarray
    """(M, 3) surface points."""
    normals: np.ndarray
    """(M, 3) outward unit normals at the points."""
    diameter_m: float
    symmetries: np.ndarray
    """(S, 4, 4) symmetry transforms, identity first (continuous axes sampled), for MSSD."""
    discrete: np.ndarray
    """(D, 4, 4) the discrete symmetries, identity first."""
    axis: np.ndarray | None
    """(3,) continuous symmetry axis through the origin, or None."""
    held_out: bool = False

    @functools.cached_property
    def half_extent_m(self) -> np.ndarray:
        """(3,) half the axis-aligned extent of the surface points, model frame."""
        return np.ptp(self.points_m, axis=0) / 2


def _sample(mesh, n: int, seed: int):
    import trimesh

    pts, face = trimesh.sample.sample_surface_even(mesh, n, seed=seed)
    if len(pts) < n // 2:  # very thin meshes: fall back to area-weighted sampling
        pts, face = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(pts), np.asarray(mesh.face_normals[face])


def from_part(obj_id: int, part, n_points: int = 1500) -> ObjectModel:
    """ObjectModel of a catalog :class:`cell.part_model.PartModel`."""
    pts, nrm = _sample(part.mesh, n_points, seed=obj_id)
    return ObjectModel(obj_id, part.name, part.family, pts, nrm, part.diameter_m,
                       symmetry_transforms(part.symmetries_discrete, part.symmetries_continuous),
                       symmetry_transforms(part.symmetries_discrete, []),
                       part.symmetries_continuous[0] if part.symmetries_continuous else None, part.held_out)


class ModelFileError(ValueError):
    """A BOP dataset's model files that are missing or cannot be read; names the file."""


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ModelFileError(f"{path}: not valid JSON ({e})") from None


def _read_mesh(path: Path, obj: int):
    """The triangle mesh of ``path`` (mm), or ModelFileError naming the file."""
    from cell.mesh_import import read_triangle_mesh

    if not path.is_file():
        raise ModelFileError(f"{path} is missing (models_info.json lists object {obj})")
    try:
        return read_triangle_mesh(path)
    except ValueError as e:
        raise ModelFileError(f"{path}: not a readable PLY mesh ({str(e).removeprefix(f'{path}: ')})") from None


def load_bop_models(dataset: Path, n_points: int = 1500) -> dict[int, ObjectModel]:
    """ObjectModels of every object of a BOP dataset, by obj_id (names and families from parts.json)."""
    info_path = dataset / "models" / "models_info.json"
    if not info_path.is_file():
        raise FileNotFoundError(f"{info_path} not found: is {dataset} a BOP dataset (binpick export-bop)?")
    info = _read_json(info_path)
    parts_path = dataset / "parts.json"
    parts = {p["obj_id"]: p for p in _read_json(parts_path)} if parts_path.is_file() else {}
    models = {}
    for key, entry in info.items():
        obj = int(key)
        if "diameter" not in entry:
            raise ModelFileError(f"{info_path}: object {key} has no 'diameter'")
        mesh = _read_mesh(dataset / "models" / f"obj_{obj:06d}.ply", obj)
        mesh.apply_scale(1e-3)
        disc = []
        for S in entry.get("symmetries_discrete", []):
            S = np.array(S, float).reshape(4, 4)
            S[:3, 3] *= 1e-3
            disc.append(S)
        cont = [np.array(c["axis"], float) for c in entry.get("symmetries_continuous", [])]
        pts, nrm = _sample(mesh, n_points, seed=obj)
        p = parts.get(obj, {})
        models[obj] = ObjectModel(obj, p.get("category", f"obj_{obj:06d}"), p.get("family", "all"), pts, nrm,
                                  entry["diameter"] * 1e-3, symmetry_transforms(disc, cont), symmetry_transforms(disc, []),
                                  cont[0] if cont else None, p.get("held_out", False))
    return models
