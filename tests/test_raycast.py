import hashlib

import numpy as np
import pytest
import trimesh

from synthrgbd.annotate import annotate
from synthrgbd.camera import Camera, Intrinsics, look_at, pose_from_angles
from synthrgbd.classes import CEILING, FLOOR, WALL
from synthrgbd.renderers import make_renderer
from synthrgbd.scene import Cuboid, MeshShape, Scene, SceneObject, yaw_matrix
from tests.conftest import room_5x4

ROOM = room_5x4()


def room_scene():
    objs = [
        SceneObject(
            "bed1", "bed", Cuboid(np.array([2.5, 2.2, 0.3]), np.array([2, 1.5, 0.6]), yaw_matrix(20), 20.0)
        ),
        SceneObject(
            "lamp1",
            "lamp",
            MeshShape(
                trimesh.creation.cylinder(radius=0.15, height=1.2),
                transform=np.array([[1, 0, 0, 4.2], [0, 1, 0, 1.0], [0, 0, 1, 0.6], [0, 0, 0, 1.0]]),
            ),
        ),
    ]
    return Scene("room", ROOM, objs)


@pytest.fixture(scope="module")
def rendered():
    scene = room_scene()
    cam = Camera(Intrinsics(), pose_from_angles([0.6, 0.5, 1.4], 35, -25, 3))
    return scene, cam, make_renderer("raycast").render(scene, cam)


def test_floor_pixels_backproject_to_z0(rendered):
    scene, cam, frame = rendered
    floor = frame.class_id == FLOOR
    assert floor.sum() > 10000
    pts = cam.world_points(frame.depth)
    assert np.abs(pts[floor][:, 2]).max() < 1e-3


def test_wall_pixels_lie_on_their_planes(rendered):
    scene, cam, frame = rendered
    pts = cam.world_points(frame.depth)
    n_obj = len(scene.objects)
    # walls: N+3.. in polygon order: edge 0 is y = 0, edge 1 is x = 5, edge 2 is y = 4, edge 3 is x = 0
    planes = {n_obj + 3: (1, 0.0), n_obj + 4: (0, 5.0), n_obj + 5: (1, 4.0), n_obj + 6: (0, 0.0)}
    seen = 0
    for iid, (axis, value) in planes.items():
        m = frame.instance == iid
        if m.sum() > 1000:
            seen += 1
            assert np.abs(pts[m][:, axis] - value).max() < 1e-3
            assert (frame.class_id[m] == WALL).all()
    assert seen >= 2


def test_instance_table_and_layout_numbering(rendered):
    scene, cam, frame = rendered
    infos = frame.instances
    assert [i.object_id for i in infos[:2]] == ["bed1", "lamp1"]
    assert infos[2].object_id == "floor" and infos[2].nyu40 == FLOOR
    assert infos[3].object_id == "ceiling" and infos[3].nyu40 == CEILING
    assert [i.object_id for i in infos[4:]] == ["wall0", "wall1", "wall2", "wall3"]
    assert infos[0].category == "bed" and infos[2].category is None


def test_normals_are_unit_and_face_the_camera(rendered):
    scene, cam, frame = rendered
    hit = frame.depth > 0
    n = frame.normals[hit]
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1, atol=1e-5)
    rays = cam.intrinsics.rays()[hit]
    assert ((n * rays).sum(axis=1) <= 1e-6).all()
    floor = frame.class_id == FLOOR
    np.testing.assert_allclose(
        frame.normals[floor].astype(np.float64).mean(0), cam.gravity_in_camera(), atol=1e-5
    )


def test_cuboid_head_on_has_analytic_depth_and_extent():
    # a 1 x 1 x 1 m cube whose front face is at y = 3, camera at y = 0 looking along +y, no room
    cube = SceneObject("c", "box", Cuboid(np.array([0.0, 3.5, 0.0]), np.array([1.0, 1.0, 1.0])))
    scene = Scene("cube", None, [cube])
    K = Intrinsics()
    cam = Camera(K, look_at([0, 0, 0], [0, 1, 0]))
    frame = make_renderer("raycast").render(scene, cam)
    hit = frame.depth > 0
    np.testing.assert_allclose(frame.depth[hit], 3.0, atol=1e-6)
    # analytic extent: u in [cx - fx * 0.5 / 3, cx + fx * 0.5 / 3], centres inside
    u0, u1 = K.cx - K.fx * 0.5 / 3, K.cx + K.fx * 0.5 / 3
    v0, v1 = K.cy - K.fy * 0.5 / 3, K.cy + K.fy * 0.5 / 3
    cols = np.flatnonzero(hit.any(axis=0))
    rows = np.flatnonzero(hit.any(axis=1))
    assert cols[0] == int(np.ceil(u0)) and cols[-1] == int(np.floor(u1))
    assert rows[0] == int(np.ceil(v0)) and rows[-1] == int(np.floor(v1))
    assert hit.sum() == len(cols) * len(rows)
    np.testing.assert_allclose(frame.normals[hit].astype(np.float64).mean(0), [0, 0, -1], atol=1e-6)
    ann = annotate(frame)
    assert len(ann) == 1 and ann[0].bbox == (cols[0], rows[0], len(cols), len(rows))
    assert ann[0].area == hit.sum() and not ann[0].truncated


def test_two_renders_are_byte_identical():
    scene = room_scene()
    cam = Camera(Intrinsics(), pose_from_angles([0.6, 0.5, 1.4], 35, -25, 3))
    a = make_renderer("raycast").render(scene, cam)
    b = make_renderer("raycast").render(room_scene(), cam)
    for name in ("depth", "instance", "class_id", "normals"):
        ha = hashlib.sha256(getattr(a, name).tobytes()).hexdigest()
        hb = hashlib.sha256(getattr(b, name).tobytes()).hexdigest()
        assert ha == hb, name


def test_empty_scene_renders_nothing():
    frame = make_renderer("raycast").render(Scene("e", None, []), Camera(Intrinsics(), np.eye(4)))
    assert not frame.depth.any() and not frame.instance.any()
