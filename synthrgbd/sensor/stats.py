"""Statistics that compare simulated and real Kinect v1 depth (used to tune and test the presets).

* :func:`level_spacing` - the spacing of adjacent depth levels over ``z1 * z2`` (the lattice constant
  ``1 / (8 f b)``), and the cruder ``dz / z^2`` that the real-frame statistics of docs/sensor.md use;
* :func:`second_difference_rms` - the trimmed RMS of the second difference of the disparity (in 1/8-px
  steps) at several lags. Disparity is affine in the pixel coordinates on a plane, so second
  differences remove the scene's planes and keep the sensor's noise and quantization; the growth with
  the lag measures how spatially correlated the noise is.
"""

from __future__ import annotations

import numpy as np

from . import kinect


def disparity_steps(depth: np.ndarray, depth_param1: float = kinect.NYU_DEPTH_PARAM1) -> np.ndarray:
    """Disparity in lattice steps, ``8 f b / z`` (float64); NaN where the depth is missing.

    Parameters
    ----------
    depth : (H, W) array_like
        z-depth in metres, 0 / NaN = missing.
    depth_param1 : float
        ``8 f b`` in px*m (351.3 for the NYU Kinect).

    Returns
    -------
    numpy.ndarray
    """
    z = np.asarray(depth, dtype=np.float64)
    ok = np.isfinite(z) & (z > 0)
    return np.where(ok, depth_param1 / np.where(ok, z, 1.0), np.nan)


def second_difference_rms(steps: np.ndarray, lags=(1, 2, 4, 8), trim: float = 6.0) -> np.ndarray:
    """Trimmed RMS of ``k(x + h) - 2 k(x) + k(x - h)`` along rows and columns, for each lag ``h``.

    Parameters
    ----------
    steps : (H, W) array_like
        Disparity in lattice steps, NaN = missing (see :func:`disparity_steps`).
    lags : sequence of int
        Lags in pixels.
    trim : float
        Second differences larger than this (in steps) are depth edges, not noise, and are left out.

    Returns
    -------
    numpy.ndarray
        One RMS per lag (steps); NaN for a lag with no valid triple.
    """
    k = np.asarray(steps, dtype=np.float64)
    out = []
    for h in lags:
        h = int(h)
        if h < 1:
            raise ValueError(f"lags must be >= 1, got {h}")
        parts = []
        if k.shape[1] > 2 * h:
            parts.append((k[:, :-2 * h] - 2 * k[:, h:-h] + k[:, 2 * h:]).ravel())
        if k.shape[0] > 2 * h:
            parts.append((k[:-2 * h] - 2 * k[h:-h] + k[2 * h:]).ravel())
        v = np.concatenate(parts) if parts else np.empty(0)
        v = v[np.isfinite(v) & (np.abs(v) <= trim)]
        out.append(float(np.sqrt(np.mean(v * v))) if v.size else float("nan"))
    return np.array(out)


def depth_levels(depth: np.ndarray, *, z_range: tuple[float, float] | None = None, float32: bool = False,
                 min_count: int = 1) -> np.ndarray:
    """The distinct depth levels of a frame, sorted, float64 metres: the one level extractor behind
    both level-spacing statistics (this module's and :func:`synthrgbd.validate.stats.level_spacing`).

    Parameters
    ----------
    depth : (H, W) array_like
        z-depth in metres, 0 / NaN = missing.
    z_range : (float, float), optional
        Only depths in this range.
    float32 : bool
        Compare depths at float32 resolution (rendered and stored depth are float32).
    min_count : int
        Only levels that at least this many pixels hold.
    """
    z = np.asarray(depth, dtype=np.float64)
    z = z[np.isfinite(z) & (z > 0)]
    if z_range is not None:
        z = z[(z >= z_range[0]) & (z <= z_range[1])]
    if float32:
        z = z.astype(np.float32)
    if min_count <= 1:
        return np.unique(z).astype(np.float64)
    levels, counts = np.unique(z, return_counts=True)
    return levels[counts >= min_count].astype(np.float64)


def level_spacing(depth: np.ndarray, z_range: tuple[float, float] | None = None,
                  max_gap: float = 0.05) -> dict:
    """Spacing of adjacent distinct depth levels in a frame.

    Parameters
    ----------
    depth : (H, W) array_like
        z-depth in metres, 0 / NaN = missing.
    z_range : (float, float), optional
        Only levels in this range are used.
    max_gap : float
        Adjacent levels farther apart than this (m) are a gap in the scene, not one lattice step.

    Returns
    -------
    dict
        ``per_z1z2_mm_per_m2``: median of ``(z2 - z1) / (z1 z2)`` in mm per m^2 (the lattice constant
        ``1000 / (8 f b)``); ``per_z2_mm_per_m2``: median of ``(z2 - z1) / z1^2``; ``n_levels``.
    """
    lv = depth_levels(depth, z_range=z_range)
    if lv.size < 2:
        nan = float("nan")
        return {"per_z1z2_mm_per_m2": nan, "per_z2_mm_per_m2": nan, "n_levels": int(lv.size)}
    z1, z2 = lv[:-1], lv[1:]
    keep = (z2 - z1) < max_gap
    dz = (z2 - z1)[keep]
    z1, z2 = z1[keep], z2[keep]
    return {"per_z1z2_mm_per_m2": float(np.median(1000 * dz / (z1 * z2))),
            "per_z2_mm_per_m2": float(np.median(1000 * dz / z1 ** 2)), "n_levels": int(lv.size)}
