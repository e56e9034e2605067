import copy
import json

import numpy as np
import pytest
import trimesh

from synthrgbd.cli import main
from synthrgbd.scene import SceneError, load_scene, save_scene, scene_to_dict

GOOD = {
    "format": "synthrgbd.scene/1",
    "id": "unit",
    "room": {"floor": [[0, 0], [4, 0], [4, 3], [0, 3]], "height": 2.5},
    "objects": [
        {
            "id": "bed1",
            "class": "bed",
            "shape": {"type": "cuboid", "center": [2, 1.5, 0.3], "size": [2, 1.6, 0.6], "yaw_deg": 15.5},
        },
        {
            "id": "box1",
            "class": "box",
            "shape": {
                "type": "cuboid",
                "center": [3.5, 0.5, 0.2],
                "size": [0.4, 0.4, 0.4],
                "rotation": [[0, -1, 0], [1, 0, 0], [0, 0, 1]],
            },
        },
        {
            "id": "lamp1",
            "class": "lamp",
            "shape": {
                "type": "mesh",
                "path": "meshes/lamp.obj",
                "scale": 0.5,
                "transform": [[1, 0, 0, 0.5], [0, 1, 0, 0.5], [0, 0, 1, 0], [0, 0, 0, 1]],
            },
        },
    ],
    "cameras": [
        {
            "name": "orig",
            "intrinsics": {
                "fx": 518.8579,
                "fy": 519.4696,
                "cx": 325.58,
                "cy": 253.74,
                "width": 640,
                "height": 480,
            },
            "pose": [[1, 0, 0, 0.3], [0, 0, 1, 0.3], [0, -1, 0, 1.4], [0, 0, 0, 1]],
        }
    ],
}


@pytest.fixture
def scene_dir(tmp_path):
    (tmp_path / "meshes").mkdir()
    trimesh.creation.cylinder(radius=0.2, height=1.0).export(tmp_path / "meshes" / "lamp.obj")
    return tmp_path


def write(dirpath, doc, name="scene.json"):
    path = dirpath / name
    path.write_text(json.dumps(doc) if not isinstance(doc, str) else doc)
    return path


