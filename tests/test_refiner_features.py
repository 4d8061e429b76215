import numpy as np
import torch

from refiner.crop import crop_points, to_local
from refiner.features import POINT_FEATURES, POOLED_FEATURES, CandidateInputs, pooled_features, soft_correspondences


def poses(B, gen):
    from scipy.spatial.transform import Rotation

    T = torch.eye(4, dtype=torch.float64).repeat(B, 1, 1)
    T[:, :3, :3] = torch.tensor(Rotation.random(B, random_state=0).as_matrix())
    T[:, :3, 3] = torch.rand(B, 3, generator=gen, dtype=torch.float64) * 0.2 + torch.tensor([-0.1, -0.1, 0.6])
    return T


def test_crop_matches_naive_loop():
    gen = torch.Generator().manual_seed(0)
    pts = torch.rand(3000, 3, generator=gen, dtype=torch.float64) * 0.3 + torch.tensor([-0.15, -0.15, 0.55])
    T = poses(5, gen)
    half = torch.full((5, 3), 0.03, dtype=torch.float64)
    crops = crop_points(pts, T, half, k=64, margin_m=0.005, generator=gen)
    for b in range(5):
        R, t = T[b, :3, :3].numpy(), T[b, :3, 3].numpy()
        inside = [i for i, p in enumerate(pts.numpy()) if np.all(np.abs(R.T @ (p - t)) <= 0.035)]
        got = crops.index[b][crops.valid[b]].tolist()
        assert set(got) <= set(inside)
        assert len(got) == min(64, len(inside))
        for i, p in zip(got, crops.points_local[b][crops.valid[b]].numpy()):
            assert np.allclose(p, R.T @ (pts[i].numpy() - t))


def test_to_local_inverts_pose():
    gen = torch.Generator().manual_seed(1)
    T = poses(3, gen)
    q = torch.rand(10, 3, dtype=torch.float64)
    p_cam = torch.einsum("bij,nj->bni", T[:, :3, :3], q) + T[:, None, :3, 3]
    for b in range(3):
        assert torch.allclose(to_local(p_cam[b], T[b:b + 1])[0], q)


def test_soft_correspondences_normalised_and_sharpen_with_small_tau():
    gen = torch.Generator().manual_seed(2)
    p = torch.rand(2, 20, 3, generator=gen)
    q = torch.rand(2, 30, 3, generator=gen)
    for tau in (0.5, 0.01):
        alpha, target, nearest = soft_correspondences(p, q, torch.tensor(tau))
        assert torch.allclose(alpha.sum(-1), torch.ones(2, 20), atol=1e-5)
    alpha, target, _ = soft_correspondences(p, q, torch.tensor(0.001))
    hard_alpha, hard_target, _ = soft_correspondences(p, q, torch.tensor(0.001), hard=True)
    assert torch.allclose(target, hard_target, atol=1e-3)  # tau -> 0 tends to the nearest neighbour
    nn_idx = torch.cdist(p, q).argmin(-1)
    assert torch.allclose(hard_target, torch.gather(q, 1, nn_idx[..., None].expand(-1, -1, 3)))


def test_pooled_features_shape_gradient_and_perfect_alignment():
    gen = torch.Generator().manual_seed(3)
    B, K, Q = 4, 32, 48
    q = torch.rand(B, Q, 3, generator=gen) * 0.04 - 0.02
    nq = torch.nn.functional.normalize(torch.randn(B, Q, 3, generator=gen), dim=-1)
    c = CandidateInputs(points=q[:, :K].clone(), valid=torch.ones(B, K, dtype=torch.bool), normals=nq[:, :K],
                        confidence=torch.ones(B, K), rgb=torch.full((B, K, 3), 0.5), model_points=q,
                        model_normals=nq, radius_m=torch.full((B,), 0.03),
                        camera_local=torch.tensor([0.0, 0.0, -0.6]).expand(B, 3))
    tau = torch.tensor(0.004, requires_grad=True)
    f = pooled_features(c, tau)
    assert f.shape == (B, POOLED_FEATURES) and POOLED_FEATURES == 2 * POINT_FEATURES + 28
    assert torch.isfinite(f).all()
    near90 = f[:, 2 * POINT_FEATURES + 6]
    assert torch.allclose(near90, torch.zeros(B), atol=1e-3)  # observed points lie on the model (cdist rounding)
    f.sum().backward()
    assert tau.grad is not None and torch.isfinite(tau.grad)
    # shifting the observation by 5 mm shows up in the mean correspondence residual
    c2 = CandidateInputs(**{**c.__dict__, "points": c.points + torch.tensor([0.005, 0.0, 0.0])})
    f2 = pooled_features(c2, torch.tensor(0.004))
    assert f2[:, 9].mean() < -0.05  # residual x (target - p) / radius points back along -x


def test_bin_context_local_occupancy_matches_brute_force():
    from refiner.inputs import SceneObservation, bin_context

    rng = np.random.default_rng(4)
    pts_bin = np.column_stack([rng.uniform(-0.15, 0.15, 4000), rng.uniform(-0.1, 0.1, 4000),
                               np.where(rng.random(4000) < 0.4, rng.uniform(0.01, 0.05, 4000), 0.0)])
    T_cam_bin = np.eye(4)
    T_cam_bin[:3, 3] = [0.0, 0.0, 0.7]
    obs = SceneObservation(pts_bin + T_cam_bin[:3, 3], np.zeros((4000, 3)), np.ones(4000),
                           np.zeros((4000, 3), np.uint8), T_cam_bin, (0.32, 0.24, 0.2))
    T = np.tile(np.eye(4), (6, 1, 1))
    T[:, :3, 3] = pts_bin[:6] + T_cam_bin[:3, 3]
    occ = bin_context(obs, T, radius_m=0.05)[:, 6]
    for b in range(6):
        near = np.linalg.norm(pts_bin[:, :2] - pts_bin[b, :2], axis=1) <= 0.05
        assert np.isclose(occ[b], (near & (pts_bin[:, 2] > 0.005)).sum() / near.sum())


def test_crop_with_a_prebuilt_tree_is_the_same_crop():
    from scipy.spatial import cKDTree

    gen = torch.Generator().manual_seed(5)
    pts = torch.rand(2000, 3, generator=gen, dtype=torch.float64) * 0.3 + torch.tensor([-0.15, -0.15, 0.55])
    T = poses(4, gen)
    half = torch.full((4, 3), 0.04, dtype=torch.float64)
    a = crop_points(pts, T, half, 32, generator=torch.Generator().manual_seed(9))
    b = crop_points(pts, T, half, 32, generator=torch.Generator().manual_seed(9), tree=cKDTree(pts.numpy()))
    assert torch.equal(a.index, b.index) and torch.equal(a.valid, b.valid) and a.valid.any()
