import numpy as np
import pytest

from perception.camera import Intrinsics
from perception.sensor import SensorParams, apply_sensor, axial_sigma_m

INTR = Intrinsics(320, 240, 50.0)


def flat(z_m=0.8):
    """A fronto-parallel plane at depth z: every pixel valid, incidence 0."""
    depth = np.full((240, 320), z_m, np.float32)
    rgb = np.full((240, 320, 3), 128, np.uint8)
    material = np.zeros((240, 320), int)
    return rgb, depth, material


def only(**kw):
    """Parameters with every effect off except those given."""
    off = dict(axial_noise_base_mm=0.0, axial_noise_quadratic_mm=0.0, lateral_noise_px=0.0, specular_dropout=0.0,
               flying_pixel_prob=0.0, holes_per_mpx=0.0, global_dropout=0.0, incidence_dropout_start_deg=90.0,
               incidence_dropout_full_deg=91.0)
    off.update(kw)
    return SensorParams(**off)


def test_clean_mode_is_exact():
    rgb, depth, mat = flat()
    obs = apply_sensor(rgb, depth, mat, INTR, SensorParams(clean=True), np.random.default_rng(0))
    assert np.array_equal(obs.depth_m, depth) and np.all(obs.confidence == 1.0) and not obs.dropped.any()


def test_axial_noise_sigma_matches_model():
    rgb, depth, mat = flat(0.9)
    params = only(axial_noise_base_mm=1.0, axial_noise_quadratic_mm=2.0)
    obs = apply_sensor(rgb, depth, mat, INTR, params, np.random.default_rng(0))
    expected = axial_sigma_m(np.array(0.9), np.array(0.0), params)
    assert expected == pytest.approx(1e-3 * (1.0 + 2.0 * 0.25))
    measured = np.std(obs.depth_m[5:-5, 5:-5] - 0.9)
    assert measured == pytest.approx(expected, rel=0.05)


def test_dark_material_is_noisier():
    rgb, depth, mat = flat(0.9)
    mat[:, 160:] = 1
    params = only(axial_noise_base_mm=1.0, dark_noise_factor=2.0)
    obs = apply_sensor(rgb, depth, mat, INTR, params, np.random.default_rng(0))
    ratio = np.std(obs.depth_m[10:-10, 170:-10] - 0.9) / np.std(obs.depth_m[10:-10, 10:150] - 0.9)
    assert ratio == pytest.approx(2.0, rel=0.1)


@pytest.mark.parametrize("blob_px", [0.0, 3.0])
@pytest.mark.parametrize("fraction", [0.1, 0.4])
def test_global_dropout_fraction(fraction, blob_px):
    rgb, depth, mat = flat()
    obs = apply_sensor(rgb, depth, mat, INTR, only(global_dropout=fraction, dropout_blob_px=blob_px),
                       np.random.default_rng(1))
    assert obs.dropped.mean() == pytest.approx(fraction, abs=0.01)
    assert np.all(obs.depth_m[obs.dropped] == 0) and np.all(obs.confidence[obs.dropped] == 0)


def test_global_dropout_comes_in_blobs_of_the_set_size():
    """The chance that the pixel k to the right of a dropped one is dropped too: the share itself for
    independent pixels, far above it within a blob, falling back towards it beyond the blob's size."""
    rgb, depth, mat = flat()

    def neighbour_dropped(blob_px, k):
        d = apply_sensor(rgb, depth, mat, INTR, only(global_dropout=0.2, dropout_blob_px=blob_px),
                         np.random.default_rng(3)).dropped
        return (d[:, :-k] & d[:, k:]).sum() / d[:, :-k].sum()

    assert neighbour_dropped(0.0, 1) == pytest.approx(0.2, abs=0.02)
    assert neighbour_dropped(3.0, 1) > 0.8
    assert neighbour_dropped(3.0, 30) == pytest.approx(0.2, abs=0.05)
    assert neighbour_dropped(8.0, 8) > neighbour_dropped(3.0, 8) + 0.2


