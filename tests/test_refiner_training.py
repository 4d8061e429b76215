import dataclasses
import numpy as np
import pytest
import torch

from cell.part_catalog import PART_NAMES, get_part
from perception.object_model import from_part
from refiner.checkpoint import CheckpointError, _digest, load_checkpoint, save_checkpoint
from refiner.inputs import CONTEXT_FEATURES, SceneObservation
from refiner.networks import NetConfig, RefinerNet
from refiner.training import _inputs, make_samples, refine_samples, train


def synthetic_scene(n_parts=6, seed=0):
    """Observed points sampled on posed models (camera-facing side), and perturbed candidates."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    names = ["stepped_block", "box_housing", "l_bracket", "gearbox_housing", "u_bracket", "offset_flange"][:n_parts]
    models = [from_part(PART_NAMES.index(n) + 1, get_part(n), 400) for n in names]
    T_gt, pts, nrm = [], [], []
    for k, m in enumerate(models):
        T = np.eye(4)
        T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        T[:3, 3] = [(k % 3 - 1) * 0.09, (k // 3 - 0.5) * 0.09, 0.6]
        p = m.points_m @ T[:3, :3].T + T[:3, 3]
        n = m.normals @ T[:3, :3].T
        facing = np.sum(n * p, axis=1) < 0
        pts.append(p[facing])
        nrm.append(n[facing])
        T_gt.append(T)
    P = np.vstack(pts)
    obs = SceneObservation(P, np.vstack(nrm), np.ones(len(P)), np.full((len(P), 3), 128, np.uint8),
                           np.array([[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 0.75], [0, 0, 0, 1.0]]), (0.4, 0.3, 0.2))
    T_gt = np.array(T_gt)
    T0 = T_gt.copy()
    T0[:, :3, 3] += rng.normal(0, 0.004, (n_parts, 3))
    return obs, T0, T_gt, models


def test_net_shapes_gate_and_bounds():
    obs, T0, T_gt, models = synthetic_scene()
    data = make_samples(obs, T0, T_gt, models)
    assert data["context"].shape == (6, CONTEXT_FEATURES)
    for cfg in (NetConfig(), NetConfig(kind="mlp"), NetConfig(kind="transformer"), NetConfig(gate=False), NetConfig(wavelet=False),
                NetConfig(soft_corr=False), NetConfig(context=False), NetConfig(width=24)):
        net = RefinerNet(cfg).eval()
        T, conf, mag = refine_samples(net, data)
        assert T.shape == (6, 4, 4) and conf.shape == (6,) and mag.shape == (6, 2)
        assert (mag[:, 0] <= 0.020 * 3 ** 0.5 + 1e-6).all() and (mag[:, 1] <= np.radians(12) * 3 ** 0.5 + 1e-6).all()


@pytest.mark.parametrize("kind", ["waveletkan", "mlp", "transformer"])
def test_a_few_training_steps_lower_the_loss(kind):
    parts = [make_samples(*synthetic_scene(seed=s)) for s in range(4)]
    data = {k: torch.cat([p[k] for p in parts]) for k in parts[0]}
    net = RefinerNet(NetConfig(kind=kind))
    hist = train(net, data, epochs=25, batch=8, lr=5e-3, seed=0)
    assert hist[-1]["loss"] < 0.8 * hist[0]["loss"]


def test_a_lone_last_candidate_does_not_stop_training():
    obs, T0, T_gt, models = synthetic_scene()
    data = make_samples(obs, T0, T_gt, models)  # 6 candidates: batches of 5 leave one over
    hist = train(RefinerNet(NetConfig()), data, epochs=2, batch=5)
    assert len(hist) == 2 and all(np.isfinite(h["loss"]) for h in hist)
    with pytest.raises(ValueError, match="at least 2 candidates"):
        train(RefinerNet(NetConfig()), {k: v[:1] for k, v in data.items()}, epochs=1)


def test_checkpoint_round_trip_is_deterministic_and_corruption_is_caught(tmp_path):
    obs, T0, T_gt, models = synthetic_scene()
    data = make_samples(obs, T0, T_gt, models)
    net = RefinerNet(NetConfig())
    train(net, data, epochs=2, batch=6)
    path = tmp_path / "w.pt"
    digest = save_checkpoint(path, net, {"note": "test"})
    a, meta = load_checkpoint(path)
    b, _ = load_checkpoint(path)
    assert meta["sha256"] == digest and meta["provenance"] == {"note": "test"}
    Ta, ca, _ = refine_samples(a, data)
    Tb, cb, _ = refine_samples(b, data)
    assert torch.equal(Ta, Tb) and torch.equal(ca, cb)
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    bad = tmp_path / "bad.pt"
    bad.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError):
        load_checkpoint(bad)
    (tmp_path / "junk.pt").write_text("not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable"):
        load_checkpoint(tmp_path / "junk.pt")
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")


def test_a_checkpoint_of_an_older_input_version_is_refused_by_name(tmp_path):
    net = RefinerNet(NetConfig())
    path = tmp_path / "w.pt"
    save_checkpoint(path, net, {})
    blob = torch.load(path, weights_only=True)
    blob["format"] = "binpick-refiner-1"
    torch.save(blob, tmp_path / "old.pt")
    with pytest.raises(CheckpointError, match="binpick-refiner-1.*re-train"):
        load_checkpoint(tmp_path / "old.pt")
    blob["format"] = "something-else"
    torch.save(blob, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="not a binpick refiner checkpoint"):
        load_checkpoint(tmp_path / "foreign.pt")


def _rotation_perturbed_samples(seeds):
    """Samples of synthetic scenes whose candidates are 1-6 degrees and about 5 mm off."""
    from scipy.spatial.transform import Rotation

    parts = []
    for s in seeds:
        obs, _, T_gt, models = synthetic_scene(seed=s)
        rng = np.random.default_rng(10_000 + s)
        T0 = T_gt.copy()
        for i in range(len(T0)):
            w = rng.normal(size=3)
            T0[i, :3, :3] = T_gt[i, :3, :3] @ Rotation.from_rotvec(w / np.linalg.norm(w) * np.radians(rng.uniform(1, 6))).as_matrix()
            T0[i, :3, 3] += rng.normal(0, 0.003, 3)
        parts.append(make_samples(obs, T0, T_gt, models, seed=s))
    return {k: torch.cat([p[k] for p in parts]) for k in parts[0]}


def test_on_clean_crops_the_refiner_learns_rotation_too():
    """With only the part's own camera-facing points in the crops, a trained WaveletKAN corrects the
    rotation as well as the translation, so the update and the loss carry rotation; in the bins the
    noise of the observed normals and points keeps it from being learned (see the README)."""
    from refiner.loss import geodesic

    train_set, test_set = _rotation_perturbed_samples(range(150)), _rotation_perturbed_samples(range(5000, 5040))
    net = RefinerNet(NetConfig())
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # batches of 64: a second thread only adds overhead
    try:
        train(net, train_set, epochs=30, batch=64, seed=0)
    finally:
        torch.set_num_threads(threads)
    T, _, _ = refine_samples(net, test_set)
    re0 = geodesic(test_set["T0"][:, :3, :3], test_set["T_gt"][:, :3, :3]).median()
    re1 = geodesic(T[:, :3, :3], test_set["T_gt"][:, :3, :3]).median()
    te0 = (test_set["T0"][:, :3, 3] - test_set["T_gt"][:, :3, 3]).norm(dim=1).median()
    te1 = (T[:, :3, 3] - test_set["T_gt"][:, :3, 3]).norm(dim=1).median()
    assert np.degrees(float(re0)) > 3.0 and float(te0) > 0.004
    assert re1 < 0.7 * re0 and te1 < 0.4 * te0


def older_checkpoint(tmp_path, fmt: str, predates: tuple) -> tuple[dict, object]:
    """(blob, path) of a default network's checkpoint rewritten as format ``fmt``, whose config
    lacks the entries ``predates`` (with a matching content hash)."""
    save_checkpoint(tmp_path / "w.pt", RefinerNet(NetConfig()), {})
    blob = torch.load(tmp_path / "w.pt", weights_only=True)
    assert blob["format"] == "binpick-refiner-5" and blob["config"]["segments"] is True
    old = {k: v for k, v in blob["config"].items() if k not in predates}
    blob.update(format=fmt, config=old, sha256=_digest(blob["state_dict"], old))
    path = tmp_path / f"{fmt}.pt"
    torch.save(blob, path)
    return blob, path


def test_a_format_3_checkpoint_loads_without_segments(tmp_path):
    """Weights trained before the segments (format 3) keep their inputs: ``segments`` is off."""
    blob, path = older_checkpoint(tmp_path, "binpick-refiner-3", ("segments", "point_width"))
    loaded, meta = load_checkpoint(path)
    assert loaded.cfg == dataclasses.replace(NetConfig(), segments=False) and meta["format"] == "binpick-refiner-3"
    blob["format"] = "binpick-refiner-2"
    torch.save(blob, tmp_path / "v2.pt")
    with pytest.raises(CheckpointError, match="binpick-refiner-2.*re-train"):
        load_checkpoint(tmp_path / "v2.pt")


def test_the_point_embedding_pools_points_in_any_order_and_learns():
    """``point_width``: a per-point WaveletKAN whose pooled output enters the trunk; the same crop in
    another point order gives the same output, and a training step reaches the embedding's weights."""
    obs, T0, T_gt, models = synthetic_scene()
    data = make_samples(obs, T0, T_gt, models)
    torch.manual_seed(0)
    net = RefinerNet(NetConfig(point_width=8))
    torch.nn.init.normal_(net.residual.weight, std=0.1)
    net.eval()
    inputs = _inputs(data, slice(None))
    perm = torch.randperm(inputs.points.shape[1])
    fields = ("points", "valid", "normals", "confidence", "rgb")
    shuffled = dataclasses.replace(inputs, **{f: getattr(inputs, f)[:, perm] for f in fields})
    with torch.no_grad():
        xi, conf = net(inputs, data["context"])
        xi_p, conf_p = net(shuffled, data["context"])
    assert torch.allclose(xi, xi_p, atol=1e-5) and torch.allclose(conf, conf_p, atol=1e-5)
    assert xi.abs().max() > 1e-4  # not a vacuous equality
    net.train()
    xi, conf = net(inputs, data["context"])
    (xi.pow(2).sum() + conf.sum()).backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in net.point_kan.parameters())
    assert RefinerNet(NetConfig()).point_kan is None


def test_a_format_4_checkpoint_loads_without_the_point_embedding(tmp_path):
    _, path = older_checkpoint(tmp_path, "binpick-refiner-4", ("point_width",))
    loaded, meta = load_checkpoint(path)
    assert loaded.cfg == NetConfig() and loaded.point_kan is None and meta["format"] == "binpick-refiner-4"
