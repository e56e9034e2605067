"""Floor-plane refinement of a gravity estimate.

The authors' gravity estimator (:func:`synthrgbd.hha.geocentric`) aligns the up direction with the
dominant horizontal / vertical normals of the whole frame; furniture sides and other non-layout
surfaces bias it by 1-2 degrees in some rooms. When the floor is visible, a least-squares plane
through the floor pixels gives the up direction (its normal) and the camera height directly.
:func:`fit_floor` finds that plane from a rough up estimate.

Conventions as in :mod:`synthrgbd.hha`: OpenCV camera frame (x right, y down, z forward), metres,
"up" is the world up direction expressed in the camera frame. The camera sits at the origin, so a
floor below the camera has ``n . P = -camera_height`` for its unit upward normal ``n``.

Algorithm (fully vectorised):

1. Candidates: valid pixels with finite points, and, when normals are given, whose normal is within
   ``max_tilt`` degrees of ``up`` or ``-up`` (walls and furniture sides drop out).
2. Cluster search on a strided subsample (at most ~40k points): histogram of heights ``h = P . up`` in
   1 cm bins (``np.bincount``), summed over a 5 cm window; the floor is the lowest window holding at
   least ``min_pixels`` pixels (subsample counts scaled back up), climbed to its local maximum so the
   seed sits on the floor's peak rather than on its lower rim.
3. Plane fit (eigenvector of the smallest eigenvalue of the 3x3 covariance, ``np.linalg.eigh``) to the
   points within 5 cm of that height, then to the points within shrinking distance bands of the
   current plane (5, 2.5, 1.5 cm).
4. Steps 2-3 run a second time from the fitted normal: with the tilt error gone the height histogram
   is sharp, so a wrong cluster picked from a smeared first histogram is corrected.
5. The final fits use **all** candidates: twice a band of ``max(3 * rms, 1 cm)``; then the same
   from the plane of the largest 8-connected image region of those inliers alone (a surface just
   above the floor but apart from it, such as a plinth, is its own region); then three
   Tukey-biweight refits of those inliers (cut-off 4.685 robust standard deviations of their
   residuals, at least 2 mm), so that a horizontal surface 1-2 cm above the floor inside the band
   (a rug, a plinth) does not tilt the plane. The normal is oriented to agree with ``up``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Integral, Real

import numpy as np

from ..errors import InputError, check_direction, check_mask

__all__ = ["FloorPlane", "fit_floor"]

_BIN = 0.01  # metres, height-histogram bin
_WINDOW_BINS = 5  # bins summed into one cluster window (5 cm: a floor seen with a slightly wrong up)
_SEED_BAND = 0.05  # metres, half-width of the first selection around the cluster's height
_COARSE_BANDS = (0.05, 0.025, 0.015)  # metres, shrinking |distance to plane| bands (subsample)
_FINAL_SIGMAS = 3.0  # final band = max(3 rms, _MIN_BAND)
_MIN_BAND = 0.01  # metres: the band never shrinks below 1 cm, so noise cannot make it collapse
_FINAL_ITERATIONS = 2
_SUBSAMPLE_TARGET = 20_000  # points for the cluster search and the coarse fits
_ROBUST_ITERATIONS = 3  # Tukey-biweight refits after the band fits
_TUKEY_C = 4.685  # the biweight's usual constant, in robust standard deviations (1.4826 MAD)
_MIN_SCALE = 0.002  # metres: the biweight's cut-off never shrinks below 2 mm
_REFERENCE_PIXELS = 640 * 480  # min_pixels is meant for a 640x480 frame; smaller frames scale it


@dataclass(frozen=True)
class FloorPlane:
    """A fitted floor plane.

    Attributes
    ----------
    up : (3,) unit world-up direction in the camera frame: the fitted floor plane's normal, oriented
        to agree with the initial estimate (``up . up_initial > 0``).
    camera_height : float, metres, the camera centre's distance above the fitted plane (> 0 for a
        camera above the floor); ``up . P + camera_height = 0`` on the plane.
    inliers : int, the number of pixels the final fit used.
    rms : float, metres, RMS distance of those inliers to the plane.
    """

    up: np.ndarray
    camera_height: float
    inliers: int
    rms: float


# ----------------------------------------------------------------------------------------------
# input checking


def _numeric(arr: np.ndarray) -> bool:
    kind = arr.dtype
    return kind.kind in "iuf"  # signed / unsigned integers and floats; not bool, complex or objects


def _check_points(points) -> np.ndarray:
    arr = np.asarray(points)
    if arr.ndim != 3 or arr.shape[-1] != 3:
        raise InputError(f"points: expected an (H, W, 3) array of camera-frame metres, got shape {arr.shape}")
    if not _numeric(arr):
        raise InputError(f"points: expected a numeric array, got dtype {arr.dtype}")
    return arr


def _check_valid(valid, shape: tuple[int, int]) -> np.ndarray:
    return check_mask(valid, shape, "valid", " (the points' H, W)")


def _check_up(up) -> np.ndarray:
    return check_direction(up, "up", "camera frame", 1e-12)


def _check_normals(normals, shape: tuple[int, ...]) -> np.ndarray | None:
    if normals is None:
        return None
    n = np.asarray(normals)
    if n.shape != shape:
        raise InputError(
            f"normals: expected an array of shape {shape} (the points' shape), got shape {n.shape}"
        )
    if not _numeric(n):
        raise InputError(f"normals: expected a numeric array, got dtype {n.dtype}")
    return n


def _check_min_pixels(min_pixels) -> int:
    if isinstance(min_pixels, bool) or not isinstance(min_pixels, Integral) or min_pixels < 3:
        raise InputError(f"min_pixels: expected an integer >= 3 (a plane needs 3 points), got {min_pixels!r}")
    return int(min_pixels)


def _check_max_tilt(max_tilt) -> float:
    if isinstance(max_tilt, bool) or not isinstance(max_tilt, Real) or not (0.0 < float(max_tilt) < 90.0):
        raise InputError(f"max_tilt: expected degrees with 0 < max_tilt < 90, got {max_tilt!r}")
    return float(max_tilt)


# ----------------------------------------------------------------------------------------------
# the algorithm


def _fit_plane(P: np.ndarray, towards: np.ndarray, w: np.ndarray | None = None
               ) -> tuple[np.ndarray, float, float] | None:
    """Least-squares plane of (N, 3) points: (unit normal with ``n . towards > 0``, offset d, rms).

    The plane is ``n . P + d = 0``; the normal is the covariance's eigenvector of the smallest
    eigenvalue, which minimises the sum of squared orthogonal distances. The moments go through BLAS
    (``ones @ P``, ``P.T @ P``): numpy's axis-0 reductions over an (N, 3) array measured 5-10x slower.
    Raw moments minus the mean's outer product lose ~1e-15 N m^2 to cancellation, far below what
    moves the normal.
    """
    if len(P) < 3:
        return None
    if w is None:
        w = np.ones(len(P))
    N = float(w.sum())
    if not N > 0:
        return None
    mean = (w @ P) / N
    cov = (P.T * w) @ P - N * np.outer(mean, mean)
    ev, V = np.linalg.eigh(cov)
    if not ev[1] > 1e-12 * max(ev[2], 1e-300):  # collinear (or coincident) points: no unique plane
        return None
    n = V[:, 0]
    if n @ towards < 0:
        n = -n
    return n, -float(n @ mean), math.sqrt(max(float(ev[0]), 0.0) / N)


def _dot_last(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``a @ v`` over the last axis of an (H, W, 3) array, flattened to (H * W,).

    ``Geocentric.normals`` is a (3, H, W) array seen as (H, W, 3): read as such it goes through one
    gemv without the copy that ``a @ v`` would make.
    """
    planes = np.moveaxis(a, -1, 0)
    if planes.flags.c_contiguous:
        return v @ planes.reshape(3, -1)
    return a.reshape(-1, 3) @ v


