"""Spawning a PartModel as a PyBullet rigid body.

The collision shape is one OBJ with an ``o pieceN`` block per convex piece (PyBullet then builds a
compound of convex hulls, keeping every concavity); files are cached by the model's content hash.
"""
from __future__ import annotations


import numpy as np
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


def part_files(model: PartModel) -> tuple[str, str]:
    """(collision OBJ, visual OBJ) paths for a model, written on first use."""
    d = cache_dir("parts", f"{model.name}-{model.content_hash}")
    col, vis = d / "collision.obj", d / "visual.obj"
    if not col.exists():
        write_pieces_obj(model.pieces, col)
    if not vis.exists():
        write_text_atomic(vis, trimesh.exchange.obj.export_obj(model.mesh, include_normals=False,
                                                          include_color=False, include_texture=False))
    return str(col), str(vis)


def spawn_part(world: World, model: PartModel, T_world_part: np.ndarray) -> int:
    """Create a dynamic body for ``model`` at ``T_world_part`` (model frame = centre of mass); its id."""
    p = world.p
    col_file, vis_file = part_files(model)
    col = p.createCollisionShape(p.GEOM_MESH, fileName=col_file)
    vis = p.createVisualShape(p.GEOM_MESH, fileName=vis_file, rgbaColor=list(model.rgba))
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
