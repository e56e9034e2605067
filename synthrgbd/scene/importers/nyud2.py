"""The NYUD2 labeled set (``nyu_depth_v2_labeled.mat``) -> a *real* training set in the toolkit's layout.

The file is MATLAB v7.3 (HDF5, read with h5py), so every array is stored transposed: MATLAB's
``images`` (480 x 640 x 3 x N) is HDF5 ``(N, 3, 640, 480)``, ``depths`` / ``rawDepths`` / ``labels`` /
``instances`` (480 x 640 x N) are ``(N, 640, 480)``; ``names`` (894 x 1) and ``scenes`` (N x 1) are cell
arrays: datasets of object references to ``uint16`` char arrays under ``#refs#``.

Per frame the importer writes ``depth.png`` (the filled ``depths``), ``sensor_depth.png`` (the raw
Kinect ``rawDepths``, 0 = missing), ``rgb.png``, ``hha.png`` and ``disparity.png`` (from the filled
depth with the raw depth's holes as the missing mask, as the authors did), ``instance.png``,
``class.png`` (NYU-40 via the user's ``classMapping40.mat``) and ``frame.json``; then
``annotations.json`` (COCO) and ``manifest.json`` (``kind: "real"``).

Instances follow the NYU toolbox's ``get_instance_masks.m``: one instance per distinct
(``labels``, ``instances``) pair with a non-zero label. An instance is annotated when its majority
label (over its pixels) names one of the paper's 19 categories, spelled as in the 894-name list
(``garbage bin``, ``night stand``, ...): ``monitor`` and ``garbage bin`` are not NYU-40 classes, so the
category comes from the 894 names, as in Gupta et al.'s ``detectionTasks.m``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...annotate import annotate_instances
from ...camera import Intrinsics
from ...classes import CEILING, DETECTION_CLASSES, FLOOR, WALL
from ...errors import InputError
from ...imageio import depth_to_mm, encode_png
from ...sets import annotation_records, frame_files, frame_record, write_frame, write_index
from ..geometry import InstanceInfo
from ._common import ImportReport, detection_category_894, fail, item_error, progress, safe_id
from ._matlab import h5_cell_strings, is_hdf5, load_mat_v5, mnumeric, read_class_mapping

SPLITS = ("train", "test", "all")

# Gupta et al.'s ECCV 2014 crop of the 640x480 frames (nyu-hooks cropIt.m: I(46:470, 41:600)).
GUPTA_CROP = (40, 45, 560, 425)  # x0, y0, width, height (0-based)

_FIELDS = ("images", "depths", "rawDepths", "labels", "instances")


def read_splits(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """``{"train": ..., "test": ...}`` 1-based labeled-image indices from the official ``splits.mat``."""
    data = load_mat_v5(path, required=("trainNdxs", "testNdxs"))
    out = {}
    for key, name in (("trainNdxs", "train"), ("testNdxs", "test")):
        v = mnumeric(data[key], path, key).ravel()
        if v.size == 0 or (v != np.round(v)).any() or v.min() < 1:
            raise fail(path, key, "expected positive integer (1-based) image indices")
        out[name] = v.astype(np.int64)
    if np.intersect1d(out["train"], out["test"]).size:
        raise fail(path, "trainNdxs/testNdxs", "expected disjoint train and test indices")
    return out


@dataclass
class LabeledFrame:
    """One frame of the labeled set, in image order (H, W)."""

    index: int  # 1-based
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32, filled
    raw_depth: np.ndarray  # (H, W) float32, 0 = missing
    labels: np.ndarray  # (H, W) int, 894-list index, 0 = unlabeled
    instances: np.ndarray  # (H, W) int
    scene: str


class LabeledSet:
    """Lazy reader of ``nyu_depth_v2_labeled.mat`` (v7.3). Use as a context manager.

    Parameters
    ----------
    path : path-like

    Raises
    ------
    InputError
        When the file is missing, not HDF5, lacks a variable or has inconsistent shapes.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        import h5py

        self.path = Path(path)
        if not self.path.is_file():
            raise fail(self.path, "$", "file not found")
        if not is_hdf5(self.path):
            raise fail(self.path, "$", "expected a MATLAB v7.3 (HDF5) file such as nyu_depth_v2_labeled.mat")
        try:
            self.f = h5py.File(self.path, "r")
        except OSError as exc:
            raise fail(self.path, "$", f"not a readable HDF5 file ({exc})") from None
        try:
            self._check()
            self.names = h5_cell_strings(self.f, "names", self.path)
            self.scenes = h5_cell_strings(self.f, "scenes", self.path) if "scenes" in self.f else None
        except InputError:
            self.f.close()
            raise
        except (OSError, KeyError, ValueError) as exc:
            self.f.close()
            raise fail(self.path, "$", f"corrupt file ({type(exc).__name__}: {exc})") from None
        if self.scenes is not None and len(self.scenes) != self.n:
            self.f.close()
            raise fail(
                self.path, "scenes", f"expected {self.n} entries (one per image), got {len(self.scenes)}"
            )

    def _check(self) -> None:
        import h5py

        f, p = self.f, self.path
        for name in _FIELDS:
            if name not in f or not isinstance(f[name], h5py.Dataset):
                raise fail(
                    p, name, f"missing variable; the file holds {sorted(k for k in f if k != '#refs#')}"
                )
        img = f["images"]
        if img.ndim != 4 or img.shape[1] != 3:
            raise fail(
                p, "images", f"expected MATLAB H x W x 3 x N (HDF5 (N, 3, W, H)), got HDF5 shape {img.shape}"
            )
        self.n, _, self.width, self.height = (int(s) for s in img.shape)
        for name in _FIELDS[1:]:
            ds = f[name]
            if ds.shape != (self.n, self.width, self.height):
                raise fail(
                    p,
                    name,
                    f"expected MATLAB {self.height} x {self.width} x {self.n} "
                    f"(HDF5 {(self.n, self.width, self.height)}), got HDF5 shape {ds.shape}",
                )
        if img.dtype != np.uint8:
            raise fail(p, "images", f"expected uint8, got {img.dtype}")

    def __enter__(self) -> LabeledSet:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.f.close()

    def __len__(self) -> int:
        return self.n

    def frame(self, index: int) -> LabeledFrame:
        """Frame ``index`` (1-based). Raises :class:`InputError` for unreadable or invalid data."""
        if not 1 <= index <= self.n:
            raise fail(self.path, "images", f"image index {index} out of range 1..{self.n}")
        i = index - 1
        try:
            rgb = np.ascontiguousarray(self.f["images"][i].transpose(2, 1, 0))
            depth = np.ascontiguousarray(self.f["depths"][i].T, dtype=np.float32)
            raw = np.ascontiguousarray(self.f["rawDepths"][i].T, dtype=np.float32)
            labels = np.ascontiguousarray(self.f["labels"][i].T).astype(np.int64)
            inst = np.ascontiguousarray(self.f["instances"][i].T).astype(np.int64)
        except (OSError, ValueError, KeyError) as exc:
            raise fail(
                self.path, f"image {index}", f"cannot read the arrays ({type(exc).__name__}: {exc})"
            ) from None
        for name, a in (("depths", depth), ("rawDepths", raw)):
            bad = ~np.isfinite(a) | (a < 0)
            if bad.any():
                raise fail(
                    self.path,
                    f"{name}(:,:,{index})",
                    f"expected finite depths >= 0 in metres, {int(bad.sum())} pixels are not",
                )
        if labels.min() < 0 or labels.max() > len(self.names):
            raise fail(
                self.path,
                f"labels(:,:,{index})",
                f"expected label indices 0..{len(self.names)} (into names), "
                f"got {labels.min()}..{labels.max()}",
            )
        if inst.min() < 0:
            raise fail(self.path, f"instances(:,:,{index})", "expected instance numbers >= 0")
        scene = self.scenes[i] if self.scenes is not None else f"nyud2_{index:04d}"
        return LabeledFrame(index, rgb, depth, raw, labels, inst, scene)


