"""Symmetry groups of parts in the BOP convention.

``symmetries_discrete`` holds (4, 4) rigid motions excluding the identity; ``symmetries_continuous``
holds axes (through the model origin) of full rotational symmetry. Units: metres and radians.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from cell.se3 import make_T

AXES = {"x": np.array([1.0, 0.0, 0.0]), "y": np.array([0.0, 1.0, 0.0]), "z": np.array([0.0, 0.0, 1.0])}


def axis_permutation_rotations() -> np.ndarray:
    """(24, 3, 3) the proper rotations that permute and flip the coordinate axes."""
    from itertools import permutations, product

    out = []
    for perm in permutations(range(3)):
        for signs in product([1, -1], repeat=3):
            R = np.zeros((3, 3))
            for i, j in enumerate(perm):
                R[i, j] = signs[i]
            if np.linalg.det(R) > 0:
                out.append(R)
    return np.array(out)


def rotation_T(axis: str | np.ndarray, angle_rad: float) -> np.ndarray:
    """(4, 4) rotation about an axis ('x', 'y', 'z' or a (3,) vector) through the origin."""
    a = AXES[axis] if isinstance(axis, str) else np.asarray(axis, float) / np.linalg.norm(axis)
    return make_T(Rotation.from_rotvec(a * angle_rad).as_matrix())


def group_closure(generators: list[np.ndarray], max_size: int = 64) -> list[np.ndarray]:
    """All products of (4, 4) generators, identity excluded, as a list without duplicates."""
    group = [np.eye(4)]
    frontier = [np.eye(4)]
    while frontier:
        new = []
        for A in frontier:
            for G in generators:
                C = G @ A
                if not any(np.allclose(C, B, atol=1e-9) for B in group):
                    group.append(C)
                    new.append(C)
                    if len(group) > max_size:
                        raise ValueError(f"symmetry group exceeds {max_size} elements; is a generator irrational?")
        frontier = new
    return group[1:]


def discrete_generators(spec: list[tuple[str, int]]) -> list[np.ndarray]:
    """Generators from ``[(axis, fold), ...]``, e.g. ``[('z', 6)]`` for a hexagonal part."""
    return [rotation_T(axis, 2 * np.pi / fold) for axis, fold in spec]


def symmetry_transforms(symmetries_discrete, symmetries_continuous, continuous_steps: int = 72) -> np.ndarray:
    """(S, 4, 4) every symmetry of a part, identity first, continuous axes sampled in ``continuous_steps``.

    With one continuous axis this is the product of the discretised continuous rotations with the
    discrete group, as in the BOP toolkit. Parts with two or more continuous axes (spheres) are not
    in the catalog and raise.
    """
    discrete = [np.eye(4)] + [np.asarray(S, float) for S in symmetries_discrete]
    if len(symmetries_continuous) > 1:
        raise ValueError("more than one continuous symmetry axis is not supported")
    if not symmetries_continuous:
        return np.stack(discrete)
    axis = np.asarray(symmetries_continuous[0], float)
    rots = [rotation_T(axis, 2 * np.pi * k / continuous_steps) for k in range(continuous_steps)]
    return np.stack([R @ D for D in discrete for R in rots])


def surface_deviation_m(surface_points: np.ndarray, T: np.ndarray, probe_points: np.ndarray) -> float:
    """Largest distance from ``T``-moved probe points (N, 3) to a dense surface sample (M, 3), metres.

    Close to zero (the sample spacing) when ``T`` maps the part onto itself.
    """
    from scipy.spatial import cKDTree

    moved = probe_points @ T[:3, :3].T + T[:3, 3]
    dist, _ = cKDTree(surface_points).query(moved)
    return float(np.max(dist))
