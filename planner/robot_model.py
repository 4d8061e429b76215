"""The planning robot: an xArm6 + tool in its own PyBullet client for IK and forward kinematics, and
its links as FCL collision objects.

Planning never touches the simulation's client: setting joints for a check cannot disturb the
running physics. Arm links use the xArm6's own collision meshes (V-HACD hulls shipped with
pybullet_data); the tool links are FCL primitives built from :class:`cell.arm_urdf.ToolGeometry`.
"""
from __future__ import annotations

import functools

import fcl
import numpy as np
import trimesh

from cell.arm import ARM_JOINTS, Arm
from cell.arm_urdf import ToolGeometry
from cell.se3 import T_from_pos_quat, make_T
from cell.world import PhysicsSettings, World

PLANNED_ARM_LINKS = (2, 3, 4, 5, 6)
"""Links that can reach the bin (the base and link 1 stay beside the robot's foot)."""
_JOINT_LIST, _ZERO_VELOCITIES = list(ARM_JOINTS), [[0.0]] * len(ARM_JOINTS)
"""The arguments of every joint reset in the planning client that do not change."""


@functools.lru_cache(maxsize=None)
def _mesh_bvh(path: str) -> fcl.BVHModel:
    mesh = trimesh.load(path, force="mesh")
    bvh = fcl.BVHModel()
    bvh.beginModel(len(mesh.vertices), len(mesh.faces))
    bvh.addSubModel(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int32))
    bvh.endModel()
    return bvh


def set_pose(obj: fcl.CollisionObject, T: np.ndarray) -> None:
    """Place an FCL object at a 4x4 pose: its rotation and translation set as they are (the same
    values as through an ``fcl.Transform``, without building one)."""
    obj.setRotation(T[:3, :3])
    obj.setTranslation(T[:3, 3])


def convex_geometry(vertices: np.ndarray, faces: np.ndarray) -> fcl.Convex:
    """An FCL convex shape from a convex piece's (V, 3) vertices and (F, 3) triangles."""
    flat = np.column_stack([np.full(len(faces), 3), faces]).ravel()
    return fcl.Convex(np.asarray(vertices, float), len(faces), flat)


def tool_shapes(tool: str, g: ToolGeometry, opening_m: float = 0.0) -> list[tuple[fcl.CollisionGeometry, np.ndarray]]:
    """(geometry, T_tcp_geom) of the tool's parts in the TCP frame (z along the approach)."""
    if tool == "suction":
        L, Lc = g.suction_shaft_length_m, g.cup_length_m
        z_flange = -g.T_flange_tcp_z_m("suction")
        return [(fcl.Cylinder(g.suction_shaft_radius_m, L), make_T(t=[0, 0, z_flange + L / 2])),
                (fcl.Cylinder(g.cup_radius_m, Lc), make_T(t=[0, 0, -Lc / 2]))]
    px, py, pz = g.palm_size_m
    fx, fy, fz = g.finger_size_m
    z_flange = -g.T_flange_tcp_z_m("jaw")
    half = min(opening_m, g.max_opening_m) / 2
    E = g.jaw_extension_m
    shapes = [(fcl.Cylinder(g.jaw_extension_radius_m, E), make_T(t=[0, 0, z_flange + E / 2])),
              (fcl.Box(px, py, pz), make_T(t=[0, 0, z_flange + E + pz / 2]))]
    for sign in (1, -1):
        shapes.append((fcl.Box(fx, fy, fz), make_T(t=[0, sign * (half + fy / 2), z_flange + E + pz + fz / 2])))
    return shapes


def jaw_closing_object(g: ToolGeometry, opening_m: float, T_world_tcp: np.ndarray) -> fcl.CollisionObject:
    """The space a jaw's fingers sweep as they close from ``opening_m`` at a TCP pose: a box between
    their inner faces (1 mm short of each), as wide and as long as a finger. Whatever lies in it
    besides the target is pinched with it."""
    fx, _, fz = g.finger_size_m
    z = -g.T_flange_tcp_z_m("jaw") + g.jaw_extension_m + g.palm_size_m[2] + fz / 2
    obj = fcl.CollisionObject(fcl.Box(fx, max(min(opening_m, g.max_opening_m) - 0.002, 1e-4), fz))
    set_pose(obj, T_world_tcp @ make_T(t=[0, 0, z]))
    return obj


