"""``synthrgbd noise``: apply a Kinect v1 sensor model to a 16-bit depth PNG."""

from __future__ import annotations

import argparse

from ._options import (
    add_camera,
    add_depth_scale,
    add_seed,
    add_sensor,
    camera_intrinsics,
    camera_spec,
    deprecated,
    sensor_params,
)

NAME = "noise"
HELP = "apply a Kinect v1 sensor model (preset) to a 16-bit depth PNG"
DESCRIPTION = (
    "Read a 16-bit depth PNG (0 = missing), simulate a depth sensor on it and write the result at the "
    "same scale. Presets: clean, gupta2014 (the paper's quantized disparity with low-resolution noise), "
    "handa2014, nguyen2012, kinect_v1; single components work too. `synthrgbd noise --list` prints "
    "every preset and its parameters. The output PNG gets a sidecar NOISY.png.json with the model and "
    "its parameters."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("depth", nargs="?", help="input depth PNG (16-bit, 0 = missing)")
    parser.add_argument("--out", help="output depth PNG (16-bit, same scale as the input)")
    add_sensor(parser)
    deprecated(parser, "--model", "--sensor", dest="sensor")
    deprecated(parser, "--param", "--sensor-param", dest="sensor_param", append=True)
    add_seed(parser, what="the sensor model (same seed, same output)")
    add_depth_scale(parser)
    add_camera(parser)
    parser.add_argument("--list", action="store_true",
                        help="print the presets and their parameters, then exit")
    parser.add_argument("--no-sidecar", action="store_true", help="do not write the OUT.json metadata file")


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    import cv2
    import numpy as np

    from ..errors import InputError
    from ..imageio import atomic_write_bytes, read_depth_units, units_to_metres, write_json
    from ..sensor import describe, get_model, list_presets

    if args.list:
        for name, params in list_presets().items():
            print(f"{name}: {describe(name)}")
            print("  " + json.dumps(params, sort_keys=True))
        return 0
    if not args.depth or not args.out:
        raise InputError("noise: give DEPTH.png and --out NOISY.png (or --list)")
    from ..depth_input import check_depth_png, check_depth_scale, check_valid_depth
    from ..outputs import refuse_overwrite

    check_depth_scale(args.depth_scale)
    src = Path(args.depth)
    if not src.is_file():
        raise InputError(f"{src}: no such file")
    refuse_overwrite(args.out, [src])
    if not args.no_sidecar:
        refuse_overwrite(Path(args.out).with_name(Path(args.out).name + ".json"), [src], "--out's sidecar")
    check_depth_png(src)  # 16-bit grey PNG within the pixel limit, from its header: nothing decoded yet
    raw = read_depth_units(src)
    check_valid_depth(raw.astype(np.float32), src)
    model = get_model(args.sensor, **sensor_params(args.sensor_param))
    camera = camera_intrinsics(camera_spec(args.camera, args.crop_origin), raw.shape[1], raw.shape[0],
                               str(src))
    depth = units_to_metres(raw, args.depth_scale)
    out = model.apply(depth, rng=np.random.default_rng(args.seed), camera=camera)
    units = np.rint(out.astype(np.float64) * args.depth_scale)
    if units.max(initial=0) > 65535:
        raise InputError(f"{src}: output depth {out.max():.3f} m does not fit 16 bits at --depth-scale "
                         f"{args.depth_scale}")
    ok, buf = cv2.imencode(".png", units.astype(np.uint16))
    if not ok:  # pragma: no cover - OpenCV always encodes uint16
        raise RuntimeError("PNG encoding failed")
    dst = Path(args.out)
    if not dst.parent.is_dir():
        raise InputError(f"{dst}: the output folder {dst.parent} does not exist")
    atomic_write_bytes(dst, buf.tobytes())
    if not args.no_sidecar:
        meta = {"input": str(src), "seed": args.seed, "depth_scale": args.depth_scale,
                "camera": {"fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy,
                           "width": camera.width, "height": camera.height},
                "sensor": model.to_dict()}
        write_json(dst.with_name(dst.name + ".json"), meta)
    valid_in = int((raw > 0).sum())
    valid_out = int((units > 0).sum())
    print(f"{dst}: model {model.name}, seed {args.seed}, valid pixels {valid_in} -> {valid_out}")
    return 0
