import numpy as np
import torch

from refiner.crop import crop_points
from refiner.features import (POINT_FEATURES, POOLED_FEATURES, CandidateInputs, normal_agreement, point_features,
                               pooled_features, soft_correspondences)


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
    # room for every point: the crop is exactly the box's points, in cloud order
    whole = crop_points(pts, T, half, k=3000, margin_m=0.005, generator=gen)
    for b in range(5):
        R, t = T[b, :3, :3].numpy(), T[b, :3, 3].numpy()
        inside = [i for i, p in enumerate(pts.numpy()) if np.all(np.abs(R.T @ (p - t)) <= 0.035)]
        assert whole.index[b][whole.valid[b]].tolist() == inside
        assert whole.valid[b].sum() == len(inside) and not whole.valid[b, len(inside):].any()


def test_soft_correspondences_normalised_and_sharpen_with_small_tau():
    gen = torch.Generator().manual_seed(2)
    p = torch.rand(2, 20, 3, generator=gen)
    q = torch.rand(2, 30, 3, generator=gen)
    for tau in (0.5, 0.01):
        alpha, target, *_ = soft_correspondences(p, q, torch.tensor(tau))
        assert torch.allclose(alpha.sum(-1), torch.ones(2, 20), atol=1e-5)
    alpha, target, *_ = soft_correspondences(p, q, torch.tensor(0.001))
    hard_alpha, hard_target, *_ = soft_correspondences(p, q, torch.tensor(0.001), hard=True)
    assert torch.allclose(target, hard_target, atol=1e-3)  # tau -> 0 tends to the nearest neighbour
    nn_idx = torch.cdist(p, q).argmin(-1)
    assert torch.allclose(hard_target, torch.gather(q, 1, nn_idx[..., None].expand(-1, -1, 3)))
    # Eq. 2 written out, over the seen model points only, against the one-product form
    seen = torch.rand(2, 30, generator=gen) < 0.5
    corr = soft_correspondences(p.double(), q.double(), torch.tensor(0.2, dtype=torch.float64), seen=seen)
    for b in range(2):
        for i in range(20):
            d2 = torch.tensor([float(((p[b, i] - q[b, j]) ** 2).sum()) if seen[b, j] else float("inf") for j in range(30)],
                              dtype=torch.float64)
            naive = torch.exp(-d2 / 0.04) / torch.exp(-d2 / 0.04).sum()
            assert torch.allclose(corr.alpha[b, i], naive, atol=1e-9)
            assert torch.isclose(corr.nearest_m[b, i], d2.min().sqrt(), atol=1e-9)


def test_pooled_features_shape_gradient_and_perfect_alignment():
    gen = torch.Generator().manual_seed(3)
    B, K, Q = 4, 32, 48
    q = torch.rand(B, Q, 3, generator=gen) * 0.04 - 0.02
    nq = torch.nn.functional.normalize(torch.randn(B, Q, 3, generator=gen), dim=-1)
    cam = torch.tensor([0.0, 0.0, -0.6])
    nq = torch.where(((cam - q) * nq).sum(-1, keepdim=True) > 0, nq, -nq)  # observed surfaces face the camera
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


def plate_inputs(offset_m: float, tilt_rad: float = 0.0) -> CandidateInputs:
    """A 3 mm plate (front face z = 0 towards the camera at z = -0.5, back face z = 3 mm) observed on
    its front face, displaced by ``offset_m`` along +z and with observed normals tilted by ``tilt_rad``."""
    g = torch.linspace(-0.02, 0.02, 9)
    xy = torch.cartesian_prod(g, g)
    front = torch.cat([xy, torch.zeros(len(xy), 1)], 1)
    back = torch.cat([xy, torch.full((len(xy), 1), 0.003)], 1)
    q = torch.cat([front, back])[None]
    nq = torch.cat([torch.tensor([0.0, 0.0, -1.0]).expand(len(xy), 3), torch.tensor([0.0, 0.0, 1.0]).expand(len(xy), 3)])[None]
    K = len(xy)
    n_obs = torch.tensor([np.sin(tilt_rad), 0.0, -np.cos(tilt_rad)], dtype=torch.float32).expand(1, K, 3)
    return CandidateInputs(points=front[None] + torch.tensor([0.0, 0.0, offset_m]), valid=torch.ones(1, K, dtype=torch.bool),
                           normals=n_obs, confidence=torch.ones(1, K), rgb=torch.full((1, K, 3), 0.5),
                           model_points=q, model_normals=nq, radius_m=torch.full((1,), 0.03),
                           camera_local=torch.tensor([[0.0, 0.0, -0.5]]))


