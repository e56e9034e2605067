"""The set format's schema and writer (synthrgbd.sets): what validate_set accepts and rejects, the
atomic frame writer, and that real and synthetic manifests carry the same fields."""

from __future__ import annotations

import json

import pytest
from _fixture_sets import write_fixture_set

from synthrgbd.errors import InputError
from synthrgbd.sets import (
    FORMAT,
    RGBDSet,
    frame_complete,
    frame_files,
    schema_errors,
    validate_set,
    write_frame,
)


@pytest.fixture(scope="module")
def fixture_sets(tmp_path_factory):
    root = tmp_path_factory.mktemp("sets")
    syn = write_fixture_set(root / "syn", n_scenes=1, views=2, size=(80, 60), kind="synthetic", min_area=10)
    real = write_fixture_set(root / "real", n_scenes=1, views=2, size=(80, 60), kind="real", seed=1,
                             split_of_scene=lambda k: "test", min_area=10)
    return syn, real


def test_fixture_sets_validate_and_read(fixture_sets):
    for root in fixture_sets:
        validate_set(root)
        s = RGBDSet(root)
        assert len(s) == 2 and all(f.K is not None for f in s)
    assert [f.split for f in RGBDSet(fixture_sets[1])] == ["test", "test"]


def test_real_and_synthetic_manifests_carry_the_same_fields(fixture_sets):
    syn, real = (json.loads((r / "manifest.json").read_text()) for r in fixture_sets)
    assert syn["format"] == real["format"] == FORMAT
    assert set(syn) == set(real)
    assert set(syn["frames"][0]) == set(real["frames"][0])
    syn_coco, real_coco = (json.loads((r / "annotations.json").read_text()) for r in fixture_sets)
    assert set(syn_coco["images"][0]) == set(real_coco["images"][0])


def test_schema_names_the_bad_field(fixture_sets):
    manifest = json.loads((fixture_sets[0] / "manifest.json").read_text())
    manifest["frames"][0]["split"] = "training"
    del manifest["frames"][0]["K"]
    errors = schema_errors("manifest", manifest)
    assert any(e.startswith("$.frames[0].split") and "training" in e for e in errors)
    assert any(e.startswith("$.frames[0]") and "'K' is a required property" in e for e in errors)
    assert schema_errors("manifest", json.loads((fixture_sets[0] / "manifest.json").read_text())) == []


def test_validate_set_catches_a_changed_file(fixture_sets, tmp_path):
    import shutil

    root = tmp_path / "copy"
    shutil.copytree(fixture_sets[0], root)
    victim = sorted((root / "frames").iterdir())[0] / "hha.png"
    victim.write_bytes(victim.read_bytes() + b"\0")
    with pytest.raises(InputError, match=r"hha\.png: SHA-256 differs"):
        validate_set(root)
    validate_set(root, hashes=False)


def test_write_frame_replaces_whole_and_frame_complete_checks(tmp_path):
    meta = {"frame": "a__v0000", "scene_id": "a", "view_index": 0, "split": "train", "width": 1, "height": 1,
            "K": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "pose": None, "sensor": {"name": "real", "params": {}},
            "instances": [], "annotations": []}
    first = write_frame(tmp_path, "a__v0000", frame_files({"depth.png": b"1", "hha.png": b"2"}, meta))
    second = write_frame(tmp_path, "a__v0000", frame_files({"depth.png": b"3"}, meta))
    assert first == second and sorted(p.name for p in second.iterdir()) == ["depth.png", "frame.json"]
    assert not list(tmp_path.glob(".tmp-*"))
    assert frame_complete(second)
    (second / "depth.png").write_bytes(b"")  # an unflushed file: the frame is made again
    assert not frame_complete(second) and not second.exists()
    with pytest.raises(InputError, match="split 'training'"):
        frame_files({}, {**meta, "split": "training"})
    with pytest.raises(InputError, match="non-finite"):
        frame_files({}, {**meta, "K": [[float("nan")] * 3] * 3})
