"""Procedural rooms (synthrgbd.scene.rooms.random_room)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from matplotlib.path import Path as MplPath

from synthrgbd.camera import Intrinsics
from synthrgbd.errors import InputError
from synthrgbd.renderers import make_renderer
from synthrgbd.scene import Cuboid, MeshShape, Scene, SceneObject, load_scene, save_scene, yaw_matrix
from synthrgbd.scene.furniture import FURNITURE_CLASSES
from synthrgbd.scene.rooms import ROOM_KINDS, kinect_viewpoints, random_room
from tests.conftest import room_5x4

ROOMS = [
    (0, None, None, None),
    (1, "bedroom", None, "rect"),
    (2, "living_room", None, "L"),
    (3, "office", 14, "L"),
    (4, "kitchen", None, None),
    (5, "bathroom", None, None),
    (6, "classroom", 22, "L"),
    (7, None, 25, "rect"),
]
SUPPORTED_ONLY = {"pillow", "monitor"}


@pytest.fixture(scope="module", params=ROOMS, ids=[f"seed{r[0]}-{r[1]}-{r[2]}-{r[3]}" for r in ROOMS])
def room(request):
    seed, kind, n, shape = request.param
    scene = random_room(seed, n, kind=kind, shape=shape)
    if shape is not None:
        assert scene.metadata["shape"] == shape
        assert len(scene.room.floor) == {"rect": 4, "L": 6}[shape]
    return scene, n


def _obb(obj):
    """(center, axes (3x3, columns), half sizes) of an object's box in its own axes: the test's oracle."""
    s = obj.shape
    if isinstance(s, Cuboid):
        return np.asarray(s.center), np.asarray(s.rotation), np.asarray(s.size) / 2
    R = s.transform[:3, :3]
    v = obj.world_mesh().vertices @ R
    lo, hi = v.min(axis=0), v.max(axis=0)
    return R @ ((lo + hi) / 2), R, (hi - lo) / 2


def _obb_overlap_depth(a, b) -> float:
    """Smallest penetration depth over the 15 separating axes (<= 0: apart or touching)."""
    ca, Ra, ea = a
    cb, Rb, eb = b
    axes = [Ra[:, i] for i in range(3)] + [Rb[:, i] for i in range(3)]
    axes += [np.cross(Ra[:, i], Rb[:, j]) for i in range(3) for j in range(3)]
    depth = np.inf
    d = cb - ca
    for ax in axes:
        n = np.linalg.norm(ax)
        if n < 1e-9:
            continue
        ax = ax / n
        ra = np.sum(ea * np.abs(Ra.T @ ax))
        rb = np.sum(eb * np.abs(Rb.T @ ax))
        depth = min(depth, ra + rb - abs(d @ ax))
    return depth


def test_the_overlap_oracle_itself():
    I = np.eye(3)
    R45 = yaw_matrix(45.0)
    h = np.array([0.5, 0.5, 0.5])
    assert _obb_overlap_depth((np.zeros(3), I, h), (np.array([0.9, 0, 0]), I, h)) == pytest.approx(0.1)
    assert _obb_overlap_depth((np.zeros(3), I, h), (np.array([1.0, 0, 0]), I, h)) == pytest.approx(0.0)
    assert _obb_overlap_depth((np.zeros(3), I, h), (np.array([1.2, 0, 0]), I, h)) < 0
    # corner of a turned box into a face: apart at 0.5 + sqrt(0.5) + eps, overlapping just inside
    d = 0.5 + np.sqrt(0.5)
    assert _obb_overlap_depth((np.zeros(3), I, h), (np.array([d + 0.01, 0, 0]), R45, h)) < 0
    assert _obb_overlap_depth((np.zeros(3), I, h), (np.array([d - 0.01, 0, 0]), R45, h)) > 0
    # stacked: touching in z is apart
    assert _obb_overlap_depth((np.zeros(3), I, h), (np.array([0, 0, 1.0]), R45, h)) <= 1e-12


def test_object_count_classes_and_mix(room):
    scene, n = room
    if n is not None:
        assert len(scene.objects) == n
    assert 5 <= len(scene.objects) <= 25
    assert len({o.id for o in scene.objects}) == len(scene.objects)
    assert all(o.class_name in FURNITURE_CLASSES for o in scene.objects)
    types = {type(o.shape) for o in scene.objects}
    assert types == {Cuboid, MeshShape}
    assert all(o.shape.path is None for o in scene.objects if isinstance(o.shape, MeshShape))
    assert scene.metadata["kind"] in ROOM_KINDS
    subs = scene.metadata["substituted"]
    assert all(placed in ("box", "garbage-bin", "chair") for _, placed in subs)
    assert len(subs) <= 0.25 * len(scene.objects), subs  # fillers stay the exception


def test_objects_inside_the_room_and_under_the_ceiling(room):
    scene, _ = room
    poly = MplPath(scene.room.floor)
    for o in scene.objects:
        v = o.world_mesh().vertices
        assert poly.contains_points(v[:, :2], radius=-1e-9).all(), o.id  # radius < 0: strictly inside (CCW)
        assert v[:, 2].max() < scene.room.height, o.id


def test_floor_plan_is_a_ccw_rectangle_or_l(room):
    scene, _ = room
    f = scene.room.floor
    e = np.roll(f, -1, axis=0) - f
    assert (np.abs(e).min(axis=1) < 1e-9).all(), "axis-aligned walls"
    area = 0.5 * np.sum(f[:, 0] * np.roll(f[:, 1], -1) - np.roll(f[:, 0], -1) * f[:, 1])
    assert area > 4.0
    prev = np.roll(e, 1, axis=0)
    turn = prev[:, 0] * e[:, 1] - prev[:, 1] * e[:, 0]
    assert (turn < 0).sum() == (0 if len(f) == 4 else 1)  # an L has one reflex corner
    # no footprint swallows the reflex corner (all corners inside is not enough for an L)
    for r in f[turn < 0]:
        for o in scene.objects:
            c, R, e3 = _obb(o)
            local = (np.array([*r, 0.0]) - c) @ R
            assert not (np.abs(local[:2]) < e3[:2]).all(), o.id


def test_objects_rest_on_the_floor_or_their_support(room):
    scene, _ = room
    supports = {k: v["support"] for k, v in scene.metadata["objects"].items()}
    for o in scene.objects:
        zmin = o.world_mesh().vertices[:, 2].min()
        sup = supports[o.id]
        if o.class_name in SUPPORTED_ONLY:
            assert sup is not None, o.id
        if sup is None:
            assert abs(zmin) < 1e-9, o.id
            continue
        base = scene.object(sup)
        assert zmin <= 1.35, (o.id, sup)  # on a table, desk, dresser, bed...: not on a headboard
        assert base.class_name in {"bed", "sofa", "table", "desk", "dresser", "night-stand", "counter"}
        bmesh = base.world_mesh()
        c, R, e = _obb(o)
        # oracle 1: a ray cast down from just above the object's base meets the support at once
        grid = [(u, v) for u in (-0.6, 0.0, 0.6) for v in (-0.6, 0.0, 0.6)]
        pts = np.array([c + R @ [u * e[0], v * e[1], 0.0] for u, v in grid])
        pts[:, 2] = zmin + 1e-4
        loc, ray, _ = bmesh.ray.intersects_location(
            pts, np.tile([0, 0, -1.0], (len(pts), 1)), multiple_hits=False
        )
        assert len(ray) == len(pts), o.id
        # most rays meet the support at once (a few fall through the gaps between sofa cushions)
        assert np.mean(zmin - loc[:, 2] < 1e-3) >= 0.5, o.id
        assert np.all(loc[:, 2] < zmin + 1e-6), o.id
        # oracle 2: nothing of the support stands above the object's base within its footprint
        up, ray_up, _ = bmesh.ray.intersects_location(
            pts, np.tile([0, 0, 1.0], (len(pts), 1)), multiple_hits=False
        )
        assert len(ray_up) == 0, (o.id, sup)


def test_no_two_objects_interpenetrate(room):
    scene, _ = room
    supports = {k: v["support"] for k, v in scene.metadata["objects"].items()}
    boxes = [_obb(o) for o in scene.objects]
    for i, a in enumerate(scene.objects):
        for j in range(i + 1, len(scene.objects)):
            b = scene.objects[j]
            if supports[a.id] == b.id or supports[b.id] == a.id:
                continue  # a pillow lies inside the bed's bounding box, on the mattress: checked above
            assert _obb_overlap_depth(boxes[i], boxes[j]) < 1e-6, (a.id, b.id)


def test_nothing_stands_in_front_of_a_door(room):
    scene, _ = room
    supports = {k: v["support"] for k, v in scene.metadata["objects"].items()}
    for door in scene.objects:
        if door.class_name != "door":
            continue
        c, R, e = _obb(door)
        zone = (c + R @ [0.0, e[1] + 0.45, 0.0], R, np.array([e[0], 0.45, e[2]]))
        for o in scene.objects:
            if o is not door and supports[o.id] is None:
                assert _obb_overlap_depth(zone, _obb(o)) < 1e-6, (door.id, o.id)


def test_cameras_are_kinect_like_and_see_three_instances(room):
    scene, _ = room
    assert scene.cameras and len(scene.camera_names) == len(scene.cameras)
    renderer = make_renderer("raycast")
    poly = MplPath(scene.room.floor)
    for cam in scene.cameras:
        assert cam.intrinsics == Intrinsics()
        p = cam.position
        assert 1.0 <= p[2] <= 1.6
        assert poly.contains_point(p[:2])
        fwd = cam.pose[:3, 2]
        pitch = math.degrees(math.asin(fwd[2]))
        assert -30.0 - 1e-6 <= pitch <= -5.0 + 1e-6
        right = cam.pose[:3, 0]
        assert abs(math.degrees(math.asin(right[2]))) < 8.0  # roll: nearly level
        for o in scene.objects:  # not standing inside furniture
            c, R, e = _obb(o)
            local = (p - c) @ R
            assert not (np.abs(local[:2]) < e[:2]).all(), o.id
        frame = renderer.render(scene, cam)
        counts = np.bincount(frame.instance.ravel(), minlength=len(frame.instances) + 1)
        seen = [i for i in frame.instances if i.category is not None and counts[i.instance_id] >= 200]
        assert len(seen) >= 3, (scene.id, [i.object_id for i in seen])


def test_same_seed_same_scene_bytes(tmp_path):
    files = []
    for k in range(2):
        save_scene(random_room(42, 9, kind="office", n_cameras=2), tmp_path / f"r{k}" / "room.json")
        root = tmp_path / f"r{k}"
        files.append(
            {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}
        )
    assert files[0].keys() == files[1].keys() and len(files[0]) > 2
    assert files[0] == files[1]
    other = random_room(43, 9, kind="office")
    a = random_room(42, 9, kind="office")
    assert [o.class_name for o in a.objects] != [o.class_name for o in other.objects] or not np.allclose(
        a.room.floor, other.room.floor
    )
    # and the saved room loads back to the same geometry
    back = load_scene(tmp_path / "r0" / "room.json")
    assert len(back.cameras) == 2
    for x, y in zip(a.objects, back.objects, strict=True):
        assert x.class_name == y.class_name
        np.testing.assert_allclose(x.world_mesh().bounds, y.world_mesh().bounds, atol=1e-5)


def test_default_count_is_within_5_to_25():
    counts = [len(random_room(s).objects) for s in range(100, 104)]
    assert all(5 <= c <= 25 for c in counts)


def test_bad_arguments_raise_input_error():
    for kwargs in (
        {"seed": -1},
        {"seed": 1.5},
        {"seed": 0, "n_objects": 0},
        {"seed": 0, "n_objects": 41},
        {"seed": 0, "kind": "garage"},
        {"seed": 0, "n_cameras": 0},
        {"seed": 0, "cuboid_fraction": 2},
        {"seed": 0, "shape": "round"},
    ):
        with pytest.raises(InputError):
            random_room(**kwargs)
    with pytest.raises(InputError, match="kind.*bedroom"):
        random_room(0, kind="garage")


def test_meshes_are_closed_models():
    scene = random_room(9, 12, kind="bedroom")
    for o in scene.objects:
        if isinstance(o.shape, MeshShape):
            assert isinstance(o.shape.mesh, trimesh.Trimesh) and o.shape.mesh.is_watertight
            assert abs(o.shape.mesh.bounds[0, 2]) < 1e-9


def test_kinect_viewpoints_for_a_scene_built_in_code():
    objs = [
        SceneObject(
            "b1", "bed", Cuboid(np.array([2.5, 2, 0.3]), np.array([2, 1.5, 0.6]), yaw_matrix(20), 20.0)
        ),
        SceneObject("t1", "table", Cuboid(np.array([4.2, 0.8, 0.37]), np.array([0.8, 0.6, 0.74]))),
        SceneObject("c1", "chair", Cuboid(np.array([0.8, 3.2, 0.45]), np.array([0.45, 0.45, 0.9]))),
    ]
    scene = Scene("t", room_5x4(), objs)
    rng = np.random.default_rng(0)
    cams = kinect_viewpoints(scene, rng, n_cameras=2)
    assert len(cams) == 2
    again = kinect_viewpoints(scene, np.random.default_rng(0), n_cameras=2)
    for (a, sa), (b, sb) in zip(cams, again, strict=True):
        np.testing.assert_array_equal(a.pose, b.pose)
        assert sa == sb
    assert np.linalg.norm(cams[0][0].position[:2] - cams[1][0].position[:2]) >= 1.0
    frame = make_renderer("raycast").render(scene, cams[0][0])
    counts = np.bincount(frame.instance.ravel(), minlength=len(frame.instances) + 1)
    assert all(counts[i] >= 200 for i in (1, 2, 3)), counts[:4]
    for cam, _ in cams:
        assert 1.0 <= cam.position[2] <= 1.6
        for o in objs:  # 0.45 m from every footprint
            local = (cam.position - o.shape.center) @ o.shape.rotation
            assert (np.abs(local[:2]) - o.shape.size[:2] / 2).max() > 0.3
    with pytest.raises(InputError, match="room"):
        kinect_viewpoints(Scene("n", None, objs), rng)


def test_the_room_checks_catch_a_broken_room():
    # the checks above are the oracle: a room with an object pushed into another must fail them
    scene = random_room(8, 10, kind="office", cuboid_fraction=0.0)
    meshes = [o for o in scene.objects if isinstance(o.shape, MeshShape)]
    floor = [o for o in meshes if scene.metadata["objects"][o.id]["support"] is None]
    a, b = floor[0], floor[1]
    b.shape.transform = b.shape.transform.copy()
    b.shape.transform[:2, 3] = a.shape.transform[:2, 3] + 0.1
    with pytest.raises(AssertionError):
        test_no_two_objects_interpenetrate((scene, None))
    lifted = random_room(8, 10, kind="office", cuboid_fraction=0.0)
    first = next(o for o in lifted.objects if isinstance(o.shape, MeshShape))
    first.shape.transform[2, 3] += 0.05  # floating above the floor or its support
    with pytest.raises(AssertionError):
        test_objects_rest_on_the_floor_or_their_support((lifted, None))
    outside = random_room(8, 10, kind="office", cuboid_fraction=0.0)
    next(o for o in outside.objects if isinstance(o.shape, MeshShape)).shape.transform[0, 3] -= 20.0
    with pytest.raises(AssertionError):
        test_objects_inside_the_room_and_under_the_ceiling((outside, None))
