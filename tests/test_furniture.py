"""Parametric furniture (synthrgbd.scene.furniture) and cuboid-ification (synthrgbd.scene.cuboids)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from synthrgbd.classes import DETECTION_CLASSES
from synthrgbd.errors import InputError
from synthrgbd.scene import Cuboid, MeshShape, Scene, SceneObject, load_scene, save_scene, yaw_matrix
from synthrgbd.scene.cuboids import MIN_SIZE, bounding_cuboid, cuboidify
from synthrgbd.scene.furniture import FURNITURE_CLASSES, make_furniture, size_range, styles, support_surface
from tests.conftest import room_5x4

# Independent real-world bounds (w, d, h) in metres, wider than any catalogue: the oracle that the
# generator's ranges are plausible (a bed 5 cm high or a door 4 m tall would fail).
REAL_WORLD = {
    "bathtub": ((1.2, 2.0), (0.6, 1.0), (0.35, 0.8)),
    "bed": ((0.8, 2.2), (1.8, 2.4), (0.3, 1.4)),
    "bookshelf": ((0.4, 2.0), (0.2, 0.6), (0.5, 2.5)),
    "box": ((0.1, 1.0), (0.1, 1.0), (0.05, 1.0)),
    "chair": ((0.35, 0.9), (0.35, 0.9), (0.65, 1.3)),
    "counter": ((0.8, 4.0), (0.4, 0.9), (0.8, 1.15)),
    "desk": ((0.8, 2.0), (0.5, 1.0), (0.65, 0.85)),
    "door": ((0.6, 1.2), (0.02, 0.15), (1.9, 2.3)),
    "dresser": ((0.5, 2.0), (0.35, 0.7), (0.6, 1.5)),
    "garbage-bin": ((0.15, 0.6), (0.15, 0.6), (0.2, 1.0)),
    "lamp": ((0.1, 0.6), (0.1, 0.6), (0.25, 2.0)),
    "monitor": ((0.3, 0.9), (0.1, 0.5), (0.25, 0.7)),
    "night-stand": ((0.3, 0.8), (0.3, 0.6), (0.35, 0.8)),
    "pillow": ((0.3, 0.9), (0.2, 0.7), (0.05, 0.3)),
    "sink": ((0.35, 1.5), (0.3, 0.7), (0.7, 1.0)),
    "sofa": ((1.0, 3.0), (0.6, 1.2), (0.6, 1.1)),
    "table": ((0.5, 2.5), (0.4, 1.3), (0.3, 0.85)),
    "television": ((0.4, 2.0), (0.1, 0.7), (0.3, 1.2)),
    "toilet": ((0.3, 0.55), (0.5, 0.85), (0.55, 0.95)),
}
CASES = [(c, s) for c in FURNITURE_CLASSES for s in styles(c)]


def test_classes_cover_the_19_and_have_style_variants():
    assert set(FURNITURE_CLASSES) == set(DETECTION_CLASSES)
    for c in FURNITURE_CLASSES:
        assert len(styles(c)) >= 2, c
        r = size_range(c)
        assert r.shape == (3, 2) and (r[:, 0] < r[:, 1]).all()
        for k in range(3):
            lo, hi = REAL_WORLD[c][k]
            assert lo <= r[k, 0] and r[k, 1] <= hi, (c, k, r[k])


@pytest.mark.parametrize("cls,style", CASES)
def test_model_is_closed_based_centred_and_in_range(cls, style):
    for seed in range(3):
        m = make_furniture(cls, np.random.default_rng(seed), style=style)
        assert isinstance(m, trimesh.Trimesh) and len(m.faces) > 0
        assert np.isfinite(m.vertices).all()
        assert m.is_watertight, (cls, style, seed)
        assert m.volume > 0
        lo, hi = m.bounds
        assert abs(lo[2]) < 1e-9, "base on z = 0"
        np.testing.assert_allclose((lo[:2] + hi[:2]) / 2, 0.0, atol=1e-9)
        r = size_range(cls, style)
        assert ((m.extents >= r[:, 0] - 1e-9) & (m.extents <= r[:, 1] + 1e-9)).all(), (cls, style, m.extents)
        assert m.metadata["class"] == cls and m.metadata["style"] == style
        np.testing.assert_allclose(m.metadata["size"], m.extents, atol=1e-9)
        assert len(m.vertices) < 400, "keep shipped meshes small"


@pytest.mark.parametrize("cls", FURNITURE_CLASSES)
def test_explicit_size_is_exact(cls):
    size = np.mean(size_range(cls), axis=1) * [1.1, 0.9, 1.05]
    m = make_furniture(cls, np.random.default_rng(7), size=size)
    np.testing.assert_allclose(m.extents, size, atol=1e-9)


def test_same_generator_state_same_mesh_and_seeds_vary():
    for cls in FURNITURE_CLASSES:
        a = make_furniture(cls, np.random.default_rng(11))
        b = make_furniture(cls, np.random.default_rng(11))
        assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
        assert a.metadata == b.metadata
    sizes = {tuple(make_furniture("chair", np.random.default_rng(s)).metadata["size"]) for s in range(10)}
    assert len(sizes) == 10
    seen = {make_furniture("table", np.random.default_rng(s)).metadata["style"] for s in range(30)}
    assert seen == set(styles("table"))


def _top_hits(mesh, pts_xy, z_from=5.0):
    """z of the first hit of downward rays from z_from at each (x, y), NaN where none."""
    origins = np.column_stack([pts_xy, np.full(len(pts_xy), z_from)])
    dirs = np.tile([0.0, 0.0, -1.0], (len(pts_xy), 1))
    loc, ray, _ = mesh.ray.intersects_location(origins, dirs, multiple_hits=False)
    z = np.full(len(pts_xy), np.nan)
    z[ray] = loc[:, 2]
    return z


@pytest.mark.parametrize(
    "cls,style",
    [c for c in CASES if c[0] in ("bed", "sofa", "table", "desk", "dresser", "night-stand", "counter")],
)
def test_support_surface_is_the_free_top(cls, style):
    # Oracle: rays cast down onto the recorded rectangle meet the model first exactly at the
    # recorded height, so nothing of the model stands above it (headboard, arms, sofa back).
    m = make_furniture(cls, np.random.default_rng(3), style=style)
    s = support_surface(m)
    assert s is not None
    x0, x1, y0, y1 = s["rect"]
    assert x0 < x1 and y0 < y1 and 0 < s["z"] <= m.extents[2] + 1e-9
    g = np.linspace(0.02, 0.98, 9)
    pts = np.array([[x0 + (x1 - x0) * u, y0 + (y1 - y0) * v] for u in g for v in g])
    z = _top_hits(m, pts)
    assert np.isfinite(z).all() and (z <= s["z"] + 1e-6).all()
    # narrow gaps (between sofa cushions) let a few rays through; the rest meet the surface itself
    assert np.mean(np.abs(z - s["z"]) < 1e-6) >= 0.8


def test_front_faces_plus_y():
    # the tall parts (chair back, headboard, sofa back) stand at -y, the open side is +y
    chair = make_furniture("chair", np.random.default_rng(0), style="four_leg")
    high = chair.vertices[chair.vertices[:, 2] > 0.6]
    assert (high[:, 1] < 0).all()
    bed = make_furniture("bed", np.random.default_rng(0), style="headboard")
    z = support_surface(bed)["z"]
    assert (bed.vertices[bed.vertices[:, 2] > z + 0.01][:, 1] < -bed.extents[1] / 2 + 0.1).all()
    sofa = make_furniture("sofa", np.random.default_rng(0), style="armless")
    z = support_surface(sofa)["z"]
    assert (sofa.vertices[sofa.vertices[:, 2] > z + 0.01][:, 1] < 0).all()
    assert support_surface(make_furniture("chair", np.random.default_rng(0))) is None


def test_aliases_and_bad_input():
    assert make_furniture("night stand", np.random.default_rng(0)).metadata["class"] == "night-stand"
    assert styles("garbage bin") == styles("garbage-bin")
    rng = np.random.default_rng(0)
    with pytest.raises(InputError, match="class_name.*expected one of.*bathtub"):
        make_furniture("spaceship", rng)
    with pytest.raises(InputError, match="style.*expected one of"):
        make_furniture("chair", rng, style="throne")
    for bad in ([1, 2], [1, -1, 1], [1, np.nan, 1], "big"):
        with pytest.raises(InputError, match="size"):
            make_furniture("chair", rng, size=bad)
    with pytest.raises(InputError, match="rng"):
        make_furniture("chair", 42)
    assert issubclass(InputError, ValueError)


# --- cuboidify --------------------------------------------------------------------------------


def _mesh_obj(oid, cls, yaw, xyz, seed, scale=1.0, R=None):
    T = np.eye(4)
    T[:3, :3] = yaw_matrix(yaw) if R is None else R
    T[:3, 3] = xyz
    return SceneObject(oid, cls, MeshShape(make_furniture(cls, np.random.default_rng(seed)), None, T, scale))


def _scene():
    tilt = trimesh.transformations.rotation_matrix(0.3, [1, 0, 0])[:3, :3] @ yaw_matrix(40)
    objs = [
        _mesh_obj("c1", "chair", 30.0, [1.0, 1.0, 0.0], 1),
        _mesh_obj("b1", "bed", -75.0, [3.0, 2.0, 0.0], 2, scale=1.1),
        _mesh_obj("t1", "table", 0.0, [2.0, 3.0, 0.0], 3, R=tilt),
        SceneObject(
            "x1", "box", Cuboid(np.array([4.0, 1.0, 0.2]), np.array([0.4, 0.3, 0.4]), yaw_matrix(12.0), 12.0)
        ),
    ]
    return Scene("cub", room_5x4(), objs)


def test_cuboidify_keeps_class_order_and_is_the_tight_box_in_the_transform_axes():
    scene = _scene()
    out = cuboidify(scene)
    assert [o.id for o in out.objects] == [o.id for o in scene.objects]
    assert [o.class_name for o in out.objects] == [o.class_name for o in scene.objects]
    assert all(isinstance(o.shape, Cuboid) for o in out.objects)
    assert isinstance(scene.objects[0].shape, MeshShape), "input untouched"
    assert out.metadata["cuboidified"] and out.room is scene.room
    for src, dst in zip(scene.objects[:3], out.objects[:3], strict=True):
        box = dst.shape
        R = src.shape.transform[:3, :3]
        np.testing.assert_allclose(box.rotation, R, atol=1e-12)
        # oracle: the model's own local extents (times the scale) and its local bounds centre mapped out
        m = src.shape.mesh
        np.testing.assert_allclose(box.size, m.extents * src.shape.scale, atol=1e-9)
        c_local = m.bounds.mean(axis=0) * src.shape.scale
        np.testing.assert_allclose(
            box.center, src.shape.transform[:3, :3] @ c_local + src.shape.transform[:3, 3], atol=1e-9
        )
        # every vertex inside the box, and the box touches the mesh on all six sides
        v = (src.world_mesh().vertices - box.center) @ box.rotation
        assert (np.abs(v) <= box.size / 2 + 1e-9).all()
        np.testing.assert_allclose(v.max(axis=0), box.size / 2, atol=1e-9)
        np.testing.assert_allclose(v.min(axis=0), -box.size / 2, atol=1e-9)
    assert out.objects[0].shape.yaw_deg == pytest.approx(30.0)
    assert out.objects[1].shape.yaw_deg == pytest.approx(-75.0)
    assert out.objects[2].shape.yaw_deg is None  # tilted: a full rotation is kept
    x = out.objects[3].shape
    assert x.yaw_deg == 12.0 and np.array_equal(x.size, [0.4, 0.3, 0.4])


def test_cuboidify_is_not_the_minimum_volume_box_but_keeps_yaw():
    # a long thin mesh laid diagonally in its own frame: the min-volume box would turn with it
    bar = trimesh.creation.box(extents=[2.0, 0.1, 0.1])
    bar.apply_transform(trimesh.transformations.rotation_matrix(np.radians(45), [0, 0, 1]))
    T = np.eye(4)
    T[:3, :3] = yaw_matrix(10.0)
    obj = SceneObject("p", "box", MeshShape(bar, None, T))
    box = bounding_cuboid(obj)
    assert box.yaw_deg == pytest.approx(10.0)
    np.testing.assert_allclose(box.size[:2], (2.0 + 0.1) / np.sqrt(2), atol=1e-9)


def test_cuboidify_flat_mesh_and_roundtrip(tmp_path):
    flat = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], process=False)
    box = bounding_cuboid(SceneObject("f", "box", MeshShape(flat)))
    assert box.size[2] == MIN_SIZE
    scene = cuboidify(_scene())
    path = save_scene(scene, tmp_path / "c.json")
    back = load_scene(path)
    for a, b in zip(scene.objects, back.objects, strict=True):
        assert a.class_name == b.class_name
        np.testing.assert_allclose(a.shape.corners(), b.shape.corners(), atol=1e-9)
    assert not (tmp_path / "meshes").exists()


def test_upright_axes_recover_a_yaw_baked_into_the_vertices():
    # an imported mesh: the rotation lives in the vertices, the transform is the identity
    chair = make_furniture("chair", np.random.default_rng(5), style="four_leg")
    baked = chair.copy()
    T = np.eye(4)
    T[:3, :3] = yaw_matrix(33.0)
    T[:3, 3] = [1.5, 2.0, 0.0]
    baked.apply_transform(T)
    obj = SceneObject("c", "chair", MeshShape(baked))
    loose = bounding_cuboid(obj)  # the transform's axes: world-aligned, larger
    box = bounding_cuboid(obj, axes="upright")
    assert box.yaw_deg == pytest.approx(33.0)
    np.testing.assert_allclose(box.size, chair.extents, atol=1e-9)
    np.testing.assert_allclose(box.center, [1.5, 2.0, chair.extents[2] / 2], atol=1e-9)
    assert np.prod(loose.size) > np.prod(box.size) * 1.2
    # the oracle for the minimum: no yaw on a 0.5-degree grid gives a smaller footprint
    xy = baked.vertices[:, :2]
    for yaw in np.arange(0.0, 90.0, 0.5):
        R = yaw_matrix(yaw)[:2, :2]
        p = xy @ R
        assert np.prod(p.max(axis=0) - p.min(axis=0)) >= box.size[0] * box.size[1] - 1e-9
    # of the four equivalent yaws, the one nearest the transform's: here 120 -> 123
    T2 = np.eye(4)
    T2[:3, :3] = yaw_matrix(120.0)
    turned = baked.copy()
    turned.apply_transform(np.linalg.inv(T2))
    box2 = bounding_cuboid(SceneObject("c", "chair", MeshShape(turned, None, T2)), axes="upright")
    assert box2.yaw_deg == pytest.approx(123.0)
    np.testing.assert_allclose(box2.size, chair.extents[[1, 0, 2]], atol=1e-9)
    scene = cuboidify(_scene(), axes="upright")
    assert [o.class_name for o in scene.objects] == ["chair", "bed", "table", "box"]
    with pytest.raises(InputError, match="axes"):
        cuboidify(_scene(), axes="diagonal")
