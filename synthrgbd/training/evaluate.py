"""PASCAL VOC box average precision (and region AP) from COCO ground truth and COCO-format detections.

The rule is the VOC 2010+ devkit's (``VOCevaldet.m``), which the RGB-D R-CNN paper reports:

* detections of a class are sorted by decreasing score; equal scores keep the order in which they
  appear in the detections list (MATLAB's ``sort`` is stable, and so is ours);
* each detection is matched to the ground-truth box of its class and image with the largest IoU;
  it is a true positive when that IoU is >= 0.5 and the box is not yet taken, otherwise a false
  positive (a second detection of a taken box is a duplicate: false positive). The devkit does not
  fall back to the second-best box, and neither do we;
* ground truth marked ``iscrowd: 1`` plays the role of VOC's "difficult": it is not counted in the
  recall and detections matched to it are neither true nor false positives;
* AP is the area under the monotone (non-increasing) envelope of the precision/recall curve over
  all points, recall running from 0 to 1;
* a class with no ground truth has no AP (``None``) and is left out of the mean.

With ``iou_type="segm"`` the same rules give the paper's region AP (AP^r): the IoU is the mask IoU
of the detection's ``segmentation`` with each ground-truth instance's (COCO RLE or polygons),
computed by ``pycocotools.mask.iou`` as a plain IoU for crowd instances too (they are ignored as
above, not scored with COCO's intersection-over-detection rule).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from .boxes import box_iou, xywh_to_xyxy


def voc_ap(recall: np.ndarray, precision: np.ndarray) -> float:
    """Area under the monotone precision envelope (VOC 2010+ "all points").

    Parameters
    ----------
    recall, precision : (K,) arrays
        The cumulative recall and precision after each ranked detection.

    Returns
    -------
    float
        The average precision in [0, 1].
    """
    mrec = np.concatenate([[0.0], np.asarray(recall, dtype=np.float64), [1.0]])
    mpre = np.concatenate([[0.0], np.asarray(precision, dtype=np.float64), [0.0]])
    # envelope: precision at recall r is the best precision at any recall >= r
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    steps = np.nonzero(mrec[1:] != mrec[:-1])[0]
    return float(np.sum((mrec[steps + 1] - mrec[steps]) * mpre[steps + 1]))


@dataclass
class ClassResult:
    """AP of one category and the curve behind it."""

    name: str
    category_id: int
    ap: float | None
    n_gt: int
    n_det: int
    recall: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    precision: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))


@dataclass
class Evaluation:
    """Per-class results and the mean over classes that have ground truth."""

    classes: list[ClassResult]
    iou_threshold: float
    iou_type: str = "bbox"

    @property
    def mean_ap(self) -> float | None:
        aps = [c.ap for c in self.classes if c.ap is not None]
        return float(np.mean(aps)) if aps else None

    def ap(self, name: str) -> float | None:
        for c in self.classes:
            if c.name == name:
                return c.ap
        raise KeyError(name)

    def to_dict(self) -> dict:
        return {
            "metric": "PASCAL VOC box AP (all points)"
            if self.iou_type == "bbox"
            else "PASCAL VOC region AP (mask IoU, all points)",
            "iou_type": self.iou_type,
            "iou_threshold": self.iou_threshold,
            "mean_ap": self.mean_ap,
            "classes": {
                c.name: {"category_id": c.category_id, "ap": c.ap, "n_gt": c.n_gt, "n_det": c.n_det}
                for c in self.classes
            },
        }

    def to_markdown(self, only_with_gt: bool = False, skip_empty: bool = False) -> str:
        """A Markdown table; ``only_with_gt`` drops classes without ground truth, ``skip_empty``
        those with neither ground truth nor detections."""
        rows = ["| class | AP (%) | ground truth | detections |", "|---|---:|---:|---:|"]
        for c in self.classes:
            if (only_with_gt and c.n_gt == 0) or (skip_empty and c.n_gt == 0 and c.n_det == 0):
                continue
            ap = "n/a" if c.ap is None else f"{100 * c.ap:.1f}"
            rows.append(f"| {c.name} | {ap} | {c.n_gt} | {c.n_det} |")
        m = self.mean_ap
        rows.append(f"| **mean** | **{'n/a' if m is None else f'{100 * m:.1f}'}** | | |")
        return "\n".join(rows) + "\n"


def _load_json(obj, what: str):
    if isinstance(obj, (str, Path)):
        from ..imageio import read_json

        return read_json(obj, f"{what} file"), str(obj)
    return obj, f"<{what}>"


def _check_box(box, where: str, field_name: str = "bbox") -> list[float]:
    if not isinstance(box, (list, tuple)) or len(box) != 4:
        raise InputError(f"{where}: field '{field_name}' must be [x, y, w, h], got {box!r}")
    try:
        vals = [float(v) for v in box]
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where}: field '{field_name}' must hold 4 numbers, got {box!r}") from exc
    if not all(math.isfinite(v) for v in vals) or vals[2] < 0 or vals[3] < 0:
        raise InputError(f"{where}: field '{field_name}' must be finite with w, h >= 0, got {box!r}")
    return vals


IOU_TYPES = ("bbox", "segm")


def _check_rle(seg, height: int, width: int, where: str) -> dict:
    """A COCO ``segmentation`` (compressed or uncompressed RLE, or polygons) as a compressed RLE."""
    from pycocotools import mask as mask_utils

    if isinstance(seg, dict) and "counts" in seg and "size" in seg:
        size = seg["size"]
        if not isinstance(size, (list, tuple)) or [int(v) for v in size] != [height, width]:
            raise InputError(
                f"{where}: field 'segmentation' has size {size!r}, expected the image's [{height}, {width}]"
            )
        counts = seg["counts"]
        if isinstance(counts, list):  # uncompressed RLE
            return mask_utils.frPyObjects({"size": [height, width], "counts": counts}, height, width)
        if isinstance(counts, str):
            counts = counts.encode("ascii")
        if not isinstance(counts, bytes):
            raise InputError(f"{where}: field 'segmentation' counts must be an RLE string or list")
        return {"size": [height, width], "counts": counts}
    if isinstance(seg, list) and seg and all(isinstance(p, list) and len(p) >= 6 for p in seg):
        return mask_utils.merge(mask_utils.frPyObjects(seg, height, width))
    raise InputError(
        f"{where}: field 'segmentation' must be a COCO RLE {{size, counts}} or a list of polygons, "
        f"got {type(seg).__name__}"
    )


def evaluate_detections(
    gt,
    detections,
    iou_threshold: float = 0.5,
    image_ids: list[int] | None = None,
    iou_type: str = "bbox",
) -> Evaluation:
    """VOC box AP per category, or region AP (mask IoU) with ``iou_type="segm"``.

    Parameters
    ----------
    gt : dict or path
        COCO ground truth (``images``, ``annotations``, ``categories``); for ``segm`` every
        annotation needs a ``segmentation`` and every image its ``width`` and ``height``.
    detections : list or path
        COCO results: ``[{"image_id", "category_id", "bbox": [x, y, w, h], "score"}, ...]``; for
        ``segm`` each needs a ``segmentation`` (COCO RLE, as ``synthrgbd masks predict`` writes)
        and the ``bbox`` is optional.
    iou_threshold : float
        Minimum IoU for a true positive (0.5 in the paper).
    image_ids : list of int, optional
        Evaluate on these images only (default: every image of ``gt``); detections on other images
        are ignored.
    iou_type : {"bbox", "segm"}
        Box IoU (box AP) or mask IoU (region AP).

    Returns
    -------
    Evaluation
        One :class:`ClassResult` per category of ``gt`` in its order, and the mean AP.
    """
    gt, gt_name = _load_json(gt, "ground truth")
    dets, det_name = _load_json(detections, "detections")
    if iou_type not in IOU_TYPES:
        raise InputError(f"iou_type must be one of {', '.join(IOU_TYPES)}, got {iou_type!r}")
    segm = iou_type == "segm"
    if not isinstance(gt, dict):
        raise InputError(f"{gt_name}: expected a COCO object with images, annotations, categories")
    for key in ("images", "annotations", "categories"):
        if not isinstance(gt.get(key), list):
            raise InputError(f"{gt_name}: field '{key}' is missing or not a list")
    if isinstance(dets, dict) and "annotations" in dets:
        dets = dets["annotations"]
    if not isinstance(dets, list):
        raise InputError(f"{det_name}: expected a list of COCO results (image_id, category_id, bbox, score)")
    if not 0.0 < iou_threshold <= 1.0:
        raise InputError(f"iou_threshold must lie in (0, 1], got {iou_threshold}")

    known_images = {int(im["id"]) for im in gt["images"]}
    sizes = {}
    if segm:
        for k, im in enumerate(gt["images"]):
            try:
                sizes[int(im["id"])] = (int(im["height"]), int(im["width"]))
            except (KeyError, TypeError, ValueError) as exc:
                raise InputError(
                    f"{gt_name}: images[{k}] needs integer fields 'width' and 'height' for mask IoU"
                ) from exc
    selected = known_images if image_ids is None else {int(i) for i in image_ids}
    cats = [(int(c["id"]), str(c["name"])) for c in gt["categories"]]
    cat_ids = {cid for cid, _ in cats}

    # ground truth per (category, image): (box, crowd flag, RLE or None)
    gt_boxes: dict[tuple[int, int], list] = {}
    for k, a in enumerate(gt["annotations"]):
        where = f"{gt_name}: annotations[{k}]"
        if int(a.get("image_id", -1)) not in known_images:
            raise InputError(f"{where}: field 'image_id' {a.get('image_id')!r} is not an image id")
        if int(a.get("category_id", -1)) not in cat_ids:
            raise InputError(f"{where}: field 'category_id' {a.get('category_id')!r} is not a category id")
        iid = int(a["image_id"])
        if iid not in selected:
            continue
        rle = None
        if segm:
            if "segmentation" not in a:
                raise InputError(f"{where}: field 'segmentation' is missing (needed for iou_type 'segm')")
            rle = _check_rle(a["segmentation"], *sizes[iid], where)
        gt_boxes.setdefault((int(a["category_id"]), iid), []).append(
            (_check_box(a.get("bbox"), where), bool(a.get("iscrowd", 0)), rle)
        )

    required = ("image_id", "category_id", "segmentation" if segm else "bbox", "score")
    det_by_cat: dict[int, list] = {cid: [] for cid in cat_ids}
    for k, d in enumerate(dets):
        where = f"{det_name}: [{k}]"
        if not isinstance(d, dict):
            raise InputError(f"{where}: expected an object with {', '.join(required)}")
        for key in required:
            if key not in d:
                raise InputError(f"{where}: field '{key}' is missing")
        iid, cid = int(d["image_id"]), int(d["category_id"])
        if iid not in known_images:
            raise InputError(f"{where}: field 'image_id' {iid} is not an image of {gt_name}")
        if cid not in cat_ids:
            raise InputError(f"{where}: field 'category_id' {cid} is not a category of {gt_name}")
        score = float(d["score"])
        if not math.isfinite(score):
            raise InputError(f"{where}: field 'score' must be finite, got {d['score']!r}")
        box = _check_box(d["bbox"], where) if "bbox" in d or not segm else None
        rle = _check_rle(d["segmentation"], *sizes[iid], where) if segm else None
        if iid in selected:
            det_by_cat[cid].append((iid, box, score, rle))

    if segm:
        from pycocotools import mask as mask_utils

        def iou_of(d, entries) -> np.ndarray:
            # iscrowd all 0: plain IoU; crowd instances are then ignored by the matching below
            return np.asarray(mask_utils.iou([d[3]], [e[2] for e in entries], [0] * len(entries))).reshape(-1)
    else:

        def iou_of(d, entries) -> np.ndarray:
            return box_iou(xywh_to_xyxy(np.array(d[1])), xywh_to_xyxy(np.array([e[0] for e in entries])))[0]

    results = []
    for cid, name in cats:
        n_gt = sum(sum(1 for e in v if not e[1]) for (c, _), v in gt_boxes.items() if c == cid)
        cdets = det_by_cat[cid]
        if n_gt == 0:
            results.append(ClassResult(name, cid, None, 0, len(cdets)))
            continue
        scores = np.array([d[2] for d in cdets], dtype=np.float64)
        order = np.argsort(-scores, kind="stable")
        taken = {key: np.zeros(len(v), bool) for key, v in gt_boxes.items() if key[0] == cid}
        tp = np.zeros(len(cdets))
        fp = np.zeros(len(cdets))
        for rank, j in enumerate(order):
            iid = cdets[j][0]
            entries = gt_boxes.get((cid, iid))
            if not entries:
                fp[rank] = 1
                continue
            ious = iou_of(cdets[j], entries)
            best = int(np.argmax(ious))
            if ious[best] >= iou_threshold:
                if entries[best][1]:
                    continue  # matched a crowd / difficult box: ignored
                if not taken[(cid, iid)][best]:
                    taken[(cid, iid)][best] = True
                    tp[rank] = 1
                else:
                    fp[rank] = 1
            else:
                fp[rank] = 1
        counted = (tp + fp) > 0
        ctp, cfp = np.cumsum(tp[counted]), np.cumsum(fp[counted])
        recall = ctp / n_gt
        precision = ctp / np.maximum(ctp + cfp, np.finfo(np.float64).tiny)
        results.append(ClassResult(name, cid, voc_ap(recall, precision), n_gt, len(cdets), recall, precision))
    return Evaluation(results, iou_threshold, iou_type)


def write_evaluation(evaluation: Evaluation, out_json: str | Path, out_md: str | Path | None = None) -> None:
    """Write the evaluation as JSON (and a Markdown table), each atomically."""
    from ._io import atomic_write_text

    atomic_write_text(out_json, json.dumps(evaluation.to_dict(), indent=2) + "\n")
    if out_md is not None:
        atomic_write_text(out_md, evaluation.to_markdown(skip_empty=True))
