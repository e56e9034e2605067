"""The error for bad user input (files, fields, options): the CLI prints it without a traceback."""

from __future__ import annotations


class RunError(RuntimeError):
    """A run could not finish for a reason outside its input (a worker process killed by the OS, say).
    The CLI prints it on one line and exits 1; what the run already wrote is kept."""


class InputError(ValueError):
    """Bad input. The message names the file (when there is one), the field and what was expected."""


def check_mask(value, shape: tuple, name: str, shape_note: str = ""):
    """``value`` as a bool mask of ``shape`` (integers and floats: non-zero = True), else InputError.

    ``shape_note`` says where the expected shape comes from, e.g. " (the points' H, W)".
    """
    import numpy as np

    m = np.asarray(value)
    if m.shape != shape:
        raise InputError(f"{name}: expected a bool mask of shape {shape}{shape_note}, got shape {m.shape}")
    if m.dtype != bool:
        if not (np.issubdtype(m.dtype, np.integer) or np.issubdtype(m.dtype, np.floating)):
            raise InputError(f"{name}: expected a bool mask, got dtype {m.dtype}")
        m = m != 0
    return m


def check_direction(value, name: str, frame: str, min_norm: float):
    """``value`` as a unit 3-vector (float64), else InputError: finite, norm at least ``min_norm``.

    ``frame`` says what the vector is, e.g. "up, camera frame".
    """
    import numpy as np

    message = f"{name}: expected a finite non-zero 3-vector ({frame}), got {value!r}"
    try:
        v = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise InputError(message) from exc
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) < min_norm:
        raise InputError(message)
    return v / np.linalg.norm(v)
