import math

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from refiner.se3_update import XI_MAX, apply_local_update, bounded_residual, so3_exp


def test_so3_exp_matches_scipy_and_is_smooth_at_zero():
    w = torch.tensor([[0.1, -0.2, 0.3], [0.0, 0.0, 0.0], [1e-8, 0, 0], [2.0, 1.0, -0.5]], dtype=torch.float64)
    R = so3_exp(w)
    ref = Rotation.from_rotvec(w.numpy()).as_matrix()
    assert np.allclose(R.numpy(), ref, atol=1e-12)
    w0 = torch.zeros(1, 3, dtype=torch.float64, requires_grad=True)
    so3_exp(w0).sum().backward()
    assert torch.isfinite(w0.grad).all()


def test_known_residual_on_known_pose_rotates_about_the_part():
    T0 = torch.eye(4, dtype=torch.float64)[None].clone()
    T0[0, :3, :3] = torch.tensor(Rotation.from_euler("z", 90, degrees=True).as_matrix())
    T0[0, :3, 3] = torch.tensor([0.1, 0.0, 0.6])
    xi = torch.tensor([[0.01, 0.0, 0.0, 0.0, 0.0, math.radians(10)]], dtype=torch.float64)
    T = apply_local_update(T0, xi)[0].numpy()
    # translation: 1 cm along the part's x axis, which the 90 degree turn maps to camera +y
    assert np.allclose(T[:3, 3], [0.1, 0.01, 0.6], atol=1e-12)
    # rotation: 10 degrees more about the part's own z (the part origin does not move for dt = 0)
    assert np.allclose(T[:3, :3], Rotation.from_euler("z", 100, degrees=True).as_matrix(), atol=1e-12)
    T_rot_only = apply_local_update(T0, torch.tensor([[0, 0, 0, 0.3, 0.2, 0.1]], dtype=torch.float64))[0]
    assert np.allclose(T_rot_only[:3, 3].numpy(), T0[0, :3, 3].numpy())


def test_local_update_equals_adjoint_of_left_update():
    rng = np.random.default_rng(0)
    R0 = Rotation.random(random_state=rng).as_matrix()
    T0 = np.eye(4)
    T0[:3, :3], T0[:3, 3] = R0, [0.05, -0.02, 0.7]
    w_local = np.array([0.02, -0.05, 0.04])
    T_local = apply_local_update(torch.tensor(T0)[None], torch.tensor([[0, 0, 0, *w_local]]))[0].numpy()
    # the same rotation as a left (camera-frame) update about the part's centre
    w_cam = R0 @ w_local
    R_left = Rotation.from_rotvec(w_cam).as_matrix() @ R0
    assert np.allclose(T_local[:3, :3], R_left, atol=1e-12)


def test_bounded_residual_respects_clip_and_gate():
    raw = torch.full((2, 6), 50.0)
    xi_open = bounded_residual(raw, torch.full((2, 6), 50.0))
    assert torch.allclose(xi_open, torch.tensor(XI_MAX, dtype=torch.float32).expand(2, 6))
    xi_shut = bounded_residual(raw, torch.full((2, 6), -50.0))
    assert xi_shut.abs().max() < 1e-12
