"""Filling the holes of sensor depth the way NYU Depth v2 did (``fill_depth_colorization.m``).

The NYUD2 labeled set's ``depths`` are its ``rawDepths`` filled by the NYU toolbox's
``fill_depth_colorization.m`` (Silberman et al., ECCV 2012; a slight adaptation of Levin, Lischinski
& Weiss, *Colorization using optimization*, SIGGRAPH 2004), and Gupta et al.'s HHA of a NYUD2 frame
is computed from that filled depth with the raw holes as the mask (synthrgbd.hha, docs/hha.md).
To encode a synthetic frame the same way, its holes need the same fill:

``colorization``
    The toolbox's system, vectorised: depth divided by its maximum; for every pixel the affinities
    to its 3x3 neighbours ``w = exp(-(g_n - g)^2 / csig)`` from the grey image ``g`` (MATLAB
    ``rgb2gray`` of the RGB in [0, 1]), with ``csig = max(0.6 var(window), -min((g_n - g)^2) /
    ln(0.01), 2e-6)``, normalised to sum 1; rows ``x - sum w x_n`` plus ``alpha`` times the data
    term on known pixels; one sparse solve (SuperLU). Every pixel comes from the solve, as in the
    toolbox (known pixels move slightly with ``alpha = 1``).
``holes``
    A fast stand-in: the same affinities, but the known pixels held fixed (the limit of large
    ``alpha``), so only the missing pixels are unknowns: a system the size of the holes (10-25% of
    the frame), solved in a fraction of the time. docs/sensor.md compares it with ``colorization``.

Without an RGB image the affinities are uniform (a grey image of constants), which makes both a
harmonic (membrane) interpolation of the holes.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from ..errors import InputError

FILL_METHODS = ("colorization", "holes")


def _gray(rgb: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray:
    if rgb is None:
        return np.zeros(shape, np.float64)
    a = np.asarray(rgb)
    if a.shape[:2] != shape or a.ndim != 3 or a.shape[2] < 3:
        raise InputError(f"fill_depth: rgb must have shape {shape + (3,)}, got {a.shape}")
    a = a[..., :3].astype(np.float64)
    if np.issubdtype(np.asarray(rgb).dtype, np.integer):
        a /= float(np.iinfo(np.asarray(rgb).dtype).max)
    # MATLAB rgb2gray
    return 0.298936021293775 * a[..., 0] + 0.587043074451121 * a[..., 1] + 0.114020904255103 * a[..., 2]


def _affinities(gray: np.ndarray):
    """(rows, cols, vals) of ``-w`` for every pixel's 3x3 neighbours (row-major indices), the
    toolbox's weights, all pixels at once."""
    H, W = gray.shape
    idx = np.arange(H * W).reshape(H, W)
    offs = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dy, dx) != (0, 0)]
    pad = np.pad(gray, 1, mode="constant", constant_values=np.nan)
    ipad = np.pad(idx, 1, mode="constant", constant_values=-1)
    nb = np.stack([pad[1 + dy:1 + dy + H, 1 + dx:1 + dx + W] for dy, dx in offs])  # (8, H, W)
    ni = np.stack([ipad[1 + dy:1 + dy + H, 1 + dx:1 + dx + W] for dy, dx in offs])
    inside = ni >= 0
    win = np.concatenate([nb, gray[None]], axis=0)  # the window with the centre (NaN outside)
    c_var = np.nanmean((win - np.nanmean(win, axis=0)) ** 2, axis=0)
    d2 = np.where(inside, (nb - gray[None]) ** 2, np.inf)
    mgv = d2.min(axis=0)
    csig = np.maximum(np.maximum(c_var * 0.6, -mgv / np.log(0.01)), 2e-6)
    w = np.where(inside, np.exp(-np.where(inside, d2, 0.0) / csig[None]), 0.0)
    w /= w.sum(axis=0, keepdims=True)
    rows = np.broadcast_to(idx[None], ni.shape)[inside]
    return rows, ni[inside], -w[inside]


def fill_depth(depth: np.ndarray, rgb: np.ndarray | None = None, *, method: str = "holes",
               alpha: float = 1.0) -> np.ndarray:
    """Fill the missing pixels (0 / NaN) of a depth map with the NYU toolbox's colorization fill.

    Parameters
    ----------
    depth : (H, W) array
        Metres, 0 / NaN / negative = missing.
    rgb : (H, W, 3) array, optional
        The colour image (uint8 / uint16, or float in [0, 1]) whose grey levels steer the fill; none:
        uniform affinities.
    method : "colorization" or "holes"
        The toolbox's full system, or the fast stand-in with known pixels held (module docstring).
    alpha : float
        The data term's weight (``colorization`` only; the toolbox's default is 1).

    Returns
    -------
    (H, W) float32
        Depth in metres, no holes (an all-missing frame comes back all 0).
    """
    if method not in FILL_METHODS:
        raise InputError(f"fill_depth: method must be one of {', '.join(FILL_METHODS)}, got {method!r}")
    if not alpha > 0:
        raise InputError(f"fill_depth: alpha must be > 0, got {alpha!r}")
    z = np.asarray(depth, dtype=np.float64)
    if z.ndim != 2:
        raise InputError(f"fill_depth: depth must be 2-D (H, W), got shape {z.shape}")
    gray = _gray(rgb, z.shape)
    with np.errstate(invalid="ignore"):
        known = np.isfinite(z) & (z > 0)
    if not known.any():
        return np.zeros(z.shape, np.float32)
    if known.all():
        return z.astype(np.float32)
    H, W = z.shape
    zmax = z[known].max()
    zn = np.where(known, z / zmax, 0.0)
    rows, cols, vals = _affinities(gray)
    n = H * W
    if method == "colorization":
        data = known.ravel() * float(alpha)
        A = sp.csr_matrix((np.concatenate([vals, np.ones(n) + data]),
                           (np.concatenate([rows, np.arange(n)]), np.concatenate([cols, np.arange(n)]))),
                          shape=(n, n))
        x = spsolve(A.tocsc(), data * zn.ravel())
        return (x.reshape(H, W) * zmax).astype(np.float32)
    # holes: x_i - sum_j w_ij x_j = 0 for missing i, with the known x_j moved to the right-hand side
    kflat = known.ravel()
    hole = np.flatnonzero(~kflat)
    pos = np.full(n, -1)
    pos[hole] = np.arange(hole.size)
    sel = ~kflat[rows]
    r, c, v = rows[sel], cols[sel], vals[sel]
    unk = ~kflat[c]
    b = np.zeros(hole.size)
    np.add.at(b, pos[r[~unk]], -v[~unk] * zn.ravel()[c[~unk]])
    A = sp.csr_matrix((np.concatenate([v[unk], np.ones(hole.size)]),
                       (np.concatenate([pos[r[unk]], np.arange(hole.size)]),
                        np.concatenate([pos[c[unk]], np.arange(hole.size)]))), shape=(hole.size, hole.size))
    out = zn.ravel().copy()
    out[hole] = spsolve(A.tocsc(), b)
    return (out.reshape(H, W) * zmax).astype(np.float32)


__all__ = ["FILL_METHODS", "fill_depth"]