def test_correspondences_use_only_the_model_faces_the_camera_sees():
    # 2 mm behind the front face the observed points are nearer the back face (1 mm), which the
    # camera cannot see: the correspondences still go to the front face
    c = plate_inputs(0.002)
    f, corr = point_features(c, torch.tensor(0.002))
    assert corr.alpha[0, :, 81:].sum() < 1e-6  # no weight on the back face's points
    assert torch.allclose(f[0, :, 8] * 0.03, torch.full((81,), 0.002), atol=1e-5)  # nearest distance: front face
    assert torch.allclose(f[0, :, 11] * 0.03, torch.full((81,), -0.002), atol=1e-4)  # residual points back to it


def test_normal_agreement_discounts_points_whose_normal_disagrees_with_the_model():
    agree = [normal_agreement(c.normals, point_features(c, torch.tensor(0.004))[1])[0].mean().item()
             for c in (plate_inputs(0.0), plate_inputs(0.0, np.radians(32)), plate_inputs(0.0, np.radians(60)))]
    assert agree[0] > 0.99 and 0.15 < agree[1] < 0.3 and agree[2] < 0.01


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


def test_model_points_are_taken_from_the_side_that_faces_the_camera():
    from cell.part_catalog import get_part
    from perception.object_model import from_part
    from refiner.inputs import loss_points, seen_model_points_batch

    def seen_model_points(m, cam, q):
        points, normals = seen_model_points_batch([m], cam[None], q)
        return points[0], normals[0]

    m = from_part(1, get_part("stepped_block"))
    cam = np.array([0.0, 0.0, -0.6])  # the camera above the part's -z side
    pts, nrm = seen_model_points(m, cam, 256)
    assert pts.shape == (256, 3) and nrm.shape == (256, 3)
    facing = ((cam - pts) * nrm).sum(1) > 0
    n_facing = int((((cam - m.points_m) * m.normals).sum(1) > 0).sum())
    assert facing.sum() == min(256, n_facing) and facing[:min(256, n_facing)].all()
    few, _ = seen_model_points(m, cam, 2000)  # more than face the camera: the others fill up
    assert len(few) == min(2000, len(m.points_m)) and len(np.unique(few, axis=0)) == len(few)
    # the loss's points cover the whole part, both sides
    lp = loss_points(m)
    assert len(lp) == 128 and lp[:, 2].min() < m.points_m[:, 2].min() + 0.003 and lp[:, 2].max() > m.points_m[:, 2].max() - 0.003


def test_batched_model_points_are_each_candidates_own_selection():
    from cell.part_catalog import get_part
    from perception.object_model import from_part
    from refiner.inputs import seen_model_points_batch

    a, b = from_part(1, get_part("stepped_block")), from_part(2, get_part("offset_flange"))
    rng = np.random.default_rng(4)
    models = [a, b, a, a, b]
    cams = rng.normal(size=(5, 3)) * 0.4
    pts, nrm = seen_model_points_batch(models, cams, 256)
    assert pts.shape == nrm.shape == (5, 256, 3)
    for i, (m, cam) in enumerate(zip(models, cams)):  # the selection written out, one candidate at a time
        facing = ((cam - m.points_m) * m.normals).sum(axis=1) > 0
        sel = np.flatnonzero(facing)
        sel = sel[np.linspace(0, len(sel) - 1, 256).astype(int)] if len(sel) > 256 else sel
        if len(sel) < 256:
            rest = np.flatnonzero(~facing)
            sel = np.concatenate([sel, rest[np.linspace(0, len(rest) - 1, 256 - len(sel)).astype(int)]])
        assert np.array_equal(pts[i], m.points_m[sel]) and np.array_equal(nrm[i], m.normals[sel])


