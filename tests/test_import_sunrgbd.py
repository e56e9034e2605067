"""SUN RGB-D importer: the real mmdetection3d fixture, a .mat fixture made here, class mapping, errors."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import scipy.io
from scipy.spatial import Delaunay

from synthrgbd.classes import DETECTION_CLASSES, NYU40_CLASSES, detection_category, is_known, nyu40_id
from synthrgbd.errors import InputError
from synthrgbd.renderers import make_renderer
from synthrgbd.scene import Scene, load_scene
from synthrgbd.scene.importers import import_sunrgbd
from synthrgbd.scene.importers.sunrgbd import (
    CLASS_MAP,
    SUNRGBD_10,
    SUNRGBD_37,
    SUNRGBD_DETECTION_19,
    map_class,
    read_calib,
    read_labels,
)
from tests.conftest import SHARED_DATA

SHARED = SHARED_DATA  # defined once, in tests/conftest.py
FIXTURE = SHARED / "scene_annotations" / "sunrgbd_mmdet3d_fixture"


def fixture_dir() -> Path:
    if not FIXTURE.is_dir():
        pytest.skip(f"needs {FIXTURE}")
    return FIXTURE


def _oracle_lines(stem: str):
    """Parse the fixture by hand (independently of the importer): (Rtilt, K, boxes)."""
    rows = (FIXTURE / "calib" / f"{stem}.txt").read_text().split("\n")
    Rtilt = np.array([float(v) for v in rows[0].split()]).reshape(3, 3, order="F")
    K = np.array([float(v) for v in rows[1].split()]).reshape(3, 3, order="F")
    boxes = []
    for line in (FIXTURE / "label" / f"{stem}.txt").read_text().splitlines():
        d = line.split(" ")
        boxes.append((d[0], np.array([float(x) for x in d[1:]])))
    return Rtilt, K, boxes


def _oracle_corners(v: np.ndarray) -> np.ndarray:
    """VoteNet's sunrgbd_utils.compute_box_3d, written out: (8, 3) corners in upright depth coords."""
    center, w, l, h = v[4:7], v[7], v[8], v[9]
    heading = -np.arctan2(v[11], v[10])
    c, s = np.cos(-heading), np.sin(-heading)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    xc = [-l, l, l, -l, -l, l, l, -l]
    yc = [w, w, -w, -w, w, w, -w, -w]
    zc = [h, h, h, h, -h, -h, -h, -h]
    return (R @ np.vstack([xc, yc, zc])).T + center


def _oracle_mask(corners: np.ndarray, Rtilt, K, W, H) -> np.ndarray:
    """Project upright-depth corners as VoteNet does (MATLAB 1-based pixels -> 0-based) and mark the
    pixel centres inside their convex hull: the box's silhouette in the image."""
    pc = (Rtilt.T @ corners.T).T
    cam = np.stack([pc[:, 0], -pc[:, 2], pc[:, 1]], axis=1)  # flip_axis_to_camera
    assert (cam[:, 2] > 0.05).all(), "the oracle needs every corner in front of the camera"
    uv = cam @ K.T
    uv = uv[:, :2] / uv[:, 2:] - 1.0
    v, u = np.mgrid[0:H, 0:W]
    inside = Delaunay(uv).find_simplex(np.column_stack([u.ravel(), v.ravel()])) >= 0
    return inside.reshape(H, W)


def _extent(mask: np.ndarray):
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    return np.array([cols[0], rows[0], cols[-1], rows[-1]], dtype=float)


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    src = fixture_dir()
    out = tmp_path_factory.mktemp("sun")
    report = import_sunrgbd(src, out)
    return src, out, report


def test_fixture_imports_every_image(imported):
    _, out, report = imported
    assert report.ok and len(report.converted) == 4
    assert [c["objects"] for c in report.converted] == [6, 2, 5, 4]
    assert (out / "import_report.json").is_file()
    for c in report.converted:
        scene = load_scene(c["path"])
        assert scene.cameras and scene.camera_names == ["original"]
        assert scene.cameras[0].intrinsics.shape == (530, 730)