def test_load_good_scene(scene_dir):
    scene = load_scene(write(scene_dir, GOOD))
    assert scene.id == "unit" and len(scene.objects) == 3 and len(scene.cameras) == 1
    np.testing.assert_allclose(scene.objects[1].shape.rotation, [[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    lamp = scene.objects[2].world_mesh()
    np.testing.assert_allclose(lamp.bounds[:, 2], [-0.25, 0.25], atol=1e-9)  # scaled, then transformed


def test_save_load_roundtrip_is_exact(scene_dir, tmp_path_factory):
    scene = load_scene(write(scene_dir, GOOD))
    doc = scene_to_dict(scene)
    out = save_scene(scene, scene_dir / "copy.json")
    again = load_scene(out)
    assert scene_to_dict(again) == doc
    assert json.loads(out.read_text())["objects"][0]["shape"]["yaw_deg"] == 15.5


def test_in_memory_mesh_is_written_on_save(scene_dir):
    from synthrgbd.scene import MeshShape, Scene, SceneObject

    mesh = trimesh.creation.icosphere(1, radius=0.3)
    scene = Scene("mem", None, [SceneObject("p", "pillow", MeshShape(mesh))])
    path = save_scene(scene, scene_dir / "mem.json")
    again = load_scene(path)
    np.testing.assert_allclose(again.objects[0].shape.mesh.vertices, mesh.vertices, atol=1e-6)
    assert scene_to_dict(load_scene(save_scene(again, scene_dir / "mem2.json"))) == scene_to_dict(again)


def mutate(fn):
    doc = copy.deepcopy(GOOD)
    fn(doc)
    return doc


BAD = [
    ("malformed", '{"format": ', "$", "malformed JSON"),
    ("nan", json.dumps(GOOD).replace("15.5", "NaN"), "$", "NaN"),
    ("format", mutate(lambda d: d.update(format="other/2")), "$.format", "synthrgbd.scene/1"),
    ("missing-id", mutate(lambda d: d.pop("id")), "$.id", "missing"),
    (
        "missing-size",
        mutate(lambda d: d["objects"][0]["shape"].pop("size")),
        "$.objects[0].shape.size",
        "missing",
    ),
    (
        "unknown-class",
        mutate(lambda d: d["objects"][1].update({"class": "spaceship"})),
        "$.objects[1].class",
        "unknown class",
    ),
    (
        "negative-size",
        mutate(lambda d: d["objects"][0]["shape"].update(size=[2, -1, 0.6])),
        "$.objects[0].shape.size[1]",
        "> 0",
    ),
    (
        "zero-size",
        mutate(lambda d: d["objects"][0]["shape"].update(size=[2, 0, 0.6])),
        "$.objects[0].shape.size[1]",
        "> 0",
    ),
    (
        "overflow-inf",
        json.dumps(GOOD).replace("[2, 1.5, 0.3]", "[2, 1e999, 0.3]"),
        "$.objects[0].shape.center[1]",
        "finite",
    ),
    ("infinity", json.dumps(GOOD).replace("15.5", "Infinity"), "$", "Infinity"),
    (
        "not-rotation",
        mutate(lambda d: d["objects"][1]["shape"].update(rotation=[[1, 0, 0], [0, 2, 0], [0, 0, 1]])),
        "$.objects[1].shape.rotation",
        "rotation matrix",
    ),
    (
        "reflection",
        mutate(lambda d: d["objects"][1]["shape"].update(rotation=[[1, 0, 0], [0, 1, 0], [0, 0, -1]])),
        "$.objects[1].shape.rotation",
        "det = +1",
    ),
    (
        "wrong-shape",
        mutate(lambda d: d["objects"][0]["shape"].update(center=[1, 2])),
        "$.objects[0].shape.center",
        "shape 3",
    ),
    (
        "mesh-missing",
        mutate(lambda d: d["objects"][2]["shape"].update(path="meshes/nope.obj")),
        "$.objects[2].shape.path",
        "not found",
    ),
    (
        "mesh-outside",
        mutate(lambda d: d["objects"][2]["shape"].update(path="../outside.obj")),
        "$.objects[2].shape.path",
        "outside",
    ),
    (
        "mesh-broken",
        mutate(lambda d: d["objects"][2]["shape"].update(path="meshes/broken.obj")),
        "$.objects[2].shape.path",
        "broken.obj",
    ),
    ("duplicate-id", mutate(lambda d: d["objects"][1].update(id="bed1")), "$.objects[1].id", "unique"),
    (
        "shape-type",
        mutate(lambda d: d["objects"][0]["shape"].update(type="sphere")),
        "$.objects[0].shape.type",
        "'cuboid' or 'mesh'",
    ),
    (
        "clockwise-floor",
        mutate(lambda d: d["room"].update(floor=[[0, 0], [0, 3], [4, 3], [4, 0]])),
        "$.room.floor",
        "counter-clockwise",
    ),
    (
        "camera-pose",
        mutate(lambda d: d["cameras"][0].update(pose=[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]])),
        "$.cameras[0].pose",
        "shape 4x4",
    ),
    (
        "camera-fx",
        mutate(lambda d: d["cameras"][0]["intrinsics"].update(fx=0)),
        "$.cameras[0].intrinsics.fx",
        "> 0",
    ),
    ("string-number", mutate(lambda d: d["room"].update(height="2.5")), "$.room.height", "a number"),
]


@pytest.mark.parametrize("name,doc,field,expected", BAD, ids=[b[0] for b in BAD])
def test_bad_input_names_file_and_field(scene_dir, name, doc, field, expected):
    (scene_dir / "meshes" / "broken.obj").write_text("v 0 0 0\nf 1 2 3 4 oops\n")
    (scene_dir.parent / "outside.obj").write_text("")
    path = write(scene_dir, doc)
    with pytest.raises(SceneError) as info:
        load_scene(path)
    err = info.value
    assert err.file == str(path)
    assert err.field == field
    assert expected in str(err)
    assert str(path) in str(err) and field in str(err)


def test_allow_root_permits_another_folder(scene_dir):
    shared = scene_dir / "lib"
    shared.mkdir()
    trimesh.creation.box().export(shared / "box.obj")
    sub = scene_dir / "sub"
    sub.mkdir()
    doc = mutate(lambda d: d["objects"][2]["shape"].update(path="../lib/box.obj"))
    with pytest.raises(SceneError, match="outside"):
        load_scene(write(sub, doc))
    assert len(load_scene(write(sub, doc), allow_root=scene_dir).objects) == 3


def test_cli_prints_error_without_traceback(scene_dir, capsys):
    path = write(scene_dir, mutate(lambda d: d["objects"][1].update({"class": "spaceship"})))
    code = main(["render", str(path), "--out", str(scene_dir / "out")])
    err = capsys.readouterr().err
    assert code == 2
    assert "Traceback" not in err
    assert str(path) in err and "$.objects[1].class" in err
