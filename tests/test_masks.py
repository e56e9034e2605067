"""Random-forest instance masks (synthrgbd.training.masks) and region AP (evaluate, iou_type="segm").

Region AP is checked on hand-made masks with the AP worked out by hand; the forest on a rendered
fixture set against two baselines (the filled box, the class prior alone), measured here.
"""

from __future__ import annotations

import json
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("sklearn")
mask_utils = pytest.importorskip("pycocotools.mask")

from synthrgbd.cli import main  # noqa: E402
from synthrgbd.errors import InputError  # noqa: E402
from synthrgbd.sets import RGBDSet  # noqa: E402
from synthrgbd.training.evaluate import evaluate_detections  # noqa: E402
from synthrgbd.training.masks import (  # noqa: E402
    MaskConfig,
    MaskForest,
    fit_mask_forest,
    mask_to_rle,
    segment_detections,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _fixture_sets import write_fixture_set  # noqa: E402

H, W = 40, 60


def rect(x1, y1, x2, y2) -> np.ndarray:
    m = np.zeros((H, W), bool)
    m[y1:y2, x1:x2] = True
    return m


def bbox_of(m: np.ndarray) -> list[int]:
    ys, xs = np.nonzero(m)
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)]


def gt_masks(masks: list[tuple[int, np.ndarray]], crowd=()) -> dict:
    anns = [
        {
            "id": k + 1,
            "image_id": 1,
            "category_id": cid,
            "bbox": bbox_of(m),
            "area": int(m.sum()),
            "iscrowd": int(k + 1 in crowd),
            "segmentation": mask_to_rle(m),
        }
        for k, (cid, m) in enumerate(masks)
    ]
    return {
        "images": [{"id": 1, "width": W, "height": H, "file_name": "f1/hha.png"}],
        "annotations": anns,
        "categories": [{"id": 1, "name": "bed"}, {"id": 2, "name": "chair"}],
    }


def seg_det(m: np.ndarray, score: float, cid: int = 1, bbox=None) -> dict:
    return {
        "image_id": 1,
        "category_id": cid,
        "score": score,
        "bbox": bbox if bbox is not None else bbox_of(m),
        "segmentation": mask_to_rle(m),
    }


# ------------------------------------------------------------------ region AP by hand


def test_mask_iou_threshold_is_inclusive():
    g = rect(0, 0, 10, 10)  # 100 px
    gt = gt_masks([(1, g)])
    # 10 x 20 holds g: IoU = 100 / 200 = 0.5 exactly -> TP; 10 x 21: 100 / 210 < 0.5 -> FP
    assert evaluate_detections(gt, [seg_det(rect(0, 0, 20, 10), 1.0)], iou_type="segm").ap("bed") == 1.0
    assert evaluate_detections(gt, [seg_det(rect(0, 0, 21, 10), 1.0)], iou_type="segm").ap("bed") == 0.0
    # shifted by half: 50 / 150 = 1/3 -> FP
    assert evaluate_detections(gt, [seg_det(rect(5, 0, 15, 10), 1.0)], iou_type="segm").ap("bed") == 0.0


def test_box_perfect_mask_wrong_is_tp_for_bbox_and_fp_for_segm():
    a = rect(0, 0, 10, 10)
    # b: an L inside the box [20, 0, 40, 20): left column and bottom row, 20*4 + 16*4 = 144 px
    b = rect(20, 0, 24, 20) | rect(20, 16, 40, 20)
    box_b = rect(20, 0, 40, 20)
    wrong = box_b & ~b  # the box minus the L: IoU with b is 0, same box
    assert bbox_of(wrong) != bbox_of(b)  # its own bbox is smaller: give it b's box explicitly
    gt = gt_masks([(1, a), (1, b)])
    dets = [seg_det(wrong, 0.9, bbox=bbox_of(b)), seg_det(a, 0.8)]
    # bbox: both boxes exact -> TP, TP -> AP 1
    assert evaluate_detections(gt, dets, iou_type="bbox").ap("bed") == pytest.approx(1.0)
    # segm: FP (P=0) then TP (P=1/2, R=1/2), b never found -> AP = 1/2 * 1/2 = 1/4
    ev = evaluate_detections(gt, dets, iou_type="segm")
    assert ev.ap("bed") == pytest.approx(0.25)
    assert ev.iou_type == "segm" and ev.to_dict()["iou_type"] == "segm"
    assert "region AP" in ev.to_dict()["metric"]