def test_crop_draws_are_one_randperm_per_full_box_in_candidate_order():
    gen = torch.Generator().manual_seed(6)
    pts = torch.rand(3000, 3, generator=gen, dtype=torch.float64) * 0.3 + torch.tensor([-0.15, -0.15, 0.55])
    T = poses(6, gen)
    half = torch.tensor([[0.03] * 3, [0.005] * 3, [0.04] * 3, [0.001] * 3, [0.05] * 3, [0.02] * 3], dtype=torch.float64)
    crops = crop_points(pts, T, half, k=40, margin_m=0.005, generator=torch.Generator().manual_seed(11))
    ref_gen = torch.Generator().manual_seed(11)
    full = 0
    for b in range(6):
        R, t = T[b, :3, :3].numpy(), T[b, :3, 3].numpy()
        inside = np.flatnonzero(np.all(np.abs((pts.numpy() - t) @ R) <= half[b].numpy() + 0.005, axis=1))
        if len(inside) > 40:
            inside, full = inside[torch.randperm(len(inside), generator=ref_gen)[:40].numpy()], full + 1
        assert crops.index[b][crops.valid[b]].tolist() == inside.tolist()
    assert full >= 2 and (~crops.valid).any()  # both kinds of box occur


def _noisy_patch(seed: int, B: int, K: int, Q: int, noise_m: float, valid_share: float) -> CandidateInputs:
    """B candidates whose K observed points are model points (of Q, in a 4 cm cube) plus noise."""
    gen = torch.Generator().manual_seed(seed)
    q = torch.rand(B, Q, 3, generator=gen) * 0.04 - 0.02
    nq = torch.nn.functional.normalize(torch.randn(B, Q, 3, generator=gen), dim=-1)
    p = q[:, :K] + torch.randn(B, K, 3, generator=gen) * noise_m
    return CandidateInputs(points=p, valid=torch.rand(B, K, generator=gen) < valid_share, normals=nq[:, :K],
                           confidence=torch.rand(B, K, generator=gen), rgb=torch.rand(B, K, 3, generator=gen),
                           model_points=q, model_normals=nq, radius_m=torch.full((B,), 0.03),
                           camera_local=torch.tensor([0.0, 0.0, -0.6]).expand(B, 3))


def test_model_side_coverage_counts_only_valid_points_near_facing_model_points():
    from refiner.features import COVER_M, facing_camera
    from refiner.inference import COVERAGE

    c = _noisy_patch(8, 3, 40, 60, 0.002, 0.7)
    p, q, valid = c.points, c.model_points, c.valid
    got = pooled_features(c, torch.tensor(0.005))[:, COVERAGE]
    facing = facing_camera(c)
    for b in range(len(p)):
        near = [any(valid[b, i] and float((p[b, i] - q[b, j]).norm()) < COVER_M for i in range(p.shape[1]))
                for j in range(q.shape[1]) if facing[b, j]]
        assert 0 < sum(near) < len(near)
        assert abs(float(got[b]) - sum(near) / len(near)) < 1e-6


def test_swap_statistics_are_the_pooled_features_they_stand_for():
    from refiner.features import swap_statistics
    from refiner.inference import COVERAGE, TRIMMED_RESIDUAL

    c = _noisy_patch(11, 4, 50, 70, 0.003, 0.8)
    for hard, weighted in ((False, True), (True, False)):
        pooled = pooled_features(c, torch.tensor(0.004), hard, weighted)
        residual, coverage = swap_statistics(c, torch.tensor(0.004), hard, weighted)
        assert torch.equal(residual, pooled[:, TRIMMED_RESIDUAL]) and torch.equal(coverage, pooled[:, COVERAGE])
        assert (residual > 0).all() and ((coverage > 0) & (coverage < 1)).all()
