"""Kinect v1 (PrimeSense PS1080) triangulation constants and depth <-> disparity conversions.

The Kinect v1 measures the horizontal shift (disparity) of a projected IR dot pattern between the
projector and the IR camera, to 1/8 pixel, and reports it as an 11-bit integer ``raw``. Its depth is

    z = f * b / d,          d = disparity in IR-camera pixels,

and the NYU Depth V2 toolbox (``depth_rel2depth_abs.m``; ``camera_params.m`` depthParam1/2) converts
the raw value with

    z = 351.3 / (1092.5 - raw)  metres,

so ``8 * f * b = 351.3`` px*m (f*b = 43.9125 px*m; with the NYU IR focal length f = 582.62 px this is
b = 7.54 cm) and one raw step is 1/8 pixel of disparity. Adjacent depth levels z1 < z2 therefore obey

    (z2 - z1) / (z1 * z2) = 1 / (8 f b) = 2.8466 mm per m^2,

which is what real Kinect v1 frames show (2.87 - 2.96 mm/m^2 measured as dz/z^2 at one level, which
is 1/(8fb) * (1 + 1/(1092.5 - raw)); see docs/sensor.md). Raw 2047 means "no measurement".

Disparity here is always in the Kinect IR camera's pixels, whatever camera rendered the depth: the
lattice is a property of the sensor, not of the image the depth was registered to.
"""

from __future__ import annotations

import numpy as np

#: 8 * f * b in px*m: NYU Depth V2 toolbox, depthParam1 (camera_params.m).
NYU_DEPTH_PARAM1 = 351.3
#: The raw value at zero disparity: NYU Depth V2 toolbox, depthParam2 (camera_params.m).
NYU_DEPTH_PARAM2 = 1092.5
#: Disparity sub-pixel steps per pixel of the PS1080 (1/8 pixel; Konolige & Mihelich, "Technical
#: description of Kinect calibration", ROS wiki 2011; Khoshelham & Elberink, Sensors 2012).
SUBPIXEL_STEPS = 8
#: f * b in px*m implied by the NYU constants.
FOCAL_BASELINE = NYU_DEPTH_PARAM1 / SUBPIXEL_STEPS
#: Projector-to-IR-camera baseline in metres (Khoshelham & Elberink 2012: about 7.5 cm).
BASELINE_M = 0.075
#: NYU IR (depth) camera focal length in px (camera_params.m fx_d).
NYU_IR_FX = 582.6244816773795
#: 11-bit raw code of a missing measurement.
RAW_INVALID = 2047
#: The range the Kinect v1 reports reliably (Microsoft: 0.8-4 m default mode; the raw stream goes
#: from about 0.5 m to 8-10 m; the NYU toolbox clips at 10 m). Our default valid range.
Z_MIN = 0.5
Z_MAX = 8.0


def depth_to_disparity(depth: np.ndarray, focal_baseline: float = FOCAL_BASELINE) -> np.ndarray:
    """Disparity ``d = f*b / z`` in pixels; 0 where the depth is missing (0, NaN or inf).

    Parameters
    ----------
    depth : array_like
        z-depth in metres.
    focal_baseline : float
        f * b in px*m.

    Returns
    -------
    numpy.ndarray
        float64 disparity in pixels, 0 = missing.
    """
    z = np.asarray(depth, dtype=np.float64)
    ok = np.isfinite(z) & (z > 0)
    out = np.zeros(z.shape, dtype=np.float64)
    np.divide(focal_baseline, z, out=out, where=ok)
    return out


def disparity_to_depth(disparity: np.ndarray, focal_baseline: float = FOCAL_BASELINE) -> np.ndarray:
    """Depth ``z = f*b / d`` in metres; 0 where the disparity is not positive and finite.

    Parameters
    ----------
    disparity : array_like
        Disparity in pixels.
    focal_baseline : float
        f * b in px*m.

    Returns
    -------
    numpy.ndarray
        float64 depth in metres, 0 = missing.
    """
    return depth_to_disparity(disparity, focal_baseline)  # the same reciprocal map


