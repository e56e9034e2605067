"""The CLI's shared vocabulary: each option that more than one verb takes is defined here, once, with
one type, one unit and one meaning (as Kubric's shared flags are). docs/cli.md lists them.

============================  ==============================================================================
``--depth-scale UNITS``       stored depth units per metre of a depth PNG (1000 = mm, 5000 = TUM, 10000 =
                              the NYUD2 labeled set), in every verb
``--camera SPEC``             the full-frame camera: ``nyu`` (NYUD2 colour camera, 640x480, 0-based
                              pixels), ``nyu-matlab`` (the NYU toolbox numbers as MATLAB's 1-based code
                              reads them) or ``FX,FY,CX,CY`` (pixels). An image of another size is that
                              frame resized (same aspect ratio; the intrinsics scale with it), unless
                              ``--crop-origin X0,Y0`` says it is a crop of it
``--sensor NAME``             a sensor preset or component (``synthrgbd noise --list``)
``--sensor-param KEY=VALUE``  override one parameter of ``--sensor``; VALUE is JSON (repeatable)
``--model FILE``              a trained model file, nothing else
``--workers N``               parallel worker processes (results never depend on it)
``--progress/--no-progress``  a progress bar on stderr; default: on when stderr is a terminal
``--seed N``                  the seed of every random draw of the verb
``--set DIR``                 the set a verb reads (``--split``, ``--split-file JSON`` choose its frames)
============================  ==============================================================================

Old spellings (``--model`` for a sensor preset, ``--param``, ``--intrinsics``, ``--jobs``,
``generate --ratio``) still parse, with a deprecation warning naming the new one; they are hidden
from ``--help``. Every action this module adds carries ``vocabulary`` (the shared name), which the
option-consistency test (tests/test_cli_options.py) checks.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings

from ..errors import InputError

CAMERA_PRESETS = ("nyu", "nyu-matlab")


def _tag(action: argparse.Action, name: str) -> argparse.Action:
    action.vocabulary = name  # type: ignore[attr-defined]
    return action


def _positive_float(option: str):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not (v > 0 and v != float("inf")):
            raise argparse.ArgumentTypeError(f"expected a positive finite number, got {text!r}")
        return v

    parse.__name__ = "positive_float"
    return parse


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return v


positive_float = _positive_float("value")
positive_int = _positive_int


def _seed(text: str) -> int:
    # numpy's generators take 0..2**63-1 (a negative seed is a ValueError deep inside a run)
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not 0 <= v < 2**63:
        raise argparse.ArgumentTypeError(f"expected an integer in 0..2**63-1, got {text!r}")
    return v


class _Deprecated(argparse.Action):
    """An old spelling: stores into the new option's ``dest`` after a DeprecationWarning (shown on
    stderr) that names the new spelling."""

    def __init__(self, option_strings, dest, new: str, append: bool = False, **kwargs):
        self.new = new
        self.append = append
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        warn_deprecated(f"{option_string} is deprecated: use {self.new}")
        if self.nargs == 0:
            values = self.const
        if self.append:
            values = [*(getattr(namespace, self.dest, None) or []), values]
        setattr(namespace, self.dest, values)


def warn_deprecated(message: str) -> None:
    warnings.warn(message, DeprecationWarning, stacklevel=3)
    print(f"synthrgbd: warning: {message}", file=sys.stderr)


def deprecated(p: argparse.ArgumentParser, old: str, new: str, dest: str, **kwargs) -> argparse.Action:
    """Register ``old`` as a hidden, deprecated spelling of ``new`` (same ``dest``; ``append=True``
    for a repeatable option). It is marked ``deprecated_for`` so that the option-consistency test
    can tell it from a live option."""
    action = p.add_argument(old, dest=dest, action=_Deprecated, new=new, help=argparse.SUPPRESS,
                            default=argparse.SUPPRESS, **kwargs)
    action.deprecated_for = new  # type: ignore[attr-defined]
    return action


# ----------------------------------------------------------------------------- depth


def add_depth_scale(p: argparse.ArgumentParser, default: float | None = 1000.0, note: str = ""
                    ) -> argparse.Action:
    """``--depth-scale UNITS``: stored units per metre of the depth PNGs."""
    return _tag(
        p.add_argument(
            "--depth-scale",
            type=positive_float,
            default=default,
            metavar="UNITS",
            help="stored depth units per metre (1000 = mm, 5000 = TUM, 10000 = NYUD2 labeled)" + note,
        ),
        "--depth-scale",
    )


# ----------------------------------------------------------------------------- camera


def add_camera(p: argparse.ArgumentParser, default: str | None = "nyu", crop_origin: bool = True,
               note: str = "") -> argparse.Action:
    """``--camera SPEC`` (and ``--crop-origin X0,Y0``): see :func:`camera_intrinsics`."""
    action = _tag(
        p.add_argument(
            "--camera",
            default=default,
            metavar="SPEC",
            help="full-frame camera: 'nyu' (NYUD2 colour camera, 640x480, 0-based pixels), 'nyu-matlab' "
            "(the NYU toolbox numbers as the authors' 1-based MATLAB code reads them) or 'fx,fy,cx,cy'; "
            "an image of another size is that frame resized, unless --crop-origin places it" + note,
        ),
        "--camera",
    )
    if crop_origin:
        _tag(
            p.add_argument(
                "--crop-origin",
                default=None,
                metavar="X0,Y0",
                help="the images are crops whose top-left pixel is (X0, Y0) of the camera's full frame: "
                "the principal point shifts by it",
            ),
            "--crop-origin",
        )
    return action


def floats(text: str, n: int, option: str) -> list[float]:
    """``n`` comma-separated finite numbers, else InputError naming ``option``."""
    parts = [t.strip() for t in str(text).split(",")]
    try:
        vals = [float(t) for t in parts]
    except ValueError:
        vals = []
    if len(vals) != n or not all(v == v and abs(v) != float("inf") for v in vals):
        raise InputError(f"{option} {text!r}: expected {n} comma-separated numbers")
    return vals


def camera_spec(camera: str, crop_origin: str | None = None, matlab_pixels: bool = False) -> dict:
    """Validated ``--camera`` / ``--crop-origin`` values as plain data (pickles to workers)."""
    spec: dict = {"kind": camera, "matlab": bool(matlab_pixels), "origin": None}
    if camera not in CAMERA_PRESETS:
        spec["kind"] = "custom"
        fx, fy, cx, cy = floats(camera, 4, "--camera")
        if fx <= 0 or fy <= 0:
            raise InputError(f"--camera {camera!r}: focal lengths must be > 0")
        spec["values"] = (fx, fy, cx, cy)
    elif matlab_pixels:
        raise InputError("--matlab-pixels applies to --camera fx,fy,cx,cy only "
                         "('nyu-matlab' already is 1-based)")
    if crop_origin is not None:
        x0, y0 = floats(crop_origin, 2, "--crop-origin")
        if x0 != int(x0) or y0 != int(y0) or x0 < 0 or y0 < 0:
            raise InputError(f"--crop-origin {crop_origin!r}: expected two non-negative integers")
        spec["origin"] = (int(x0), int(y0))
    return spec


def camera_intrinsics(spec: dict | str, width: int, height: int, path: str = ""):
    """The intrinsics of a ``width`` x ``height`` image under ``--camera`` (one meaning everywhere).

    The camera names the full frame: ``nyu`` / ``nyu-matlab`` are 640x480, ``fx,fy,cx,cy`` are taken
    at the image's own size. With a crop origin the image is a crop of that frame (the principal
    point shifts, the crop must fit); without one, an image of another size than the preset's is
    the frame resized (:meth:`Intrinsics.scaled`), which needs the same aspect ratio (within 0.5%).
    """
    from ..camera import NYU_CX, NYU_CY, NYU_FX, NYU_FY, Intrinsics

    if isinstance(spec, str):
        spec = camera_spec(spec)
    origin = spec.get("origin")
    if spec["kind"] in CAMERA_PRESETS:
        if spec["kind"] == "nyu-matlab":
            from ..hha import matlab_intrinsics

            full = matlab_intrinsics(NYU_FX, NYU_FY, NYU_CX, NYU_CY)
        else:
            full = Intrinsics()
        if origin is None:
            if (width, height) == (full.width, full.height):
                return full
            if abs(width * full.height - height * full.width) <= 0.005 * width * full.height:
                return full.scaled(width, height)
            raise InputError(f"{path or 'image'}: a {width}x{height} image does not fit the "
                             f"{full.width}x{full.height} camera of --camera {spec['kind']}: another aspect "
                             "ratio, so not the frame resized; give --crop-origin X0,Y0 if it is a crop, "
                             "or --camera fx,fy,cx,cy")
        x0, y0 = origin
        if x0 + width > full.width or y0 + height > full.height:
            raise InputError(f"{path or 'image'}: a {width}x{height} image at crop origin ({x0}, {y0}) does "
                             f"not fit the {full.width}x{full.height} camera of --camera {spec['kind']}")
        return full.crop(x0, y0, width, height)
    fx, fy, cx, cy = spec["values"]
    if spec.get("matlab"):
        cx, cy = cx - 1.0, cy - 1.0
    x0, y0 = origin or (0, 0)
    return Intrinsics(fx, fy, cx - x0, cy - y0, width, height)


# ----------------------------------------------------------------------------- sensor


def add_sensor(p: argparse.ArgumentParser, default: str | None = "gupta2014", *, several: bool = False,
               params: bool = True, required: bool = False) -> argparse.Action:
    """``--sensor NAME`` (``NAME[,NAME...]`` with ``several``) and ``--sensor-param KEY=VALUE``."""
    what = "sensor presets or components, comma-separated, or 'all'" if several else \
        "sensor preset or component"
    action = _tag(
        p.add_argument("--sensor", default=default, required=required,
                       metavar="NAME[,NAME...]" if several else "NAME",
                       help=f"{what} (`synthrgbd noise --list`)"),
        "--sensor",
    )
    if params:
        _tag(
            p.add_argument("--sensor-param", action="append", default=[], metavar="KEY=VALUE",
                           help="override one parameter of the sensor model (VALUE is JSON; repeatable)"),
            "--sensor-param",
        )
    return action


def sensor_params(items: list[str], base: dict | None = None) -> dict:
    """``--sensor-param KEY=VALUE`` items as a dict (over ``base``); VALUE must be JSON."""
    out = dict(base or {})
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise InputError(f"--sensor-param: expected KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            raise InputError(f"--sensor-param {key}: VALUE must be JSON (a number, true/false, a quoted "
                             f"string or a list), got {value!r}") from None
    return out


# ----------------------------------------------------------------------------- model files


def add_set(p: argparse.ArgumentParser, split: str, what: str = "the set folder", split_file: bool = True
            ) -> None:
    """``--set DIR`` (a set, synthrgbd layout), ``--split NAME`` (train, val, test or all; default
    ``split``) and, with ``split_file``, ``--split-file JSON`` (:func:`add_split_file`): the frames a
    verb reads."""
    _tag(p.add_argument("--set", required=True, metavar="DIR", help=what), "--set")
    p.add_argument("--split", default=split, help="split to use (train, val, test or all)")
    if split_file:
        add_split_file(p)


def add_split_file(p: argparse.ArgumentParser, help: str = "") -> argparse.Action:
    """``--split-file JSON``: ``{train|val|test: [frame names]}`` overriding the frames' splits."""
    return _tag(p.add_argument("--split-file", default=None, metavar="JSON",
                               help=help or "JSON {train|val|test: [frame names]} overriding splits"),
                "--split-file")