@pytest.mark.parametrize("stem", ["000001", "000002", "000003", "000004"])
def test_render_from_original_camera_matches_projected_corners(imported, stem):
    _, out, _ = imported
    scene = load_scene(out / f"sunrgbd_{stem}.json")
    cam = scene.cameras[0]
    W, H = cam.intrinsics.width, cam.intrinsics.height
    Rtilt, K, boxes = _oracle_lines(stem)
    assert len(boxes) == len(scene.objects)
    renderer = make_renderer("raycast")
    full = renderer.render(scene, cam)
    for k, ((name, v), obj) in enumerate(zip(boxes, scene.objects, strict=True)):
        want = _oracle_mask(_oracle_corners(v), Rtilt, K, W, H)
        oracle = _extent(want)
        alone = Scene("one", None, [obj])
        frame = renderer.render(alone, cam)
        mask = frame.instance == 1
        assert mask.sum() > 100, f"{stem} box {k} ({name}) is not visible"
        got = _extent(mask)
        assert np.abs(got - oracle).max() <= 1.0, (stem, name, got, oracle)
        iou = (mask & want).sum() / (mask | want).sum()
        assert iou > 0.99, (stem, name, iou)
        # in the whole scene the visible part (occlusion allowed) stays inside the projected box
        vis = full.instance == k + 1
        if vis.any():
            e = _extent(vis)
            assert (e[:2] >= oracle[:2] - 2).all() and (e[2:] <= oracle[2:] + 2).all(), (stem, name)


def test_floor_at_lowest_box_base_and_camera_height(imported):
    _, out, _ = imported
    Rtilt, K, boxes = _oracle_lines("000001")
    lowest = min(_oracle_corners(v)[:, 2].min() for _, v in boxes)
    scene = load_scene(out / "sunrgbd_000001.json")
    cam = scene.cameras[0]
    assert cam.position[2] == pytest.approx(-lowest, abs=1e-6)
    base = min(o.shape.corners()[:, 2].min() for o in scene.objects)
    assert base == pytest.approx(0.0, abs=1e-6)
    assert scene.room is not None and not scene.room.walls and not scene.room.ceiling
    # gravity: world up seen from the camera is Rtilt's up mapped into the OpenCV frame
    up_depth = Rtilt.T @ np.array([0.0, 0.0, 1.0])
    up_cv = np.array([up_depth[0], -up_depth[2], up_depth[1]])
    np.testing.assert_allclose(cam.gravity_in_camera(), up_cv / np.linalg.norm(up_cv), atol=1e-4)
    # the floor renders at z = 0 below the camera
    frame = make_renderer("raycast").render(scene, cam)
    floor_id = len(scene.objects) + 1
    pts = cam.world_points(frame.depth)[frame.instance == floor_id]
    assert len(pts) > 1000 and np.abs(pts[:, 2]).max() < 1e-6


def test_classes_mapped(imported):
    _, out, report = imported
    scene = load_scene(out / "sunrgbd_000001.json")
    got = {o.id: (o.class_name, o.category) for o in scene.objects}
    assert got["000_bed"] == ("bed", "bed")
    assert got["001_night_stand"] == ("night-stand", "night-stand")
    assert got["003_dresser_mirror"][0] == "mirror"
    assert got["005_lamp"] == ("lamp", "lamp")
    assert scene.metadata["original_classes"]["002_ottoman"] == "ottoman"
    assert "classes mapped to otherprop" not in report.notes


