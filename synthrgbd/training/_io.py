"""Atomic file writes for the training stack, on top of :func:`synthrgbd.imageio.atomic_write_bytes`."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from ..imageio import atomic_write_bytes, atomic_write_text, write_json

__all__ = [
    "atomic_save_npz",
    "atomic_torch_save",
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_write_text",
]


def atomic_write_json(path: str | Path, obj) -> Path:
    """The toolkit's JSON (:func:`synthrgbd.imageio.write_json`: sorted keys, no NaN)."""
    return write_json(path, obj)


def atomic_save_npz(path: str | Path, **arrays: np.ndarray) -> Path:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue())


def atomic_torch_save(path: str | Path, obj) -> Path:
    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    return atomic_write_bytes(path, buf.getvalue())