def add_model_file(p: argparse.ArgumentParser, help: str, required: bool = True) -> argparse.Action:
    """``--model FILE``: a trained model file (never a sensor preset)."""
    return _tag(p.add_argument("--model", required=required, metavar="FILE", help=help), "--model")


# ----------------------------------------------------------------------------- running


def add_workers(p: argparse.ArgumentParser, default: int = 1, what: str = "parallel worker processes"
                ) -> argparse.Action:
    """``--workers N``."""
    return _tag(p.add_argument("--workers", type=positive_int, default=default, metavar="N",
                               help=f"{what} (results do not depend on it)"), "--workers")


def add_progress(p: argparse.ArgumentParser) -> argparse.Action:
    """``--progress/--no-progress``; None (the default) = on when stderr is a terminal."""
    return _tag(p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                               help="show a progress bar on stderr (default: when stderr is a terminal)"),
                "--progress")


def progress_enabled(args: argparse.Namespace) -> bool:
    """The ``--progress`` choice, or whether stderr is a terminal when none was made."""
    choice = getattr(args, "progress", None)
    if choice is None:
        try:
            return sys.stderr.isatty()
        except (AttributeError, ValueError):
            return False
    return bool(choice)


def add_seed(p: argparse.ArgumentParser, default: int | None = 0, what: str = "every random draw"
             ) -> argparse.Action:
    """``--seed N``."""
    return _tag(p.add_argument("--seed", type=_seed, default=default, metavar="N", help=f"seed of {what}"),
                "--seed")


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows each option's default from the parser (never retyped in a help text); an option whose
    argparse default is None but that has a ``config_default`` (a config field's default, used when
    neither the option nor --config sets it) shows that."""

    def _get_help_string(self, action):
        text = action.help or ""
        if text is argparse.SUPPRESS or "%(default)" in text or "(default" in text:
            return text
        shown = getattr(action, "config_default", action.default)
        if shown in (None, False, [], argparse.SUPPRESS) or action.option_strings == []:
            return text
        if isinstance(action, argparse.BooleanOptionalAction) and action.default is None:
            return text
        return f"{text} (default: {shown})"


def config_default(action: argparse.Action, value) -> argparse.Action:
    """Mark what an option with ``default=None`` falls back to (shown by :class:`HelpFormatter`)."""
    action.config_default = value  # type: ignore[attr-defined]
    return action
