"""The one set of checks for depth a verb reads from a user (``hha``, ``noise``, ``validate-noise``):
a 16-bit single-channel PNG (8-bit PNGs and JPEGs renamed ``.png`` refused), or a 2-D ``.npy`` of
metres, within the pixel limit, with a finite positive ``--depth-scale`` and at least one valid
(finite, > 0) pixel."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from .errors import InputError
from .limits import check_pixels, png_size


def check_depth_scale(value: float, option: str = "--depth-scale") -> float:
    """``value`` as a float if finite and > 0 (units per metre), else InputError."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = float("nan")
    if not (math.isfinite(v) and v > 0):
        raise InputError(f"{option} {value}: expected a finite positive number of units per metre")
    return v


def check_depth_png(path: str | os.PathLike) -> tuple[int, int]:
    """``(width, height)`` of a 16-bit single-channel PNG, from its header; else InputError."""
    w, h, bits, colour = png_size(path)
    if bits != 16 or colour != 0:
        kinds = {0: "grey", 2: "RGB", 3: "palette", 4: "grey+alpha", 6: "RGBA"}
        raise InputError(
            f"{path}: expected a single-channel 16-bit depth PNG, got a {bits}-bit "
            f"{kinds.get(colour, f'colour type {colour}')} PNG"
        )
    check_pixels(w, h, f"{path} (depth)")
    return w, h


def load_depth(path: str | os.PathLike, depth_scale: float) -> np.ndarray:
    """Depth in float64 metres (0 = missing) from a 16-bit PNG in ``depth_scale`` units per metre or
    a ``.npy`` of metres, every check of this module applied.

    Raises
    ------
    InputError
        Naming the file and what was expected.
    """
    import cv2

    p = Path(path)
    scale = check_depth_scale(depth_scale)
    if not p.is_file():
        raise InputError(f"{p}: no such file")
    if p.suffix.lower() == ".npy":
        try:
            arr = np.load(p, mmap_mode="r", allow_pickle=False)  # header only, until read
        except (OSError, ValueError) as exc:
            raise InputError(f"{p}: not a readable .npy array ({exc})") from None
        numeric = np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)
        if arr.ndim != 2 or not numeric:
            raise InputError(f"{p}: expected a 2-D numeric array of metres, got {arr.dtype} {arr.shape}")
        check_pixels(arr.shape[1], arr.shape[0], f"{p} (depth)")
        depth = np.asarray(arr, dtype=np.float64)
    else:
        check_depth_png(p)
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise InputError(f"{p}: not a readable PNG")
        # float64 division: the authors' oracle was made from the PNG in double precision
        depth = img.astype(np.float64) / scale
    check_valid_depth(depth, p)
    return depth


def check_valid_depth(depth: np.ndarray, path) -> None:
    """InputError when no pixel of ``depth`` is a finite positive depth (all zero / NaN / inf)."""
    ok = np.isfinite(depth) & (depth > 0)
    if not ok.any():
        raise InputError(f"{path}: holds no valid depth (every pixel is 0, NaN or inf); expected a depth map")