def instance_table(labels: np.ndarray, instances: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Instances as in the NYU toolbox's get_instance_masks.m.

    Parameters
    ----------
    labels, instances : (H, W) int

    Returns
    -------
    instance_map : (H, W) int32
        1..M, 0 where the label is 0.
    label_of : (M,) int64
        The label of each instance (the only one its pixels carry, hence their majority).
    number_of : (M,) int64
        The instance number within its label.
    """
    labels = np.asarray(labels, dtype=np.int64)
    instances = np.asarray(instances, dtype=np.int64)
    base = int(instances.max(initial=0)) + 1
    # dense (label, number) keys: a bincount finds the pairs in one pass, in unique(..., 'rows') order
    key = np.where(labels > 0, labels * base + instances, 0)
    present = np.bincount(key.ravel(), minlength=int(labels.max(initial=0) + 1) * base) > 0
    present[0] = False
    uniq = np.flatnonzero(present)
    lut = np.zeros(len(present), dtype=np.int32)
    lut[uniq] = np.arange(1, len(uniq) + 1, dtype=np.int32)
    imap = lut[key]
    # an instance is one (label, number) pair, so its pixels all carry its label: that label is the
    # majority label the paper's rule asks for
    return imap, (uniq // base).astype(np.int64), (uniq % base).astype(np.int64)


def nyud2_frame_files(
    fr: LabeledFrame,
    names: list[str],
    mapping: dict[str, int],
    K: Intrinsics,
    split: str,
    crop: bool,
    source: str,
) -> tuple[dict[str, bytes], dict]:
    """The files of one frame (name -> PNG / JSON bytes) and its frame.json dict."""
    from ...hha import encode_disparity, encode_hha

    rgb, depth, raw, labels, inst = fr.rgb, fr.depth, fr.raw_depth, fr.labels, fr.instances
    if crop:
        x0, y0, w, h = GUPTA_CROP
        sl = (slice(y0, y0 + h), slice(x0, x0 + w))
        rgb, depth, raw, labels, inst = rgb[sl], depth[sl], raw[sl], labels[sl], inst[sl]
    lut40 = np.zeros(len(names) + 1, dtype=np.int64)
    for i, n in enumerate(names):
        lut40[i + 1] = mapping[n.strip().lower()]
    imap, label_of, number_of = instance_table(labels, inst)
    infos = []
    for k, (lab, num) in enumerate(zip(label_of, number_of, strict=True), start=1):
        name = names[lab - 1]
        nyu40 = int(lut40[lab])
        kind = "layout" if nyu40 in (WALL, FLOOR, CEILING) else "object"
        infos.append(
            InstanceInfo(k, f"{safe_id(name)}_{int(num)}", name, nyu40, detection_category_894(name), kind)
        )
    missing = ~(raw > 0)
    images = {
        "depth.png": encode_png(depth_to_mm(depth)),
        "sensor_depth.png": encode_png(depth_to_mm(np.where(missing, 0.0, raw))),
        "rgb.png": encode_png(rgb),
        "hha.png": encode_png(encode_hha(depth, K, missing)),
        "disparity.png": encode_png(encode_disparity(depth, K, missing)),
        "instance.png": encode_png(imap.astype(np.uint16)),
        "class.png": encode_png(lut40[labels].astype(np.uint16)),
    }
    # real ground truth: every visible instance of a detection category, no minimum area
    anns = annotation_records(annotate_instances(imap, infos, min_area=1))
    meta = {
        "frame": frame_name(fr.index),
        "scene_id": fr.scene,
        "view_index": int(fr.index),
        "split": split,
        "width": K.width,
        "height": K.height,
        "K": K.K.tolist(),
        "pose": None,
        "sensor": {
            "name": "real",
            "params": {"dataset": "nyud2", "depth": "depths (filled)", "sensor_depth": "rawDepths"},
        },
        "source": source,
        "crop": list(GUPTA_CROP) if crop else None,
        "instances": [i.to_dict() for i in infos],
        "annotations": anns,
    }
    return frame_files(images, meta), frame_record(images, meta)


def frame_name(index: int) -> str:
    """``nyud2_NNNN`` for the 1-based labeled index."""
    return f"nyud2_{int(index):04d}"


def import_nyud2(
    source: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    splits: str | os.PathLike,
    mapping: str | os.PathLike,
    split: str = "train",
    indices: list[int] | None = None,
    limit: int | None = None,
    crop: bool = False,
    show_progress: bool = False,
) -> ImportReport:
    """Convert (a split of) the NYUD2 labeled set into a real training set.

    Parameters
    ----------
    source : path-like
        ``nyu_depth_v2_labeled.mat`` (MATLAB v7.3).
    out_dir : path-like
        The set folder (``manifest.json``, ``annotations.json``, ``frames/``, ``import_report.json``).
    splits : path-like
        The official ``splits.mat`` (``trainNdxs``, ``testNdxs``, 1-based).
    mapping : path-like
        ``classMapping40.mat`` (``allClassName``, ``mapClass``: 894 -> 40).
    split : {"train", "test", "all"}
        Which images to convert (``all``: both, each frame keeps its own split).
    indices : list of int, optional
        1-based image indices to convert instead of the whole split (their split still comes from
        ``splits``; an index in neither split is ``train``).
    limit : int, optional
        Convert at most this many images.
    crop : bool
        Apply Gupta et al.'s 560x425 crop (the border the Kinect does not see), shifting K.
    show_progress : bool

    Returns
    -------
    ImportReport
        A frame that cannot be read or converted is skipped with its reason; the batch goes on.
    """
    if split not in SPLITS:
        raise InputError(f"unknown split {split!r}: expected one of {', '.join(SPLITS)}")
    split_idx = read_splits(splits)
    map40 = read_class_mapping(mapping)
    out = Path(out_dir)
    report = ImportReport("nyud2", str(source), str(out))
    with LabeledSet(source) as ds:
        unknown = sorted({n for n in ds.names if n.strip().lower() not in map40})
        if unknown:
            raise fail(
                mapping,
                "allClassName",
                f"expected every name of {ds.path} 'names' to be mapped; "
                f"missing {unknown[:10]}{' ...' if len(unknown) > 10 else ''}",
            )
        split_of = {int(i): "test" for i in split_idx["test"]}
        split_of.update({int(i): "train" for i in split_idx["train"]})
        if indices is not None:
            todo = [int(i) for i in indices]
        elif split == "all":
            todo = sorted(split_of)
        else:
            todo = sorted(int(i) for i in split_idx[split])
        if limit is not None:
            todo = todo[:limit]
        K = Intrinsics()
        if (ds.width, ds.height) != (K.width, K.height):
            K = K.scaled(ds.width, ds.height)
        if crop:
            K = K.crop(*GUPTA_CROP)
        frames_dir = out / "frames"
        frames_dir.mkdir(parents=True, exist_ok=True)
        written: list[dict] = []
        for idx in progress(todo, len(todo), "nyud2", show_progress):
            item = f"{ds.path}:image {idx}"
            try:
                if not 1 <= idx <= ds.n:
                    raise fail(splits, "index", f"image index {idx} is out of range 1..{ds.n} of {ds.path}")
                fr = ds.frame(idx)
                fsplit = split_of.get(idx, "train")
                files, meta = nyud2_frame_files(fr, ds.names, map40, K, fsplit, crop, str(ds.path))
            except (ValueError, OSError) as exc:  # InputError is a ValueError
                report.skip(item, str(item_error(item, exc)))
                continue
            name = meta["frame"]
            anns = meta["annotations"]
            write_frame(frames_dir, name, files)
            written.append(meta)
            report.converted.append(
                {
                    "id": name,
                    "source": item,
                    "path": str(frames_dir / name),
                    "annotations": len(anns),
                    "split": fsplit,
                }
            )
            for a in anns:
                report.count("annotations per category", DETECTION_CLASSES[a["category_id"] - 1])
    write_index(
        out,
        kind="real",
        description="NYUD2 labeled set imported by synthrgbd",
        info={"source": str(source)},
        frames=[(meta, None) for meta in written],
        config={
            "source": "nyud2",
            "mat": str(source),
            "splits": str(splits),
            "mapping": str(mapping),
            "split": split,
            "crop": list(GUPTA_CROP) if crop else None,
            "hha": "filled depth with the raw depth's holes as the missing mask",
        },
        skipped=report.skipped,
    )
    report.write(out)
    return report
