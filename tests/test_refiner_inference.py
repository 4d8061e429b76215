import numpy as np
import pytest
import torch

from refiner.checkpoint import load_named, shipped_weights
from refiner.inference import refine_scene
from refiner.networks import NetConfig, RefinerNet
from refiner.registry import LEARNED, net_config
from tests.test_refiner_training import synthetic_scene


class ScriptedHead(torch.nn.Module):
    """A real feature extractor with a head that applies a given local residual (B, 6)."""

    def __init__(self, xi):
        super().__init__()
        self.inner = RefinerNet(NetConfig()).eval()
        self.xi = torch.as_tensor(xi, dtype=torch.float32)

    def features(self, inputs, context):
        return self.inner.features(inputs, context)

    def swap_statistics(self, inputs):
        return self.inner.swap_statistics(inputs)

    def head(self, feats):
        return self.xi, torch.full((len(self.xi),), 0.9)


def _toward_truth(T0, T_gt, gain):
    """Local residuals moving each candidate ``gain`` of the way to its ground truth (translation only)."""
    d = np.einsum("bji,bj->bi", T0[:, :3, :3], T_gt[:, :3, 3] - T0[:, :3, 3])
    return np.hstack([gain * d, np.zeros((len(T0), 3))])


def test_swap_safeguard_keeps_corrections_and_rejects_moves_off_the_part():
    obs, T0, T_gt, models = synthetic_scene()
    T0 = T_gt.copy()
    T0[:, :3, 3] += np.array([0.006, -0.004, 0.0])
    good = refine_scene(ScriptedHead(_toward_truth(T0, T_gt, 1.0)), obs, T0, models)
    assert not good.rejected.any()
    assert np.allclose(good.T_cam_part[:, :3, 3], T_gt[:, :3, 3], atol=1e-4)
    # 18 mm sideways off every part: worse residuals, no better coverage -> the coarse pose is kept
    away = np.tile([0.018, 0.0, 0.0, 0.0, 0.0, 0.0], (len(T0), 1))
    bad = refine_scene(ScriptedHead(away), obs, T0, models)
    assert bad.rejected.mean() >= 0.5
    assert np.allclose(bad.T_cam_part[bad.rejected], T0[bad.rejected])
    assert (bad.confidence[bad.rejected] == 0).all()
    assert set(good.seconds) == {"crop", "features", "network"}


def test_second_pass_composes_two_updates():
    obs, T0, T_gt, models = synthetic_scene()
    xi = np.tile([0.002, 0.0, 0.0, 0.0, 0.0, 0.01], (len(T0), 1))
    one = refine_scene(ScriptedHead(xi), obs, T0, models, passes=1, swap_residual_ratio=1e9)
    two = refine_scene(ScriptedHead(xi), obs, T0, models, passes=2, swap_residual_ratio=1e9)
    assert np.allclose(one.residual[:, 0], 0.002, atol=1e-5)
    assert np.allclose(two.residual[:, 0], 0.004, atol=1e-5)
    assert np.allclose(two.residual[:, 1], 0.02, atol=1e-5)


@pytest.mark.parametrize("name", sorted(LEARNED))
def test_shipped_weights_load_and_refine_deterministically(name):
    assert shipped_weights(name).exists(), f"no shipped weights for {name}"
    net, meta = load_named(name)
    assert meta["config"]["kind"] == net_config(name).kind
    assert NetConfig(**meta["config"]) == net_config(name)
    assert meta["provenance"]["refiner"] == name and meta["provenance"]["candidates"] > 1000
    obs, T0, T_gt, models = synthetic_scene(seed=3)
    a = refine_scene(net, obs, T0, models)
    b = refine_scene(load_named(name)[0], obs, T0, models)
    assert np.array_equal(a.T_cam_part, b.T_cam_part) and np.array_equal(a.confidence, b.confidence)
    assert (a.residual[:, 0] <= 0.020 * 3 ** 0.5 + 1e-6).all()


