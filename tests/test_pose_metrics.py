import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cell import pose_metrics as pm
from cell.part_catalog import get_part
from cell.symmetry import rotation_T, symmetry_transforms


def model_points(name, n=200):
    m = get_part(name)
    return m, m.sample_surface(n, np.random.default_rng(0)), symmetry_transforms(m.symmetries_discrete, m.symmetries_continuous)


def discrete_and_axis(m):
    return symmetry_transforms(m.symmetries_discrete, []), (m.symmetries_continuous[0] if m.symmetries_continuous else None)


def random_pose(rng):
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.uniform(-0.2, 0.2, 3) + [0, 0, 0.7]
    return T


def test_zero_error_at_ground_truth():
    m, x, syms = model_points("l_bracket")
    T = random_pose(np.random.default_rng(1))
    assert pm.te(T, T)[0] == 0 and pm.re(T, T, syms)[0] == pytest.approx(0, abs=1e-6)
    assert pm.add(T, T, x)[0] == 0 and pm.adds(T, T, x)[0] == 0 and pm.mssd(T, T, x, syms)[0] == 0


def test_adds_never_exceeds_add():
    rng = np.random.default_rng(2)
    m, x, _ = model_points("gearbox_housing")
    for _ in range(20):
        T_g, T_e = random_pose(rng), random_pose(rng)
        assert pm.adds(T_e, T_g, x)[0] <= pm.add(T_e, T_g, x)[0] + 1e-12


@pytest.mark.parametrize("name, S", [("sleeve_short", rotation_T("z", 0.7)), ("sleeve_short", rotation_T("x", np.pi)),
                                     ("u_bracket", rotation_T("z", np.pi)), ("hex_cap", rotation_T("z", np.pi / 3))])
def test_symmetric_equivalent_has_zero_error(name, S):
    m, x, syms = model_points(name, 2000)
    T_g = random_pose(np.random.default_rng(3))
    T_e = T_g @ S
    D, axis = discrete_and_axis(m)
    assert pm.te(T_e, T_g, D, axis)[0] == pytest.approx(0, abs=1e-9)
    assert pm.re(T_e, T_g, D, axis)[0] == pytest.approx(0, abs=1e-6)  # exact, also for continuous axes
    assert pm.re(T_e, T_g, syms)[0] == pytest.approx(0, abs=np.radians(2.6))  # sampled every 5 degrees
    assert pm.adds(T_e, T_g, x)[0] < 1.5e-3  # the sample spacing
    assert pm.add(T_e, T_g, x)[0] > 3e-3  # plain ADD does not see the symmetry


def test_asymmetric_part_rotated_has_error():
    m, x, syms = model_points("l_bracket")
    T_g = random_pose(np.random.default_rng(4))
    T_e = T_g @ rotation_T("z", np.pi)
    assert np.degrees(pm.re(T_e, T_g, syms)[0]) == pytest.approx(180, abs=1e-6)
    assert pm.adds(T_e, T_g, x)[0] > 5e-3


def test_fast_metrics_equal_naive_reference():
    rng = np.random.default_rng(5)
    m, x, syms = model_points("u_bracket", 60)
    T_g = np.array([random_pose(rng) for _ in range(6)])
    T_e = T_g.copy()
    for T in T_e:
        T[:3, :3] = T[:3, :3] @ Rotation.from_rotvec(rng.normal(0, 0.2, 3)).as_matrix()
        T[:3, 3] += rng.normal(0, 0.01, 3)
    np.testing.assert_allclose(pm.re(T_e, T_g, syms), [pm.re_naive(a, b, syms) for a, b in zip(T_e, T_g)], atol=1e-9)
    # the closed form for a continuous axis equals the naive minimum over a fine sampling of the axis
    ms, xs, _ = model_points("sleeve_short", 10)
    D, axis = discrete_and_axis(ms)
    fine = symmetry_transforms(ms.symmetries_discrete, ms.symmetries_continuous, continuous_steps=3600)
    np.testing.assert_allclose(pm.re(T_e, T_g, D, axis), [pm.re_naive(a, b, fine) for a, b in zip(T_e, T_g)],
                               atol=2e-3)
    np.testing.assert_allclose(pm.add(T_e, T_g, x), [pm.add_naive(a, b, x) for a, b in zip(T_e, T_g)], atol=1e-12)
    np.testing.assert_allclose(pm.adds(T_e, T_g, x), [pm.adds_naive(a, b, x) for a, b in zip(T_e, T_g)], atol=1e-12)
    np.testing.assert_allclose(pm.mssd(T_e, T_g, x, syms), [pm.mssd_naive(a, b, x, syms) for a, b in zip(T_e, T_g)],
                               atol=1e-12)