def test_segm_duplicates_and_classes_follow_the_box_rules():
    a, b = rect(0, 0, 10, 10), rect(30, 10, 50, 30)
    gt = gt_masks([(1, a), (1, b), (2, rect(0, 20, 10, 40))])
    # bed: a (TP, P=1, R=.5), a again (duplicate FP, P=1/2), b (TP, P=2/3, R=1) -> 1/2 + 1/2 * 2/3 = 5/6
    # chair: one detection with the wrong mask (IoU 0) -> AP 0; mean (5/6 + 0) / 2
    dets = [seg_det(a, 0.9), seg_det(a, 0.8), seg_det(b, 0.7), seg_det(rect(40, 0, 50, 5), 0.9, cid=2)]
    ev = evaluate_detections(gt, dets, iou_type="segm")
    assert ev.ap("bed") == pytest.approx(5 / 6) and ev.ap("chair") == 0.0
    assert ev.mean_ap == pytest.approx(5 / 12)


def test_segm_crowd_is_ignored_with_plain_iou():
    a, crowd = rect(0, 0, 10, 10), rect(20, 0, 60, 40)
    gt = gt_masks([(1, a), (1, crowd)], crowd=(2,))
    # a detection covering the crowd region: neither TP nor FP; the crowd is not in the recall
    ev = evaluate_detections(gt, [seg_det(crowd, 0.9), seg_det(a, 0.5)], iou_type="segm")
    assert ev.ap("bed") == pytest.approx(1.0) and ev.classes[0].n_gt == 1
    # a small mask inside the crowd region: its IoU with it is 100 / 1600 < 0.5 (COCO's
    # intersection-over-detection would be 1 and ignore it); as in the box path it is an FP:
    # FP (P=0) then a (P=1/2, R=1) -> AP 1/2
    small = rect(30, 10, 40, 20)
    ev = evaluate_detections(gt, [seg_det(small, 0.9), seg_det(a, 0.5)], iou_type="segm")
    assert ev.ap("bed") == pytest.approx(0.5)


def test_segm_bad_input_names_the_field():
    gt = gt_masks([(1, rect(0, 0, 10, 10))])
    no_seg = {"image_id": 1, "category_id": 1, "bbox": [0, 0, 10, 10], "score": 1.0}
    with pytest.raises(InputError, match="'segmentation' is missing"):
        evaluate_detections(gt, [no_seg], iou_type="segm")
    bad_size = seg_det(rect(0, 0, 10, 10), 1.0)
    bad_size["segmentation"]["size"] = [H + 1, W]
    with pytest.raises(InputError, match=r"\[0\]: field 'segmentation' has size"):
        evaluate_detections(gt, [bad_size], iou_type="segm")
    gt2 = json.loads(json.dumps(gt))
    del gt2["annotations"][0]["segmentation"]
    with pytest.raises(InputError, match=r"annotations\[0\]: field 'segmentation'"):
        evaluate_detections(gt2, [seg_det(rect(0, 0, 10, 10), 1.0)], iou_type="segm")
    with pytest.raises(InputError, match="iou_type"):
        evaluate_detections(gt, [], iou_type="mask")
    # the box path does not need masks
    assert evaluate_detections(gt2, [no_seg]).ap("bed") == 1.0


# ------------------------------------------------------------------ the forest on rendered rooms


