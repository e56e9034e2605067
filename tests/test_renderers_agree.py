"""Every backend against ``raycast``: shipped scenes and rooms built here, 5 seeded random views each.

Pass criteria (issue 6): depth within 1 mm on >= 99.5 % of the pixels where both hit something,
pixels within 1 px of a depth discontinuity excluded; instance ids equal on >= 99.5 % of all pixels.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from synthrgbd.camera import Camera, Intrinsics, pose_from_angles
from synthrgbd.errors import InputError
from synthrgbd.renderers import make_renderer
from synthrgbd.scene import Cuboid, MeshShape, Room, Scene, SceneObject, load_scene, yaw_matrix
from tests.conftest import room_5x4

REPO = Path(__file__).resolve().parents[1]
SHIPPED = sorted((REPO / "scenes").glob("*.json"))
VIEWS = 5


def box_room() -> Scene:
    """A rectangular room with cuboids, a cylinder and an icosphere."""
    cyl = trimesh.creation.cylinder(radius=0.25, height=0.9, sections=32)
    cyl.apply_translation([0.8, 3.2, 0.45])
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    ball.apply_translation([3.9, 0.9, 0.3])
    objects = [
        SceneObject("bed", "bed",
                    Cuboid(np.array([2.5, 2.0, 0.3]), np.array([2.0, 1.5, 0.6]), yaw_matrix(20))),
        SceneObject("desk", "desk",
                    Cuboid(np.array([4.2, 3.2, 0.38]), np.array([1.2, 0.6, 0.76]), yaw_matrix(-5))),
        SceneObject("shelf", "bookshelf", Cuboid(np.array([0.25, 1.5, 0.9]), np.array([0.4, 1.0, 1.8]))),
        SceneObject("bin", "garbage bin", MeshShape(cyl)),
        SceneObject("ball", "pillow", MeshShape(ball)),
    ]
    return Scene("agree-boxes", room_5x4(), objects)


def l_room() -> Scene:
    """A non-convex (L-shaped) room, so walls occlude walls; a rotated mesh chair-like block."""
    floor = np.array([[0, 0], [6, 0], [6, 2.5], [2.5, 2.5], [2.5, 5], [0, 5]], float)
    block = trimesh.creation.box(extents=[0.5, 0.5, 0.9])
    T = np.eye(4)
    T[:3, :3] = yaw_matrix(33)
    T[:3, 3] = [1.2, 3.8, 0.45]
    objects = [
        SceneObject("sofa", "sofa", Cuboid(np.array([4.5, 0.6, 0.4]), np.array([2.0, 0.9, 0.8]))),
        SceneObject("chair", "chair", MeshShape(block, transform=T)),
        SceneObject("lamp", "lamp", MeshShape(trimesh.creation.cone(radius=0.2, height=0.5, sections=24),
                                              transform=np.array([[1, 0, 0, 5.5], [0, 1, 0, 2.1],
                                                                  [0, 0, 1, 1.2], [0, 0, 0, 1.0]]))),
    ]
    return Scene("agree-L", Room(floor, 2.8), objects)


def random_views(scene: Scene, n: int, seed: int) -> list[Camera]:
    """Kinect-like views from inside the room, outside every object's bounding box."""
    rng = np.random.default_rng(seed)
    poly = np.asarray(scene.room.floor, np.float32)
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    boxes = [obj.world_mesh().bounds for obj in scene.objects]
    views = []
    while len(views) < n:
        xy = rng.uniform(lo + 0.3, hi - 0.3)
        z = rng.uniform(1.0, 1.7)
        if cv2.pointPolygonTest(poly, (float(xy[0]), float(xy[1])), True) < 0.3:
            continue
        p = np.array([xy[0], xy[1], z])
        if any(np.all(p > b[0] - 0.1) and np.all(p < b[1] + 0.1) for b in boxes):
            continue
        views.append(Camera(Intrinsics(), pose_from_angles(p, rng.uniform(0, 360), rng.uniform(-35, -5),
                                                           rng.uniform(-4, 4))))
    return views


def discontinuity_mask(depth: np.ndarray, rel: float = 0.05) -> np.ndarray:
    """Pixels within 1 px of a depth jump (over ``rel`` of the depth) or of a hit/miss boundary."""
    kernel = np.ones((3, 3), np.uint8)
    hi = cv2.dilate(depth, kernel)
    lo = cv2.erode(depth, kernel)
    return ((hi - lo) > rel * np.maximum(depth, 1e-6)) | (lo == 0)


def agreement(frame, ref) -> tuple[float, float]:
    both = (frame.depth > 0) & (ref.depth > 0)
    valid = both & ~discontinuity_mask(ref.depth)
    depth_ok = float(np.mean(np.abs(frame.depth - ref.depth)[valid] <= 1e-3))
    return depth_ok, float(np.mean(frame.instance == ref.instance))


