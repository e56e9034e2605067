"""Compiled per-pixel conversions of :mod:`synthrgbd.imageio` (numba, no fast-math).

One pass instead of numpy's five (``nan_to_num``, multiply, ``rint``, ``clip``, ``astype``), each a
full-frame temporary: 2.0 -> 0.2 ms for a 640x480 depth map on the AMD EPYC (AVX2) machine. The same
IEEE operations per value, so the same units (tests/test_imageio.py compares them).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def depth_units(depth, scale, out):
    """``out`` (same size, uint16) = rint(depth x scale) clipped to 0..65535; NaN and +-inf -> 0.

    ``depth`` is float32 or float64 (taken to float64 first, as numpy's ``asarray(..., float64)``);
    rint rounds half to even, as ``np.rint``."""
    d = depth.ravel()
    o = out.ravel()
    for k in range(d.size):
        v = np.float64(d[k])
        if not (v - v == 0.0):  # NaN or +-inf (nan_to_num's 0)
            o[k] = 0
            continue
        r = np.rint(v * scale)
        if r <= 0.0:
            o[k] = 0
        elif r >= 65535.0:
            o[k] = 65535
        else:
            o[k] = np.uint16(r)