def _mean_iou(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    inter = (pred & gt).sum((1, 2))
    union = (pred | gt).sum((1, 2))
    return inter / np.maximum(union, 1)


def _filled_boxes(boxes: np.ndarray, h: int, w: int) -> np.ndarray:
    out = np.zeros((len(boxes), h, w), bool)
    for k, b in enumerate(boxes):
        out[k, int(b[1]) : int(b[3]), int(b[0]) : int(b[2])] = True
    return out


@pytest.fixture(scope="module")
def rooms(tmp_path_factory):
    """12 rooms x 3 views at 160x120: 8 rooms train (24 images, 80 instances), 4 test (12, 40)."""
    root = write_fixture_set(
        tmp_path_factory.mktemp("masks") / "set",
        n_scenes=12,
        views=3,
        seed=3,
        split_of_scene=lambda k: "test" if k >= 8 else "train",
    )
    return RGBDSet(root)


@pytest.fixture(scope="module")
def forest(rooms):
    return fit_mask_forest(rooms.split("train"), MaskConfig())  # the defaults: 50 x 50 grid, 30 trees


def test_forest_beats_box_and_prior_baselines(rooms, forest):
    """Measured on this machine with the default config (grid 50, 30 trees, 400 cells per box,
    3 jittered copies): on the 40 test instances with their ground-truth boxes the mean mask IoU is
    0.899 for the forest, 0.700 for the filled box and 0.693 for the class prior alone; region AP
    (IoU 0.5) 1.000 against 0.884 (filled box). Fit about 6 s, prediction 0.3 s for 12 images."""
    test = rooms.split("test")
    ious = {"forest": [], "box": [], "prior": []}
    dets = {"forest": [], "box": []}
    for f in test:
        gt = f.masks()
        pred = forest.predict(f, f.boxes, f.labels)
        assert pred.shape == gt.shape and pred.dtype == bool
        # nothing outside the box
        assert not (pred & ~_filled_boxes(f.boxes, f.height, f.width)).any()
        box = _filled_boxes(f.boxes, f.height, f.width)
        ious["forest"] += list(_mean_iou(pred, gt))
        ious["box"] += list(_mean_iou(box, gt))
        ious["prior"] += list(_mean_iou(forest.predict_prior(f, f.boxes, f.labels), gt))
        for name, masks in (("forest", pred), ("box", box)):
            for m, lab in zip(masks, f.labels, strict=True):
                dets[name].append(
                    {
                        "image_id": f.image_id,
                        "category_id": int(lab),
                        "score": 1.0,
                        "segmentation": mask_to_rle(m),
                    }
                )
    m = {k: float(np.mean(v)) for k, v in ious.items()}
    assert len(ious["forest"]) == 40
    assert m["forest"] > 0.85, m
    assert m["forest"] > m["box"] + 0.12 and m["forest"] > m["prior"] + 0.12, m
    ids = [f.image_id for f in test]
    ap = {
        k: evaluate_detections(rooms.coco, v, image_ids=ids, iou_type="segm").mean_ap for k, v in dets.items()
    }
    assert ap["forest"] > ap["box"] + 0.05, ap
    # the boxes alone are perfect: box AP 1 whatever the masks
    anns = [a for f in test for a in f.annotations]
    box_dets = [{**d, "bbox": a["bbox"]} for d, a in zip(dets["box"], anns, strict=True)]
    assert evaluate_detections(rooms.coco, box_dets, image_ids=ids).mean_ap == pytest.approx(1.0)


def test_sensor_depth_features(rooms):
    """depth_kind="sensor_depth": the depth features come from the set's sensor depth (in this
    fixture the render quantised to 5 mm) instead of the clean render; the forest still beats the
    filled box by more than 0.1 mean IoU."""
    model = fit_mask_forest(rooms.split("train"), MaskConfig(depth_kind="sensor_depth", n_estimators=10))
    ious, boxes = [], []
    for f in rooms.split("test"):
        gt = f.masks()
        ious += list(_mean_iou(model.predict(f, f.boxes, f.labels), gt))
        boxes += list(_mean_iou(_filled_boxes(f.boxes, f.height, f.width), gt))
    assert np.mean(ious) > np.mean(boxes) + 0.1, (np.mean(ious), np.mean(boxes))


def test_prior_is_the_mean_training_mask(rooms, forest):
    cfg = forest.config
    assert sorted(forest.priors) == forest.categories
    for p in forest.priors.values():
        assert p.shape == (cfg.grid, cfg.grid) and 0.0 <= p.min() and p.max() <= 1.0
    # an unseen category falls back to the mean over all categories
    assert forest.prior(999) is forest.global_prior
    f = rooms.split("test")[0]
    assert forest.predict(f, f.boxes[:1], np.array([999])).shape == (1, f.height, f.width)


def test_same_seed_same_masks_and_save_load(rooms, forest, tmp_path):
    train = rooms.split("train")[:9]
    f = rooms.split("test")[0]
    cfg = MaskConfig(grid=20, n_estimators=5, seed=7)
    a = fit_mask_forest(train, cfg).predict_proba(f, f.boxes, f.labels)
    b = fit_mask_forest(train, MaskConfig(grid=20, n_estimators=5, seed=7)).predict_proba(
        f, f.boxes, f.labels
    )
    c = fit_mask_forest(train, MaskConfig(grid=20, n_estimators=5, seed=8)).predict_proba(
        f, f.boxes, f.labels
    )
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c, strict=True))

    path = forest.save(tmp_path / "m.pkl")
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    back = MaskForest.load(path)
    assert back.config == forest.config and back.categories == forest.categories
    np.testing.assert_array_equal(back.predict(f, f.boxes, f.labels), forest.predict(f, f.boxes, f.labels))


