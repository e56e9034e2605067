"""``synthrgbd masks``: train the random-forest instance-mask model, add masks to detections."""

from __future__ import annotations

import argparse

from ._options import add_model_file, add_progress, add_seed, add_workers, deprecated, progress_enabled

NAME = "masks"
HELP = "instance masks from detection boxes (random forest on geocentric features): train, predict"
DESCRIPTION = (
    "The paper's Section 5: each detection box is cut into a grid of cells (50 x 50 by default) that a "
    "random forest labels figure / ground from HHA, relative depth and height, the cell's position and "
    "the class's mean mask. `masks train` fits it on a set's ground-truth instances, `masks predict` adds "
    "a COCO RLE 'segmentation' to every detection; `synthrgbd evaluate --iou-type segm` then gives "
    "region AP."
)


def _split_args(p: argparse.ArgumentParser, default: str) -> None:
    p.add_argument("--set", required=True, help="the set folder (synthrgbd layout)")
    p.add_argument("--split", default=default, help="split to use (train, val, test or all)")
    p.add_argument(
        "--split-file", default=None, help="JSON {train|val|test: [frame names]} overriding splits"
    )
    add_progress(p)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from ..training.masks import DEFAULT_FEATURES, FEATURES, MaskConfig

    d = MaskConfig()
    sub = parser.add_subparsers(
        dest="masks_action", metavar="ACTION", required=True, help="train a model, or add masks to detections"
    )
    fmt = parser.formatter_class
    t = sub.add_parser(
        "train", help="fit the mask forest on a set's ground-truth instances", formatter_class=fmt
    )
    _split_args(t, "train")
    t.add_argument("--out", required=True, help="model file to write (pickle)")
    t.add_argument("--grid", type=int, default=d.grid, help="cells per box side")
    t.add_argument("--trees", type=int, default=d.n_estimators, help="trees in the forest")
    t.add_argument("--max-depth", type=int, default=d.max_depth, help="tree depth limit (0 = none)")
    t.add_argument(
        "--min-samples-leaf", type=int, default=d.min_samples_leaf, help="cells per leaf, at least"
    )
    t.add_argument(
        "--cells-per-box", type=int, default=d.cells_per_box, help="training cells drawn per box (0 = all)"
    )
    t.add_argument("--jitter", type=int, default=d.jitter, help="jittered copies per ground-truth box")
    t.add_argument("--jitter-iou", type=float, default=d.jitter_iou, help="least IoU of a jittered copy")
    t.add_argument("--threshold", type=float, default=d.threshold, help="cell probability for figure")
    t.add_argument(
        "--features",
        default=",".join(DEFAULT_FEATURES),
        help=f"comma-separated, among {', '.join(FEATURES)}",
    )
    t.add_argument(
        "--depth-kind",
        choices=("depth", "sensor_depth"),
        default=d.depth_kind,
        help="depth image for the depth features",
    )
    add_seed(t, default=d.seed, what="the jitter, cell draw and forest")
    add_workers(t, default=d.n_jobs, what="forest threads")
    deprecated(t, "--jobs", "--workers", dest="workers", type=int)
    p = sub.add_parser(
        "predict", help="add a COCO RLE 'segmentation' to every detection", formatter_class=fmt
    )
    add_model_file(p, "model file written by `synthrgbd masks train`")
    _split_args(p, "test")
    p.add_argument("--detections", required=True, help="COCO results JSON (as `synthrgbd detect` writes)")
    p.add_argument("--out", required=True, help="detections with 'segmentation' to write (COCO results JSON)")


def _frames(args):
    from ..errors import InputError
    from ..sets import RGBDSet

    s = RGBDSet(args.set, args.split_file)
    frames = s.frames if args.split == "all" else s.split(args.split)
    if not frames:
        raise InputError(f"{s.root}: no frame in split {args.split!r}")
    return s, frames


def _train(args) -> int:
    from ..training.masks import MaskConfig, fit_mask_forest

    config = MaskConfig(
        grid=args.grid,
        n_estimators=args.trees,
        max_depth=None if args.max_depth == 0 else args.max_depth,
        min_samples_leaf=args.min_samples_leaf,
        cells_per_box=None if args.cells_per_box == 0 else args.cells_per_box,
        jitter=args.jitter,
        jitter_iou=args.jitter_iou,
        threshold=args.threshold,
        features=args.features,
        depth_kind=args.depth_kind,
        seed=args.seed,
        n_jobs=args.workers,
    )
    _, frames = _frames(args)
    model = fit_mask_forest(frames, config, progress=progress_enabled(args))
    model.save(args.out)
    st = model.stats
    print(
        f"trained on {st['gt_boxes']} instances ({st['training_boxes']} boxes with jitter, "
        f"{st['cells']} cells) of {st['frames']} images in {st['seconds']:.1f} s; wrote {args.out}"
    )
    return 0


def _predict(args) -> int:
    from pathlib import Path

    from ..errors import InputError
    from ..imageio import read_json
    from ..training._io import atomic_write_json
    from ..training.masks import MaskForest, segment_detections

    model = MaskForest.load(args.model)
    s, frames = _frames(args)
    path = Path(args.detections)
    dets = read_json(path, "detections file (COCO results JSON)")
    if isinstance(dets, dict) and isinstance(dets.get("annotations"), list):
        dets = dets["annotations"]
    if not isinstance(dets, list):
        raise InputError(f"{path}: expected a list of COCO results (image_id, category_id, bbox, score)")
    ids = {f.image_id for f in frames}
    for k, d in enumerate(dets):
        if isinstance(d, dict) and "image_id" in d and d["image_id"] not in ids:
            raise InputError(
                f"{path}: [{k}] field 'image_id' {d['image_id']!r} is not an image of split {args.split!r} "
                f"of {s.root} (use --split all or the detections' split)"
            )
    out = segment_detections(model, frames, dets, source=str(path), progress=progress_enabled(args))
    atomic_write_json(args.out, out)
    print(
        f"wrote {len(out)} detections with masks on {len({d['image_id'] for d in out})} images to {args.out}"
    )
    return 0


def run(args: argparse.Namespace) -> int:
    return _train(args) if args.masks_action == "train" else _predict(args)