def _cases():
    cases = [pytest.param("code:boxes", id="code-boxes"), pytest.param("code:L", id="code-L")]
    if SHIPPED:
        cases += [pytest.param(str(p), id=p.stem) for p in SHIPPED]
    else:
        cases.append(pytest.param("", id="shipped", marks=pytest.mark.skip(
            reason=f"needs the shipped scenes {REPO / 'scenes'}/*.json")))
    return cases


def _scene(case: str) -> Scene:
    if case == "code:boxes":
        return box_room()
    if case == "code:L":
        return l_room()
    return load_scene(case)


@pytest.fixture(scope="module")
def backends():
    out = {"raycast": make_renderer("raycast")}
    try:
        out["pyrender"] = make_renderer("pyrender", platform="egl", rgb=False)
    except RuntimeError as exc:
        if "Install:" not in str(exc):
            raise
        out["pyrender"] = exc
    try:
        out["mitsuba"] = make_renderer("mitsuba", rgb=False)
    except RuntimeError as exc:
        out["mitsuba"] = exc
    yield out
    if not isinstance(out["pyrender"], Exception):
        out["pyrender"].close()


@pytest.mark.parametrize("case", _cases())
@pytest.mark.parametrize("backend", ["pyrender", "mitsuba"])
@pytest.mark.slow  # measured > 5 s on the 2-core machine
def test_backend_agrees_with_raycast(backends, backend, case):
    r = backends[backend]
    if isinstance(r, Exception):
        pytest.skip(f"{backend} unavailable: {r}")
    scene = _scene(case)
    seed = sum(map(ord, scene.id))  # per-scene views, identical for every backend
    worst = []
    for cam in random_views(scene, VIEWS, seed):
        ref = backends["raycast"].render(scene, cam)
        frame = r.render(scene, cam)
        depth_ok, inst_ok = agreement(frame, ref)
        worst.append((depth_ok, inst_ok))
        assert (ref.depth > 0).mean() > 0.9, "a view should look at the room"
        assert depth_ok >= 0.995, (scene.id, cam.pose.tolist(), depth_ok)
        assert inst_ok >= 0.995, (scene.id, cam.pose.tolist(), inst_ok)


def test_discontinuity_mask_marks_both_sides_of_a_jump():
    d = np.full((5, 8), 2.0, np.float32)
    d[:, 4:] = 4.0
    m = discontinuity_mask(d)
    assert m[:, 3:5].all() and not m[:, :3].any() and not m[:, 5:].any()


def test_auto_picks_the_fastest_working_backend_and_says_so(capsys):
    from synthrgbd.renderers.auto import pick_auto

    K = Intrinsics().scaled(160, 120)
    r = pick_auto(intrinsics=K, frames=1)
    report = r.auto_report
    assert report.ms_per_frame, report
    assert report.picked == min(report.ms_per_frame, key=report.ms_per_frame.get)
    assert r.name == report.picked.split("-")[0]
    assert "renderer auto: picked " + report.picked in capsys.readouterr().err
    assert "raycast" in report.ms_per_frame  # raycast always works
    # every candidate is either timed, unavailable with a reason, or skipped with one
    labels = set(report.ms_per_frame) | set(report.unavailable) | set(report.skipped)
    assert labels == {"pyrender-egl", "pyrender-osmesa", "mitsuba", "raycast"}
    frame = r.render(box_room(), random_views(box_room(), 1, 0)[0])
    assert frame.depth.shape == (480, 640)
    if hasattr(r, "close"):
        r.close()


def test_auto_with_rgb_leaves_out_raycast_and_honours_candidates():
    from synthrgbd.renderers.auto import pick_auto

    K = Intrinsics().scaled(160, 120)
    only = pick_auto(intrinsics=K, frames=1, candidates=["raycast"], verbose=False)
    assert only.name == "raycast" and only.auto_report.picked == "raycast"
    with pytest.raises(InputError, match="RGB"):
        pick_auto(rgb=True, candidates=["raycast"], verbose=False)
    with pytest.raises(InputError, match="candidate"):
        pick_auto(candidates=["vulkan"], verbose=False)
    with pytest.raises(InputError, match="option"):
        pick_auto(colour=True, verbose=False)
    try:
        r = pick_auto(rgb=True, intrinsics=K, frames=1, candidates=["mitsuba"], spp=2, verbose=False)
    except RuntimeError as exc:
        pytest.skip(f"mitsuba unavailable: {exc}")
    assert r.name == "mitsuba" and r.spp == 2
    assert r.render(box_room(), random_views(box_room(), 1, 0)[0]).rgb is not None
