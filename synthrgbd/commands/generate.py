"""``synthrgbd generate``: make (or resume) an N x augmentation set from scene files."""

from __future__ import annotations

import argparse
import json
import sys

NAME = "generate"
HELP = "render N novel views per scene with a sensor model, HHA and COCO annotations into a set folder"
DESCRIPTION = (
    HELP + ". Re-running the same command resumes an interrupted run; a folder made with another "
    "configuration is refused. Options given on the command line override those of --config."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenes", nargs="+", help="scene files, folders of *.json or globs")
    p.add_argument("--out", required=True, help="the set's folder")
    p.add_argument(
        "--config",
        help="JSON file with any GenerateConfig fields (ratio, seed, renderer, sensor, "
        "sensor_params, cuboids, size, hha_gravity, min_area, viewpoints)",
    )
    p.add_argument("--ratio", type=int, default=None, help="views per scene, the N of 'N x' (default 2)")
    p.add_argument("--seed", type=int, default=None, help="global seed (default 0)")
    p.add_argument("--renderer", default=None, help="raycast (default), pyrender, mitsuba or auto")
    p.add_argument(
        "--sensor", default=None, help="sensor preset (default gupta2014; see `synthrgbd noise --list`)"
    )
    p.add_argument(
        "--sensor-param",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one parameter of the sensor preset (repeatable; VALUE is JSON)",
    )
    p.add_argument(
        "--cuboids",
        action="store_true",
        default=None,
        help="render every object as its oriented bounding cuboid (the paper's setup), classes kept",
    )
    p.add_argument(
        "--size", default=None, metavar="WxH", help="image size (default: the scene camera's, 640x480)"
    )
    p.add_argument(
        "--hha-gravity",
        choices=("pose", "estimate", "floor"),
        default=None,
        help="HHA with gravity/camera height from the pose (default), estimated from depth as the "
        "authors do (estimate), or that estimate refined by a floor-plane fit (floor)",
    )
    p.add_argument(
        "--depth-fill",
        choices=("none", "holes", "colorization"),
        default=None,
        help="also write sensor_depth_filled.png (the NYU toolbox's colorization fill, or its fast "
        "stand-in 'holes') and encode HHA from it with the holes as the mask, as NYUD2 did (default none)",
    )
    p.add_argument(
        "--split",
        choices=("train", "val", "test"),
        default=None,
        help="the split written into every frame and the COCO index (default train)",
    )
    p.add_argument("--workers", type=int, default=1, help="parallel workers")
    p.add_argument(
        "--executor", choices=("local", "ray"), default="local", help="local processes or Ray tasks"
    )
    p.add_argument(
        "--ray-address", default=None, help="address of a running Ray cluster (default: start a local one)"
    )
    p.add_argument(
        "--chunk-size", type=int, default=None, help="views per task (default 4 with several workers)"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def parse_size(text: str):
    from ..errors import InputError

    try:
        w, h = text.lower().split("x")
        return int(w), int(h)
    except ValueError:
        raise InputError(f"--size: expected WxH such as 640x480, got {text!r}") from None


def run(args: argparse.Namespace) -> int:
    from ..errors import InputError
    from ..generate import GenerateConfig, expand_scene_args, generate

    base: dict = {}
    if args.config:
        try:
            with open(args.config, encoding="utf-8") as fh:
                base = json.load(fh)
        except (OSError, json.JSONDecodeError) as exc:
            raise InputError(f"{args.config}: cannot read the config: {exc}") from None
        if not isinstance(base, dict):
            raise InputError(f"{args.config}: expected a JSON object of config fields")
    for key in ("ratio", "seed", "renderer", "sensor", "cuboids", "hha_gravity", "split", "depth_fill"):
        value = getattr(args, key)
        if value is not None:
            base[key] = value
    if args.size:
        base["size"] = list(parse_size(args.size))
    if args.sensor_param:
        params = dict(base.get("sensor_params", {}))
        for item in args.sensor_param:
            key, sep, value = item.partition("=")
            if not sep:
                raise InputError(f"--sensor-param: expected KEY=VALUE, got {item!r}")
            try:
                params[key] = json.loads(value)
            except json.JSONDecodeError:
                params[key] = value
        base["sensor_params"] = params
    config = GenerateConfig.from_dict(base, source=args.config or "options")
    paths = expand_scene_args(args.scenes)
    if not paths:
        raise InputError(f"no scene files match {' '.join(args.scenes)}")
    summary = generate(
        paths,
        args.out,
        config,
        workers=args.workers,
        executor=args.executor,
        ray_address=args.ray_address,
        chunk_size=args.chunk_size,
        progress=not args.no_progress,
    )
    for line in summary.lines():
        print(line, file=sys.stderr if line.startswith("  bad") else sys.stdout)
    return 0 if summary.ok else 1