def test_load_errors(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        MaskForest.load(tmp_path / "nope.pkl")
    (tmp_path / "junk.pkl").write_text("[1, 2]")
    with pytest.raises(InputError, match="junk.pkl: not a mask model"):
        MaskForest.load(tmp_path / "junk.pkl")
    (tmp_path / "other.pkl").write_bytes(pickle.dumps({"format": "something else"}))
    with pytest.raises(InputError, match="'format'"):
        MaskForest.load(tmp_path / "other.pkl")
    (tmp_path / "v9.pkl").write_bytes(pickle.dumps({"format": "synthrgbd.maskforest", "version": 9}))
    with pytest.raises(InputError, match="'version' is 9"):
        MaskForest.load(tmp_path / "v9.pkl")


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"grid": 1}, "grid"),
        ({"n_estimators": 0}, "n_estimators"),
        ({"threshold": 0.0}, "threshold"),
        ({"jitter_iou": 1.5}, "jitter_iou"),
        ({"jitter": -1}, "jitter"),
        ({"features": ("hha", "colour")}, "features"),
        ({"features": ()}, "features"),
        ({"depth_kind": "disparity"}, "depth_kind"),
        ({"max_features": "all"}, "max_features"),
        ({"cells_per_box": 0}, "cells_per_box"),
    ],
)
def test_bad_config(kw, field):
    with pytest.raises(InputError, match=f"field '{field}'"):
        MaskConfig(**kw)


def test_bad_boxes_and_missing_rgb(rooms, forest, tmp_path):
    f = rooms.split("test")[0]
    with pytest.raises(InputError, match="boxes must be"):
        forest.predict(f, np.zeros((2, 3)), np.array([1, 1]))
    with pytest.raises(InputError, match="labels must be"):
        forest.predict(f, f.boxes, f.labels[:-1])
    # a box wholly outside the image gives an empty mask
    out = forest.predict(f, np.array([[500.0, 500.0, 520.0, 530.0]]), np.array([1]))
    assert out.shape == (1, f.height, f.width) and not out.any()
    with pytest.raises(InputError, match="rgb.png"):
        fit_mask_forest(rooms.split("train")[:1], MaskConfig(features=("position", "rgb")))
    with pytest.raises(InputError, match="field 'bbox'"):
        segment_detections(forest, [f], [{"image_id": f.image_id, "category_id": 1, "score": 1}], "d.json")


