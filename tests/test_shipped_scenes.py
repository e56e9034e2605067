"""The example scenes that ship in scenes/: they load, render and show at least 3 detection instances."""

from __future__ import annotations

import importlib.util
import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from synthrgbd.camera import Intrinsics
from synthrgbd.renderers import make_renderer
from synthrgbd.scene import Cuboid, MeshShape, load_scene, save_scene
from synthrgbd.scene.cuboids import cuboidify
from synthrgbd.scene.rooms import random_room

SCENES = Path(__file__).resolve().parents[1] / "scenes"
REQUIRED = ("bedroom", "living_room", "office", "kitchen", "bathroom", "classroom")
FILES = sorted(SCENES.glob("*.json")) if SCENES.is_dir() else []
MIN_PIXELS = 200  # at 640x480


def _need_scenes():
    if not FILES:
        pytest.skip(f"needs {SCENES}/*.json (the shipped example scenes)")


def _visible(frame) -> list[str]:
    counts = np.bincount(frame.instance.ravel(), minlength=len(frame.instances) + 1)
    return [
        i.object_id for i in frame.instances if i.category is not None and counts[i.instance_id] >= MIN_PIXELS
    ]


@pytest.fixture(scope="module")
def renderer():
    return make_renderer("raycast")


def test_the_set_is_complete():
    _need_scenes()
    names = {p.stem for p in FILES}
    assert set(REQUIRED) <= names
    assert 6 <= len(FILES) <= 8
    assert any(len(json.loads(p.read_text())["objects"]) == 25 for p in FILES), "the 25-object bench room"
    meshes = list((SCENES / "meshes").glob("*.obj"))
    assert 0 < sum(p.stat().st_size for p in meshes) < 400_000, "keep the shipped meshes small"
    used = set()
    for p in FILES:
        for o in json.loads(p.read_text())["objects"]:
            if o["shape"]["type"] == "mesh":
                used.add((SCENES / o["shape"]["path"]).resolve())
    assert {m.resolve() for m in meshes} == used, "every mesh file is used, none is missing"
    assert (SCENES / "README.md").is_file() and "synthrgbd.scene/1" in (SCENES / "README.md").read_text()


@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_scene_loads_renders_and_shows_three_instances(path, renderer):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        scene = load_scene(path)
        assert scene.id == path.stem
        assert {type(o.shape) for o in scene.objects} == {Cuboid, MeshShape}
        assert scene.cameras
        for o in scene.objects:
            if isinstance(o.shape, MeshShape):
                assert o.shape.mesh.is_watertight, o.id
        for cam in scene.cameras:
            assert cam.intrinsics == Intrinsics()
            assert 1.0 <= cam.position[2] <= 1.6
            pitch = math.degrees(math.asin(cam.pose[2, 2]))
            assert -30.0 - 1e-6 <= pitch <= -5.0 + 1e-6
            frame = renderer.render(scene, cam)
            assert frame.depth.shape == (480, 640) and (frame.depth > 0).all(), "closed room: every ray hits"
            assert len(_visible(frame)) >= 3, (path.stem, _visible(frame))


@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_cuboidified_scene_keeps_classes_and_boxes(path, renderer):
    scene = load_scene(path)
    boxes = cuboidify(scene)
    assert [(o.id, o.class_name) for o in boxes.objects] == [(o.id, o.class_name) for o in scene.objects]
    for src, dst in zip(scene.objects, boxes.objects, strict=True):
        v = (src.world_mesh().vertices - dst.shape.center) @ dst.shape.rotation
        assert (np.abs(v) <= dst.shape.size / 2 + 1e-9).all()
        np.testing.assert_allclose(np.abs(v).max(axis=0), dst.shape.size / 2, atol=1e-9)
        if isinstance(src.shape, MeshShape):
            np.testing.assert_allclose(dst.shape.rotation, src.shape.transform[:3, :3], atol=1e-9)
    assert len(_visible(renderer.render(boxes, boxes.cameras[0]))) >= 3


@pytest.mark.platform  # tests/test_portability.py reruns it with numpy's AVX-512 / AVX2 kernels off
@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_scene_is_what_the_generator_makes(path, tmp_path):
    # the shipped files are random_room's output for the recorded seed: regenerate and compare bytes
    data = json.loads(path.read_text())
    meta = data.get("metadata", {})
    if meta.get("generator") != "synthrgbd.scene.rooms.random_room":
        pytest.skip(f"{path.name} is not a generated room")
    scene = random_room(
        meta["seed"],
        len(data["objects"]),
        kind=meta["kind"],
        n_cameras=len(data["cameras"]),
        scene_id=data["id"],
        shape=meta["shape"],
    )
    out = save_scene(scene, tmp_path / path.name)
    assert out.read_text() == path.read_text()
    for o in data["objects"]:
        if o["shape"]["type"] == "mesh":
            rel = o["shape"]["path"]
            assert (tmp_path / rel).read_bytes() == (SCENES / rel).read_bytes(), rel


def test_make_scenes_script_lists_the_shipped_set():
    _need_scenes()
    spec = importlib.util.spec_from_file_location("make_scenes", SCENES / "make_scenes.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert {name for name, *_ in mod.SCENES} == {p.stem for p in FILES}
