"""NYUCAD importer: model files written here in the Guo-Hoiem layout (scipy), checked by hand-derived
geometry and by rendering."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import scipy.io
import trimesh

from synthrgbd.errors import InputError
from synthrgbd.renderers import make_renderer
from synthrgbd.scene import MeshShape, load_scene
from synthrgbd.scene.importers.nyucad import import_nyucad, scene_from_nyucad

FLOOR_Y, CEIL_Y = -1.3, 1.3


def _pts(xyz) -> np.ndarray:
    """A MATLAB 1 x N struct array with fields x, y, z."""
    xyz = np.asarray(xyz, float)
    arr = np.empty((1, len(xyz)), dtype=[("x", object), ("y", object), ("z", object)])
    for i, (x, y, z) in enumerate(xyz):
        arr[0, i] = (x, y, z)
    return arr


def _layout(label: str, xyz) -> dict:
    return {
        "model": {"label": label, "type": "layout", "surfaces": {"polygon": {"pts": _pts(xyz)}}},
        "mesh": {"comp": {"vertices": np.zeros((0, 3)), "faces": np.zeros((0, 3))}},
    }


def _box_obj(label: str, center, extents, split_comps: bool = False) -> dict:
    """A box mesh in the Y-up model frame; optionally as two components (1-based faces)."""
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(center)
    v, f = np.asarray(m.vertices), np.asarray(m.faces) + 1
    if split_comps:
        comps = np.empty((1, 2), dtype=object)
        comps[0, 0] = {"vertices": v, "faces": f[:6].astype(float)}
        comps[0, 1] = {"vertices": v, "faces": f[6:].astype(float)}
    else:
        comps = {"vertices": v, "faces": f.astype(float)}
    return {
        "model": {"label": label, "type": "cuboid", "surfaces": {"polygon": {"pts": _pts(v[:4])}}},
        "mesh": {"comp": comps},
    }


def rot_x(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


def write_model(path: Path, R=None, objects=None, drop: tuple[str, ...] = ()) -> None:
    """A Guo-Hoiem model file: a 4 x 5.5 m room (Y up, camera at the origin looking along -z)."""
    fl = [[-2, FLOOR_Y, 0.5], [2, FLOOR_Y, 0.5], [2, FLOOR_Y, -5], [-2, FLOOR_Y, -5]]
    objs = (
        [
            _layout("floor", fl),
            _layout("wall", [[-2, FLOOR_Y, -5], [2, FLOOR_Y, -5], [2, CEIL_Y, -5], [-2, CEIL_Y, -5]]),
            _layout("wall", [[2, FLOOR_Y, 0.5], [2, FLOOR_Y, -5], [2, CEIL_Y, -5], [2, CEIL_Y, 0.5]]),
            _layout("ceiling", [[x, CEIL_Y, z] for x, _, z in fl]),
            _box_obj("bed", [0.5, FLOOR_Y + 0.5, -3.0], [0.6, 1.0, 0.8]),
            _box_obj("night stand", [-1.0, FLOOR_Y + 0.3, -4.0], [0.5, 0.6, 0.4], split_comps=True),
            _box_obj("weird gadget", [1.5, FLOOR_Y + 0.1, -2.0], [0.2, 0.2, 0.2]),
            _box_obj("coffee table", [-1.5, FLOOR_Y + 0.2, -2.0], [0.6, 0.4, 0.6]),
        ]
        if objects is None
        else objects
    )
    cell = np.empty((1, len(objs)), dtype=object)
    for i, o in enumerate(objs):
        cell[0, i] = o
    model = {"objects": cell, "camera": {"R": np.eye(3) if R is None else R}}
    for key in drop:
        model.pop(key)
    scipy.io.savemat(path, {"model": model})


def test_geometry_matches_what_was_written(tmp_path):
    write_model(tmp_path / "0001_bedroom_0001_1.mat")
    report = import_nyucad(tmp_path / "0001_bedroom_0001_1.mat", tmp_path / "out")
    assert report.ok, report.summary()
    scene = load_scene(report.converted[0]["path"])
    assert scene.id == "nyucad_0001_bedroom_0001_1"
    # without the 894 mapping an alias never makes a detection category: coffee table is otherfurniture
    # (its class in the official 894 -> 40 mapping), not the category table
    assert [o.class_name for o in scene.objects] == ["bed", "night-stand", "otherprop", "otherfurniture"]
    assert all(isinstance(o.shape, MeshShape) for o in scene.objects)
    assert report.notes["labels mapped to otherprop"] == {"weird gadget": 1}
    # Y-up (x, y, z) -> z-up (x, -z, y - floor): the bed box, derived by hand
    lo, hi = scene.objects[0].world_mesh().bounds
    np.testing.assert_allclose(lo, [0.2, 2.6, 0.0], atol=1e-5)
    np.testing.assert_allclose(hi, [0.8, 3.4, 1.0], atol=1e-5)
    # two components merged: all 12 triangles of the night stand
    assert len(scene.objects[1].world_mesh().faces) == 12
    np.testing.assert_allclose(
        scene.objects[1].world_mesh().bounds, [[-1.25, 3.8, 0.0], [-0.75, 4.2, 0.6]], atol=1e-5
    )
    # the room: floor and walls bound x in [-2, 2], y in [-0.5, 5]; ceiling 2.6 m up
    r = scene.room
    assert r.walls and r.ceiling and r.height == pytest.approx(CEIL_Y - FLOOR_Y)
    np.testing.assert_allclose(
        sorted(map(tuple, np.round(r.floor, 6))), sorted([(-2, -0.5), (2, -0.5), (2, 5), (-2, 5)]), atol=1e-6
    )
    # R = I: a level camera 1.3 m up looking along +y (the model's -z)
    cam = scene.cameras[0]
    np.testing.assert_allclose(cam.position, [0, 0, 1.3], atol=1e-9)
    np.testing.assert_allclose(cam.pose[:3, 2], [0, 1, 0], atol=1e-9)
    np.testing.assert_allclose(cam.gravity_in_camera(), [0, -1, 0], atol=1e-9)


def test_render_from_the_original_camera(tmp_path):
    R = rot_x(15.0)  # world -> GL camera: the camera pitched down 15 degrees
    write_model(tmp_path / "m.mat", R=R)
    scene = scene_from_nyucad(tmp_path / "m.mat")
    cam = scene.cameras[0]
    # world up seen by the camera: R maps the model's up (0, 1, 0) into the GL camera; GL -> CV flips y, z
    up_gl = R @ np.array([0.0, 1.0, 0.0])
    np.testing.assert_allclose(cam.gravity_in_camera(), up_gl * [1, -1, -1], atol=1e-9)
    assert cam.pose[2, 2] == pytest.approx(-np.sin(np.radians(15.0)))  # the optical axis points down
    frame = make_renderer("raycast").render(scene, cam)
    # the bed's front face centre, Y-up (0.5, -0.8, -2.6): in GL camera coords R p, OpenCV (x, -y, -z)
    p_cv = (R @ np.array([0.5, FLOOR_Y + 0.5, -2.6])) * [1, -1, -1]
    u, v = cam.intrinsics.project(p_cv[None])[0]
    iu, iv = int(round(u)), int(round(v))
    assert frame.instance[iv, iu] == 1
    assert frame.depth[iv, iu] == pytest.approx(p_cv[2], abs=0.02)
    # the floor renders flat at z = 0
    floor_id = len(scene.objects) + 1
    pts = cam.world_points(frame.depth)[frame.instance == floor_id]
    assert len(pts) > 1000 and np.abs(pts[:, 2]).max() < 1e-6


def test_batch_goes_on_past_bad_files(tmp_path):
    src = tmp_path / "mat"
    src.mkdir()
    write_model(src / "a.mat")
    write_model(src / "b.mat", R=2 * np.eye(3))
    bad_faces = [
        _layout("floor", [[-2, FLOOR_Y, 0.5], [2, FLOOR_Y, 0.5], [2, FLOOR_Y, -5]]),
        _box_obj("chair", [0, -1, -3], [0.5, 0.5, 0.5]),
    ]
    bad_faces[1]["mesh"]["comp"]["faces"] = bad_faces[1]["mesh"]["comp"]["faces"] + 100
    write_model(src / "c.mat", objects=bad_faces)
    write_model(src / "d.mat", drop=("camera",))
    (src / "e.mat").write_bytes(b"MATLAB 5.0 MAT-file" + b"\x00" * 40)
    write_model(src / "f.mat", objects=[_box_obj("chair", [0, -1, -3], [0.5, 0.5, 0.5])])
    report = import_nyucad(src, tmp_path / "out")
    assert [c["id"] for c in report.converted] == ["nyucad_a"]
    reasons = {Path(s["source"]).name: s["reason"] for s in report.skipped}
    assert set(reasons) == {"b.mat", "c.mat", "d.mat", "e.mat", "f.mat"}
    assert "model.camera.R: expected a rotation matrix" in reasons["b.mat"]
    assert "model.objects{2}.mesh.comp(1).faces: expected 1-based vertex indices in 1..8" in reasons["c.mat"]
    assert "model.camera: missing field" in reasons["d.mat"]
    assert "e.mat: $: not a readable MATLAB .mat file" in reasons["e.mat"]
    assert "expected a 'floor' object" in reasons["f.mat"]
    saved = json.loads((tmp_path / "out" / "import_report.json").read_text())
    assert len(saved["skipped"]) == 5
    # the meshes were written beside the scene and load back
    assert len(list((tmp_path / "out" / "meshes").glob("nyucad_a__*.obj"))) == 4


def test_missing_source_raises(tmp_path):
    with pytest.raises(InputError, match="not found"):
        import_nyucad(tmp_path / "nothing", tmp_path / "out")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="found none"):
        import_nyucad(tmp_path / "empty", tmp_path / "out")


def test_labels_through_the_nyud2_mapping(tmp_path):
    mapping = Path(__file__).resolve().parents[2] / "shared" / "data" / "nyud2_meta" / "classMapping40.mat"
    if not mapping.is_file():
        pytest.skip(f"needs {mapping}")
    write_model(tmp_path / "m.mat")
    report = import_nyucad(tmp_path / "m.mat", tmp_path / "out", mapping=mapping)
    scene = load_scene(report.converted[0]["path"])
    # the 894 -> 40 mapping: coffee table -> otherfurniture (39); the unknown name still falls back
    assert [o.class_name for o in scene.objects] == ["bed", "night-stand", "otherprop", "otherfurniture"]
    assert [o.nyu40 for o in scene.objects] == [4, 32, 40, 39]
    assert report.notes["labels mapped to otherprop"] == {"weird gadget": 1}
