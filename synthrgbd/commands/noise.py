"""``synthrgbd noise``: apply a Kinect v1 sensor model to a 16-bit depth PNG."""

from __future__ import annotations

import argparse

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
    parser.add_argument("--model", default="gupta2014", help="sensor preset or component name")
    parser.add_argument("--seed", type=int, default=0, help="random seed (same seed, same output)")
    parser.add_argument("--depth-scale", type=float, default=1000.0,
                        help="PNG units per metre (1000 = millimetres, 5000 = TUM)")
    parser.add_argument("--camera", default="nyu",
                        help="intrinsics: 'nyu' (NYUD2 colour camera, scaled to the image size) "
                             "or 'fx,fy,cx,cy'")
    parser.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                        help="override a model parameter (JSON value), repeatable, "
                             "e.g. --param noise_sigma_px=0.2")
    parser.add_argument("--list", action="store_true",
                        help="print the presets and their parameters, then exit")
    parser.add_argument("--no-sidecar", action="store_true", help="do not write the OUT.json metadata file")


def _camera(spec: str, width: int, height: int):
    from ..camera import Intrinsics
    from ..errors import InputError

    if spec == "nyu":
        nyu = Intrinsics()
        return nyu if (width, height) == (nyu.width, nyu.height) else nyu.scaled(width, height)
    try:
        fx, fy, cx, cy = (float(v) for v in spec.split(","))
        return Intrinsics(fx, fy, cx, cy, width, height)
    except ValueError as exc:
        raise InputError(f"--camera: expected 'nyu' or 'fx,fy,cx,cy' with fx, fy > 0, "
                         f"got {spec!r} ({exc})") from None


def _params(items: list[str]) -> dict:
    import json

    from ..errors import InputError

    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise InputError(f"--param: expected KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            raise InputError(f"--param {key}: value must be JSON (a number, true/false or a list), "
                             f"got {value!r}") from None
    return out


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    import cv2
    import numpy as np

    from ..errors import InputError
    from ..imageio import atomic_write_bytes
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
    raw = cv2.imread(str(src), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise InputError(f"{src}: not a readable image")
    if raw.ndim != 2 or raw.dtype != np.uint16:
        raise InputError(f"{src}: expected a single-channel 16-bit depth PNG, got dtype {raw.dtype} "
                         f"with shape {raw.shape}")
    check_valid_depth(raw.astype(np.float32), src)
    model = get_model(args.model, **_params(args.param))
    camera = _camera(args.camera, raw.shape[1], raw.shape[0])
    depth = raw.astype(np.float32) / np.float32(args.depth_scale)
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
        atomic_write_bytes(dst.with_name(dst.name + ".json"), (json.dumps(meta, indent=1) + "\n").encode())
    valid_in = int((raw > 0).sum())
    valid_out = int((units > 0).sum())
    print(f"{dst}: model {model.name}, seed {args.seed}, valid pixels {valid_in} -> {valid_out}")
    return 0
