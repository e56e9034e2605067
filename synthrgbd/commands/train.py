"""``synthrgbd train``: the RGB-D R-CNN pipeline on a real set plus N x synthetic frames."""

from __future__ import annotations

import argparse

from ._options import add_progress, add_seed, progress_enabled

NAME = "train"
HELP = "finetune CNNs on HHA / disparity / RGB windows, train fc6 SVMs with hard negatives (RGB-D R-CNN)"
DESCRIPTION = (
    "Trains the paper's detector: proposals for every training image, CNN finetuning per input mode "
    "(R-CNN windows, SGD), fc6 features, one linear SVM per class with hard-negative mining. "
    "--synthetic DIR --ratio N adds N x |real train| synthetic images drawn deterministically by --seed. "
    "Options given here override the config file; writes <out>/model.pt for `synthrgbd detect`."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config", default=None, help="JSON file with TrainConfig fields (see docs/training.md)"
    )
    parser.add_argument("--real", default=None, help="the real set folder (its train split is used)")
    parser.add_argument("--synthetic", default=None, help="a generated set: the pool of synthetic images")
    parser.add_argument(
        "--ratio", type=float, default=None, help="synthetic images per real training image (0 = real only)"
    )
    add_seed(parser, default=None, what="the synthetic draw, sampling and init")
    parser.add_argument(
        "--split-file", default=None, help="JSON {train|val|test: [frame names]} overriding splits"
    )
    parser.add_argument("--out", default=None, help="output folder (checkpoints, curves, model.pt)")
    parser.add_argument(
        "--cache",
        default=None,
        help="proposal cache folder shared between runs (default <out>/proposals); "
        "`synthrgbd detect --cache` takes the same folder",
    )
    parser.add_argument(
        "--feature-cache",
        default=None,
        help="fc6 feature cache folder, keyed by image, proposals and network weights (default: none)",
    )
    parser.add_argument(
        "--modes",
        default=None,
        help="comma-separated input modes: hha, disparity, rgb (rgb,hha = the paper's two-stream model)",
    )
    parser.add_argument(
        "--classes", default=None, help="comma-separated categories (default: all with boxes)"
    )
    parser.add_argument(
        "--arch", default=None, choices=["alexnet", "small"], help="network (default alexnet)"
    )
    parser.add_argument(
        "--weights",
        default=None,
        help="alexnet weights: auto (torchvision's local ImageNet cache), a state-dict path, or none",
    )
    parser.add_argument("--iters", type=int, default=None, help="finetuning iterations (default 40000)")
    parser.add_argument("--lr", type=float, default=None, help="base learning rate (default 0.001)")
    parser.add_argument(
        "--lr-step",
        type=int,
        default=None,
        help="divide the rate by 10 every this many iterations (default 20000)",
    )
    parser.add_argument("--batch-size", type=int, default=None, help="windows per batch (default 128)")
    parser.add_argument(
        "--fg-per-batch", type=int, default=None, help="foreground windows per batch (default 32)"
    )
    parser.add_argument(
        "--input-size", type=int, default=None, help="warp size (default: the network's, 227)"
    )
    parser.add_argument(
        "--layer", default=None, choices=["pool5", "fc6", "fc7"], help="SVM features (default fc6)"
    )
    parser.add_argument("--device", default=None, help="torch device for finetuning (cpu, cuda)")
    parser.add_argument("--resume", action="store_true", help="continue finetuning from <out>/<mode>/last.pt")
    add_progress(parser)


# flag -> TrainConfig field, and flag -> FinetuneConfig field
_TRAIN_FIELDS = (("real", "real"), ("synthetic", "synthetic"), ("ratio", "ratio"), ("seed", "seed"),
                 ("split_file", "split_file"), ("out", "out"), ("layer", "layer"),
                 ("cache", "proposal_cache"), ("feature_cache", "feature_cache"), ("modes", "modes"),
                 ("classes", "classes"))
_FINETUNE_FIELDS = (("arch", "arch"), ("weights", "weights"), ("iters", "max_iter"), ("lr", "lr"),
                    ("lr_step", "lr_step"), ("batch_size", "batch_size"), ("fg_per_batch", "fg_per_batch"),
                    ("input_size", "input_size"), ("device", "device"))


def build_config(args: argparse.Namespace):
    """The TrainConfig of --config (or the defaults) with the flags given on top: one mapping."""
    from ..training.pipeline import TrainConfig

    cfg = TrainConfig.load(args.config) if args.config else TrainConfig()
    changes = {f: getattr(args, a) for a, f in _TRAIN_FIELDS if getattr(args, a, None) not in (None, "")}
    ft = {f: getattr(args, a) for a, f in _FINETUNE_FIELDS if getattr(args, a, None) is not None}
    if args.resume:
        changes["resume"] = True
    if args.progress is not None or not progress_enabled(args):
        ft["progress"] = progress_enabled(args)
    if ft:
        changes["finetune"] = ft
    return cfg.replace(**changes)


def run(args: argparse.Namespace) -> int:
    import logging

    from ..training.pipeline import train

    logging.basicConfig(level=logging.INFO, format="%(message)s")
    cfg = build_config(args)
    path = train(cfg)
    print(f"wrote {path}")
    return 0
