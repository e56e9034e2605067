"""`synthrgbd rooms`, `generate --split`, `evaluate --split-file` and the split plumbing."""

from __future__ import annotations

import json

import pytest

from synthrgbd.cli import main
from synthrgbd.scene import Cuboid, MeshShape, load_scene
from synthrgbd.scene.room_sets import RoomBatch, check_disjoint, make_rooms, read_index
from synthrgbd.sets import RGBDSet
from tests.conftest import cli


@pytest.mark.slow
@pytest.mark.slow  # measured > 5 s on the 2-core machine
def test_rooms_cli_is_seeded_and_follows_the_options(tmp_path):
    args = [
        "rooms",
        "--n",
        "3",
        "--seed",
        "40",
        "--kinds",
        "bedroom,office",
        "--objects",
        "6-9",
        "--cuboid-fraction",
        "0",
        "--cameras",
        "2",
        "--no-progress",
    ]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    assert main([*args, "--out", str(tmp_path / "b")]) == 0
    idx = read_index(tmp_path / "a")
    assert [r["seed"] for r in idx["rooms"]] == [40, 41, 42]
    assert [r["kind"] for r in idx["rooms"]] == ["bedroom", "office", "bedroom"]
    for r in idx["rooms"]:
        a = (tmp_path / "a" / r["file"]).read_bytes()
        assert a == (tmp_path / "b" / r["file"]).read_bytes()  # same options, same bytes
        scene = load_scene(tmp_path / "a" / r["file"])
        assert 6 <= len(scene.objects) <= 9 and len(scene.cameras) == 2
        # cuboid fraction 0: meshes, except the one cuboid random_room keeps in every mixed room
        assert sum(isinstance(o.shape, Cuboid) for o in scene.objects) == 1
        assert sum(isinstance(o.shape, MeshShape) for o in scene.objects) == len(scene.objects) - 1
    # a folder holding another batch is refused; overlapping seed ranges are refused
    assert main(["rooms", "--n", "2", "--seed", "41", "--out", str(tmp_path / "a"), "--no-progress"]) == 2
    other = make_rooms(RoomBatch(n=2, seed=42, kinds=("kitchen",)), tmp_path / "c")
    with pytest.raises(Exception, match="disjoint seeds"):
        check_disjoint([("train", idx), ("test", other)])
    assert main(["rooms", "--n", "2", "--kinds", "garage", "--out", str(tmp_path / "d")]) == 2


@pytest.mark.slow
@pytest.mark.slow  # measured > 5 s on the 2-core machine
def test_generate_split_and_evaluate_split_file(tmp_path, capsys):
    make_rooms(RoomBatch(n=2, seed=7, kinds=("bedroom",), objects=(6, 6)), tmp_path / "rooms")
    out = tmp_path / "set"
    rc = cli("generate", tmp_path / "rooms" / "scenes", "--out", out, "--ratio", "2", "--size", "80x60",
             "--split", "test", "--no-progress")
    assert rc == 0
    s = RGBDSet(out)
    assert {f.split for f in s.frames} == {"test"} and len(s.split("test")) == 4
    coco = json.loads((out / "annotations.json").read_text())
    assert {im["split"] for im in coco["images"]} == {"test"}
    # ground truth as detections: AP 1 on the images the split file puts in test
    dets = [
        {"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"], "score": 1.0}
        for a in coco["annotations"]
    ]
    (tmp_path / "dets.json").write_text(json.dumps(dets))
    names = [f.name for f in s.frames]
    (tmp_path / "split.json").write_text(json.dumps({"train": names[:3], "test": names[3:]}))
    rc = cli("evaluate", "--gt", out / "annotations.json", "--detections", tmp_path / "dets.json",
             "--split-file", tmp_path / "split.json", "--out", tmp_path / "ev")
    assert rc == 0
    ap = json.loads((tmp_path / "ev" / "ap.json").read_text())
    n_gt = sum(c["n_gt"] for c in ap["classes"].values())
    assert n_gt == sum(a["image_id"] == s.frames[3].image_id for a in coco["annotations"])  # test frame only
    assert ap["mean_ap"] == 1.0
    # rgb on a raycast set: refused before any work, naming the renderers that write rgb.png
    rc = cli("train", "--real", out, "--split-file", tmp_path / "split.json", "--modes", "rgb", "--arch",
             "small", "--out", tmp_path / "rgbrun")
    assert rc == 2
    err = capsys.readouterr().err
    assert "--renderer pyrender" in err and "mitsuba" in err and "rgb.png" in err
    assert not (tmp_path / "rgbrun" / "rgb").exists()
    (tmp_path / "split2.json").write_text(json.dumps({"train": names}))
    rc = cli("evaluate", "--gt", out / "annotations.json", "--detections", tmp_path / "dets.json",
             "--split-file", tmp_path / "split2.json")
    assert rc == 2  # no image in the test split