def _lowest_cluster(h: np.ndarray, weight: float, min_count: int) -> float | None:
    """Height of the lowest 5 cm window of ``h`` holding ``min_count`` pixels, or None.

    Each subsample point stands for ``weight`` pixels. The window found first is on the cluster's
    lower rim; it is moved up while the window count grows, so the seed is the cluster's peak.
    """
    lo = float(h.min())
    idx = ((h - lo) / _BIN).astype(np.intp)
    counts = np.bincount(idx).astype(np.float64) * weight
    cum = np.concatenate(([0.0], np.cumsum(counts)))
    k = min(_WINDOW_BINS, len(counts))
    window = cum[k:] - cum[:-k]  # window[i] = pixels in bins i .. i + k - 1
    hits = np.flatnonzero(window >= min_count)
    if hits.size == 0:
        return None
    i = int(hits[0])
    # Climb to the local maximum (vectorised: the first later window that is smaller than its
    # predecessor ends the climb).
    drops = np.flatnonzero(np.diff(window[i:]) < 0)
    i += int(drops[0]) if drops.size else len(window) - 1 - i
    return lo + (i + k / 2.0) * _BIN


def _band_fits(P: np.ndarray, plane, bands, towards: np.ndarray):
    """Refit ``plane`` to the points of ``P`` within each band in turn; None when a fit fails."""
    for band in bands:
        n, d, rms = plane
        if band is None:  # the adaptive final band
            band = max(_FINAL_SIGMAS * rms, _MIN_BAND)
        sel = np.abs(P @ n + d) < band
        plane = _fit_plane(np.compress(sel, P, axis=0), towards)  # compress: 3x faster than P[sel]
        if plane is None:
            return None, sel
    return plane, sel


