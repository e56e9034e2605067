"""2D annotations from a rendered frame: boxes, masks, areas and truncation of detection instances.

Rules (documented in docs/architecture.md):

* only instances whose detection category is one of the paper's 19 are annotated;
* the box is the tight box of the *visible* pixels: ``[x, y, w, h]`` with ``x`` the smallest
  column and ``w = max column - min column + 1`` (COCO convention, pixel units);
* ``area`` is the number of visible pixels;
* an instance is ``truncated`` when its visible pixels touch the image border;
* instances with fewer than ``min_area`` visible pixels (default 200 at 640x480, scaled with the
  image area for other sizes) are dropped: at that size a Kinect frame holds too few depth samples
  for a detector to learn from, and the paper's NYUD2 ground truth has few smaller boxes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import scaled_min_area
from .classes import coco_category_id
from .renderers.base import Frame

DEFAULT_MIN_AREA = 200  # pixels at 640x480


@dataclass
class Annotation:
    """One annotated instance."""

    instance_id: int
    object_id: str
    category: str
    category_id: int  # COCO id 1..19
    bbox: tuple[int, int, int, int]  # x, y, w, h
    area: int
    truncated: bool
    mask: np.ndarray  # (H, W) bool

    def to_dict(self) -> dict:
        return {
            "instance_id": self.instance_id,
            "object_id": self.object_id,
            "category": self.category,
            "category_id": self.category_id,
            "bbox": list(self.bbox),
            "area": self.area,
            "truncated": self.truncated,
        }


def annotate(frame: Frame, *, min_area: int | None = None) -> list[Annotation]:
    """Annotations of the detection instances visible in ``frame``.

    Parameters
    ----------
    frame : Frame
        A rendered frame (its ``instance`` map and instance table are used).
    min_area : int, optional
        Minimum number of visible pixels; default :data:`DEFAULT_MIN_AREA` scaled to the frame size.

    Returns
    -------
    list of Annotation, in increasing instance id.
    """
    if min_area is None:
        min_area = scaled_min_area(frame.instance.shape)
    return annotate_instances(frame.instance, frame.instances, min_area=min_area)


def annotate_instances(instance: np.ndarray, infos, *, min_area: int = 1) -> list[Annotation]:
    """Annotations from an instance map and its instance table (``infos[i - 1]`` describes id i).

    The same rules as :func:`annotate`; real ground truth uses ``min_area=1`` (every visible instance).
    """
    H, W = instance.shape
    counts = np.bincount(instance.ravel(), minlength=len(infos) + 1)
    out = []
    for info in infos:
        iid = info.instance_id
        if info.category is None or counts[iid] < max(min_area, 1):
            continue
        mask = instance == iid
        rows = np.flatnonzero(mask.any(axis=1))
        cols = np.flatnonzero(mask.any(axis=0))
        y0, y1, x0, x1 = int(rows[0]), int(rows[-1]), int(cols[0]), int(cols[-1])
        truncated = y0 == 0 or x0 == 0 or y1 == H - 1 or x1 == W - 1
        out.append(
            Annotation(
                iid,
                info.object_id,
                info.category,
                coco_category_id(info.category),
                (x0, y0, x1 - x0 + 1, y1 - y0 + 1),
                int(counts[iid]),
                bool(truncated),
                mask,
            )
        )
    return out
