"""MATLAB's ``uint8`` rounding, shared by the numpy encoder and the compiled kernels."""

from __future__ import annotations

import numpy as np

HALF_DOWN = 0.49999999999999994  # the largest double below 0.5


def to_uint8(x: np.ndarray) -> np.ndarray:
    """MATLAB ``uint8`` of a NaN-free array: round half away from zero, saturate to 0..255.

    For x >= 0, ``floor(x + 0.49999999999999994)`` is exactly MATLAB's ``round``: ``floor(x + 0.5)``
    would round 0.49999999999999994 up (the sum rounds to 1.0), and for every other x the two agree
    (x = k + 0.5 still rounds up because the sum rounds to k + 1). Negative values clip to 0 either way.
    The kernels' ``_u8`` does the same per value.
    """
    t = np.add(x, HALF_DOWN)
    np.clip(t, 0.0, 255.0, out=t)
    return t.astype(np.uint8)  # truncation = floor for t >= 0
