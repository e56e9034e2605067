"""Boxes, IoU and greedy non-maximum suppression.

Box convention (one for the whole training stack): ``(x1, y1, x2, y2)`` float corners with the end
*exclusive*, so a COCO box ``[x, y, w, h]`` (``x`` = min column, ``w`` = max - min + 1) becomes
``(x, y, x + w, y + h)`` and its area is ``w * h``. This equals PASCAL VOC's inclusive-pixel
``+1`` convention, so IoUs match the VOC devkit's for integer boxes.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError


def xywh_to_xyxy(boxes: np.ndarray) -> np.ndarray:
    """COCO ``[x, y, w, h]`` boxes (N, 4) to ``(x1, y1, x2, y2)`` corners (N, 4) float64."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    return np.column_stack([b[:, 0], b[:, 1], b[:, 0] + b[:, 2], b[:, 1] + b[:, 3]])


def xyxy_to_xywh(boxes: np.ndarray) -> np.ndarray:
    """``(x1, y1, x2, y2)`` corners (N, 4) to COCO ``[x, y, w, h]`` (N, 4) float64."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    return np.column_stack([b[:, 0], b[:, 1], b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]])


def box_area(boxes: np.ndarray) -> np.ndarray:
    """Areas (N,) of ``(x1, y1, x2, y2)`` boxes; degenerate boxes have area 0."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    return np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise intersection over union.

    Parameters
    ----------
    a : (N, 4) array
        ``(x1, y1, x2, y2)`` boxes.
    b : (M, 4) array
        ``(x1, y1, x2, y2)`` boxes.

    Returns
    -------
    (N, M) float64 array
        IoU of every pair; 0 where the union is empty.
    """
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    iw = np.clip(np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    ih = np.clip(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = iw * ih
    union = box_area(a)[:, None] + box_area(b)[None, :] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, inter / union, 0.0)
    return iou


def nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float = 0.3) -> np.ndarray:
    """Greedy non-maximum suppression, as R-CNN's ``nms.m``.

    The highest-scoring box is kept and every remaining box whose IoU with it is *greater than*
    ``iou_threshold`` is dropped; repeat. Equal scores keep their input order (stable sort), so
    the result does not depend on the sort implementation.

    Parameters
    ----------
    boxes : (N, 4) array
        ``(x1, y1, x2, y2)`` boxes.
    scores : (N,) array
        Scores (higher = better).
    iou_threshold : float
        Suppression threshold (the paper uses 0.3 for detection).

    Returns
    -------
    (K,) int64 array
        Indices of the kept boxes, by decreasing score.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    if len(boxes) != len(scores):
        raise InputError(f"nms: {len(boxes)} boxes but {len(scores)} scores")
    if not 0.0 <= iou_threshold <= 1.0:
        raise InputError(f"nms: iou_threshold must lie in [0, 1], got {iou_threshold}")
    order = np.argsort(-scores, kind="stable")
    keep = []
    while order.size:
        i = order[0]
        keep.append(i)
        if order.size == 1:
            break
        ious = box_iou(boxes[i : i + 1], boxes[order[1:]])[0]
        order = order[1:][ious <= iou_threshold]
    return np.asarray(keep, dtype=np.int64)


def clip_boxes(boxes: np.ndarray, width: int, height: int) -> np.ndarray:
    """Clip ``(x1, y1, x2, y2)`` boxes to an image of ``width x height`` pixels."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4).copy()
    b[:, [0, 2]] = np.clip(b[:, [0, 2]], 0, width)
    b[:, [1, 3]] = np.clip(b[:, [1, 3]], 0, height)
    return b
