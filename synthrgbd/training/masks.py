"""Instance masks from detection boxes with a random forest on geocentric features (Gupta et al.
ECCV 2014, Section 5), simplified to a cell grid.

The paper labels the superpixels of a detection box figure / ground with a structured random forest
on geocentric features. Here every box is divided into ``grid x grid`` cells (50 x 50 by default,
the paper's resolution), and one sklearn :class:`~sklearn.ensemble.RandomForestClassifier` labels
each cell from features of that cell:

* ``position``: the cell centre in box coordinates, ``u, v`` in [0, 1];
* ``hha``: the three HHA channels averaged over the cell;
* ``depth``: the cell's mean depth minus the box's median depth (metres), and the fraction of the
  cell with a valid depth;
* ``height``: the cell's height above the floor (HHA G channel) minus the height of the box's
  bottom (its 5th percentile over valid pixels), metres;
* ``prior``: the category's mean training mask at that cell (learned in :func:`fit_mask_forest`);
* ``category``: the category, one-hot over the categories seen in training;
* ``rgb`` (optional): the cell's mean colour, for sets that have ``rgb.png``.

Every channel is box-averaged to the grid with ``cv2.resize(..., INTER_AREA)`` (one call per box),
so there is no per-pixel Python loop. The forest's cell probabilities are upsampled back to the box
with ``INTER_LINEAR``, thresholded and pasted into the image.

Training uses the ground-truth boxes and ``jitter`` jittered copies of each (IoU >= ``jitter_iou``
with it), so that the forest sees boxes as imprecise as detections; a cell's target is 1 when the
instance's ground-truth mask covers at least half of it.
"""

from __future__ import annotations

import pickle
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..imageio import encode_rle
from .boxes import box_iou

FORMAT = "synthrgbd.maskforest"
VERSION = 1
FEATURES = ("position", "hha", "depth", "height", "prior", "category", "rgb")
DEFAULT_FEATURES = ("position", "hha", "depth", "height", "prior", "category")
_BOTTOM_PERCENTILE = 5.0  # the "bottom" of a box: robust to a few stray low pixels