def test_specular_dropout_only_on_specular_material():
    rgb, depth, mat = flat()
    mat[:120] = 2
    obs = apply_sensor(rgb, depth, mat, INTR, only(specular_dropout=0.3), np.random.default_rng(2))
    assert obs.dropped[:120].mean() == pytest.approx(0.3, abs=0.03)
    assert obs.dropped[120:].mean() == 0.0


def test_steep_incidence_drops_out():
    # a plane tilted 80 degrees away from the camera: beyond the default dropout start
    v, u = np.mgrid[0:240, 0:320].astype(float)
    K = INTR.K
    y = (v - K[1, 2]) / K[1, 1]
    tilt = np.radians(80)
    # plane through (0, 0, 0.8) whose normal is tilted 80 degrees from the optical axis
    n = np.array([0.0, np.sin(tilt), -np.cos(tilt)])
    rays = np.stack([(u - K[0, 2]) / K[0, 0], y, np.ones_like(u)], -1)
    z = (n @ np.array([0, 0, 0.8])) / (rays @ n)
    z = np.where((z > 0.3) & (z < 2.5), z, 0).astype(np.float32)
    rgb = np.zeros((240, 320, 3), np.uint8)
    mat = np.zeros((240, 320), int)
    obs = apply_sensor(rgb, z, mat, INTR, only(incidence_dropout_start_deg=65, incidence_dropout_full_deg=85),
                       np.random.default_rng(3))
    valid = z > 0
    assert obs.dropped[valid].mean() > 0.3
    flat_obs = apply_sensor(*flat(), INTR, only(incidence_dropout_start_deg=65, incidence_dropout_full_deg=85),
                            np.random.default_rng(3))
    assert flat_obs.dropped.mean() < 0.01


def test_flying_pixels_and_confidence_at_edges():
    rgb, depth, mat = flat(0.8)
    depth[:, 160:] = 1.0  # a 20 cm step
    obs = apply_sensor(rgb, depth, mat, INTR, only(flying_pixel_prob=1.0), np.random.default_rng(4))
    edge = obs.depth_m[:, 159:161]
    between = (edge > 0.81) & (edge < 0.99)
    assert between.mean() > 0.5
    assert obs.confidence[:, 159:161].mean() < obs.confidence[:, 40:120].mean()
    assert 0.0 <= obs.confidence.min() and obs.confidence.max() <= 1.0


def test_holes_and_determinism():
    rgb, depth, mat = flat()
    params = only(holes_per_mpx=400.0, hole_radius_px=5.0)
    a = apply_sensor(rgb, depth, mat, INTR, params, np.random.default_rng(5))
    b = apply_sensor(rgb, depth, mat, INTR, params, np.random.default_rng(5))
    assert a.dropped.any()
    assert np.array_equal(a.depth_m, b.depth_m)


def test_confidence_counts_the_consistent_returns_among_the_24_neighbours():
    from perception.sensor import _confidence

    z = np.full((60, 80), 0.8)
    z[20:25, 20:25] = 0.0  # a 5 x 5 hole around (22, 22) ...
    z[22, 22] = 0.8  # ... with one return left in its centre: no consistent neighbour
    z[40, 42:] = 0.9  # 10 cm behind: 1 of (40, 40)'s 24 neighbours, 3 of (41, 42)'s
    zero = np.zeros_like(z)  # incidence 0 and matte: the confidence is the consistent share alone
    conf = _confidence(z, z > 0, zero, zero.astype(int), np.radians(80.0), only())
    assert conf[22, 22] == 0.0 and conf[10, 60] == 1.0
    assert conf[40, 40] == 23 / 24 and conf[41, 42] == 21 / 24
    assert conf[0, 0] == 8 / 24 and conf[0, 40] == 14 / 24  # beyond the image counts as no return
