"""Frozen reference implementations of the sensor code, kept once: the tests check today's code
against them bit for bit (or to float tolerance) and bench/bench_sensor.py times today's code
against them side by side."""

from __future__ import annotations

import numpy as np

from synthrgbd.sensor import components as C


def apply_as_before(model, depth, *, rng, camera, normals=None):
    """SensorModel.apply as it was before issue 13 (presets.py at 32d8802), step for step: the
    normals converted to float64 and cleaned up front, whether a component reads them or not."""
    arr = np.asarray(depth)
    z = arr.astype(np.float32)
    with np.errstate(invalid="ignore"):
        missing = ~(z > 0) | ~np.isfinite(z)
    z[missing] = 0.0
    n = None
    if normals is not None:
        n = np.asarray(normals, dtype=np.float64)
        n = np.where(np.isfinite(n), n, 0.0)
    ctx = C.Context(rng, camera, n, z)
    for step in model.steps:
        z = step(z, ctx)
    out = np.array(z, dtype=np.float32, copy=z is arr)
    out[~(out > 0) | ~np.isfinite(out) | missing] = 0.0
    return out


def simkinect_filter_disp(disp: np.ndarray, pat: np.ndarray, invalid: float = 99999999.9) -> np.ndarray:
    """simkinect's ``filterDisp`` as written there (a Python loop over 9x9 windows), binary dots.

    ``disp``: disparity, 0 = invalid (stored as ``invalid`` inside, as simkinect does); ``pat``: the
    dot pattern. Returns the filtered disparity, 0 = invalid."""
    disp = np.where(disp > 0, disp, invalid)
    yy, xx = np.mgrid[0:9, 0:9] - 4
    r2 = (xx ** 2 + yy ** 2).astype(float)
    vals = r2 * 1.2 ** 2
    vals[vals == 0] = 1
    weights = 1 / vals
    fill = 1 / (1 + r2)
    fill[r2 > 9] = -1.0
    H, W = disp.shape
    out = np.full((H, W), invalid)
    interp = np.zeros((H, W))
    p = pat.astype(float)
    for r in range(H - 9):
        for c in range(W - 9):
            if p[r + 4, c + 4] > 0:
                win = disp[r:r + 9, c:c + 9]
                dots = p[r:r + 9, c:c + 9]
                n_thresh = dots.sum()
                if dots[win < invalid].sum() > n_thresh / 1.2:
                    mean = win[win < invalid].mean()
                    cur = np.where(win < invalid, dots, 0) * ((np.abs(win - mean) * weights) < 0.1)
                    if cur.sum() > n_thresh / 1.2 and win[4, 4] < invalid:
                        out[r + 4, c + 4] = win[4, 4]
                        iw = interp[r:r + 9, c:c + 9]
                        dw = out[r:r + 9, c:c + 9]
                        sub = iw < fill
                        iw[sub] = fill[sub]
                        dw[sub] = out[r + 4, c + 4]
    return np.where(out < invalid, out, 0.0)
