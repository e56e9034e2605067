"""``synthrgbd preview``: a contact sheet of random frames of a set (depth, sensor depth, HHA, boxes)."""

from __future__ import annotations

import argparse

from ._options import add_seed

NAME = "preview"
HELP = "write a contact sheet of random frames of a set: depth, sensor depth, HHA and boxes"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "set_dir", metavar="DIR", help="a set made by `synthrgbd generate` (or an imported real set)"
    )
    p.add_argument("--out", default=None, help="PNG to write (default DIR/preview.png)")
    p.add_argument("--frames", type=int, default=4, help="how many frames")
    add_seed(p, what="the draw of the frames shown")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..errors import InputError
    from ..outputs import refuse_overwrite
    from ..preview import set_preview

    if args.frames < 1:
        raise InputError(f"--frames {args.frames}: expected an integer >= 1")
    out = Path(args.out) if args.out else Path(args.set_dir) / "preview.png"
    refuse_overwrite(out, [args.set_dir])  # never over the set's index or frames
    n = set_preview(args.set_dir, out, n_frames=args.frames, seed=args.seed)
    print(f"{n} frames -> {out}")
    return 0
