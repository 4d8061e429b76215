import numpy as np

from cell.bin import ZONES, BinSpec, inside_inner_volume, inside_tray, wall_distances_m, zone_of


def test_zones_partition_floor_in_documented_shares():
    spec = BinSpec(inner_length_m=0.4, inner_width_m=0.3)
    x = np.linspace(-0.2, 0.2, 401)[:-1] + 0.0005
    y = np.linspace(-0.15, 0.15, 301)[:-1] + 0.0005
    X, Y = np.meshgrid(x, y, indexing="ij")
    z = zone_of(spec, np.column_stack([X.ravel(), Y.ravel()]))
    assert set(z) == set(ZONES)
    share = {k: np.mean(z == k) for k in ZONES}
    assert abs(share["center"] - 0.25) < 0.01
    for k in ZONES[1:]:
        assert abs(share[k] - 3 / 16) < 0.01


def test_zone_names_follow_the_bin_frame():
    spec = BinSpec()
    pts = np.array([[0, 0, 0], [-0.15, 0.1, 0], [-0.15, -0.1, 0], [0.15, 0.1, 0], [0.15, -0.1, 0]])
    assert list(zone_of(spec, pts)) == ["center", "front_left", "front_right", "rear_left", "rear_right"]


def test_inner_volume_walls_and_tray():
    spec = BinSpec(inner_length_m=0.32, inner_width_m=0.24, depth_m=0.2)
    assert inside_inner_volume(spec, np.array([[0.0, 0.0, 0.1]]))[0]
    assert not inside_inner_volume(spec, np.array([[0.2, 0.0, 0.1]]))[0]
    assert not inside_inner_volume(spec, np.array([[0.0, 0.0, 0.25]]))[0]
    d = wall_distances_m(spec, np.array([[0.1, -0.02, 0.0]]))[0]
    assert np.allclose(d, [0.26, 0.06, 0.10, 0.14])
    tray_centre = spec.T_world_tray[:3, 3] + [0, 0, 0.01]
    assert inside_tray(spec, tray_centre[None])[0]
    assert not inside_tray(spec, np.array([spec.center_world_m]))[0]
