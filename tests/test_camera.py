import numpy as np
import pytest

from synthrgbd.camera import Camera, Intrinsics, invert_pose, look_at, pose_from_angles


def test_default_is_nyu_colour_camera():
    K = Intrinsics()
    assert (K.fx, K.fy, K.cx, K.cy, K.width, K.height) == (
        518.85790117450188,
        519.46961112127485,
        325.58244941119034,
        253.73616633400465,
        640,
        480,
    )


def test_project_backproject_roundtrip():
    K = Intrinsics()
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 8, K.shape)
    pts = K.backproject(depth)
    uv = K.project(pts.reshape(-1, 3))
    u, v = K.pixel_grid()
    np.testing.assert_allclose(uv[:, 0], u.ravel(), atol=1e-9)
    np.testing.assert_allclose(uv[:, 1], v.ravel(), atol=1e-9)
    np.testing.assert_allclose(pts[..., 2], depth)


def test_crop_shifts_principal_point():
    K = Intrinsics()
    C = K.crop(40, 45, 560, 425)
    assert (C.cx, C.cy, C.width, C.height) == (K.cx - 40, K.cy - 45, 560, 425)
    p = np.array([[0.3, -0.2, 2.0]])
    np.testing.assert_allclose(C.project(p), K.project(p) - [40, 45])
    with pytest.raises(ValueError, match="does not fit"):
        K.crop(600, 0, 100, 10)


def test_scaled_keeps_pixel_centre_alignment():
    K = Intrinsics().scaled(320, 240)
    p = np.array([[0.3, -0.2, 2.0]])
    np.testing.assert_allclose((Intrinsics().project(p) + 0.5) / 2 - 0.5, K.project(p))


def test_invalid_intrinsics_are_refused():
    with pytest.raises(ValueError, match="fx"):
        Intrinsics(fx=-1)
    with pytest.raises(ValueError, match="width"):
        Intrinsics(width=0)


def test_look_at_points_the_optical_axis_and_keeps_up():
    eye, target = np.array([1.0, 2.0, 1.5]), np.array([3.0, 2.0, 0.5])
    pose = look_at(eye, target)
    R = pose[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    z = (target - eye) / np.linalg.norm(target - eye)
    np.testing.assert_allclose(R[:, 2], z)
    assert R[2, 1] < 0  # image y (down) points down in the world
    np.testing.assert_allclose(invert_pose(pose) @ pose, np.eye(4), atol=1e-12)


def test_pose_from_angles_pitch_and_roll():
    pose = pose_from_angles([0, 0, 1.4], yaw_deg=90, pitch_deg=-20, roll_deg=0)
    fwd = pose[:3, 2]
    np.testing.assert_allclose(fwd, [0, np.cos(np.radians(20)), -np.sin(np.radians(20))], atol=1e-12)
    cam = Camera(Intrinsics(), pose)
    g = cam.gravity_in_camera()
    assert g[1] < 0 and abs(g[0]) < 1e-12  # no roll: up is straight up in the image
    rolled = Camera(Intrinsics(), pose_from_angles([0, 0, 1.4], 90, -20, 10)).gravity_in_camera()
    assert np.degrees(np.arctan2(-rolled[0], -rolled[1])) == pytest.approx(10, abs=1e-9)
