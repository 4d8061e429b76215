"""Spawning a PartModel as a PyBullet rigid body.

The collision shape is one OBJ with an ``o pieceN`` block per convex piece (PyBullet then builds a
compound of convex hulls, keeping every concavity); files are cached by the model's content hash.
"""
from __future__ import annotations

import os
import shutil
import tempfile

import numpy as np
import pybullet
import trimesh

from cell.cache import cache_dir, write_text_atomic
from cell.part_model import PartModel
from cell.se3 import pos_quat_from_T
from cell.world import World


def write_pieces_obj(pieces, path) -> None:
    """Write convex pieces to one OBJ, one object block per piece (atomic rename)."""
    lines, offset = [], 1
    for k, piece in enumerate(pieces):
        lines.append(f"o piece{k}")
        lines += [f"v {x:.7f} {y:.7f} {z:.7f}" for x, y, z in piece.vertices]
        lines += [f"f {a + offset} {b + offset} {c + offset}" for a, b, c in piece.faces]
        offset += len(piece.vertices)
    write_text_atomic(path, "\n".join(lines) + "\n")


def part_files(model: PartModel, rewrite: bool = False) -> tuple[str, str]:
    """(collision OBJ, visual OBJ) paths for a model, written on first use (again with ``rewrite``)."""
    d = cache_dir("parts", f"{model.name}-{model.content_hash}")
    col, vis = d / "collision.obj", d / "visual.obj"
    if rewrite or not col.exists():
        write_pieces_obj(model.pieces, col)
    if rewrite or not vis.exists():
        write_text_atomic(vis, trimesh.exchange.obj.export_obj(model.mesh, include_normals=False,
                                                          include_color=False, include_texture=False))
    return str(col), str(vis)


def _shapes(p, model: PartModel, col_file: str, vis_file: str) -> tuple[int, int]:
    """(collision shape, visual shape) ids from the model's cached OBJ files."""
    return (p.createCollisionShape(p.GEOM_MESH, fileName=col_file),
            p.createVisualShape(p.GEOM_MESH, fileName=vis_file, rgbaColor=list(model.rgba)))


def spawn_part(world: World, model: PartModel, T_world_part: np.ndarray) -> int:
    """Create a dynamic body for ``model`` at ``T_world_part`` (model frame = centre of mass); its id."""
    p = world.p
    try:
        col, vis = _shapes(p, model, *part_files(model))
    except pybullet.error:  # a damaged cache file (edited, or left by another version): write both again
        files = part_files(model, rewrite=True)
        # PyBullet remembers a failed load by file name for the rest of the client's life, so this
        # client reads fresh copies under new names
        with tempfile.TemporaryDirectory(dir=os.path.dirname(files[0])) as tmp:
            copies = [shutil.copy(f, os.path.join(tmp, os.path.basename(f))) for f in files]
            col, vis = _shapes(p, model, *copies)
    pos, quat = pos_quat_from_T(T_world_part)
    # PyBullet reports and sets a base's pose as that of its inertial frame, so the inertial frame
    # is kept equal to the model frame (origin at the centre of mass, identity rotation); the
    # products of inertia are dropped, a small error for these near-axis-aligned parts.
    body = p.createMultiBody(
        baseMass=model.mass_kg, baseCollisionShapeIndex=col, baseVisualShapeIndex=vis,
        basePosition=pos.tolist(), baseOrientation=quat.tolist(),
    )
    world.set_dynamics_defaults(body)
    p.changeDynamics(body, -1, localInertiaDiagonal=np.maximum(np.diag(model.inertia_kg_m2), 1e-9).tolist())
    return body