def _robust_refit(P: np.ndarray, plane, towards: np.ndarray):
    """Tukey-biweight refits of ``plane`` to the inliers ``P``: a horizontal surface a centimetre or
    two above the floor (a rug, a cabinet's plinth) shares the band fits' 1.5 cm band and tilts the
    least-squares plane; with weights scaled by the floor's own spread (its residuals' MAD, at
    least 2 mm) that surface gets weight 0 and the floor alone decides."""
    for _ in range(_ROBUST_ITERATIONS):
        n, d, _ = plane
        r = P @ n + d
        mad = float(np.median(np.abs(r - np.median(r))))
        c = max(_TUKEY_C * 1.4826 * mad, _MIN_SCALE)
        u = np.clip(1.0 - (r / c) ** 2, 0.0, None)
        refit = _fit_plane(P, towards, u * u)
        if refit is None:
            break
        plane = refit
    return plane


def _largest_piece(C: np.ndarray, pixel: np.ndarray, sel: np.ndarray, plane, shape, towards):
    """Refit from the largest 8-connected image region of the inliers alone, then band-fit again.

    A horizontal surface within the band of the floor but apart from it (a cabinet's plinth 2 cm
    up, seen as its own region because its riser's normals are not horizontal) tilts the plane
    through both into a compromise no band or weighting undoes. The largest region is floor only;
    its plane, extended by the adaptive band, takes in every other piece of floor and leaves out
    the surfaces above it. Returns (plane, sel), unchanged when there is one region or a fit fails.
    """
    import cv2

    H, W = shape
    pix = pixel[sel]
    img = np.zeros(H * W, np.uint8)
    img[pix] = 1
    n_regions, labels = cv2.connectedComponents(img.reshape(H, W), connectivity=8)
    if n_regions <= 2:  # background + one region
        return plane, sel
    region = labels.ravel()[pix]
    counts = np.bincount(region)
    counts[0] = 0
    largest = int(counts.argmax())
    seed = _fit_plane(np.compress(region == largest, np.compress(sel, C, axis=0), axis=0), towards)
    if seed is None:
        return plane, sel
    refit, refit_sel = _band_fits(C, seed, (None,) * _FINAL_ITERATIONS, towards)
    return (plane, sel) if refit is None else (refit, refit_sel)


def _search_and_fit(S: np.ndarray, up: np.ndarray, weight: float, min_count: int):
    """Cluster search on the subsample ``S`` along ``up``, then the coarse band fits."""
    h = S @ up
    h0 = _lowest_cluster(h, weight, min_count)
    if h0 is None:
        return None
    plane = _fit_plane(np.compress(np.abs(h - h0) < _SEED_BAND, S, axis=0), up)
    if plane is None:
        return None
    plane, _ = _band_fits(S, plane, _COARSE_BANDS, up)
    return plane