def test_rgb_feature_when_the_set_has_it(tmp_path):
    root = write_fixture_set(tmp_path / "rgb", n_scenes=2, views=2, seed=4, rgb=True)
    frames = RGBDSet(root).frames
    m = fit_mask_forest(frames, MaskConfig(grid=16, n_estimators=3, features=("position", "hha", "rgb")))
    # position 2 + hha 3 + rgb 3 features
    assert m.forest.n_features_in_ == 8
    assert m.predict(frames[0], frames[0].boxes, frames[0].labels).any()


def _predict(model, root, detections, out, *extra) -> int:
    """``synthrgbd masks predict`` through the CLI entry point; returns its exit code."""
    return main(["masks", "predict", "--model", str(model), "--set", str(root), "--detections",
                 str(detections), "--out", str(out), *extra])


def test_cli_train_predict_evaluate(rooms, tmp_path, capsys):
    test = rooms.split("test")
    dets = [
        {"image_id": f.image_id, "category_id": int(lab), "bbox": a["bbox"], "score": 1.0 - 0.01 * k}
        for f in test
        for k, (lab, a) in enumerate(zip(f.labels, f.annotations, strict=True))
    ]
    (tmp_path / "dets.json").write_text(json.dumps(dets))
    model = tmp_path / "m.pkl"
    argv = ["masks", "train", "--set", str(rooms.root), "--out", str(model), "--grid", "20", "--trees", "8",
            "--no-progress"]
    assert main(argv) == 0
    assert "trained on 80 instances" in capsys.readouterr().out
    segm = tmp_path / "segm.json"
    assert _predict(model, rooms.root, tmp_path / "dets.json", segm, "--no-progress") == 0
    out = json.loads(segm.read_text())
    assert len(out) == len(dets) and all(d["segmentation"]["size"] == [120, 160] for d in out)
    assert [d["bbox"] for d in out] == [d["bbox"] for d in dets]
    ev_dir = tmp_path / "ev"
    argv = ["evaluate", "--gt", str(rooms.root / "annotations.json"), "--detections", str(segm),
            "--split", "test", "--iou-type", "segm", "--out", str(ev_dir)]
    assert main(argv) == 0
    res = json.loads((ev_dir / "ap.json").read_text())
    ref = evaluate_detections(rooms.coco, out, image_ids=[f.image_id for f in test], iou_type="segm")
    assert res["iou_type"] == "segm" and res["mean_ap"] == pytest.approx(ref.mean_ap)
    assert res["mean_ap"] > 0.9
    capsys.readouterr()

    # bad inputs: exit 2, the message names the file and the field
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([{"image_id": test[0].image_id, "category_id": 1, "score": 1.0}]))
    assert _predict(model, rooms.root, bad, tmp_path / "x.json") == 2
    err = capsys.readouterr().err
    assert "bad.json" in err and "'bbox'" in err
    train_id = rooms.split("train")[0].image_id
    bad.write_text(json.dumps([{"image_id": train_id, "category_id": 1, "bbox": [0, 0, 5, 5], "score": 1.0}]))
    assert _predict(model, rooms.root, bad, tmp_path / "x.json") == 2
    assert "'image_id'" in capsys.readouterr().err
    assert _predict(bad, rooms.root, bad, tmp_path / "x.json") == 2
    assert "not a mask model" in capsys.readouterr().err
    assert main(["masks", "train", "--set", str(rooms.root), "--out", str(model), "--grid", "1"]) == 2
    assert "field 'grid'" in capsys.readouterr().err
