import numpy as np
import pytest

from cell.se3 import inv_T, make_T, transform_points
from perception.camera import Camera, Intrinsics, backproject, mount_pose


def plane_world(world):
    """A large static box whose top face is the plane z = 0."""
    p = world.p
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[1, 1, 0.05])
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[1, 1, 0.05])
    return p.createMultiBody(0, col, vis, basePosition=[0, 0, -0.05])


def test_intrinsics_follow_tinyrenderer_convention():
    i = Intrinsics(640, 480, 50.0)
    assert i.K[0, 0] == pytest.approx(240 / np.tan(np.radians(25)))
    assert i.K[0, 2] == 320 and i.K[1, 2] == 239
    j = Intrinsics.from_focal(640, 480, i.fy_px)
    assert j.fov_v_deg == pytest.approx(50.0)


@pytest.mark.parametrize("tilt_deg", [0.0, 35.0])
def test_backprojection_lies_on_known_geometry(world, tilt_deg):
    plane_world(world)
    p = world.p
    box = p.createMultiBody(0, p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.05, 0.04, 0.03]),
                            p.createVisualShape(p.GEOM_BOX, halfExtents=[0.05, 0.04, 0.03]),
                            basePosition=[0.02, -0.03, 0.03])
    cam = Camera(world, Intrinsics(640, 480, 50.0), mount_pose([0, 0, 0], 0.7, tilt_deg, 200.0))
    frame = cam.render()
    # interior pixels only: erode masks by 2 px so that edge pixels (half on, half off) are excluded
    import cv2

    for body, check in ((0, lambda q: np.abs(q[:, 2])), (box, None)):
        mask = cv2.erode((frame.seg == body).astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
        pts_cam, _ = backproject(frame.depth_m, cam.intrinsics, mask)
        q = transform_points(cam.T_world_cam, pts_cam)
        if body == 0:
            err = np.abs(q[:, 2])
        else:  # distance to the box surface (points are on its visible faces)
            local = q - [0.02, -0.03, 0.03]
            err = np.min(np.abs(np.abs(local) - [0.05, 0.04, 0.03]), axis=1)
        assert len(err) > 500
        assert np.percentile(err, 99) < 1e-3, f"{tilt_deg} deg: 99th percentile error {np.percentile(err, 99) * 1000:.2f} mm"


def test_mount_pose_looks_at_target():
    T = mount_pose([0.4, 0.0, 0.0], 0.8, 25.0, 180.0)
    optical_axis = T[:3, 2]
    to_target = np.array([0.4, 0.0, 0.0]) - T[:3, 3]
    assert np.allclose(optical_axis, to_target / np.linalg.norm(to_target))
    assert np.degrees(np.arccos(-optical_axis[2])) == pytest.approx(25.0)
    assert T[0, 3] < 0.4  # leans toward the robot side (azimuth 180)
    assert np.allclose(inv_T(T) @ T, np.eye(4))
    assert np.allclose(make_T(), np.eye(4))


def test_smoothed_normals_of_a_noisy_tilted_plane_are_closer_to_its_normal_and_keep_a_step():
    from perception.camera import depth_normals, smoothed_depth_normals

    K = np.array([[600.0, 0, 160], [0, 600.0, 120], [0, 0, 1]])
    v, u = np.mgrid[0:240, 0:320].astype(float)
    x, y = (u - 160) / 600, (v - 120) / 600
    n_true = np.array([0.0, np.sin(0.4), -np.cos(0.4)])  # a plane tilted 23 degrees, facing the camera
    z = 0.7 / (np.cos(0.4) - np.sin(0.4) * y)  # the plane n . p = -0.7 along each pixel's ray (x, y, 1) z
    z[:, 200:] += 0.05  # a 5 cm step: the filter must not blend across it
    noisy = z + np.random.default_rng(0).normal(0, 0.0008, z.shape)
    plane = (slice(20, 220), slice(20, 180))
    def angle(n):
        return np.degrees(np.arccos(np.clip(np.abs(n[plane] @ n_true), -1, 1)))
    raw, smooth = angle(depth_normals(noisy, K)), angle(smoothed_depth_normals(noisy, K))
    assert np.median(smooth) < 0.5 * np.median(raw)
    beyond = smoothed_depth_normals(noisy, K)[20:220, 205:300]  # the far side of the step is a plane too
    assert np.median(np.degrees(np.arccos(np.clip(np.abs(beyond @ n_true), -1, 1)))) < 0.5 * np.median(raw)


def test_normals_at_some_pixels_equal_those_of_the_whole_image_and_of_the_plane():
    from perception.camera import depth_normals, depth_normals_at, smoothed_depth_normals

    rng = np.random.default_rng(1)
    K = np.array([[300.0, 0, 80.3], [0, 300.0, 60.7], [0, 0, 1]])
    v, u = np.mgrid[0:120, 0:160].astype(float)
    n_true = np.array([0.0, np.sin(0.3), -np.cos(0.3)])  # a tilted plane n . p = -0.55, facing the camera
    depth = 0.55 / (np.cos(0.3) - np.sin(0.3) * (v - K[1, 2]) / K[1, 1])
    depth[rng.random(depth.shape) < 0.1] = 0.0  # holes: their neighbours get no normal
    px = np.vstack([np.argwhere(np.ones(depth.shape, bool))[::7], [[0, 0], [119, 159], [0, 80], [60, 159]]])
    at = depth_normals_at(depth, K, px)
    assert np.array_equal(at, depth_normals(depth, K)[px[:, 0], px[:, 1]])
    assert np.array_equal(smoothed_depth_normals(depth, K, pixels=px), smoothed_depth_normals(depth, K)[px[:, 0], px[:, 1]])
    zero = np.abs(at).sum(axis=1) == 0
    border = (px[:, 0] == 0) | (px[:, 0] == 119) | (px[:, 1] == 0) | (px[:, 1] == 159)
    assert zero[border].all() and zero.any() and not zero.all()
    assert np.allclose(at[~zero], n_true, atol=1e-9)  # exact on a plane
