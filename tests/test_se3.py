import numpy as np
from scipy.spatial.transform import Rotation

from cell.se3 import T_from_pos_quat, cross3


def test_cross3_gives_the_bits_of_np_cross():
    rng = np.random.default_rng(0)
    for n in (1, 7, 300):
        a, b = rng.normal(size=(n, 3)) * 1e-2, rng.normal(size=(n, 3))
        assert np.array_equal(cross3(a, b), np.cross(a, b))
        assert np.array_equal(cross3(a[0], b[0]), np.cross(a[0], b[0]))  # one vector


def test_a_pose_from_position_and_quaternion_matches_scipy():
    rng = np.random.default_rng(1)
    for q in Rotation.random(20, random_state=2).as_quat():
        t = rng.normal(size=3)
        T = T_from_pos_quat(tuple(t), tuple(q * 1.7))  # the quaternion need not be unit
        assert np.allclose(T[:3, :3], Rotation.from_quat(q).as_matrix(), atol=1e-12)
        assert np.array_equal(T[:3, 3], t) and np.array_equal(T[3], [0, 0, 0, 1])