def test_class_map_complete_for_37_10_and_19():
    for name in SUNRGBD_37 + SUNRGBD_10 + SUNRGBD_DETECTION_19:
        assert name in CLASS_MAP, name
        cls, known = map_class(name)
        assert known and is_known(cls), (name, cls)
    # every 37-class name lands on the NYU-40 class of the same meaning, in the NYU-40 order
    for i, name in enumerate(SUNRGBD_37):
        assert nyu40_id(map_class(name)[0]) == i + 1, name
    # the 19 land on the paper's 19 categories, in order
    assert [detection_category(map_class(n)[0]) for n in SUNRGBD_DETECTION_19] == list(DETECTION_CLASSES)
    assert len(NYU40_CLASSES) == 40
    assert map_class("some_unheard_of_thing") == ("otherprop", False)


def test_mat_source_matches_text_source(tmp_path):
    """A SUNRGBDMeta3DBB_v2-style .mat written from the fixture's numbers gives the same boxes."""
    src = fixture_dir()
    entries = []
    for stem in ("000001", "000002"):
        Rtilt, K = read_calib(src / "calib" / f"{stem}.txt")
        bbs = []
        for b in read_labels(src / "label" / f"{stem}.txt"):
            o = np.array([b.orientation[0], b.orientation[1], 0.0])
            o /= np.linalg.norm(o)
            across = np.array([-o[1], o[0], 0.0])
            # SUN RGB-D: basis rows are the axes; coeffs(1) lies across the orientation, coeffs(2) along it
            bbs.append(
                {
                    "basis": np.stack([across, o, [0, 0, 1.0]]),
                    "coeffs": b.half_extents[None, :],
                    "centroid": b.centroid[None, :],
                    "classname": b.classname,
                    "orientation": o[None, :],
                    "label": 0,
                }
            )
        gt = np.empty((1, len(bbs)), dtype=[(k, object) for k in bbs[0]])
        for j, d in enumerate(bbs):
            for k2, val in d.items():
                gt[0, j][k2] = val
        entries.append(
            {
                "sequenceName": f"/n/fs/sun3d/data/SUNRGBD/kv2/kinect2data/{stem}_sample",
                "Rtilt": Rtilt,
                "K": K,
                "sensorType": "kv2",
                "groundtruth3DBB": gt,
                "rgbpath": f"/n/fs/sun3d/data/SUNRGBD/kv2/kinect2data/{stem}/image/x.jpg",
            }
        )
    meta = np.empty((1, 2), dtype=[(k, object) for k in entries[0]])
    for j, d in enumerate(entries):
        for k2, val in d.items():
            meta[0, j][k2] = val
    mat = tmp_path / "SUNRGBDMeta3DBB_v2.mat"
    scipy.io.savemat(mat, {"SUNRGBDMeta": meta})
    report = import_sunrgbd(mat, tmp_path / "out")
    assert report.ok, report.summary()
    assert [c["id"] for c in report.converted] == [
        "sunrgbd_kv2_kinect2data_000001_sample",
        "sunrgbd_kv2_kinect2data_000002_sample",
    ]
    text = import_sunrgbd(src, tmp_path / "text", limit=2)
    for a, b in zip(report.converted, text.converted, strict=True):
        sa, sb = load_scene(a["path"]), load_scene(b["path"])
        assert sa.cameras[0].intrinsics == sb.cameras[0].intrinsics
        np.testing.assert_allclose(sa.cameras[0].pose, sb.cameras[0].pose, atol=1e-9)
        for oa, ob in zip(sa.objects, sb.objects, strict=True):
            ca, cb = oa.shape.corners(), ob.shape.corners()
            # the same 8 corners, in whatever order
            d = np.linalg.norm(ca[:, None] - cb[None], axis=-1)
            assert d.min(axis=1).max() < 1e-5, oa.id


