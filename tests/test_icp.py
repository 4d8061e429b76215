"""The ICP baseline recovers a perturbed pose from a clean observation of the part."""
import numpy as np

from cell.part_catalog import get_part
from cell.se3 import make_T
from perception.object_model import from_part
from refiner.icp import icp_refine
from scipy.spatial.transform import Rotation


def test_icp_recovers_a_small_perturbation_and_keeps_a_good_pose():
    m = from_part(1, get_part("stepped_block"))
    T_gt = make_T(Rotation.from_euler("xyz", [20, -10, 35], degrees=True).as_matrix(), [0.02, -0.01, 0.55])
    # what a camera at the origin sees: the model points facing it
    pts = m.points_m @ T_gt[:3, :3].T + T_gt[:3, 3]
    facing = np.einsum("ij,ij->i", m.normals @ T_gt[:3, :3].T, pts) < 0
    obs = pts[facing]
    dT = make_T(Rotation.from_rotvec([0.0, 0.06, 0.04]).as_matrix(), [0.004, -0.003, 0.002])
    T0 = np.array([T_gt @ dT, T_gt])
    T, conf = icp_refine(obs, T0, [m, m])
    te0 = np.linalg.norm(T0[0, :3, 3] - T_gt[:3, 3])
    te = np.linalg.norm(T[:, :3, 3] - T_gt[:3, 3], axis=1)
    assert te0 > 0.004 and te[0] < 0.0015 and te[1] < 0.001
    assert conf[1] > 0.5