def depth_to_raw(depth: np.ndarray, depth_param1: float = NYU_DEPTH_PARAM1,
                 depth_param2: float = NYU_DEPTH_PARAM2) -> np.ndarray:
    """Continuous (unrounded) Kinect raw code ``raw = p2 - p1 / z``; NaN where the depth is missing.

    Parameters
    ----------
    depth : array_like
        z-depth in metres.
    depth_param1, depth_param2 : float
        The NYU toolbox constants (8 f b in px*m, and the zero-disparity raw code).

    Returns
    -------
    numpy.ndarray
        float64 raw codes (round them to get the sensor's integer output).
    """
    z = np.asarray(depth, dtype=np.float64)
    ok = np.isfinite(z) & (z > 0)
    return np.where(ok, depth_param2 - depth_param1 / np.where(ok, z, 1.0), np.nan)


def raw_to_depth(raw: np.ndarray, depth_param1: float = NYU_DEPTH_PARAM1,
                 depth_param2: float = NYU_DEPTH_PARAM2, invalid: int | None = RAW_INVALID) -> np.ndarray:
    """Depth in metres from Kinect raw codes, ``z = p1 / (p2 - raw)`` (NYU toolbox); 0 = missing.

    Parameters
    ----------
    raw : array_like
        Raw codes (integers from the sensor, or floats).
    depth_param1, depth_param2 : float
        The NYU toolbox constants.
    invalid : int or None
        The raw code that means "missing" (2047), or None.

    Returns
    -------
    numpy.ndarray
        float64 depth in metres; 0 where ``raw`` is invalid, NaN, or at or beyond zero disparity.
    """
    r = np.asarray(raw, dtype=np.float64)
    den = depth_param2 - r
    ok = np.isfinite(den) & (den > 0)
    if invalid is not None:
        ok &= r != invalid
    out = np.zeros(r.shape, dtype=np.float64)
    np.divide(depth_param1, den, out=out, where=ok)
    return out


def quantize_depth(depth: np.ndarray, depth_param1: float = NYU_DEPTH_PARAM1,
                   depth_param2: float = NYU_DEPTH_PARAM2) -> np.ndarray:
    """Snap depth to the nearest level of the Kinect disparity lattice ``z = p1 / (p2 - k)``, k integer.

    Parameters
    ----------
    depth : array_like
        z-depth in metres, 0 / NaN = missing.
    depth_param1, depth_param2 : float
        The lattice constants (NYU defaults: levels 1/8 px of disparity apart).

    Returns
    -------
    numpy.ndarray
        float64 quantized depth, 0 = missing (also where the rounded code reaches zero disparity).
    """
    raw = np.rint(depth_to_raw(depth, depth_param1, depth_param2))
    return raw_to_depth(raw, depth_param1, depth_param2, invalid=None)


def lattice_levels(z_min: float, z_max: float, depth_param1: float = NYU_DEPTH_PARAM1,
                   depth_param2: float = NYU_DEPTH_PARAM2) -> np.ndarray:
    """All depth levels of the lattice in ``[z_min, z_max]``, ascending (metres).

    Parameters
    ----------
    z_min, z_max : float
        The depth interval in metres (``0 < z_min <= z_max``).
    depth_param1, depth_param2 : float
        The lattice constants.

    Returns
    -------
    numpy.ndarray
        float64 depths.
    """
    k_lo = np.ceil(depth_param2 - depth_param1 / z_min)
    k_hi = np.floor(depth_param2 - depth_param1 / z_max)
    k = np.arange(k_lo, k_hi + 1)
    return depth_param1 / (depth_param2 - k)


def level_spacing_mm_per_m2(depth_param1: float = NYU_DEPTH_PARAM1) -> float:
    """The lattice constant ``(z2 - z1) / (z1 z2) = 1 / (8 f b)`` in mm per m^2 (2.8466 for NYU)."""
    return 1000.0 / depth_param1