def test_mat_layout_gives_room(tmp_path):
    src = fixture_dir()
    Rtilt, K = read_calib(src / "calib" / "000002.txt")
    floor = np.array([[-2, 0.5, -1.4], [2, 0.5, -1.4], [2, 5, -1.4], [-2, 5, -1.4]])
    ceil = floor + [0, 0, 2.6]
    gt = np.empty((1, 1), dtype=[(k, object) for k in ("basis", "coeffs", "centroid", "classname")])
    gt[0, 0]["basis"], gt[0, 0]["coeffs"] = np.eye(3), np.array([[0.5, 0.4, 0.3]])
    gt[0, 0]["centroid"], gt[0, 0]["classname"] = np.array([[0.0, 3.0, -1.1]]), "chair"
    meta = np.empty(
        (1, 1),
        dtype=[
            (k, object) for k in ("sequenceName", "Rtilt", "K", "groundtruth3DBB", "gtCorner3D", "sensorType")
        ],
    )
    meta[0, 0]["sequenceName"], meta[0, 0]["Rtilt"], meta[0, 0]["K"] = (
        "SUNRGBD/kv1/b3dodata/img_0063",
        Rtilt,
        K,
    )
    meta[0, 0]["groundtruth3DBB"], meta[0, 0]["gtCorner3D"] = gt, np.concatenate([floor, ceil]).T
    meta[0, 0]["sensorType"] = "kv1"
    scipy.io.savemat(tmp_path / "m.mat", {"SUNRGBDMeta": meta})
    report = import_sunrgbd(tmp_path / "m.mat", tmp_path / "out")
    assert report.ok, report.summary()
    scene = load_scene(report.converted[0]["path"])
    assert scene.room.walls and scene.room.ceiling
    assert scene.room.height == pytest.approx(2.6)
    assert scene.cameras[0].position[2] == pytest.approx(1.4)
    assert scene.cameras[0].intrinsics.shape == (480, 640)  # kv1 size from the sensor table
    np.testing.assert_allclose(scene.objects[0].shape.center, [0.0, 3.0, 0.3], atol=1e-9)
    assert scene.metadata["floor_from"] == "layout"


def test_corrupt_and_partial_text_files_are_skipped_and_reported(tmp_path):
    src = fixture_dir()
    root = tmp_path / "export"
    shutil.copytree(src, root)
    (root / "label" / "000002.txt").write_text("bed 1 2 3\n")  # truncated line
    (root / "calib" / "000003.txt").unlink()  # missing calibration
    (root / "calib" / "000004.txt").write_text("1 0 0 0 1 0 0 0 1\n529.5 0 0 0 529.5 0 365 nan 1\n")
    report = import_sunrgbd(root, tmp_path / "out")
    assert [c["id"] for c in report.converted] == ["sunrgbd_000001"]
    reasons = {Path(s["source"]).stem: s["reason"] for s in report.skipped}
    assert set(reasons) == {"000002", "000003", "000004"}
    assert "000002.txt: line 1: expected 13 fields" in reasons["000002"]
    assert "calib/000003.txt: $: file not found" in reasons["000003"]
    assert "000004.txt: line 2 (K): expected finite numbers" in reasons["000004"]
    assert "skipped" in report.summary() and "000003" in report.summary()


def test_bad_sources_raise_input_error(tmp_path):
    with pytest.raises(InputError, match="not found"):
        import_sunrgbd(tmp_path / "nope", tmp_path / "out")
    bad = tmp_path / "bad.mat"
    bad.write_bytes(b"MATLAB 5.0 MAT-file, truncated garbage")
    with pytest.raises(InputError, match="bad.mat: \\$: not a readable MATLAB .mat file"):
        import_sunrgbd(bad, tmp_path / "out")
    scipy.io.savemat(tmp_path / "other.mat", {"x": np.ones(3)})
    with pytest.raises(InputError, match="SUNRGBDMeta: missing variable"):
        import_sunrgbd(tmp_path / "other.mat", tmp_path / "out")


