"""PartModel: one part category's geometry, mass properties and symmetries (metres, model frame).

The model frame has its origin at the centre of mass, so every proper symmetry of the part is a pure
rotation about the origin (a rigid motion that maps a uniform solid onto itself fixes its centroid).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json

import numpy as np
import trimesh
from scipy.spatial.distance import pdist

MATERIALS = ("matte", "dark", "specular")
"""Material tags read by the sensor model."""


@dataclasses.dataclass(frozen=True, eq=False)
class PartModel:
    """A rigid part: watertight surface mesh, convex collision pieces, mass and symmetries.

    All geometry is in metres in the model frame (origin at the centre of mass).
    """

    name: str
    """Category name, e.g. 'l_bracket'."""
    family: str
    """Family, e.g. 'brackets'."""
    material: str
    """One of :data:`MATERIALS`."""
    held_out: bool
    """True for the categories kept out of training (unseen-category split)."""
    mesh: trimesh.Trimesh
    """Watertight surface (the union of ``pieces``)."""
    pieces: tuple[trimesh.Trimesh, ...]
    """Convex pieces whose union is ``mesh``: the collision geometry."""
    density_kg_m3: float
    """Material density."""
    mass_kg: float
    """Mass from the mesh volume and density."""
    inertia_kg_m2: np.ndarray
    """(3, 3) inertia tensor about the centre of mass, model axes."""
    diameter_m: float
    """Largest distance between two surface points."""
    symmetries_discrete: tuple[np.ndarray, ...]
    """(4, 4) proper rigid motions (excluding the identity) that map the part onto itself."""
    symmetries_continuous: tuple[np.ndarray, ...]
    """Unit (3,) axes through the origin about which every rotation maps the part onto itself."""
    rgba: tuple[float, float, float, float]
    """Display colour."""
    source: dict
    """How the model was made: builder parameters, or a mesh file and its content hash."""

    @property
    def content_hash(self) -> str:
        """Hash of what determines the geometry (builder name and parameters, or the mesh file's hash)."""
        blob = json.dumps(self.source, sort_keys=True, default=float).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    @property
    def extents_m(self) -> np.ndarray:
        """(3,) axis-aligned extents of the mesh in the model frame."""
        return self.mesh.extents.copy()

    def sample_surface(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n, 3) points drawn uniformly on the surface, metres, model frame."""
        return self.sample_surface_faces(n, rng)[0]

    def sample_surface_faces(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(n, 3) points drawn uniformly on the surface and (n,) the index of the face of each."""
        areas = self.mesh.area_faces
        face = rng.choice(len(areas), size=n, p=areas / areas.sum())
        tri = self.mesh.triangles[face]
        u, v = rng.random(n), rng.random(n)
        flip = u + v > 1
        u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
        return tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0]), face


def union_of_pieces(pieces: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Watertight boolean union of convex pieces (manifold3d backend).

    Builders avoid pieces that share faces only partly (coincident faces leave near-duplicate
    vertices); pieces that overlap, or that share whole faces exactly, union cleanly.
    """
    return trimesh.boolean.union(list(pieces), engine="manifold")


def build_part_model(name: str, family: str, material: str, held_out: bool,
                     pieces: list[trimesh.Trimesh], density_kg_m3: float,
                     symmetries_discrete: list[np.ndarray], symmetries_continuous: list[np.ndarray],
                     rgba, source: dict, mesh: trimesh.Trimesh | None = None) -> PartModel:
    """Make a PartModel from convex pieces (and optionally a given surface mesh).

    Without ``mesh`` the surface is the boolean union of the pieces (manifold3d backend). Geometry
    is re-centred on the centre of mass; symmetry rotations are taken about that centre.
    """
    if material not in MATERIALS:
        raise ValueError(f"part {name!r}: material {material!r} is not one of {MATERIALS}")
    if mesh is None:
        mesh = pieces[0].copy() if len(pieces) == 1 else union_of_pieces(pieces)
    mesh = mesh.copy()
    mesh.merge_vertices()  # as any reader of the exported file will; must not open the surface
    if not mesh.is_watertight:
        raise ValueError(f"part {name!r}: surface mesh is not watertight")
    if mesh.volume < 0:
        mesh.invert()
    mesh.density = density_kg_m3
    com = mesh.center_mass.copy()
    mesh.apply_translation(-com)
    moved = []
    for pc in pieces:
        q = pc.copy()
        q.apply_translation(-com)
        moved.append(q)
    hull = mesh.convex_hull.vertices
    return PartModel(
        name=name, family=family, material=material, held_out=held_out, mesh=mesh,
        pieces=tuple(moved), density_kg_m3=density_kg_m3, mass_kg=float(mesh.mass),
        inertia_kg_m2=np.array(mesh.moment_inertia), diameter_m=float(pdist(hull).max()),
        symmetries_discrete=tuple(np.asarray(S, float) for S in symmetries_discrete),
        symmetries_continuous=tuple(np.asarray(a, float) / np.linalg.norm(a) for a in symmetries_continuous),
        rgba=tuple(float(c) for c in rgba), source=source,
    )
