"""NYUD2 labeled-set importer: a v7.3 fixture written here exactly as MATLAB lays it out, the official
meta files from ../shared/data/nyud2_meta, the written set checked against the rendered oracle."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import scipy.io

from synthrgbd.camera import Camera, Intrinsics, pose_from_angles
from synthrgbd.classes import DETECTION_CLASSES
from synthrgbd.errors import InputError
from synthrgbd.hha import encode_disparity, encode_hha
from synthrgbd.imageio import read_png
from synthrgbd.renderers import make_renderer
from synthrgbd.scene import Cuboid, Scene, SceneObject, yaw_matrix
from synthrgbd.scene.importers.nyud2 import (
    detection_category_894,
    import_nyud2,
    instance_table,
    read_class_mapping,
    read_splits,
)
from tests.conftest import SHARED_DATA, room_5x4

SHARED = SHARED_DATA  # defined once, in tests/conftest.py
META = SHARED / "nyud2_meta"

# the fixture's 'names' cell: real 894-list names, deliberately not in the 894-list order
NAMES = ["wall", "floor", "bed", "night stand", "chair", "monitor", "garbage bin", "stool", "ceiling", "desk"]


def meta_file(name: str) -> Path:
    p = META / name
    if not p.is_file():
        pytest.skip(f"needs {p}")
    return p


# --- writing MATLAB v7.3 files ----------------------------------------------------------------------


def _header(f_path: Path) -> None:
    text = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Sun Dec 13 21:00:00 2026 HDF5 schema 1.00 ."
    head = text.ljust(116, b" ") + b"\x00" * 8 + b"\x00\x02" + b"IM"
    with open(f_path, "r+b") as fh:
        fh.write(head.ljust(512, b"\x00"))


def _num(f: h5py.File, name: str, matlab_array: np.ndarray, cls: str) -> None:
    # MATLAB is column-major: HDF5 holds the transpose of the MATLAB array
    ds = f.create_dataset(name, data=np.ascontiguousarray(matlab_array.T), compression="gzip")
    ds.attrs["MATLAB_class"] = np.bytes_(cls)


def _char(f: h5py.File, path: str, text: str):
    ds = f.create_dataset(path, data=np.array([[ord(c)] for c in text], dtype=np.uint16))  # 1xN -> (N, 1)
    ds.attrs["MATLAB_class"] = np.bytes_("char")
    ds.attrs["MATLAB_int_decode"] = np.int32(2)
    return ds.ref


def _cellstr(f: h5py.File, name: str, items: list[str]) -> None:
    refs = [_char(f, f"#refs#/{name}_{i}", s) for i, s in enumerate(items)]
    ds = f.create_dataset(name, data=np.array([refs], dtype=h5py.ref_dtype))  # MATLAB Nx1 cell -> (1, N)
    ds.attrs["MATLAB_class"] = np.bytes_("cell")


def write_labeled_mat(path: Path, frames: list[dict], names=NAMES, skip: tuple[str, ...] = ()) -> None:
    """Write ``frames`` (each: rgb HxWx3, depth, raw, labels, instances HxW, scene) as MATLAB v7.3 would
    save nyu_depth_v2_labeled.mat: images H x W x 3 x N, the rest H x W x N, cells of char arrays."""
    with h5py.File(path, "w", userblock_size=512) as f:
        f.create_group("#refs#")
        arrays = {
            "images": (np.stack([fr["rgb"] for fr in frames], axis=3), "uint8", np.uint8),
            "depths": (np.stack([fr["depth"] for fr in frames], axis=2), "single", np.float32),
            "rawDepths": (np.stack([fr["raw"] for fr in frames], axis=2), "single", np.float32),
            "labels": (np.stack([fr["labels"] for fr in frames], axis=2), "uint16", np.uint16),
            "instances": (np.stack([fr["instances"] for fr in frames], axis=2), "uint8", np.uint8),
        }
        for name, (arr, cls, dt) in arrays.items():
            if name not in skip:
                _num(f, name, arr.astype(dt), cls)
        _cellstr(f, "names", list(names))
        _cellstr(f, "scenes", [fr["scene"] for fr in frames])
        _cellstr(f, "sceneTypes", [fr["scene"].rsplit("_", 1)[0] for fr in frames])
    _header(path)


# --- the fixture: rendered rooms labeled as NYUD2 labels them ------------------------------------------


def _room_scene() -> Scene:
    objs = [
        SceneObject(
            "bed", "bed", Cuboid(np.array([2.6, 2.2, 0.3]), np.array([2.0, 1.5, 0.6]), yaw_matrix(10), 10.0)
        ),
        SceneObject("ns", "night-stand", Cuboid(np.array([4.0, 3.4, 0.3]), np.array([0.5, 0.4, 0.6]))),
        SceneObject("chair1", "chair", Cuboid(np.array([1.2, 3.2, 0.45]), np.array([0.5, 0.5, 0.9]))),
        SceneObject("chair2", "chair", Cuboid(np.array([1.9, 3.5, 0.45]), np.array([0.5, 0.5, 0.9]))),
        SceneObject("desk", "desk", Cuboid(np.array([3.0, 3.7, 0.38]), np.array([1.2, 0.5, 0.76]))),
        SceneObject("mon", "monitor", Cuboid(np.array([3.0, 3.75, 0.98]), np.array([0.5, 0.1, 0.4]))),
        SceneObject("bin", "garbage-bin", Cuboid(np.array([0.7, 2.0, 0.2]), np.array([0.3, 0.3, 0.4]))),
        SceneObject("stool", "stool", Cuboid(np.array([1.5, 1.6, 0.25]), np.array([0.35, 0.35, 0.5]))),
    ]
    return Scene("fixture", room_5x4(), objs)


def make_frames() -> tuple[list[dict], list]:
    scene = _room_scene()
    renderer = make_renderer("raycast")
    K = Intrinsics()
    frames, oracles = [], []
    for k, (pos, yaw, pitch) in enumerate(
        [([0.4, 0.4, 1.5], 40, -22), ([4.6, 0.5, 1.4], 130, -20), ([0.4, 0.3, 1.2], 55, -15)]
    ):
        fr = renderer.render(scene, Camera(K, pose_from_angles(pos, yaw, pitch, 0)))
        labels = np.zeros(K.shape, np.uint16)
        instances = np.zeros(K.shape, np.uint8)
        seen: dict[str, int] = {}
        for info in fr.instances:
            name = (
                info.class_name
                if info.kind == "object"
                else ("wall" if info.object_id.startswith("wall") else info.object_id)
            )
            renamed = {"night-stand": "night stand", "garbage-bin": "garbage bin", "otherprop": "stool"}
            name = renamed.get(name, name)
            m = fr.instance == info.instance_id
            if not m.any():
                continue
            seen[name] = seen.get(name, 0) + 1
            labels[m] = NAMES.index(name) + 1
            instances[m] = seen[name]
        depth = fr.depth.astype(np.float32)
        v, u = np.mgrid[0 : K.height, 0 : K.width]
        raw = np.where(((u // 16 + v // 16) % 5 == 0) | (u < 8), 0.0, depth).astype(np.float32)
        rgb = np.stack([(u * 255 // K.width), (v * 255 // K.height), (fr.instance * 29) % 256], -1).astype(
            np.uint8
        )
        frames.append(
            {
                "rgb": rgb,
                "depth": depth,
                "raw": raw,
                "labels": labels,
                "instances": instances,
                "scene": f"bedroom_{k + 1:04d}",
            }
        )
        oracles.append(fr)
    return frames, oracles


def write_meta(tmp: Path, train=(1, 3), test=(2,)) -> tuple[Path, Path]:
    splits = tmp / "splits.mat"
    scipy.io.savemat(
        splits,
        {"trainNdxs": np.array(train, np.uint16)[:, None], "testNdxs": np.array(test, np.uint16)[:, None]},
    )
    return splits, meta_file("classMapping40.mat")


@pytest.fixture(scope="module")
def fixture(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("nyud2")
    frames, oracles = make_frames()
    mat = tmp / "nyu_depth_v2_labeled.mat"
    write_labeled_mat(mat, frames)
    splits, mapping = write_meta(tmp)
    return tmp, mat, splits, mapping, frames, oracles


@pytest.fixture(scope="module")
def imported(fixture):
    tmp, mat, splits, mapping, frames, oracles = fixture
    out = tmp / "set"
    report = import_nyud2(mat, out, splits=splits, mapping=mapping, split="all")
    return out, report, frames, oracles


# --- tests ------------------------------------------------------------------------------------------


def test_official_meta_files_read():
    sp = read_splits(meta_file("splits.mat"))
    assert len(sp["train"]) == 795 and len(sp["test"]) == 654
    assert sorted(np.concatenate([sp["train"], sp["test"]]).tolist()) == list(range(1, 1450))
    m = read_class_mapping(meta_file("classMapping40.mat"))
    assert len(m) == 894
    assert m["bed"] == 4 and m["night stand"] == 32 and m["monitor"] == 40 and m["garbage bin"] == 39
    assert m["wall"] == 1 and m["floor"] == 2 and m["ceiling"] == 22
    # every category but the two non-NYU-40 ones is spelled as its NYU-40 class in the 894 names
    cats = {detection_category_894(n) for n in m} - {None}
    assert cats == set(DETECTION_CLASSES)


def test_written_fixture_is_matlab_v73_layout(fixture):
    _, mat, *_ = fixture
    assert mat.read_bytes()[:10] == b"MATLAB 7.3"
    with h5py.File(mat, "r") as f:
        assert f["images"].shape == (3, 3, 640, 480) and f["depths"].shape == (3, 640, 480)
        assert f["names"].attrs["MATLAB_class"] == b"cell" and f["names"].shape == (1, len(NAMES))


def test_import_converts_every_frame_with_its_split(imported):
    out, report, frames, _ = imported
    assert report.ok, report.summary()
    assert [c["id"] for c in report.converted] == ["nyud2_0001", "nyud2_0002", "nyud2_0003"]
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["format"] == "synthrgbd.set/1" and manifest["kind"] == "real"
    assert [e["split"] for e in manifest["frames"]] == ["train", "test", "train"]
    coco = json.loads((out / "annotations.json").read_text())
    assert [c["name"] for c in coco["categories"]] == list(DETECTION_CLASSES)
    assert [c["id"] for c in coco["categories"]] == list(range(1, 20))
    assert [im["scene_id"] for im in coco["images"]] == ["bedroom_0001", "bedroom_0002", "bedroom_0003"]
    assert coco["images"][0]["file_name"] == "frames/nyud2_0001/hha.png"


@pytest.mark.slow  # measured > 5 s on the 2-core machine
def test_images_match_what_was_written(imported):
    out, _, frames, oracles = imported
    for k, (fr, oracle) in enumerate(zip(frames, oracles, strict=True)):
        d = out / "frames" / f"nyud2_{k + 1:04d}"
        np.testing.assert_array_equal(read_png(d / "rgb.png"), fr["rgb"])
        np.testing.assert_array_equal(
            read_png(d / "depth.png"), np.rint(fr["depth"].astype(np.float64) * 1000).astype(np.uint16)
        )
        raw_mm = read_png(d / "sensor_depth.png")
        np.testing.assert_array_equal(raw_mm == 0, fr["raw"] == 0)
        np.testing.assert_array_equal(raw_mm, np.rint(fr["raw"].astype(np.float64) * 1000).astype(np.uint16))
        # NYU-40 class map equals the renderer's class map (monitor -> 40, garbage bin -> 39, stool -> 40)
        cls = read_png(d / "class.png")
        np.testing.assert_array_equal(cls, np.where(fr["labels"] > 0, oracle.class_id, 0))
        # instances: one output id per rendered instance, same pixels
        inst = read_png(d / "instance.png").astype(np.int64)
        pairs = np.unique(np.stack([inst.ravel(), oracle.instance.ravel()]), axis=1)
        assert len(np.unique(pairs[0])) == pairs.shape[1] == len(np.unique(pairs[1]))
        K = Intrinsics()
        np.testing.assert_array_equal(read_png(d / "hha.png"), encode_hha(fr["depth"], K, fr["raw"] == 0))
        np.testing.assert_array_equal(read_png(d / "disparity.png"), encode_disparity(fr["depth"], K))
        meta = json.loads((d / "frame.json").read_text())
        assert meta["split"] == ["train", "test", "train"][k] and meta["pose"] is None
        np.testing.assert_allclose(meta["K"], K.K)


def test_boxes_and_masks_match_the_rendered_instances(imported):
    from pycocotools import mask as mask_utils

    out, _, frames, oracles = imported
    coco = json.loads((out / "annotations.json").read_text())
    for k, oracle in enumerate(oracles):
        want = {}
        for info in oracle.instances:
            m = oracle.instance == info.instance_id
            if info.category is None or not m.any():
                continue
            rows, cols = np.flatnonzero(m.any(1)), np.flatnonzero(m.any(0))
            want[info.object_id] = (
                DETECTION_CLASSES.index(info.category) + 1,
                [int(cols[0]), int(rows[0]), int(cols[-1] - cols[0] + 1), int(rows[-1] - rows[0] + 1)],
                int(m.sum()),
                m,
            )
        got = [a for a in coco["annotations"] if a["image_id"] == k + 1]
        assert len(got) == len(want) and len(want) >= 4
        for a in got:
            m = mask_utils.decode(a["segmentation"]).astype(bool)
            match = [w for w in want.values() if w[0] == a["category_id"] and (w[3] == m).all()]
            assert len(match) == 1, a["bbox"]
            assert a["bbox"] == match[0][1] and a["area"] == match[0][2] and a["iscrowd"] == 0
        # the stool (otherprop) and the layout are not annotated; monitor and garbage bin are
        cats = {DETECTION_CLASSES[a["category_id"] - 1] for a in got}
        assert "chair" in cats and not cats - set(DETECTION_CLASSES)
    allcats = {DETECTION_CLASSES[a["category_id"] - 1] for a in coco["annotations"]}
    assert {"monitor", "garbage-bin", "night-stand", "bed", "desk"} <= allcats


def test_dataset_reader_reads_the_set(imported):
    from synthrgbd.sets import RGBDSet

    out, *_ = imported
    ds = RGBDSet(out)
    assert ds.kind == "real" and len(ds) == 3
    assert [f.name for f in ds.split("test")] == ["nyud2_0002"]
    assert ds.frames[0].hha().shape == (480, 640, 3)


def test_split_limit_and_crop(fixture, tmp_path):
    _, mat, splits, mapping, frames, _ = fixture
    report = import_nyud2(mat, tmp_path / "t", splits=splits, mapping=mapping, split="test")
    assert [c["id"] for c in report.converted] == ["nyud2_0002"]
    report = import_nyud2(
        mat, tmp_path / "c", splits=splits, mapping=mapping, split="train", limit=1, crop=True
    )
    assert [c["id"] for c in report.converted] == ["nyud2_0001"]
    d = tmp_path / "c" / "frames" / "nyud2_0001"
    depth = read_png(d / "depth.png")
    assert depth.shape == (425, 560)
    np.testing.assert_array_equal(
        depth, np.rint(frames[0]["depth"][45:470, 40:600].astype(np.float64) * 1000).astype(np.uint16)
    )
    meta = json.loads((d / "frame.json").read_text())
    assert meta["K"][0][2] == pytest.approx(Intrinsics().cx - 40) and meta["K"][1][2] == pytest.approx(
        Intrinsics().cy - 45
    )


def test_instance_table_follows_the_toolbox():
    labels = np.array([[0, 3, 3], [2, 3, 2], [2, 0, 3]])
    inst = np.array([[0, 1, 1], [1, 2, 1], [2, 5, 2]])
    imap, lab, num = instance_table(labels, inst)
    # pairs sorted as unique(..., 'rows'): (2,1) (2,2) (3,1) (3,2)
    np.testing.assert_array_equal(lab, [2, 2, 3, 3])
    np.testing.assert_array_equal(num, [1, 2, 1, 2])
    np.testing.assert_array_equal(imap, [[0, 3, 3], [1, 4, 1], [2, 0, 4]])


def test_bad_frame_is_skipped_and_the_batch_goes_on(fixture, tmp_path):
    _, _, splits, mapping, frames, _ = fixture
    bad = [dict(fr) for fr in frames]
    bad[1]["depth"] = bad[1]["depth"].copy()
    bad[1]["depth"][10, 10] = np.nan
    mat = tmp_path / "bad.mat"
    write_labeled_mat(mat, bad)
    report = import_nyud2(mat, tmp_path / "o", splits=splits, mapping=mapping, split="all")
    assert [c["id"] for c in report.converted] == ["nyud2_0001", "nyud2_0003"]
    assert len(report.skipped) == 1 and "image 2" in report.skipped[0]["source"]
    assert "depths(:,:,2): expected finite depths >= 0" in report.skipped[0]["reason"]
    assert json.loads((tmp_path / "o" / "manifest.json").read_text())["skipped"] == report.skipped


def test_corrupt_and_partial_files_raise(fixture, tmp_path):
    _, mat, splits, mapping, frames, _ = fixture
    kw = {"splits": splits, "mapping": mapping}
    cut = tmp_path / "cut.mat"
    cut.write_bytes(mat.read_bytes()[:4000])
    with pytest.raises(InputError, match="cut.mat"):
        import_nyud2(cut, tmp_path / "o1", **kw)
    partial = tmp_path / "partial.mat"
    write_labeled_mat(partial, frames[:1], skip=("rawDepths",))
    with pytest.raises(InputError, match=r"partial.mat: rawDepths: missing variable"):
        import_nyud2(partial, tmp_path / "o2", **kw)
    v5 = tmp_path / "v5.mat"
    scipy.io.savemat(v5, {"images": np.zeros((4, 4, 3, 1), np.uint8)})
    with pytest.raises(InputError, match=r"v5.mat: \$: expected a MATLAB v7.3 \(HDF5\) file"):
        import_nyud2(v5, tmp_path / "o3", **kw)
    with pytest.raises(InputError, match=r"trainNdxs: missing variable"):
        import_nyud2(mat, tmp_path / "o4", splits=v5, mapping=mapping)
    with pytest.raises(InputError, match="unknown split"):
        import_nyud2(mat, tmp_path / "o5", split="val", **kw)
    names = tmp_path / "names.mat"
    write_labeled_mat(names, frames[:1], names=NAMES[:-1] + ["not a nyu name"])
    with pytest.raises(InputError, match=r"allClassName: expected every name .*'not a nyu name'"):
        import_nyud2(names, tmp_path / "o6", **kw)
    # indices outside the file are skipped, not fatal
    big_splits, _ = write_meta(tmp_path, train=(1, 7), test=(2,))
    report = import_nyud2(mat, tmp_path / "o7", splits=big_splits, mapping=mapping, split="train")
    assert [c["id"] for c in report.converted] == ["nyud2_0001"]
    assert "image index 7 is out of range 1..3" in report.skipped[0]["reason"]


def test_imported_set_conforms_to_the_set_schema(imported):
    from synthrgbd.sets import validate_set

    out = imported[0]
    validate_set(out)  # raises InputError listing every violation
    manifest = json.loads((out / "manifest.json").read_text())
    entry = manifest["frames"][0]
    assert entry["scene_file"] is None and entry["renderer"] is None and entry["pose"] is None
