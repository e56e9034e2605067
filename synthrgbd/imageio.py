"""PNG reading and writing in the toolkit's file conventions, atomically.

* depth: 16-bit PNG in millimetres (0 = missing), values rounded, clipped to 65.535 m;
* HHA / disparity / RGB: 8-bit PNG stored in RGB order on disk (OpenCV's BGR is converted here);
* instance / class maps: 16-bit PNG.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import cv2
import numpy as np

from .errors import InputError


def _file_mode() -> int:
    # mkstemp creates 0600 files; what we write should get the permissions open() would give
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename: readers
    never see a partial file, and a failed write leaves the old file (if any) in place. The file gets
    the usual permissions (0666 less the umask)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, _file_mode())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """:func:`atomic_write_bytes` of UTF-8 text."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of a uint8 / uint16 image; 3-channel images are taken as RGB. Deterministic."""
    img = np.ascontiguousarray(image)
    if img.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"PNG images must be uint8 or uint16, got {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 3:
        img = img[..., ::-1]
    # Level 1: about half the time of level 3 for ~10-20% larger files (bench/bench_generate.py).
    # Paeth alone: libpng's adaptive filter choice tries every filter per row and picked Paeth on
    # our depth, HHA and id maps anyway; fixing it halved the encode time at the same file sizes
    # (640x480 depth 9.5 -> 4.9 ms, HHA 12.3 -> 6.9 ms, measured here).
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1,
                                         cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_PAETH])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def write_png(path: str | os.PathLike, image: np.ndarray) -> None:
    atomic_write_bytes(path, encode_png(image))


def depth_to_mm(depth: np.ndarray) -> np.ndarray:
    """float metres (0 / NaN = missing) -> uint16 millimetres (0 = missing)."""
    d = np.nan_to_num(np.asarray(depth, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    return np.clip(np.rint(d * 1000.0), 0, 65535).astype(np.uint16)


def write_depth_png(path: str | os.PathLike, depth: np.ndarray) -> None:
    write_png(path, depth_to_mm(depth))


def read_png(path: str | os.PathLike) -> np.ndarray:
    """Read a PNG as stored (uint8 / uint16); 3-channel images come back in RGB order.

    A ``.png`` is checked from its header first: a JPEG renamed ``.png`` and a frame above the
    pixel limit (:mod:`synthrgbd.limits`) are refused before anything is decoded."""
    if str(path).lower().endswith(".png") and Path(path).is_file():
        from .limits import check_png

        check_png(path)
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        if not Path(path).is_file():
            raise InputError(f"{path}: file not found")
        raise InputError(f"{path}: not a readable image")
    if img.ndim == 3 and img.shape[2] == 3:
        img = img[..., ::-1].copy()
    return img


def read_depth_png(path: str | os.PathLike, depth_scale: float = 1000.0) -> np.ndarray:
    """A single-channel 16-bit depth PNG -> float32 metres (0 = missing); ``depth_scale``: units per metre."""
    img = read_png(path)
    if img.ndim != 2 or img.dtype != np.uint16:
        raise InputError(
            f"{path}: expected a single-channel 16-bit depth PNG, got {img.dtype} with shape {img.shape}"
        )
    if not depth_scale > 0:
        raise InputError(f"depth scale must be > 0, got {depth_scale}")
    return (img.astype(np.float64) / depth_scale).astype(np.float32)


def write_json(path: str | os.PathLike, obj) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=1, sort_keys=True, allow_nan=False) + "\n").encode())
