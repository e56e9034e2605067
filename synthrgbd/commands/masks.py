"""``synthrgbd masks``: train instance-mask forests, add masks to detections, compare with baselines."""

from __future__ import annotations

import argparse

from ._options import (
    add_model_file,
    add_progress,
    add_seed,
    add_set,
    add_workers,
    deprecated,
    progress_enabled,
)

NAME = "masks"
HELP = "instance masks from detection boxes (random forest on RGB-D superpixels or a grid)"
DESCRIPTION = (
    "The paper's Section 5: a random forest labels the RGB-D superpixels inside each detection box "
    "(--method superpixels, the default) or the cells of a grid over it (--method grid) figure / ground "
    "from HHA, relative depth and height, normals, position and the class's mean mask. `masks train` "
    "fits it on the ground-truth instances of a set (plus --ratio N x synthetic frames of --synthetic), "
    "`masks predict` adds a COCO RLE 'segmentation' to every detection, `masks compare` gives region AP "
    "and mask IoU per class for models side by side with the filled-box and class-prior baselines."
)


def _split_args(p: argparse.ArgumentParser, default: str) -> None:
    add_set(p, default, "the (real) set folder, synthrgbd layout")
    p.add_argument(
        "--cache",
        default=None,
        help="superpixel cache folder (default: none; entries keyed by frame content)",
    )
    add_progress(p)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from ..training.masks import DEFAULT_METHOD, FEATURES, METHODS, MaskConfig
    from ..training.superpixels import ALGORITHMS, SuperpixelConfig

    d = MaskConfig()
    sp = SuperpixelConfig()
    sub = parser.add_subparsers(
        dest="masks_action", metavar="ACTION", required=True, help="train a model, add masks, compare"
    )
    fmt = parser.formatter_class
    t = sub.add_parser(
        "train", help="fit the mask forest on a set's ground-truth instances", formatter_class=fmt
    )
    _split_args(t, "train")
    t.add_argument("--synthetic", default=None, help="a generated set: the pool of synthetic frames")
    t.add_argument(
        "--ratio", type=float, default=0.0, help="synthetic frames per real training frame (0 = the set only)"
    )
    t.add_argument("--out", required=True, help="model file to write (.npz: JSON header + arrays, no pickle)")
    t.add_argument(
        "--method", choices=METHODS, default=DEFAULT_METHOD, help="regions: superpixels or grid cells"
    )
    t.add_argument("--grid", type=int, default=d.grid, help="grid method: cells per box side")
    t.add_argument("--sp-algorithm", choices=ALGORITHMS, default=sp.algorithm, help="superpixel algorithm")
    t.add_argument("--sp-scale", type=float, default=sp.scale, help="felzenszwalb scale (larger: bigger)")
    t.add_argument(
        "--sp-min-size", type=int, default=sp.min_size, help="felzenszwalb smallest segment at 640x480"
    )
    t.add_argument("--sp-segments", type=int, default=sp.n_segments, help="slic segments at 640x480")
    t.add_argument(
        "--sp-edge-weight",
        type=float,
        default=sp.edge_weight,
        help="weight of the depth-edge channel (the far side of depth steps; 0 = none)",
    )
    t.add_argument(
        "--sp-edge-step",
        type=float,
        default=sp.edge_step,
        help="relative depth step at which the edge channel is at full strength",
    )
    t.add_argument(
        "--sp-cells", type=int, default=d.sp_cells, help="cut superpixels by an N x N grid of the box"
    )
    t.add_argument(
        "--smoothing",
        type=float,
        default=d.smoothing,
        help="weight of the neighbouring regions' mean, [0, 1)",
    )
    t.add_argument(
        "--per-category",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="one forest per category with enough training instances, the others sharing one "
        "(default: on for superpixels, off for the grid)",
    )
    t.add_argument(
        "--min-category-boxes",
        type=int,
        default=d.min_category_boxes,
        help="instances for a category's forest",
    )
    t.add_argument("--trees", type=int, default=d.n_estimators, help="trees in the forest")
    t.add_argument("--max-depth", type=int, default=d.max_depth, help="tree depth limit (0 = none)")
    t.add_argument(
        "--min-samples-leaf", type=int, default=d.min_samples_leaf, help="samples per leaf, at least"
    )
    t.add_argument(
        "--cells-per-box",
        type=int,
        default=d.cells_per_box,
        help="grid: training cells drawn per box (0 = all)",
    )
    t.add_argument("--jitter", type=int, default=d.jitter, help="jittered copies per ground-truth box")
    t.add_argument("--jitter-iou", type=float, default=d.jitter_iou, help="least IoU of a jittered copy")
    t.add_argument("--threshold", type=float, default=d.threshold, help="probability for figure")
    t.add_argument(
        "--features",
        default=None,
        help=f"comma-separated, among {', '.join(FEATURES)} (default: the method's)",
    )
    t.add_argument(
        "--depth-kind",
        choices=("depth", "sensor_depth"),
        default=d.depth_kind,
        help="depth image for the depth features",
    )
    add_seed(t, default=d.seed, what="the jitter, the synthetic draw and the forest")
    add_workers(t, default=d.n_jobs, what="forest threads")
    deprecated(t, "--jobs", "--workers", dest="workers", type=int)
    p = sub.add_parser(
        "predict", help="add a COCO RLE 'segmentation' to every detection", formatter_class=fmt
    )
    add_model_file(p, "model file written by `synthrgbd masks train`")
    _split_args(p, "test")
    p.add_argument("--detections", required=True, help="COCO results JSON (as `synthrgbd detect` writes)")
    p.add_argument("--out", required=True, help="detections with 'segmentation' to write (COCO results JSON)")
    c = sub.add_parser(
        "compare",
        help="region AP and mask IoU per class: models against the filled box and the class prior",
        formatter_class=fmt,
    )
    c.add_argument(
        "models",
        nargs="+",
        metavar="[NAME=]MODEL",
        help="model files written by `synthrgbd masks train`; NAME= names a column (default: its method)",
    )
    _split_args(c, "test")
    c.add_argument(
        "--detections",
        default="gt",
        help="COCO results JSON, or 'gt' (the ground-truth boxes) or 'jitter' (them moved once, IoU >= 0.5)",
    )
    c.add_argument(
        "--segm",
        action="append",
        default=[],
        help="NAME=FILE: COCO results with their own masks (e.g. a Mask R-CNN's), scored beside (repeat)",
    )
    c.add_argument(
        "--iou-thresholds", default="0.5,0.7", help="comma-separated mask IoU thresholds of region AP"
    )
    c.add_argument(
        "--min-gt", type=int, default=1, help="table rows: classes with at least this many instances"
    )
    c.add_argument("--out", default=None, help="folder for compare.json and compare.md")


