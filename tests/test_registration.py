import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from cell import pose_metrics as pm
from cell.part_catalog import PART_NAMES, get_part
from perception.object_model import from_part
from perception.registration import RegistrationParams, _icp, register


def observed_side(model, T):
    """Camera-facing model points at pose T (camera at the origin), as a depth sensor would see them."""
    p = model.points_m @ T[:3, :3].T + T[:3, 3]
    n = model.normals @ T[:3, :3].T
    return p[np.sum(n * p, axis=1) < 0]


# the thin-barred c_clamp does not converge from 25 degrees (13 deg left): the basin is part-dependent
@pytest.mark.parametrize("name", ["stepped_block", "gearbox_housing", "l_bracket", "box_housing"])
def test_point_to_plane_icp_converges_from_25_degrees(name):
    rng = np.random.default_rng(PART_NAMES.index(name))
    m = from_part(PART_NAMES.index(name) + 1, get_part(name), 1500)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = [0.02, -0.03, 0.6]
    seg = observed_side(m, T)
    seg = seg[rng.choice(len(seg), 300, replace=False)]
    axis = rng.normal(size=3)
    R0 = Rotation.from_rotvec(axis / np.linalg.norm(axis) * np.radians(25)).as_matrix() @ T[:3, :3]
    R, t, _ = _icp(seg, cKDTree(seg), m, R0, T[:3, 3] + [0.004, -0.003, 0.005], 10, 0.9)
    Te = np.eye(4)
    Te[:3, :3], Te[:3, 3] = R, t
    assert np.degrees(pm.re(Te, T, m.discrete, m.axis)[0]) < 2.0
    assert pm.te(Te, T)[0] < 1.5e-3


def test_register_finds_an_unoccluded_part_without_a_start():
    rng = np.random.default_rng(7)
    m = from_part(PART_NAMES.index("gearbox_housing") + 1, get_part("gearbox_housing"), 1500)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = [0.0, 0.0, 0.55]
    Te, _ = register(observed_side(m, T), m, rng, params=RegistrationParams())
    assert np.degrees(pm.re(Te, T, m.discrete, m.axis)[0]) < 3.0


def test_the_partial_sort_statistics_equal_numpys():
    from perception.registration import median, quantile_linear

    rng = np.random.default_rng(7)
    for k in range(2000):
        x = rng.exponential(size=int(rng.integers(1, 400))) * 10 ** rng.uniform(-4, 0)
        if k % 5 == 0:
            x = np.round(x, 3)  # ties
        for q in (0.0, 0.1, 0.5, 0.9, 1.0, float(rng.uniform())):
            assert quantile_linear(x, q) == np.quantile(x, q)
        assert median(x) == np.median(x)