@dataclass
class MaskConfig:
    """Settings of the mask forest, checked when built.

    Attributes
    ----------
    grid : int
        Cells per box side (the paper's masks are 50 x 50).
    n_estimators, max_depth, min_samples_leaf, max_features :
        The random forest's (``max_depth`` None = unlimited).
    cells_per_box : int or None
        Training cells drawn at random from each training box (None = all ``grid**2``); keeps the
        training set, and the fit time, bounded at the paper's 50 x 50 grid.
    jitter : int
        Jittered copies of every ground-truth box added to the training boxes.
    jitter_iou : float
        Minimum IoU of a jittered copy with its ground-truth box.
    threshold : float
        Cell probability at or above which a pixel is figure.
    features : tuple of str
        Which of :data:`FEATURES` to use.
    seed : int
        Seeds the jitter, the cell draw and the forest: the same seed gives the same masks.
    n_jobs : int
        Forest threads (results do not depend on it).
    depth_kind : str
        ``depth`` (the set's depth) or ``sensor_depth`` for the depth features.
    """

    grid: int = 50
    n_estimators: int = 30
    max_depth: int | None = 16
    min_samples_leaf: int = 5
    max_features: str | float | int = "sqrt"
    cells_per_box: int | None = 400
    jitter: int = 3
    jitter_iou: float = 0.7
    threshold: float = 0.5
    features: tuple[str, ...] = DEFAULT_FEATURES
    seed: int = 0
    n_jobs: int = 1
    depth_kind: str = "depth"

    def __post_init__(self) -> None:
        def _int(name: str, lo: int, allow_none: bool = False) -> None:
            v = getattr(self, name)
            if v is None and allow_none:
                return
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise InputError(f"mask config: field '{name}' must be an integer >= {lo}, got {v!r}")
            setattr(self, name, int(v))

        _int("grid", 2)
        _int("n_estimators", 1)
        _int("max_depth", 1, allow_none=True)
        _int("min_samples_leaf", 1)
        _int("cells_per_box", 1, allow_none=True)
        _int("jitter", 0)
        _int("seed", 0)
        _int("n_jobs", 1)
        for name, lo, hi in (("jitter_iou", 0.0, 1.0), ("threshold", 0.0, 1.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo < float(v) <= hi:
                raise InputError(f"mask config: field '{name}' must be a number in ({lo}, {hi}], got {v!r}")
            setattr(self, name, float(v))
        if isinstance(self.features, str):
            self.features = tuple(s.strip() for s in self.features.split(",") if s.strip())
        feats = tuple(self.features)
        bad = [f for f in feats if f not in FEATURES]
        if bad or not feats or len(set(feats)) != len(feats):
            raise InputError(
                f"mask config: field 'features' must be distinct names among {', '.join(FEATURES)}, "
                f"got {list(feats)!r}"
            )
        self.features = feats
        if self.depth_kind not in ("depth", "sensor_depth"):
            raise InputError(
                f"mask config: field 'depth_kind' must be 'depth' or 'sensor_depth', got {self.depth_kind!r}"
            )
        mf = self.max_features
        if not (
            mf in ("sqrt", "log2")
            or (isinstance(mf, float) and 0 < mf <= 1)
            or (isinstance(mf, int) and not isinstance(mf, bool) and mf >= 1)
        ):
            raise InputError(
                f"mask config: field 'max_features' must be 'sqrt', 'log2', a fraction in (0, 1] or an "
                f"integer >= 1, got {mf!r}"
            )

    def to_dict(self) -> dict:
        d = asdict(self)
        d["features"] = list(self.features)
        return d


# --------------------------------------------------------------------------------------------
# features


@dataclass
class _FrameImages:
    """The per-pixel channels of one frame, stacked once so each box needs a single resize."""

    stack: np.ndarray  # (H, W, C) float32: hha(3), depth * valid, valid, [rgb(3)]
    depth: np.ndarray
    valid: np.ndarray
    height: np.ndarray  # metres above the floor (HHA G / 100)


def _frame_images(frame, config: MaskConfig) -> _FrameImages:
    hha = frame.hha().astype(np.float32)
    depth = (frame.sensor_depth() if config.depth_kind == "sensor_depth" else frame.depth()).astype(
        np.float32
    )
    valid = (depth > 0).astype(np.float32)
    chans = [hha, (depth * valid)[..., None], valid[..., None]]
    if "rgb" in config.features:
        if not frame.has("rgb"):
            raise InputError(
                f"{frame.path('rgb')}: feature 'rgb' is in the mask config but this frame has no rgb.png"
            )
        chans.append(frame.rgb().astype(np.float32))
    return _FrameImages(np.concatenate(chans, axis=2), depth, valid > 0, hha[..., 1] / 100.0)


def _clip_box(box: np.ndarray, width: int, height: int) -> tuple[int, int, int, int] | None:
    """Integer pixel bounds of a box inside the image (end exclusive); None when nothing is left."""
    x1 = int(np.floor(max(0.0, box[0])))
    y1 = int(np.floor(max(0.0, box[1])))
    x2 = int(np.ceil(min(float(width), box[2])))
    y2 = int(np.ceil(min(float(height), box[3])))
    if x2 <= x1 or y2 <= y1:
        return None
    return x1, y1, x2, y2


def _cells(img: np.ndarray, bounds: tuple[int, int, int, int], grid: int) -> np.ndarray:
    import cv2

    x1, y1, x2, y2 = bounds
    crop = img[y1:y2, x1:x2]
    if crop.ndim == 2:
        return cv2.resize(np.ascontiguousarray(crop), (grid, grid), interpolation=cv2.INTER_AREA)
    # cv2's INTER_AREA takes at most 4 channels when a box is enlarged along one side and shrunk
    # along the other, so resize in groups of 4; cv2 drops a trailing channel axis of size 1
    parts = [
        cv2.resize(
            np.ascontiguousarray(crop[..., c : c + 4]), (grid, grid), interpolation=cv2.INTER_AREA
        ).reshape(grid, grid, -1)
        for c in range(0, crop.shape[2], 4)
    ]
    return np.concatenate(parts, axis=2)


def _raw_features(images: _FrameImages, bounds, config: MaskConfig) -> np.ndarray:
    """(grid * grid, F_raw) features of one box that do not depend on training (no prior/category)."""
    g = config.grid
    x1, y1, x2, y2 = bounds
    c = _cells(images.stack, bounds, g)
    cols = []
    if "position" in config.features:
        v, u = np.meshgrid((np.arange(g) + 0.5) / g, (np.arange(g) + 0.5) / g, indexing="ij")
        cols += [u, v]
    if "hha" in config.features:
        cols += [c[..., 0], c[..., 1], c[..., 2]]
    vbox = images.valid[y1:y2, x1:x2]
    if "depth" in config.features:
        frac = c[..., 4]
        med = float(np.median(images.depth[y1:y2, x1:x2][vbox])) if vbox.any() else 0.0
        rel = np.where(frac > 1e-6, c[..., 3] / np.maximum(frac, 1e-6) - med, 0.0)
        cols += [rel, frac]
    if "height" in config.features:
        hbox = images.height[y1:y2, x1:x2]
        sample = hbox[vbox] if vbox.any() else hbox.ravel()
        bottom = float(np.percentile(sample, _BOTTOM_PERCENTILE))
        cols.append(c[..., 1] / 100.0 - bottom)
    if "rgb" in config.features:
        cols += [c[..., 5], c[..., 6], c[..., 7]]
    if not cols:
        return np.zeros((g * g, 0), np.float32)
    return np.stack([np.asarray(a, np.float32).ravel() for a in cols], axis=1)


def _jittered(box: np.ndarray, n: int, min_iou: float, rng: np.random.Generator) -> list[np.ndarray]:
    """``n`` copies of ``box`` with each side moved by up to 25% of the box size, IoU >= min_iou."""
    w, h = box[2] - box[0], box[3] - box[1]
    scale = np.array([w, h, w, h]) * 0.25
    out = []
    for _ in range(n):
        for _ in range(100):
            cand = box + rng.uniform(-1.0, 1.0, 4) * scale
            if (
                cand[2] - cand[0] >= 1
                and cand[3] - cand[1] >= 1
                and box_iou(cand[None], box[None])[0, 0] >= min_iou
            ):
                out.append(cand)
                break
    return out


# --------------------------------------------------------------------------------------------
# the model


@dataclass
class MaskForest:
    """A trained mask forest: the sklearn forest, the class priors and the configuration.

    Attributes
    ----------
    config : MaskConfig
    forest : sklearn.ensemble.RandomForestClassifier
    categories : list of int
        The COCO category ids seen in training (the one-hot order).
    priors : dict int -> (grid, grid) float32
        Mean training mask per category; ``global_prior`` for categories not seen.
    stats : dict
        Training figures (boxes, cells, seconds).
    """

    config: MaskConfig
    forest: object
    categories: list[int]
    priors: dict[int, np.ndarray]
    global_prior: np.ndarray
    stats: dict = field(default_factory=dict)

    def prior(self, label: int) -> np.ndarray:
        return self.priors.get(int(label), self.global_prior)

    def _features(self, raw: np.ndarray, label: int) -> np.ndarray:
        cols = [raw]
        n = raw.shape[0]
        if "prior" in self.config.features:
            cols.append(self.prior(label).reshape(n, 1))
        if "category" in self.config.features:
            onehot = np.zeros((n, len(self.categories)), np.float32)
            if int(label) in self.categories:
                onehot[:, self.categories.index(int(label))] = 1.0
            cols.append(onehot)
        return np.concatenate(cols, axis=1).astype(np.float32)

    @staticmethod
    def _check_boxes(boxes, labels, where: str) -> tuple[np.ndarray, np.ndarray]:
        b = np.asarray(boxes, dtype=np.float64)
        if b.ndim != 2 or b.shape[1] != 4 or not np.all(np.isfinite(b)):
            raise InputError(
                f"{where}: boxes must be a finite (N, 4) x1, y1, x2, y2 array, got shape {b.shape}"
            )
        lab = np.asarray(labels)
        if lab.shape != (len(b),) or (len(lab) and not np.issubdtype(lab.dtype, np.integer)):
            raise InputError(
                f"{where}: labels must be (N,) integer category ids for {len(b)} boxes, got {lab!r}"
            )
        return b, lab.astype(np.int64)

    def _paste(self, probs_by_box, bounds_list, height: int, width: int) -> np.ndarray:
        import cv2

        out = np.zeros((len(bounds_list), height, width), dtype=bool)
        for k, (p, bounds) in enumerate(zip(probs_by_box, bounds_list, strict=True)):
            if bounds is None:
                continue
            x1, y1, x2, y2 = bounds
            up = cv2.resize(p.astype(np.float32), (x2 - x1, y2 - y1), interpolation=cv2.INTER_LINEAR)
            out[k, y1:y2, x1:x2] = up.reshape(y2 - y1, x2 - x1) >= self.config.threshold
        return out

    def predict_proba(self, frame, boxes, labels) -> list[np.ndarray | None]:
        """Cell probabilities ``(grid, grid)`` of figure per box (None for a box outside the image).

        Parameters
        ----------
        frame : FrameRecord
            The frame the boxes are on (its HHA and depth are read).
        boxes : (N, 4) array
            ``x1, y1, x2, y2`` boxes, end exclusive; parts outside the image are cut off.
        labels : (N,) int array
            COCO category ids.

        Returns
        -------
        list of (grid, grid) float32 arrays or None
        """
        b, lab = self._check_boxes(boxes, labels, f"frame {getattr(frame, 'name', '?')}")
        g = self.config.grid
        bounds = [_clip_box(box, frame.width, frame.height) for box in b]
        if not any(bd is not None for bd in bounds):
            return [None] * len(b)
        images = _frame_images(frame, self.config)
        feats = [
            self._features(_raw_features(images, bd, self.config), la)
            for bd, la in zip(bounds, lab, strict=True)
            if bd is not None
        ]
        # one predict call per frame: the forest's per-call overhead dominates for small grids
        pos = list(self.forest.classes_).index(1) if 1 in self.forest.classes_ else None
        if pos is None:
            probs = np.zeros(len(feats) * g * g, np.float32)
        else:
            probs = self.forest.predict_proba(np.concatenate(feats))[:, pos].astype(np.float32)
        probs = probs.reshape(-1, g, g)
        out, it = [], iter(probs)
        for bd in bounds:
            out.append(None if bd is None else next(it))
        return out

    def predict(self, frame, boxes, labels) -> np.ndarray:
        """Instance masks of ``boxes`` on ``frame``.

        Parameters
        ----------
        frame : FrameRecord
        boxes : (N, 4) array
            ``x1, y1, x2, y2`` (end exclusive).
        labels : (N,) int array
            COCO category ids (a category not seen in training gets the all-category prior).

        Returns
        -------
        (N, H, W) bool
            The cell probabilities upsampled to each box (bilinear), thresholded at
            ``config.threshold``, pasted into an image-sized mask; nothing outside the box.
        """
        b, _ = self._check_boxes(boxes, labels, f"frame {getattr(frame, 'name', '?')}")
        probs = self.predict_proba(frame, b, labels)
        bounds = [_clip_box(box, frame.width, frame.height) for box in b]
        return self._paste(probs, bounds, frame.height, frame.width)

    def predict_prior(self, frame, boxes, labels) -> np.ndarray:
        """The baseline of the class prior alone: each box's category mean mask, upsampled and
        thresholded as :meth:`predict` does. Same parameters and result."""
        b, lab = self._check_boxes(boxes, labels, f"frame {getattr(frame, 'name', '?')}")
        bounds = [_clip_box(box, frame.width, frame.height) for box in b]
        return self._paste([self.prior(la) for la in lab], bounds, frame.height, frame.width)

    def save(self, path: str | Path) -> Path:
        """Pickle the model atomically (a reader never sees half a file).

        Parameters
        ----------
        path : str or Path

        Returns
        -------
        Path
        """
        import sklearn

        from ..imageio import atomic_write_bytes

        payload = {
            "format": FORMAT,
            "version": VERSION,
            "sklearn": sklearn.__version__,
            "config": self.config.to_dict(),
            "forest": self.forest,
            "categories": list(self.categories),
            "priors": {int(k): np.asarray(v) for k, v in self.priors.items()},
            "global_prior": np.asarray(self.global_prior),
            "stats": dict(self.stats),
        }
        return atomic_write_bytes(path, pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL))

    @classmethod
    def load(cls, path: str | Path) -> MaskForest:
        """Read a model written by :meth:`save`. Pickles run code when loaded: load only your own.

        Parameters
        ----------
        path : str or Path

        Returns
        -------
        MaskForest
        """
        path = Path(path)
        try:
            data = path.read_bytes()
        except FileNotFoundError as exc:
            raise InputError(f"{path}: mask model file does not exist") from exc
        try:
            payload = pickle.loads(data)
        except Exception as exc:  # any unpickling failure means: not our file
            raise InputError(f"{path}: not a mask model written by `synthrgbd masks train` ({exc})") from exc
        if not isinstance(payload, dict) or payload.get("format") != FORMAT:
            raise InputError(f"{path}: field 'format' is not {FORMAT!r}: not a mask model")
        if payload.get("version") != VERSION:
            raise InputError(
                f"{path}: field 'version' is {payload.get('version')!r}, this synthrgbd reads version "
                f"{VERSION}: retrain with `synthrgbd masks train`"
            )
        try:
            cfg = dict(payload["config"])
            cfg["features"] = tuple(cfg["features"])
            return cls(
                MaskConfig(**cfg),
                payload["forest"],
                [int(c) for c in payload["categories"]],
                {int(k): np.asarray(v, np.float32) for k, v in payload["priors"].items()},
                np.asarray(payload["global_prior"], np.float32),
                dict(payload.get("stats", {})),
            )
        except (KeyError, TypeError) as exc:
            raise InputError(f"{path}: mask model is missing field {exc}") from exc


def fit_mask_forest(frames: Sequence, config: MaskConfig | None = None, progress: bool = False) -> MaskForest:
    """Train the mask forest on the ground-truth instances of ``frames``.

    Parameters
    ----------
    frames : sequence of FrameRecord
        Training frames (their HHA, depth and instance masks are read); crowd instances are skipped.
    config : MaskConfig, optional
        Defaults to ``MaskConfig()``.
    progress : bool
        Show a tqdm bar over the frames.

    Returns
    -------
    MaskForest
    """
    import time

    from sklearn.ensemble import RandomForestClassifier
    from tqdm import tqdm

    config = config or MaskConfig()
    t0 = time.perf_counter()
    g = config.grid
    rng = np.random.default_rng(config.seed)
    raws, targets, fracs, labels = [], [], [], []
    n_gt = 0
    for frame in tqdm(list(frames), desc="mask features", unit="img", disable=not progress):
        keep = [k for k in range(len(frame.labels)) if not frame.crowd[k]]
        if not keep:
            continue
        images = _frame_images(frame, config)
        masks = frame.masks().astype(np.float32)
        for k in keep:
            gt_box = np.asarray(frame.boxes[k], np.float64)
            if gt_box[2] - gt_box[0] < 1 or gt_box[3] - gt_box[1] < 1:
                continue
            n_gt += 1
            for box in [gt_box, *_jittered(gt_box, config.jitter, config.jitter_iou, rng)]:
                bounds = _clip_box(box, frame.width, frame.height)
                if bounds is None:
                    continue
                frac = _cells(masks[k], bounds, g)  # share of each cell covered by the instance
                raws.append(_raw_features(images, bounds, config))
                fracs.append(frac)
                targets.append((frac.ravel() >= 0.5).astype(np.int8))
                labels.append(int(frame.labels[k]))
    if not raws:
        raise InputError(
            "no non-crowd ground-truth instance in the training frames: nothing to learn masks from"
        )
    lab = np.array(labels)
    categories = sorted(set(labels))
    priors = {
        c: np.mean([f for f, la in zip(fracs, labels, strict=True) if la == c], axis=0).astype(np.float32)
        for c in categories
    }
    global_prior = np.mean(fracs, axis=0).astype(np.float32)
    model = MaskForest(config, None, categories, priors, global_prior)
    X, y = [], []
    for raw, t, la in zip(raws, targets, lab, strict=True):
        f = model._features(raw, la)
        if config.cells_per_box is not None and config.cells_per_box < g * g:
            pick = np.sort(rng.choice(g * g, config.cells_per_box, replace=False))
            f, t = f[pick], t[pick]
        X.append(f)
        y.append(t)
    X, y = np.concatenate(X), np.concatenate(y)
    forest = RandomForestClassifier(
        n_estimators=config.n_estimators,
        max_depth=config.max_depth,
        min_samples_leaf=config.min_samples_leaf,
        max_features=config.max_features,
        random_state=config.seed,
        n_jobs=config.n_jobs,
    )
    forest.fit(X, y)
    model.forest = forest
    model.stats = {
        "frames": len(frames),
        "gt_boxes": n_gt,
        "training_boxes": len(raws),
        "cells": int(len(y)),
        "figure_fraction": float(y.mean()),
        "seconds": time.perf_counter() - t0,
    }
    return model


# --------------------------------------------------------------------------------------------
# COCO helpers


def mask_to_rle(mask: np.ndarray) -> dict:
    """COCO RLE ``{"size": [H, W], "counts": str}`` of a bool (H, W) mask (JSON-ready)."""
    return encode_rle(np.asarray(mask, dtype=bool))


def segment_detections(
    model: MaskForest,
    frames: Sequence,
    detections: list[dict],
    source: str = "<detections>",
    progress: bool = False,
) -> list[dict]:
    """Copies of COCO ``detections`` with a ``segmentation`` (COCO RLE) from each box and category.

    Parameters
    ----------
    model : MaskForest
    frames : sequence of FrameRecord
        The frames the detections may lie on (by ``image_id``).
    detections : list of dict
        COCO results ``{"image_id", "category_id", "bbox": [x, y, w, h], "score"}``.
    source : str
        Name of the detections file, for error messages.
    progress : bool
        Show a tqdm bar over the images.

    Returns
    -------
    list of dict
        The detections in their order, each with ``segmentation`` added.
    """
    from tqdm import tqdm

    from .evaluate import _check_box

    by_id = {f.image_id: f for f in frames}
    per_image: dict[int, list[int]] = {}
    boxes = []
    for k, d in enumerate(detections):
        where = f"{source}: [{k}]"
        if not isinstance(d, dict):
            raise InputError(f"{where}: expected an object with image_id, category_id, bbox, score")
        for key in ("image_id", "category_id", "bbox"):
            if key not in d:
                raise InputError(f"{where}: field '{key}' is missing")
        try:
            iid, cid = int(d["image_id"]), int(d["category_id"])
        except (TypeError, ValueError) as exc:
            raise InputError(f"{where}: fields 'image_id' and 'category_id' must be integers") from exc
        if iid not in by_id:
            raise InputError(f"{where}: field 'image_id' {iid} is not an image of the chosen frames")
        x, y, w, h = _check_box(d["bbox"], where)
        boxes.append((x, y, x + w, y + h, cid))
        per_image.setdefault(iid, []).append(k)
    out = [dict(d) for d in detections]
    for iid, idx in tqdm(per_image.items(), desc="masks", unit="img", disable=not progress):
        frame = by_id[iid]
        b = np.array([boxes[k][:4] for k in idx], np.float64)
        lab = np.array([boxes[k][4] for k in idx], np.int64)
        masks = model.predict(frame, b, lab)
        for k, m in zip(idx, masks, strict=True):
            out[k]["segmentation"] = mask_to_rle(m)
    return out