def _frames(args):
    from ..errors import InputError
    from ..sets import RGBDSet

    s = RGBDSet(args.set, args.split_file)
    frames = s.frames if args.split == "all" else s.split(args.split)
    if not frames:
        raise InputError(f"{s.root}: no frame in split {args.split!r}")
    return s, frames


def _train(args) -> int:
    from ..errors import InputError
    from ..sets import RGBDSet, mix_frames
    from ..training.masks import MaskConfig, fit_mask_forest
    from ..training.superpixels import SuperpixelConfig

    config = MaskConfig(
        method=args.method,
        grid=args.grid,
        superpixel=SuperpixelConfig(
            algorithm=args.sp_algorithm,
            scale=args.sp_scale,
            min_size=args.sp_min_size,
            n_segments=args.sp_segments,
            edge_weight=args.sp_edge_weight,
            edge_step=args.sp_edge_step,
        ),
        sp_cells=args.sp_cells,
        smoothing=args.smoothing,
        per_category=args.per_category,
        min_category_boxes=args.min_category_boxes,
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
    if args.ratio and args.split != "train":
        raise InputError(f"--ratio mixes synthetic frames into the train split; got --split {args.split!r}")
    if args.ratio or args.synthetic:
        real = RGBDSet(args.set, args.split_file)
        frames = mix_frames(real, RGBDSet(args.synthetic) if args.synthetic else None, args.ratio, args.seed)
        n_real = len(real.split("train"))
    else:
        _, frames = _frames(args)
        n_real = len(frames)
    model = fit_mask_forest(frames, config, progress=progress_enabled(args), cache_dir=args.cache)
    model.stats["real_frames"] = n_real
    model.stats["synthetic_frames"] = len(frames) - n_real
    model.save(args.out)
    st = model.stats
    print(
        f"trained the {config.method} mask forest on {st['gt_boxes']} instances "
        f"({st['training_boxes']} boxes with jitter, {st['samples']} samples) of {st['frames']} images "
        f"({n_real} of the set, "
        f"{len(frames) - n_real} synthetic) in {st['seconds']:.1f} s; wrote {args.out}"
    )
    return 0


def _read_detections(path_str: str):
    import json
    from pathlib import Path

    from ..errors import InputError

    path = Path(path_str)
    try:
        dets = json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise InputError(f"{path}: detections file does not exist") from exc
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from exc
    if isinstance(dets, dict) and isinstance(dets.get("annotations"), list):
        dets = dets["annotations"]
    if not isinstance(dets, list):
        raise InputError(f"{path}: expected a list of COCO results (image_id, category_id, bbox, score)")
    return path, dets


def _check_images(dets, frames, path, s, split) -> None:
    from ..errors import InputError

    ids = {f.image_id for f in frames}
    for k, d in enumerate(dets):
        if isinstance(d, dict) and "image_id" in d and d["image_id"] not in ids:
            raise InputError(
                f"{path}: [{k}] field 'image_id' {d['image_id']!r} is not an image of split {split!r} "
                f"of {s.root} (use --split all or the detections' split)"
            )


def _predict(args) -> int:
    from ..training._io import atomic_write_json
    from ..training.masks import MaskForest, segment_detections

    model = MaskForest.load(args.model).use_cache(args.cache)
    s, frames = _frames(args)
    path, dets = _read_detections(args.detections)
    _check_images(dets, frames, path, s, args.split)
    out = segment_detections(model, frames, dets, source=str(path), progress=progress_enabled(args))
    atomic_write_json(args.out, out)
    print(
        f"wrote {len(out)} detections with masks on {len({d['image_id'] for d in out})} images to {args.out}"
    )
    return 0


def _compare(args) -> int:
    from pathlib import Path

    from ..errors import InputError
    from ..imageio import atomic_write_text
    from ..training._io import atomic_write_json
    from ..training.mask_compare import compare_masks, detections_from_gt
    from ..training.masks import MaskForest

    models = {}
    for spec in args.models:
        name, _, path = spec.rpartition("=") if "=" in spec else ("", "", spec)
        m = MaskForest.load(path).use_cache(args.cache)
        name = name or m.method
        if name in models:
            raise InputError(f"{spec}: a second model named {name!r}: name them NAME=PATH")
        models[name] = m
    try:
        thresholds = [float(v) for v in args.iou_thresholds.split(",") if v.strip()]
    except ValueError as exc:
        raise InputError(
            f"--iou-thresholds must be comma-separated numbers, got {args.iou_thresholds!r}"
        ) from exc
    if not thresholds or not all(0 < t <= 1 for t in thresholds):
        raise InputError(f"--iou-thresholds must lie in (0, 1], got {args.iou_thresholds!r}")
    s, frames = _frames(args)
    if args.detections in ("gt", "jitter"):
        dets = detections_from_gt(frames, args.detections)
    else:
        path, dets = _read_detections(args.detections)
        _check_images(dets, frames, path, s, args.split)
    segmented = {}
    for spec in args.segm:
        name, sep, file = spec.partition("=")
        if not sep or not name or not file:
            raise InputError(f"--segm must be NAME=FILE, got {spec!r}")
        segmented[name] = _read_detections(file)[1]
    cmp = compare_masks(
        s.coco, frames, dets, models, thresholds, progress=progress_enabled(args), segmented=segmented
    )
    table = cmp.to_markdown(min_gt=args.min_gt)
    print(table, end="")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_json(out / "compare.json", cmp.to_dict())
        atomic_write_text(out / "compare.md", table)
        print(f"wrote {out / 'compare.json'} and {out / 'compare.md'}")
    return 0


def run(args: argparse.Namespace) -> int:
    return {"train": _train, "predict": _predict, "compare": _compare}[args.masks_action](args)
