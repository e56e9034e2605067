"""synthrgbd.hha.floorfit against an analytic room (floor, wall, table top) and rendered scenes.

Figures are the ones measured when the tests were written (this machine); the assertions leave a
margin of roughly 10x on the analytic cases.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from synthrgbd.camera import Camera, Intrinsics, pose_from_angles
from synthrgbd.classes import FLOOR
from synthrgbd.errors import InputError
from synthrgbd.hha.floorfit import FloorPlane, fit_floor

REPO = Path(__file__).resolve().parents[1]
BATHROOM = REPO / "scenes" / "bathroom.json"

HEIGHT = 1.4  # camera above the floor, metres
TABLE_Z = 0.75  # table top above the floor
WALL_X = 4.0  # the wall x = 4 faces the camera
TABLE = (0.8, 2.6, -1.1, 1.1)  # table top extent in world x and y: (x0, x1, y0, y1)


def angle_deg(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def tilt(v, degrees: float, axis=(1.0, 0.3, 0.2)) -> np.ndarray:
    """``v`` rotated by ``degrees`` about the part of ``axis`` perpendicular to it (Rodrigues)."""
    v = np.asarray(v, float) / np.linalg.norm(v)
    k = np.asarray(axis, float)
    k = k - (k @ v) * v
    k /= np.linalg.norm(k)
    t = np.radians(degrees)
    return v * np.cos(t) + np.cross(k, v) * np.sin(t)


def analytic_room(pitch=-30.0, roll=10.0, *, table=True, wall=True, floor=True, depth_noise=0.0, seed=0):
    """Ray-cast a camera at (0, 0, HEIGHT) looking along +x: floor z = 0, wall x = WALL_X, table top.

    Returns (points, valid, exact normals (camera frame, NaN at misses), true up, labels) with labels
    0 miss, 1 floor, 2 wall, 3 table.
    """
    K = Intrinsics()
    cam = Camera(K, pose_from_angles([0.0, 0.0, HEIGHT], 0.0, pitch, roll))
    R, c = cam.pose[:3, :3], cam.position
    rays = K.rays()  # z = 1, so the ray parameter is the z-depth
    d = rays @ R.T  # world directions
    dz, dx = d[..., 2], d[..., 0]
    inf = np.full(dz.shape, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = np.where(dz < 0, -c[2] / dz, inf) if floor else inf
        t_wall = np.where(dx > 0, (WALL_X - c[0]) / dx, inf) if wall else inf
        t_table = np.where(dz < 0, (TABLE_Z - c[2]) / dz, inf)
    if table:
        hx, hy = c[0] + t_table * dx, c[1] + t_table * d[..., 1]
        x0, x1, y0, y1 = TABLE
        t_table = np.where((hx >= x0) & (hx <= x1) & (hy >= y0) & (hy <= y1), t_table, inf)
    else:
        t_table = inf
    stack = np.stack([inf, t_floor, t_wall, t_table])
    labels = np.argmin(stack, axis=0)
    t = np.min(stack, axis=0)
    valid = np.isfinite(t)
    labels[~valid] = 0
    t = np.where(valid, t, 0.0)
    if depth_noise:
        rng = np.random.default_rng(seed)
        t = t + np.where(labels == 1, rng.normal(0.0, depth_noise, t.shape), 0.0)
    points = rays * t[..., None]
    up = cam.gravity_in_camera()
    wall_n = R.T @ np.array([-1.0, 0.0, 0.0])
    normals = np.full(points.shape, np.nan)
    normals[(labels == 1) | (labels == 3)] = up
    normals[labels == 2] = -wall_n  # the wrong sign on purpose: orientation must not matter
    return points, valid, normals, up, labels


# --------------------------------------------------------------------------------------------------
# the analytic room


def test_analytic_room_is_a_fair_test():
    _, _, _, _, labels = analytic_room()
    counts = np.bincount(labels.ravel(), minlength=4)
    # The table top is a big horizontal cluster above the floor: a "largest cluster" rule would pick it.
    # Measured: floor 90411, wall 73537, table 143252 pixels: "largest cluster" would pick the table.
    assert counts[1] > 20000 and counts[2] > 20000
    assert counts[3] > 50000 and counts[3] > counts[1]


@pytest.mark.parametrize("with_normals", [True, False])
def test_analytic_floor_exact(with_normals):
    # Measured: with normals 0.0 deg / 4e-10 mm (every floor pixel, nothing else); without normals
    # 0.0071 deg / 0.16 mm (75 wall-bottom pixels inside the 1 cm final band), hence its 0.02 deg.
    points, valid, normals, up, labels = analytic_room()
    start = tilt(up, 4.0)
    assert angle_deg(start, up) == pytest.approx(4.0)
    res = fit_floor(points, valid, start, normals if with_normals else None)
    assert isinstance(res, FloorPlane)
    assert angle_deg(res.up, up) < (0.01 if with_normals else 0.02)
    assert abs(res.camera_height - HEIGHT) < 1e-3
    assert np.linalg.norm(res.up) == pytest.approx(1.0)
    assert res.up @ start > 0
    floor = int((labels == 1).sum())
    if with_normals:
        assert res.inliers == floor and res.rms < 1e-6  # ~2e-7: the raw moments' cancellation
    else:
        assert floor <= res.inliers < 1.05 * floor and res.rms < 2e-3


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_normals_orientation_does_not_matter(sign):
    points, valid, normals, up, _ = analytic_room()
    res = fit_floor(points, valid, tilt(up, 5.0, axis=(0, 0, 1)), sign * normals)
    assert res is not None and angle_deg(res.up, up) < 0.01


@pytest.mark.parametrize("with_normals", [True, False])
def test_analytic_floor_with_depth_noise(with_normals):
    # Measured: with normals 0.037 deg / -0.85 mm, without 0.0037 deg / -0.02 mm; rms 7.4 mm.
    points, valid, normals, up, labels = analytic_room(depth_noise=0.01, seed=3)
    res = fit_floor(points, valid, tilt(up, 4.0), normals if with_normals else None)
    assert res is not None
    assert angle_deg(res.up, up) < 0.2
    assert abs(res.camera_height - HEIGHT) < 0.01
    # The distance noise is the depth noise times the cosine of the ray's angle to the normal.
    assert 0.002 < res.rms < 0.01
    assert res.inliers > 0.9 * (labels == 1).sum()


def test_result_is_frozen():
    points, valid, normals, up, _ = analytic_room()
    res = fit_floor(points, valid, up, normals)
    with pytest.raises(AttributeError):
        res.camera_height = 0.0


# --------------------------------------------------------------------------------------------------
# no floor


@pytest.mark.parametrize("with_normals", [True, False])
def test_wall_only_gives_none(with_normals):
    points, valid, normals, up, labels = analytic_room(pitch=0.0, roll=0.0, floor=False, table=False)
    assert (labels == 2).all()
    assert fit_floor(points, valid, up, normals if with_normals else None) is None


def test_too_few_floor_pixels_gives_none():
    points, valid, normals, up, labels = analytic_room(table=False)
    rng = np.random.default_rng(1)
    floor = np.flatnonzero(labels.ravel() == 1)
    keep = np.zeros(labels.size, bool)
    keep[rng.choice(floor, 1500, replace=False)] = True
    sparse = valid & ((labels == 2) | keep.reshape(labels.shape))
    assert fit_floor(points, sparse, up, normals) is None  # 1500 < 2000
    res = fit_floor(points, sparse, up, normals, min_pixels=1000)
    assert res is not None and res.inliers == 1500 and angle_deg(res.up, up) < 0.01


def test_too_far_from_initial_up_gives_none():
    points, valid, normals, up, _ = analytic_room()
    start = tilt(up, 5.0)
    res = fit_floor(points, valid, start, None, max_tilt=20.0)
    assert res is not None and angle_deg(res.up, up) < 0.02
    # Without normals nothing filters by angle: the same fit is found, 5 deg > 4 from the start.
    assert fit_floor(points, valid, start, None, max_tilt=4.0) is None


def test_small_image_scales_min_pixels():
    points, valid, normals, up, labels = analytic_room(table=False)
    small = (slice(None, None, 4), slice(None, None, 4))  # 160x120: min_pixels 2000 -> 125
    pts, ok, nrm, lab = points[small], valid[small].copy(), normals[small], labels[small]
    rng = np.random.default_rng(2)
    floor = np.flatnonzero(lab.ravel() == 1)
    ok.ravel()[rng.choice(floor, len(floor) - 600, replace=False)] = False  # 600 floor pixels left
    res = fit_floor(pts, ok, up, nrm)
    assert res is not None and res.inliers == 600 and angle_deg(res.up, up) < 0.01
    assert fit_floor(pts, ok, up, nrm, min_pixels=20000) is None  # scaled: 1250 > 600


# --------------------------------------------------------------------------------------------------
# rendered scenes


@pytest.fixture(scope="module")
def bathroom():
    if not BATHROOM.exists():
        pytest.skip(f"needs {BATHROOM}")
    from synthrgbd.scene import load_scene

    return load_scene(str(BATHROOM))


def render_and_fit(scene, cam):
    from synthrgbd.hha import geocentric
    from synthrgbd.renderers import make_renderer

    frame = make_renderer("raycast").render(scene, cam)
    geo = geocentric(frame.depth, cam.intrinsics)
    res = fit_floor(geo.points, geo.valid, geo.gravity, geo.normals)
    truth = cam.gravity_in_camera()
    return res, angle_deg(geo.gravity, truth), truth, int((frame.class_id == FLOOR).sum())


def test_bathroom_first_camera(bathroom):
    # Measured: the authors' estimate 0.516 deg off; fit_floor 0.00002 deg and 0.00 mm (115749 inliers
    # of 119954 floor pixels: the 7x7 normals at the floor's edges fail the 20 deg filter).
    cam = bathroom.cameras[0]
    res, before, truth, floor = render_and_fit(bathroom, cam)
    assert before > 0.3  # there is something to refine
    assert res is not None
    assert angle_deg(res.up, truth) < 0.1
    assert abs(res.camera_height - cam.position[2]) < 0.01
    assert 0.9 * floor < res.inliers <= floor * 1.01


@pytest.mark.parametrize("pitch, roll", [(-15.0, 15.0), (-5.0, -15.0), (-15.0, -10.0)])
def test_bathroom_tilted_views(bathroom, pitch, roll):
    # Measured: the authors' estimate 1.92 / 2.01 / 1.31 deg off; fit_floor under 0.0001 deg, 0.00 mm
    # (the middle view sees only 2482 floor pixels).
    cam0 = bathroom.cameras[0]
    fwd = cam0.pose[:3, 2]
    yaw = float(np.degrees(np.arctan2(fwd[1], fwd[0])))
    cam = Camera(cam0.intrinsics, pose_from_angles(cam0.position, yaw, pitch, roll))
    res, before, truth, floor = render_and_fit(bathroom, cam)
    assert floor >= 2000
    assert before > 1.0
    assert res is not None
    assert angle_deg(res.up, truth) < 0.1
    assert abs(res.camera_height - cam.position[2]) < 0.01


# --------------------------------------------------------------------------------------------------
# bad input


def good_args():
    points = np.zeros((4, 5, 3))
    return points, np.ones((4, 5), bool), np.array([0.0, -1.0, 0.0])


@pytest.mark.parametrize(
    "change, name",
    [
        (lambda a: {**a, "points": np.zeros((4, 5))}, "points"),
        (lambda a: {**a, "points": np.zeros((4, 5, 2))}, "points"),
        (lambda a: {**a, "points": np.zeros((4, 5, 3), bool)}, "points"),
        (lambda a: {**a, "valid": np.ones((5, 4), bool)}, "valid"),
        (lambda a: {**a, "valid": np.full((4, 5), "x")}, "valid"),
        (lambda a: {**a, "up": [0.0, 0.0, 0.0]}, "up"),
        (lambda a: {**a, "up": [0.0, np.nan, 1.0]}, "up"),
        (lambda a: {**a, "up": [0.0, 1.0]}, "up"),
        (lambda a: {**a, "up": "up"}, "up"),
        (lambda a: {**a, "normals": np.zeros((4, 5))}, "normals"),
        (lambda a: {**a, "min_pixels": 2}, "min_pixels"),
        (lambda a: {**a, "min_pixels": 2000.0}, "min_pixels"),
        (lambda a: {**a, "min_pixels": True}, "min_pixels"),
        (lambda a: {**a, "max_tilt": 0.0}, "max_tilt"),
        (lambda a: {**a, "max_tilt": 90.0}, "max_tilt"),
        (lambda a: {**a, "max_tilt": float("nan")}, "max_tilt"),
        (lambda a: {**a, "max_tilt": "20"}, "max_tilt"),
    ],
)
def test_bad_input_names_the_parameter(change, name):
    points, valid, up = good_args()
    kwargs = change({"points": points, "valid": valid, "up": up})
    with pytest.raises(InputError, match=rf"^{name}: expected"):
        fit_floor(**kwargs)


def test_bad_shape_message_says_what_was_given():
    points, valid, up = good_args()
    with pytest.raises(InputError, match=r"shape \(4, 5\).*got shape \(5, 4\)"):
        fit_floor(points, np.ones((5, 4), bool), up)