def test_bad_mat_entry_is_skipped(tmp_path):
    src = fixture_dir()
    Rtilt, K = read_calib(src / "calib" / "000001.txt")
    gt = np.empty((1, 1), dtype=[(k, object) for k in ("basis", "coeffs", "centroid", "classname")])
    gt[0, 0]["basis"], gt[0, 0]["coeffs"] = np.eye(3), np.array([[0.5, 0.4, 0.3]])
    gt[0, 0]["centroid"], gt[0, 0]["classname"] = np.array([[0.0, 3.0, -1.1]]), "chair"
    meta = np.empty((1, 2), dtype=[(k, object) for k in ("sequenceName", "Rtilt", "K", "groundtruth3DBB")])
    meta[0, 0]["sequenceName"], meta[0, 0]["Rtilt"], meta[0, 0]["K"] = "SUNRGBD/a", Rtilt, K
    meta[0, 0]["groundtruth3DBB"] = gt
    meta[0, 1]["sequenceName"], meta[0, 1]["Rtilt"], meta[0, 1]["K"] = "SUNRGBD/b", Rtilt * 2, K
    meta[0, 1]["groundtruth3DBB"] = gt
    scipy.io.savemat(tmp_path / "m.mat", {"SUNRGBDMeta": meta})
    report = import_sunrgbd(tmp_path / "m.mat", tmp_path / "out")
    assert [c["id"] for c in report.converted] == ["sunrgbd_a"]
    assert len(report.skipped) == 1 and report.skipped[0]["source"] == "SUNRGBDMeta(2)"
    assert "Rtilt: expected a rotation matrix" in report.skipped[0]["reason"]


def test_raw_names_through_the_nyud2_mapping(tmp_path):
    mapping = SHARED / "nyud2_meta" / "classMapping40.mat"
    if not mapping.is_file():
        pytest.skip(f"needs {mapping}")
    root = tmp_path / "export"
    shutil.copytree(fixture_dir(), root)
    lines = (root / "label" / "000002.txt").read_text().splitlines()
    extra = [name + ln[ln.index(" ") :] for ln, name in zip(lines, ["kitchen_island", "ladder"], strict=True)]
    (root / "label" / "000002.txt").write_text("\n".join(lines + extra) + "\n")
    plain = import_sunrgbd(root, tmp_path / "a", limit=2)
    assert plain.notes["classes mapped to otherprop"] == {"kitchen_island": 1, "ladder": 1}
    mapped = import_sunrgbd(root, tmp_path / "b", limit=2, mapping=mapping)
    assert "classes mapped to otherprop" not in mapped.notes
    scene = load_scene(tmp_path / "b" / "sunrgbd_000002.json")
    assert [o.class_name for o in scene.objects] == ["bed", "night-stand", "otherstructure", "otherfurniture"]


def test_docs_mapping_table_is_the_code_table():
    import re

    doc = (Path(__file__).resolve().parents[1] / "docs" / "importers.md").read_text()
    section = doc.split("### Class mapping", 1)[1].split("\n## ", 1)[0]
    rows = dict(re.findall(r"^\| `([^`]+)` \| `([^`]+)` \|", section, flags=re.M))
    assert rows == CLASS_MAP


def test_degenerate_layout_is_skipped(tmp_path):
    Rtilt, K = read_calib(fixture_dir() / "calib" / "000002.txt")
    floor = np.array([[-2, 0.5, -1.4], [0, 0.5, -1.4], [2, 0.5, -1.4], [2, 0.5, -1.4]])  # collinear
    meta = np.empty((1, 1), dtype=[(k, object) for k in ("sequenceName", "Rtilt", "K", "gtCorner3D")])
    meta[0, 0]["sequenceName"], meta[0, 0]["Rtilt"], meta[0, 0]["K"] = "SUNRGBD/x", Rtilt, K
    meta[0, 0]["gtCorner3D"] = np.concatenate([floor, floor + [0, 0, 2.6]]).T
    scipy.io.savemat(tmp_path / "m.mat", {"SUNRGBDMeta": meta})
    report = import_sunrgbd(tmp_path / "m.mat", tmp_path / "out")
    assert not report.converted
    assert "gtCorner3D: expected floor corners that span an area" in report.skipped[0]["reason"]