class RobotModel:
    """Kinematics and collision geometry of one xArm6 + tool, in a private PyBullet client."""

    def __init__(self, tool: str, geometry: ToolGeometry = ToolGeometry(), T_world_base: np.ndarray | None = None):
        self.tool, self.geometry = tool, geometry
        self.world = World(PhysicsSettings(gravity_m_s2=0.0))
        self.arm = Arm(self.world, tool, T_world_base, geometry)
        p = self.world.p
        self.lower_rad, self.upper_rad = self.arm.lower_rad, self.arm.upper_rad
        self.max_velocity_rad_s = self.arm.max_velocity_rad_s
        self._links: list[tuple[int, fcl.CollisionObject, np.ndarray]] = []
        for link in PLANNED_ARM_LINKS:
            for d in p.getCollisionShapeData(self.arm.body, link):
                T_com_geom = T_from_pos_quat(d[5], d[6])
                self._links.append((link, fcl.CollisionObject(_mesh_bvh(d[4].decode())), T_com_geom))
        self.opening_m = geometry.max_opening_m
        self._tool_objs = [(fcl.CollisionObject(gm), T) for gm, T in tool_shapes(tool, geometry, self.opening_m)]
        self._attached: list[tuple[fcl.CollisionObject, np.ndarray]] = []
        self._rebuild()

    def close(self) -> None:
        self.world.close()

    def objects(self) -> list[fcl.CollisionObject]:
        return [o for _, o, _ in self._links] + [o for o, _ in self._tool_objs] + [o for o, _ in self._attached]

    def set_opening(self, opening_m: float) -> None:
        """Jaw fingers' gap used for collision checks."""
        if self.tool == "jaw":
            self.opening_m = opening_m
            shapes = tool_shapes("jaw", self.geometry, opening_m)
            self._tool_objs = [(o, T) for (o, _), (_, T) in zip(self._tool_objs, shapes)]

    def attach(self, pieces: list[trimesh.Trimesh], T_tcp_part: np.ndarray) -> None:
        """Carry a part's convex pieces rigidly with the TCP (for transfer planning)."""
        self.detach()
        for pc in pieces:
            self._attached.append((fcl.CollisionObject(convex_geometry(pc.vertices, pc.faces)), T_tcp_part))
        self._rebuild()

    def detach(self) -> None:
        if self._attached:
            self._attached = []
            self._rebuild()

    def _rebuild(self) -> None:
        self.manager = fcl.DynamicAABBTreeCollisionManager()
        self.manager.registerObjects(self.objects())
        self.manager.setup()
        self.tool_manager = fcl.DynamicAABBTreeCollisionManager()
        self.tool_manager.registerObjects([o for o, _ in self._tool_objs + self._attached])
        self.tool_manager.setup()

    # -- kinematics -----------------------------------------------------------------------------
    def _set_joints(self, q_rad: np.ndarray) -> None:
        """Set the six joints (velocities 0) in one call: half the cost of six, and this runs for
        every state OMPL checks. Only in this client: in the physics world the one-call reset
        changed later steps slightly, so :class:`cell.arm.Arm` keeps one call per joint."""
        self.world.p.resetJointStatesMultiDof(self.arm.body, _JOINT_LIST, targetValues=[[float(v)] for v in q_rad],
                                              targetVelocities=_ZERO_VELOCITIES)

    def fk_tcp(self, q_rad: np.ndarray) -> np.ndarray:
        """4x4 world pose of the TCP at joint positions ``q_rad``."""
        self._set_joints(q_rad)
        return self.arm.T_world_tcp()

    def solve_ik(self, T_world_tcp: np.ndarray, q_seed: np.ndarray, restarts: int = 3) -> np.ndarray | None:
        """(6,) joints reaching the pose within 0.5 mm / 0.1 degree and the joint limits, or None."""
        return self.arm.solve_ik(T_world_tcp, q_seed=q_seed, restarts=restarts, tol_m=5e-4, tol_rad=2e-3)

    def place(self, q_rad: np.ndarray) -> None:
        """Move the collision objects to configuration ``q_rad``."""
        p = self.world.p
        self._set_joints(q_rad)
        states = p.getLinkStates(self.arm.body, list(PLANNED_ARM_LINKS) + [self.arm.tcp_link],
                                 computeForwardKinematics=True)
        T_link = {link: T_from_pos_quat(s[0], s[1]) for link, s in zip(PLANNED_ARM_LINKS, states)}
        T_tcp = T_from_pos_quat(states[-1][4], states[-1][5])
        for link, obj, T_cg in self._links:
            set_pose(obj, T_link[link] @ T_cg)
        self.place_tool(T_tcp)
        self.manager.update()

    def place_tool(self, T_world_tcp: np.ndarray) -> None:
        """Move only the tool (and attached part) objects to a TCP pose, for fast grasp screening:
        ``tool_manager`` is up to date after it, the whole arm's ``manager`` only after :meth:`place`."""
        for obj, T in self._tool_objs + self._attached:
            set_pose(obj, T_world_tcp @ T)
        self.tool_manager.update()



def joint_limits(robot: RobotModel, wrap_limit_rad: float = np.pi) -> tuple[np.ndarray, np.ndarray]:
    """Planning bounds: the URDF limits with the +-2 pi joints narrowed to +-``wrap_limit_rad``."""
    return np.maximum(robot.lower_rad, -wrap_limit_rad), np.minimum(robot.upper_rad, wrap_limit_rad)

