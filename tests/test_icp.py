"""The ICP baseline recovers a perturbed pose from a clean observation of the part, and the turn
of partly occluded parts from a noisy one."""
import numpy as np

from cell.part_catalog import get_part
from cell.se3 import make_T
from perception.object_model import from_part
from refiner.icp import icp_refine
from scipy.spatial.transform import Rotation


def _seen(m, T_gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(camera-frame model points, facing mask) of what a camera at the origin sees of ``m`` at ``T_gt``."""
    pts = m.points_m @ T_gt[:3, :3].T + T_gt[:3, 3]
    return pts, np.einsum("ij,ij->i", m.normals @ T_gt[:3, :3].T, pts) < 0


def test_icp_recovers_a_small_perturbation_and_keeps_a_good_pose():
    m = from_part(1, get_part("stepped_block"))
    T_gt = make_T(Rotation.from_euler("xyz", [20, -10, 35], degrees=True).as_matrix(), [0.02, -0.01, 0.55])
    pts, facing = _seen(m, T_gt)
    obs = pts[facing]
    dT = make_T(Rotation.from_rotvec([0.0, 0.06, 0.04]).as_matrix(), [0.004, -0.003, 0.002])
    T0 = np.array([T_gt @ dT, T_gt])
    T, conf = icp_refine(obs, T0, [m, m])
    te0 = np.linalg.norm(T0[0, :3, 3] - T_gt[:3, 3])
    te = np.linalg.norm(T[:, :3, 3] - T_gt[:3, 3], axis=1)
    assert te0 > 0.004 and te[0] < 0.0015 and te[1] < 0.001
    assert conf[1] > 0.5


def test_icp_turns_partly_occluded_parts_back():
    """Thin parts seen in part (a neighbour hides the points beyond a vertical plane near their
    centre), 0.7 mm depth noise, 5 degrees and 3 mm off: the median rotation error after ICP is below
    0.75 degrees (0.58 with the shipped 95 % trimming; 80 % trimming leaves 0.95)."""
    rng = np.random.default_rng(0)
    errors = []
    for name in ("l_bracket", "c_clamp", "w_clip"):
        m = from_part(1, get_part(name))
        for k in range(8):
            T_gt = make_T(Rotation.random(random_state=k).as_matrix(), [0.02, -0.01, 0.9])
            pts, facing = _seen(m, T_gt)
            side = rng.normal(size=3)
            side[2] = 0
            seen = facing & ((pts - T_gt[:3, 3]) @ (side / np.linalg.norm(side)) < 0.005)
            obs = pts[seen] + rng.normal(0, 0.0007, (seen.sum(), 3))
            axis = rng.normal(size=3)
            dT = make_T(Rotation.from_rotvec(axis / np.linalg.norm(axis) * np.radians(5)).as_matrix(),
                        rng.normal(0, 0.003, 3))
            T, _ = icp_refine(obs, (T_gt @ dT)[None], [m])
            errors.append(np.degrees(Rotation.from_matrix(T[0, :3, :3].T @ T_gt[:3, :3]).magnitude()))
    assert np.median(errors) < 0.75
