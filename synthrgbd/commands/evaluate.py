"""``synthrgbd evaluate``: PASCAL VOC box AP (or region AP) of COCO detections against COCO ground truth."""

from __future__ import annotations

import argparse

NAME = "evaluate"
HELP = "PASCAL VOC box AP (or region AP) per class and mean (JSON + Markdown) of COCO-format detections"
DESCRIPTION = (
    "Box AP as the VOC 2010+ devkit computes it: area under the monotone precision envelope over all "
    "points, IoU >= threshold, duplicates count as false positives, iscrowd boxes ignored. A class with "
    "no ground truth has no AP and is left out of the mean. --iou-type segm uses the mask IoU of the "
    "detections' 'segmentation' (COCO RLE, as `synthrgbd masks predict` writes): the paper's region AP."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--gt", required=True, help="COCO ground truth (a set's annotations.json)")
    parser.add_argument(
        "--detections",
        required=True,
        help="COCO results JSON (list of image_id, "
        "category_id, bbox, score), as written by `synthrgbd detect`",
    )
    parser.add_argument("--iou", type=float, default=0.5, help="IoU threshold for a true positive")
    parser.add_argument(
        "--iou-type",
        choices=("bbox", "segm"),
        default="bbox",
        help="bbox: box IoU (box AP); segm: mask IoU of the detections' 'segmentation' (region AP)",
    )
    parser.add_argument(
        "--split",
        default=None,
        help="evaluate only the images of this split (train/val/test, from the COCO images' 'split' field)",
    )
    parser.add_argument("--out", default=None, help="folder for ap.json and ap.md (default: print only)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..errors import InputError
    from ..training.evaluate import evaluate_detections, write_evaluation

    image_ids = None
    if args.split:
        from ..imageio import read_json

        gt = read_json(args.gt, "COCO ground truth")
        image_ids = [im["id"] for im in gt.get("images", []) if im.get("split") == args.split]
        if not image_ids:
            raise InputError(f"{args.gt}: no image has field 'split' == {args.split!r}")
    ev = evaluate_detections(
        args.gt, args.detections, iou_threshold=args.iou, image_ids=image_ids, iou_type=args.iou_type
    )
    print(ev.to_markdown(skip_empty=True), end="")
    if args.out:
        out = Path(args.out)
        write_evaluation(ev, out / "ap.json", out / "ap.md")
        print(f"wrote {out / 'ap.json'} and {out / 'ap.md'}")
    return 0