@pytest.mark.parametrize("kind", ["waveletkan", "mlp", "transformer"])
def test_a_candidate_with_an_empty_crop_keeps_its_pose(kind):
    obs, T0, T_gt, models = synthetic_scene()
    T0 = T0.copy()
    T0[0, :3, 3] = [2.0, 2.0, 3.0]  # nowhere near the cloud: no point in its box
    torch.manual_seed(0)
    out = refine_scene(RefinerNet(NetConfig(kind=kind)).eval(), obs, T0, models)
    assert np.isfinite(out.T_cam_part).all() and np.isfinite(out.confidence).all()
    assert np.allclose(out.T_cam_part[0], T0[0], atol=1e-5)


def _with_pixels(obs):
    """``obs`` with every point on its own pixel of a (1, N) image, so any subset of points is a mask."""
    import dataclasses

    return dataclasses.replace(obs, pixels=np.column_stack([np.zeros(len(obs.points_cam), int),
                                                             np.arange(len(obs.points_cam))]))


def test_points_outside_a_candidates_segment_lose_their_confidence():
    from refiner.inputs import OUTSIDE_SEGMENT, candidate_batch

    obs, T0, T_gt, models = synthetic_scene(seed=4)
    obs = _with_pixels(obs)
    rng = np.random.default_rng(0)
    masks = [rng.random((1, len(obs.points_cam))) < 0.5 for _ in models]
    masks[1] = None  # a candidate without a segment keeps every point's confidence
    plain, _ = candidate_batch(obs, T0, models)
    cut, _ = candidate_batch(obs, T0, models, segments=masks)
    assert torch.equal(plain.points, cut.points) and torch.equal(plain.valid, cut.valid)
    for b, mask in enumerate(masks):
        v = plain.valid[b]
        if mask is None:
            assert torch.equal(cut.confidence[b], plain.confidence[b])
            continue
        inside = torch.from_numpy(mask[0][_crop_index(obs, T0, models)[b].numpy()])
        assert v.sum() > 20 and (inside & v).any() and (~inside & v).any()
        assert torch.allclose(cut.confidence[b][inside & v], plain.confidence[b][inside & v])
        assert torch.allclose(cut.confidence[b][~inside & v], OUTSIDE_SEGMENT * plain.confidence[b][~inside & v])


def _crop_index(obs, T0, models):
    """(B, K) cloud indices of ``candidate_batch``'s crops (the same seed, so the same points)."""
    from refiner.inputs import CROP_POINTS
    from refiner.crop import crop_points

    half = torch.tensor(np.array([np.ptp(m.points_m, axis=0) / 2 for m in models]), dtype=torch.float32)
    return crop_points(torch.as_tensor(obs.points_cam, dtype=torch.float32), torch.as_tensor(T0, dtype=torch.float32),
                       half, CROP_POINTS, generator=torch.Generator().manual_seed(0), tree=obs.tree_cam).index


def test_only_a_network_trained_with_segments_sees_them():
    import dataclasses

    obs, T0, T_gt, models = synthetic_scene(seed=5)
    obs = _with_pixels(obs)
    masks = [np.random.default_rng(b).random((1, len(obs.points_cam))) < 0.3 for b in range(len(models))]
    torch.manual_seed(0)
    net = RefinerNet(NetConfig()).eval()
    old = RefinerNet(dataclasses.replace(NetConfig(), segments=False)).eval()
    old.load_state_dict(net.state_dict())

    def run(n, segments=None):  # no safeguard: compare what the networks predict
        out = refine_scene(n, obs, T0, models, segments=segments, swap_residual_ratio=1e9)
        return np.concatenate([out.T_cam_part.ravel(), out.confidence])

    assert np.array_equal(run(old, masks), run(old)) and np.array_equal(run(net), run(old))
    assert not np.allclose(run(net, masks), run(net))