def fit_floor(points: np.ndarray, valid: np.ndarray, up: np.ndarray, normals: np.ndarray | None = None, *,
              min_pixels: int = 2000, max_tilt: float = 20.0) -> FloorPlane | None:
    """Fit the floor plane and return its normal (the refined up) and the camera height.

    Parameters
    ----------
    points : (H, W, 3) array
        Camera-frame points in metres (``Geocentric.points``).
    valid : (H, W) bool array
        True where ``points`` holds a measurement.
    up : (3,) array
        Initial up direction in the camera frame (e.g. ``Geocentric.gravity``), good to a few degrees
        (5 degrees is fine). Its sign matters: the floor is the lowest surface along it.
    normals : (H, W, 3) array, optional
        Unit surface normals (NaN allowed; either orientation). When given, only pixels whose normal
        is within ``max_tilt`` degrees of ``up`` or ``-up`` are candidates, which keeps the bottoms of
        walls and furniture sides out of the fit. Without them every valid pixel is a candidate.
    min_pixels : int
        Pixels the floor must hold, for a 640x480 frame; frames with fewer pixels scale it by
        their pixel count (``max(3, ceil(min_pixels * H * W / 307200))``), larger frames use it as is.
        The final fit must also keep at least this many inliers.
    max_tilt : float
        Degrees, 0 < max_tilt < 90: the normals' filter, and the largest angle allowed between the
        fitted normal and ``up``.

    Returns
    -------
    FloorPlane or None
        The fitted plane; None when no height cluster holds enough candidates, a fit degenerates, or
        the fitted normal is more than ``max_tilt`` degrees from ``up`` (keep the initial estimate).

    Raises
    ------
    InputError
        For arrays of the wrong shape or type, a non-finite or zero ``up``, ``min_pixels < 3`` or
        ``max_tilt`` outside (0, 90).
    """
    pts = _check_points(points)
    H, W = pts.shape[:2]
    mask = _check_valid(valid, (H, W))
    u0 = _check_up(up)
    nrm = _check_normals(normals, pts.shape)
    min_pixels = _check_min_pixels(min_pixels)
    max_tilt = _check_max_tilt(max_tilt)
    cos_tilt = math.cos(math.radians(max_tilt))

    if H * W < _REFERENCE_PIXELS:  # a 160x120 frame cannot hold a 640x480 frame's floor pixel count
        min_pixels = max(3, math.ceil(min_pixels * H * W / _REFERENCE_PIXELS))

    keep = mask.ravel()
    if nrm is not None:
        # |n . up| >= cos(max_tilt) either sign; NaN normals compare False and drop out.
        with np.errstate(invalid="ignore"):
            keep = keep & (np.abs(_dot_last(nrm, u0)) >= cos_tilt)
    C = np.compress(keep, pts.reshape(-1, 3), axis=0).astype(np.float64, copy=False)
    pixel = np.flatnonzero(keep)  # C's pixel indices, for the connected components below
    finite = np.isfinite(C @ np.ones(3))  # one gemv instead of isfinite(C).all(axis=1): NaN/inf survive a sum
    if not finite.all():
        C = np.compress(finite, C, axis=0)
        pixel = pixel[finite]
    if len(C) < min_pixels:
        return None

    # A strided subsample for the search and the coarse fits: the strides keep the image coverage.
    step = max(1, len(C) // _SUBSAMPLE_TARGET)
    S = np.ascontiguousarray(C[::step])  # contiguous once: a strided S would be copied by every S @ n
    weight = len(C) / len(S)  # pixels each subsample point stands for

    plane = _search_and_fit(S, u0, weight, min_pixels)
    if plane is None:
        return None
    # Second pass from the fitted normal: a sharp histogram, so the lowest cluster is the right one.
    plane = _search_and_fit(S, plane[0], weight, min_pixels)
    if plane is None:
        return None

    # Full resolution: all inliers.
    plane, sel = _band_fits(C, plane, (None,) * _FINAL_ITERATIONS, u0)
    if plane is None:
        return None
    plane, sel = _largest_piece(C, pixel, sel, plane, (H, W), u0)
    inliers = int(np.count_nonzero(sel))
    if inliers < min_pixels:
        return None
    plane = _robust_refit(np.compress(sel, C, axis=0), plane, u0)
    n, d, rms = plane
    if float(n @ u0) < cos_tilt:  # n is oriented to u0, so this is the angle test
        return None
    return FloorPlane(up=n, camera_height=d, inliers=inliers, rms=rms)
