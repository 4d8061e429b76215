"""URDFs of pybullet_data's xArm6 with a suction tool or a parallel-jaw tool on its flange.

The tool links are appended to the stock ``xarm6_robot.urdf`` (mesh paths made absolute), ending in
a massless ``tcp`` link whose pose is the tool centre point: ``T_flange_tcp`` per tool below. The
flange is link6; its z axis points out of the flange (down at the zero pose).
"""
from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import pybullet_data

from cell.cache import cache_dir

TOOLS = ("suction", "jaw")


@dataclasses.dataclass(frozen=True)
class ToolGeometry:
    """Dimensions of both tools, metres."""

    suction_shaft_length_m: float = 0.24
    """Long and thin, so the wrist stays above the rim of a deep bin."""
    suction_shaft_radius_m: float = 0.008
    cup_radius_m: float = 0.010
    """Outer radius of the suction cup rim."""
    cup_length_m: float = 0.010
    palm_size_m: tuple = (0.03, 0.09, 0.03)
    """Jaw palm box (x, y along the finger stroke, z along the flange axis)."""
    finger_size_m: tuple = (0.016, 0.008, 0.05)
    """Finger box (x, y thickness, z length)."""
    max_opening_m: float = 0.08
    """Largest gap between the fingers."""
    jaw_extension_m: float = 0.17
    """Rod between the flange and the jaw's palm (same purpose as the long suction shaft)."""
    jaw_extension_radius_m: float = 0.012

    def T_flange_tcp_z_m(self, tool: str) -> float:
        """Offset of the TCP along the flange z axis: the cup face, or the fingertip midpoint minus 1 cm."""
        if tool == "suction":
            return self.suction_shaft_length_m + self.cup_length_m
        return self.jaw_extension_m + self.palm_size_m[2] + self.finger_size_m[2] - 0.01


def _box(size, xyz, rgba="0.2 0.2 0.2 1"):
    s = " ".join(f"{v:.5f}" for v in size)
    o = " ".join(f"{v:.5f}" for v in xyz)
    return (f'<visual><origin xyz="{o}"/><geometry><box size="{s}"/></geometry>'
            f'<material name="tool"><color rgba="{rgba}"/></material></visual>'
            f'<collision><origin xyz="{o}"/><geometry><box size="{s}"/></geometry></collision>')


def _cyl(r, length, z, rgba="0.2 0.2 0.2 1"):
    return (f'<visual><origin xyz="0 0 {z:.5f}"/><geometry><cylinder radius="{r:.5f}" length="{length:.5f}"/>'
            f'</geometry><material name="tool"><color rgba="{rgba}"/></material></visual>'
            f'<collision><origin xyz="0 0 {z:.5f}"/><geometry><cylinder radius="{r:.5f}" length="{length:.5f}"/>'
            f'</geometry></collision>')


def _inertial(mass):
    return (f'<inertial><mass value="{mass}"/><origin xyz="0 0 0"/>'
            f'<inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial>')


def _fixed(name, parent, child, z):
    return (f'<joint name="{name}" type="fixed"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="0 0 {z:.5f}"/></joint>')


def tool_xml(tool: str, g: ToolGeometry) -> str:
    """URDF links and joints of one tool, attached to link6."""
    tcp = f'<link name="tcp">{_inertial(0.0)}</link>'
    if tool == "suction":
        L, Lc = g.suction_shaft_length_m, g.cup_length_m
        body = (f'<link name="suction_tool">{_inertial(0.12)}'
                f'{_cyl(g.suction_shaft_radius_m, L, L / 2, "0.6 0.6 0.65 1")}'
                f'{_cyl(g.cup_radius_m, Lc, L + Lc / 2, "0.1 0.1 0.1 1")}</link>')
        return body + _fixed("tool_joint", "link6", "suction_tool", 0.0) + tcp + _fixed(
            "tcp_joint", "suction_tool", "tcp", g.T_flange_tcp_z_m("suction"))
    if tool == "jaw":
        px, py, pz = g.palm_size_m
        fx, fy, fz = g.finger_size_m
        half = g.max_opening_m / 2
        E = g.jaw_extension_m
        palm = (f'<link name="jaw_palm">{_inertial(0.30)}{_cyl(g.jaw_extension_radius_m, E, E / 2, "0.6 0.6 0.65 1")}'
                f'{_box(g.palm_size_m, (0, 0, E + pz / 2), "0.3 0.3 0.35 1")}</link>')
        xml = palm + _fixed("tool_joint", "link6", "jaw_palm", 0.0)
        for side, sign in (("left", 1), ("right", -1)):
            xml += (f'<link name="finger_{side}">{_inertial(0.04)}'
                    f'{_box(g.finger_size_m, (0, sign * fy / 2, fz / 2), "0.15 0.15 0.15 1")}</link>'
                    f'<joint name="finger_{side}_joint" type="prismatic"><parent link="jaw_palm"/>'
                    f'<child link="finger_{side}"/><origin xyz="0 0 {E + pz:.5f}"/>'
                    f'<axis xyz="0 {sign} 0"/><limit lower="0" upper="{half:.5f}" effort="60" velocity="0.2"/>'
                    f'</joint>')
        return xml + tcp + _fixed("tcp_joint", "jaw_palm", "tcp", g.T_flange_tcp_z_m("jaw"))
    raise ValueError(f"unknown tool {tool!r}; available: {', '.join(TOOLS)}")


def arm_urdf_path(tool: str, g: ToolGeometry = ToolGeometry()) -> str:
    """Path of the composed xArm6 + tool URDF (written to the cache once per geometry)."""
    stock = Path(pybullet_data.getDataPath()) / "xarm" / "xarm6_robot.urdf"
    text = stock.read_text().replace("package://xarm_description/", f"{stock.parent / 'xarm_description'}/")
    text = text.replace("</robot>", tool_xml(tool, g) + "\n</robot>")
    key = hashlib.sha256(text.encode()).hexdigest()[:12]
    path = cache_dir("arm") / f"xarm6_{tool}_{key}.urdf"
    if not path.exists():
        tmp = path.with_suffix(".tmp")
        tmp.write_text(text)
        tmp.replace(path)
    return str(path)
