"""``synthrgbd detect``: run a trained detector (the paper's R-CNN or a torchvision Faster / Mask
R-CNN) on a set's frames, COCO results out."""

from __future__ import annotations

import argparse

NAME = "detect"
HELP = (
    "run a trained detector on a set, write COCO results JSON (R-CNN: every proposal scored, per-class "
    "NMS 0.3; mask-rcnn: boxes and RLE masks)"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, help="model.pt written by `synthrgbd train`")
    parser.add_argument("--set", required=True, help="the set folder to detect on")
    parser.add_argument("--split", default="test", help="split to run on (train, val, test or all)")
    parser.add_argument(
        "--split-file", default=None, help="JSON {train|val|test: [frame names]} overriding splits"
    )
    parser.add_argument("--out", required=True, help="detections file to write (COCO results JSON)")
    parser.add_argument(
        "--cache", default=None, help="rcnn: proposal cache folder (default: beside --out)"
    )
    parser.add_argument(
        "--score-thresh",
        type=float,
        default=None,
        help="faster-rcnn / mask-rcnn: drop detections scoring below this (default: the model's, 0.05)",
    )
    parser.add_argument("--device", default="cpu", help="torch device for the networks (cpu, cuda)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..datasets import RGBDSet
    from ..errors import InputError
    from ..training._io import atomic_write_json
    from ..training.detectors import TorchvisionDetector, detect_frames_any, load_any_model, resolve_device
    from ..training.proposals import ProposalCache

    resolve_device(args.device)
    model = load_any_model(args.model, device=args.device, score_thresh=args.score_thresh)
    s = RGBDSet(args.set, args.split_file)
    frames = s.frames if args.split == "all" else s.split(args.split)
    if not frames:
        raise InputError(f"{s.root}: no frame in split {args.split!r}")
    out = Path(args.out)
    cache = None
    if not isinstance(model, TorchvisionDetector):
        cache = ProposalCache(
            Path(args.cache) if args.cache else out.parent / "proposals", model.proposals, model.seed
        )
    dets = detect_frames_any(model, frames, cache, progress=not args.no_progress)
    atomic_write_json(out, dets)
    print(f"wrote {len(dets)} detections on {len(frames)} images to {out}")
    return 0
