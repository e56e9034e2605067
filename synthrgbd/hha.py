"""Geocentric HHA encoding of depth (Gupta et al., ECCV 2014), exact to the authors' MATLAB code.

HHA turns a depth map into three 8-bit channels a CNN can learn from:

* **R, disparity**: ``31000 / max(Z_cm, 100)``; everything nearer than 31000 / 254.5 cm = 1.218 m
  rounds to 255 (the 1 m clamp itself never shows in 8 bits); 4 m gives 78, 10 m gives 31.
* **G, height** above the floor in centimetres; the floor is the lowest point of the frame, or 130 cm
  below the camera when the lowest point is less than 90 cm below it; 254.5 cm and above give 255.
* **B, angle** between the surface normal and gravity in degrees, plus 38 (``128 - 90``): the floor is
  near 38, walls near 128, the ceiling near 218; a normal that cannot be estimated counts as 180.

The steps follow rcnn-depth ``saveHHA.m`` / ``processDepthImage.m`` / ``computeNormalsSquareSupport.m``
/ ``getYDir.m`` / ``getRMatrix.m`` (see ``docs/hha.md``), vectorised: box sums with ``cv2.boxFilter``
and the 3x3 plane fits solved in closed form for every pixel at once.

Pixel coordinates: the toolkit numbers pixel centres from 0 (:class:`synthrgbd.camera.Intrinsics`);
the MATLAB code numbers them from 1. :func:`matlab_intrinsics` is the one place that converts a
MATLAB camera matrix (such as the NYU toolbox's) to the toolkit's convention.

Gravity: the public API speaks of the **up** direction in the OpenCV camera frame (``gravity`` =
``Camera.gravity_in_camera()``). The MATLAB code works with ``yDir``, the downward direction (it
starts from the camera's +y, which points down in an upright image); ``yDir = -gravity``.
"""

from __future__ import annotations

import threading
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from .camera import Intrinsics
from .errors import InputError

__all__ = [
    "tune_malloc",
    "Geocentric",
    "geocentric",
    "encode_hha",
    "encode_disparity",
    "matlab_intrinsics",
    "NYU_MATLAB",
    "DISPARITY_CONSTANT",
    "MIN_DEPTH_CM",
    "ANGLE_OFFSET",
    "DEFAULT_FLOOR_DROP_CM",
    "FLOOR_DROP_THRESHOLD_CM",
]

# The constants of saveHHA.m / processDepthImage.m.
DISPARITY_CONSTANT = 31000.0  # R = 31000 / Z_cm: 1 m -> 310 (saturates), 2 m -> 155, 4 m -> 77.5
MIN_DEPTH_CM = 100.0  # depth is clamped to >= 1 m before the division ("prevent large disparities")
ANGLE_OFFSET = 128.0 - 90.0  # B = angle + 38: 0..217 degrees fit in 8 bits ("keeping some slack")
FLOOR_DROP_THRESHOLD_CM = -90.0  # a lowest point less than 90 cm below the camera is not taken as floor
DEFAULT_FLOOR_DROP_CM = -130.0  # ... then the floor is assumed 1.3 m below the camera

_ANGLE_WINDOW_RADIUS = 3  # 7x7 normals for the angle channel
_GRAVITY_WINDOW_RADIUS = 10  # 21x21 normals for the gravity estimate
_GRAVITY_STAGES = ((45.0, 5), (15.0, 5))  # (threshold in degrees, iterations)
_HOLE_MODES = ("zero", "matlab")


def matlab_intrinsics(fx: float, fy: float, cx: float, cy: float, width: int = 640,
                      height: int = 480) -> Intrinsics:
    """Toolkit intrinsics from a MATLAB (1-based pixel) camera matrix.

    MATLAB's ``getPointCloudFromZ`` uses ``X = (u - cx) Z / fx`` with ``u = 1..W``; the toolkit uses
    ``u = 0..W-1``, so the same rays need ``cx - 1`` and ``cy - 1``.

    Parameters
    ----------
    fx, fy, cx, cy : float
        The MATLAB camera matrix entries (principal point 1-based).
    width, height : int
        Image size in pixels.

    Returns
    -------
    Intrinsics
        The same camera with a 0-based principal point.
    """
    return Intrinsics(float(fx), float(fy), float(cx) - 1.0, float(cy) - 1.0, int(width), int(height))


# The NYU Depth v2 colour camera exactly as the authors' MATLAB code used it (NYU toolbox numbers,
# 1-based): use it to reproduce their HHA of real NYUD2 frames.
NYU_MATLAB = matlab_intrinsics(518.85790117450188, 519.46961112127485, 325.58244941119034,
                               253.73616633400465, 640, 480)


@dataclass(frozen=True)
class Geocentric:
    """The geocentric quantities behind an HHA image (all float64, camera = OpenCV frame).

    Attributes
    ----------
    points : (H, W, 3) camera-frame points in metres (0 at holes).
    normals : (H, W, 3) unit normals from the 7x7 plane fits, oriented as in the MATLAB code:
        ``N.P >= 0``, i.e. pointing away from the camera; NaN where the window held fewer than two
        valid pixels (MATLAB gets 0 / 0 there).
    gravity : (3,) unit **up** direction in the camera frame (given, or estimated from 21x21 normals).
    height : (H, W) height above the floor in metres (the G channel is ``100 * height``).
    angle : (H, W) angle between the normal and the downward direction in degrees (floor ~0, walls ~90,
        ceiling ~180); 180 where the normal is NaN.
    disparity : (H, W) ``31000 / max(Z_cm, 100)`` (the R channel before rounding).
    valid : (H, W) bool, True where the depth held a measurement.
    floor_offset : float, the camera height above the floor in metres that was used.
    estimated_gravity : bool, whether ``gravity`` was estimated.
    """

    points: np.ndarray
    normals: np.ndarray
    gravity: np.ndarray
    height: np.ndarray
    angle: np.ndarray
    disparity: np.ndarray
    valid: np.ndarray
    floor_offset: float
    estimated_gravity: bool


# ----------------------------------------------------------------------------------------------
# input checking


def _check_depth(depth, intrinsics: Intrinsics | None) -> np.ndarray:
    try:
        arr = np.asarray(depth)
    except Exception as exc:  # pragma: no cover - exotic array-likes
        raise InputError(f"depth: expected a 2-D array of metres, got {type(depth).__name__}") from exc
    if arr.ndim != 2:
        raise InputError(f"depth: expected a 2-D (H, W) array of metres, got shape {arr.shape}")
    numeric = np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)
    if arr.dtype == bool or not numeric:
        raise InputError(f"depth: expected a numeric array, got dtype {arr.dtype}")
    if intrinsics is not None:
        if not isinstance(intrinsics, Intrinsics):
            raise InputError(
                f"intrinsics: expected synthrgbd.camera.Intrinsics, got {type(intrinsics).__name__}"
            )
        if arr.shape != intrinsics.shape:
            raise InputError(
                f"depth: shape {arr.shape} does not match the intrinsics' (height, width) "
                f"{intrinsics.shape}"
            )
    return arr.astype(np.float64, copy=False)


def _check_mask(missing, shape) -> np.ndarray | None:
    if missing is None:
        return None
    m = np.asarray(missing)
    if m.shape != shape:
        raise InputError(f"missing: expected a bool mask of shape {shape}, got shape {m.shape}")
    if m.dtype != bool:
        if not (np.issubdtype(m.dtype, np.integer) or np.issubdtype(m.dtype, np.floating)):
            raise InputError(f"missing: expected a bool mask, got dtype {m.dtype}")
        m = m != 0
    return m


def _check_gravity(gravity) -> np.ndarray | None:
    if gravity is None:
        return None
    g = np.asarray(gravity, dtype=np.float64).reshape(-1)
    if g.shape != (3,) or not np.all(np.isfinite(g)) or np.linalg.norm(g) < 1e-9:
        raise InputError(f"gravity: expected a finite non-zero 3-vector (up, camera frame), got {gravity!r}")
    return g / np.linalg.norm(g)


def _check_height(camera_height) -> float | None:
    if camera_height is None:
        return None
    try:
        h = float(camera_height)
    except (TypeError, ValueError) as exc:
        raise InputError(f"camera_height: expected metres above the floor, got {camera_height!r}") from exc
    if not np.isfinite(h):
        raise InputError(f"camera_height: expected a finite number of metres, got {camera_height!r}")
    return h


# ----------------------------------------------------------------------------------------------
# the algorithm


_BAND_ROWS = 32  # rows per block of the per-pixel solve: the temporaries stay in cache


def _moments(xr: np.ndarray, yr: np.ndarray, valid: np.ndarray, terms: np.ndarray) -> np.ndarray:
    """The nine per-pixel terms of the plane fit: AtA = [x2, xy, x, y2, y, 1] w, Atb = [x, y, 1] / Z.

    ``xr = (u - cx) / fx`` is a (1, W) row and ``yr = (v - cy) / fy`` an (H, 1) column (X/Z and Y/Z do
    not depend on depth); ``w`` is 1 at valid pixels and ``inv_z`` is 0 elsewhere, so missing pixels
    drop out of every sum as MATLAB's NaN -> 0 makes them. (Summing rows first and scaling by yr
    before the column pass needs fewer passes on paper but measured slower with cv2 here.)
    ``terms`` is (9, H, W) with ``inv_z`` already in ``terms[8]``; the other eight are written.
    """
    x2, xy, wx, y2, wy, w, xz, yz, inv_z = terms
    np.copyto(w, valid)
    np.multiply(xr, w, out=wx)
    np.multiply(yr, w, out=wy)
    np.multiply(wx, xr, out=x2)
    np.multiply(wx, yr, out=xy)
    np.multiply(wy, yr, out=y2)
    np.multiply(xr, inv_z, out=xz)
    np.multiply(yr, inv_z, out=yz)
    return terms


def _box(terms, radius: int, out: np.ndarray) -> np.ndarray:
    """Unnormalised (2r+1)^2 box sums with zero padding: MATLAB ``filter2(ones(2r+1), f)``, into ``out``."""
    import cv2

    k = 2 * radius + 1
    # One 2-D call per term: faster than one interleaved multi-channel image here.
    for t, o in zip(terms, out, strict=True):
        cv2.boxFilter(t, -1, (k, k), dst=o, normalize=False, borderType=cv2.BORDER_CONSTANT)
    return out


class _Workspace:
    """Float64 scratch arrays kept for the next frame of the same size.

    A frame needs a dozen full-frame temporaries (up to 15 MB each at 640x480: about 60 MB in all,
    100 MB with a missing mask); allocating them afresh costs page faults and cold caches on every
    frame. ``ws(name, shape)`` returns the array kept under ``name`` (contents undefined), making a
    new one when the shape differs. The arrays never leave the module unless a caller asks for it
    (:func:`encode_hha` keeps nothing; :func:`geocentric` returns fresh arrays).
    """

    def __init__(self) -> None:
        self.bufs: dict[str, np.ndarray] = {}

    def __call__(self, name: str, shape: tuple) -> np.ndarray:
        a = self.bufs.get(name)
        if a is None or a.shape != shape:
            self.bufs.pop(name, None)
            a = self.bufs[name] = _aligned(shape)
        return a


_POOL: list[_Workspace] = []  # idle workspaces; one per concurrently encoding thread is made
_POOL_LOCK = threading.Lock()
_POOL_KEEP = 2  # idle workspaces kept at most


@contextmanager
def _workspace():
    """A workspace for one frame, taken from the pool and given back to it afterwards."""
    with _POOL_LOCK:
        ws = _POOL.pop() if _POOL else _Workspace()
    try:
        yield ws
    finally:
        with _POOL_LOCK:
            if len(_POOL) < _POOL_KEEP:
                _POOL.append(ws)


def _fresh(name: str, shape: tuple) -> np.ndarray:
    """A :class:`_Workspace` look-alike that allocates: for arrays that are returned to the caller."""
    return np.empty(shape)


def _axis_sums(coord: np.ndarray, radius: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Window sums of 1, c and c^2 along one axis (zero padding), for the separable no-hole path."""
    k = np.ones(2 * radius + 1)
    return (np.convolve(np.ones_like(coord), k, "same"), np.convolve(coord, k, "same"),
            np.convolve(coord * coord, k, "same"))


def _aligned(shape) -> np.ndarray:
    """An uninitialised float64 array whose data starts on a 64-byte boundary.

    ``cv2.magnitude`` (IPP) treats the first elements of a misaligned buffer apart from the rest, and
    they can come out one ulp different; aligned scratch buffers make the normals independent of
    where the allocator happened to put them.
    """
    n = int(np.prod(shape))
    buf = np.empty(n + 8)
    start = (-buf.ctypes.data % 64) // 8
    return buf[start:start + n].reshape(shape)


def _finish(x, y, z, pts, out, sl, scratch, prods=None, angle=None, down=None, first=None) -> None:
    """Normalise the unnormalised normals of one band and orient them as MATLAB does.

    Orientation: Nz > 0 first, then N.P >= 0 with P the unmasked point; a zero or NaN sign counts as
    +1. Without ``pts`` the normals stay unoriented (gravity uses only n n^T and |n.y|); ``prods``
    (6, H*W) then receives the six distinct entries of every n n^T. ``scratch`` holds three arrays
    of the band's shape (they are overwritten). With ``angle`` (H, W) and ``down`` (3,), the band's
    angles with ``down`` in degrees are written too. ``first`` = (weights, near), (H*W,) arrays,
    receives :func:`_first_pass` of the band's |ny|.
    """
    import cv2

    inv, dot, tmp = scratch
    cv2.magnitude(x, y, inv)
    cv2.magnitude(inv, z, inv)
    np.divide(1.0, inv, out=inv)
    if pts is not None:
        # Flipping to Nz > 0 and then to N.P >= 0 multiplies by sign(N.P) alone, except where N.P is
        # exactly 0: there only the first flip acts.
        np.multiply(x, pts[0][sl], out=dot)
        np.multiply(y, pts[1][sl], out=tmp)
        dot += tmp
        np.multiply(z, pts[2][sl], out=tmp)
        dot += tmp
        flip = dot < 0
        tie = dot == 0
        if tie.any():
            flip |= tie & (z < 0)
        np.negative(inv, out=inv, where=flip)
    nx, ny, nz = out[0][sl], out[1][sl], out[2][sl]
    np.multiply(x, inv, out=nx)
    np.multiply(y, inv, out=ny)
    np.multiply(z, inv, out=nz)
    if prods is not None:
        w = nx.shape[1]
        ps = slice(sl.start * w, sl.start * w + nx.size)
        for row, (a, b) in enumerate(((nx, nx), (nx, ny), (nx, nz), (ny, ny), (ny, nz), (nz, nz))):
            np.multiply(a, b, out=prods[row, ps].reshape(nx.shape))
        if first is not None:
            sim = np.abs(ny, out=tmp)
            _first_pass(sim, first[0][ps].reshape(nx.shape), first[1][ps].reshape(nx.shape))
    if angle is not None:
        cos_a = angle[sl]
        np.multiply(nx, down[0], out=cos_a)
        np.multiply(ny, down[1], out=tmp)
        cos_a += tmp
        np.multiply(nz, down[2], out=tmp)
        cos_a += tmp
        # MATLAB's max(-1, NaN) is -1 (max ignores NaN), and so is np.fmax: an undefined normal ends
        # up at 180 degrees.
        np.fmax(cos_a, -1.0, out=cos_a)
        np.minimum(cos_a, 1.0, out=cos_a)
        np.arccos(cos_a, out=cos_a)
        cos_a *= 180.0 / np.pi


def _band_scratch(n: int, width: int) -> list[np.ndarray]:
    """``n`` aligned (_BAND_ROWS, width) scratch arrays for the per-band solves."""
    return list(_aligned((n, _BAND_ROWS, width)))


def _solve(sums, pts=None, prods=None, out=None, angle=None, down=None) -> np.ndarray:
    """Unit plane normals from the nine box sums (the closed-form 3x3 solve of the MATLAB code).

    The unnormalised solution adj(AtA) Atb has the direction of inv(AtA) Atb up to the sign of
    det(AtA), which the orientation fixes, so no division by the determinant is needed. A window
    with fewer than two valid pixels gives NaN, as in MATLAB. Returns (3, H, W): nx, ny, nz.
    ``prods``, if given, receives the six n n^T terms (see :func:`_finish`); ``out``, if given, the
    normals; ``angle`` and ``down``, if given, are passed on to :func:`_finish`.
    """
    shape = sums[0].shape
    if out is None:
        out = np.empty((3,) + shape)
    bufs = _band_scratch(13, shape[1])
    with np.errstate(invalid="ignore", divide="ignore"):
        for r0 in range(0, shape[0], _BAND_ROWS):
            sl = slice(r0, r0 + _BAND_ROWS)
            a1, a2, a3, a4, a5, a6, b1, b2, b3 = (t[sl] for t in sums)
            rows = a1.shape[0]
            A, D, G, E, Hh, K, x, y, z, t, s0, s1, s2 = (b[:rows] for b in bufs)
            for res, (p, q), (u, v) in ((A, (a4, a6), (a5, a5)), (D, (a3, a5), (a2, a6)),
                                        (G, (a2, a5), (a3, a4)), (E, (a1, a6), (a3, a3)),
                                        (Hh, (a2, a3), (a1, a5)), (K, (a1, a4), (a2, a2))):
                np.multiply(p, q, out=res)
                np.multiply(u, v, out=t)
                res -= t
            for res, (p, q, r) in ((x, (A, D, G)), (y, (D, E, Hh)), (z, (G, Hh, K))):
                np.multiply(p, b1, out=res)
                np.multiply(q, b2, out=t)
                res += t
                np.multiply(r, b3, out=t)
                res += t
            # a6 counts the window's valid pixels (exact: sums of 0/1). With 0 or 1 of them MATLAB's
            # direct sums make adj(AtA) exactly 0 and N = 0/0 = NaN; cv2's running sums can leave a
            # 1e-17 residue there instead, so the NaN is set explicitly.
            np.copyto(x, np.nan, where=a6 < 1.5)
            _finish(x, y, z, pts, out, sl, (s0[:rows], s1[:rows], s2[:rows]), prods, angle, down)
    return out


_PLANE_CACHE: dict = {}


def _separable_planes(xr: np.ndarray, yr: np.ndarray, radius: int) -> tuple:
    """The depth-independent factors of :func:`_solve_separable` for one camera and window.

    They depend only on the intrinsics and the window, so the last camera's are kept: encoding a
    sequence of frames from one camera computes them once. They are never written to.
    """
    key = (xr.tobytes(), yr.tobytes(), radius)
    hit = _PLANE_CACHE.get(key)
    if hit is not None:
        return hit
    su0, su1, su2 = (t[None, :] for t in _axis_sums(xr.ravel(), radius))
    sv0, sv1, sv2 = (t[:, None] for t in _axis_sums(yr.ravel(), radius))
    vu = su0 * su2 - su1 * su1
    vv = sv0 * sv2 - sv1 * sv1
    planes = (
        su0, su1, sv0, sv1,
        su0 * vv,  # x = su0 vv (su0 b1 - su1 b3)
        sv0 * vu,  # y = sv0 vu (sv0 b2 - sv1 b3)
        (su0 * su2) * (sv0 * sv2) - (su1 * su1) * (sv1 * sv1),  # z = K b3 - su0 su1 vv b1 - sv0 sv1 vu b2
        (su0 * su1) * vv,
        (sv0 * sv1) * vu,
    )
    if len(_PLANE_CACHE) >= 2:  # the last camera's two windows: 24 MB at 640x480
        _PLANE_CACHE.clear()
    _PLANE_CACHE[key] = planes
    return planes


def _solve_separable(xr: np.ndarray, yr: np.ndarray, bsums, radius: int, pts=None, prods=None,
                     out=None, angle=None, down=None, first=None) -> np.ndarray:
    """:func:`_solve` for a frame without holes: AtA's six sums factor into row and column sums.

    With every pixel valid, the window sum of f(u) g(v) is (sum of f over the columns) x (sum of g
    over the rows), so AtA needs no 2-D filtering and its adjugate simplifies (its (1, 2) entry is
    exactly 0; the others are products of row and column factors, see :func:`_separable_planes`).
    Only the three Atb terms, which carry 1/Z, are box-filtered.
    """
    su0, su1, sv0, sv1, cx, cy, k, c1, c2 = _separable_planes(xr, yr, radius)
    shape = bsums[0].shape
    if out is None:
        out = np.empty((3,) + shape)
    bufs = _band_scratch(7, shape[1])
    with np.errstate(invalid="ignore", divide="ignore"):
        for r0 in range(0, shape[0], _BAND_ROWS):
            sl = slice(r0, r0 + _BAND_ROWS)
            b1, b2, b3 = (t[sl] for t in bsums)
            rows = b1.shape[0]
            x, y, z, t, s0, s1, s2 = (b[:rows] for b in bufs)
            v0, v1 = sv0[sl], sv1[sl]
            np.multiply(su0, b1, out=x)
            np.multiply(su1, b3, out=t)
            x -= t
            x *= cx[sl]
            np.multiply(v0, b2, out=y)
            np.multiply(v1, b3, out=t)
            y -= t
            y *= cy[sl]
            np.multiply(k[sl], b3, out=z)
            np.multiply(c1[sl], b1, out=t)
            z -= t
            np.multiply(c2[sl], b2, out=t)
            z -= t
            _finish(x, y, z, pts, out, sl, (s0[:rows], s1[:rows], s2[:rows]), prods, angle, down, first)
    return out


# |n.y| margins of the normals re-examined between full passes of getYDir, per stage: wide enough
# that a typical stage needs one full pass (its later steps add up to less), narrow enough to keep the
# re-examined set small. Any value gives the same result; only the number of full passes changes.
_BAND_MARGINS = (0.06, 0.03)


def _spans(centres, margin: float) -> list[list[float]]:
    """The open intervals |sim - t| < margin for t in ``centres``, for 0 <= sim <= 1: bounds outside
    it become infinite (they are skipped) and overlapping spans are merged (cos 45 and sin 45 differ
    by one ulp), which leaves the union unchanged."""
    spans: list[list[float]] = []
    for t in sorted(centres):
        lo, hi = t - margin, t + margin
        lo = -np.inf if lo <= 0 else lo
        hi = np.inf if hi > 1 + 1e-9 else hi
        if spans and lo < spans[-1][1]:
            spans[-1][1] = max(spans[-1][1], hi)
        else:
            spans.append([lo, hi])
    return spans


def _within(sim: np.ndarray, centres, margin: float, out: np.ndarray | None = None) -> np.ndarray:
    """|sim - t| < margin for any t in ``centres``, for 0 <= sim <= 1 (see :func:`_spans`)."""
    first = True
    for lo, hi in _spans(centres, margin):
        if lo == -np.inf and hi == np.inf:
            m = np.ones(sim.shape, bool)
        elif hi == np.inf:
            m = sim > lo
        elif lo == -np.inf:
            m = sim < hi
        else:
            m = sim > lo
            m &= sim < hi
        if first:
            if out is None:
                out = m
            else:
                np.copyto(out, m)
            first = False
        else:
            out |= m
    return out


def _first_pass(sim: np.ndarray, weights: np.ndarray, near: np.ndarray) -> None:
    """The weights and the near set of :func:`_estimate_down`'s first full pass, from sim = |n.y|
    for y = e_y (written into ``weights`` and the bool ``near``)."""
    (thresh, _), margin = _GRAVITY_STAGES[0], _BAND_MARGINS[0]
    cos_t, sin_t = np.cos(np.radians(thresh)), np.sin(np.radians(thresh))
    np.less(sim, sin_t, out=weights)
    np.subtract(weights, sim > cos_t, out=weights)
    _within(sim, {cos_t, sin_t}, margin, out=near)


def _estimate_down(normals: np.ndarray, prods: np.ndarray | None = None, ws=_fresh,
                   first: np.ndarray | None = None) -> np.ndarray:
    """getYDir.m: the downward direction from the normals, starting from the camera's +y.

    Exactly the MATLAB iteration (every valid normal, 2 stages x 5 iterations), made cheap by a
    bound: a step of y by d changes every |n.y| by at most |d|. After a full pass the normals whose
    |n.y| lies within a margin of a threshold are kept aside; while the summed steps stay under the
    margin no other normal can change set, so later iterations re-test only those and update A by
    the normals that moved. A full pass is made again whenever the bound no longer holds.

    ``normals`` is (3, H, W) (NaN = no normal). ``prods``, optional, is the (6, H*W) array of the six
    distinct entries of every n n^T (as :func:`_finish` writes it); it is computed when absent.
    ``ws`` provides the scratch arrays (a :class:`_Workspace`). ``first``, with ``prods``, is the
    bool (H*W,) near set of the first full pass, whose weights :func:`_first_pass` has then written
    into ``ws("weights", (H*W,))`` already (as :func:`_finish` does).
    """
    if ws is _fresh:
        first = None  # its weights live in the workspace
    nn = normals.reshape(3, -1)
    size = nn.shape[1]
    ok = ~np.isnan(nn[0])
    n_ok = int(np.count_nonzero(ok))
    if n_ok < size:
        nn = np.compress(ok, nn, axis=1, out=ws("nn", (3 * size,))[:3 * n_ok].reshape(3, n_ok))
        prods = first = None
    y = np.array([0.0, 1.0, 0.0])
    if nn.shape[1] == 0:
        return y
    # The six distinct entries of every n n^T, so that a full pass's A is one matrix-vector product.
    if prods is None:
        first = None
        prods = ws("prods", (6 * size,))[:6 * n_ok].reshape(6, n_ok)
        for row, (i, j) in enumerate(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))):
            np.multiply(nn[i], nn[j], out=prods[row])
    weights = ws("weights", (size,))[:n_ok]
    for (thresh, iters), margin in zip(_GRAVITY_STAGES, _BAND_MARGINS, strict=True):
        cos_t, sin_t = np.cos(np.radians(thresh)), np.sin(np.radians(thresh))
        drift = np.inf
        for _ in range(iters):
            if drift + 1e-9 >= margin:
                # +1 perpendicular set, -1 parallel set, 0 neither: A = sum_i w_i n_i n_i^T
                if first is not None:  # the first pass (y = e_y), done band by band by _finish
                    near_mask, first = first, None
                else:
                    if y[0] == 0.0 and y[1] == 1.0 and y[2] == 0.0:
                        sim = np.abs(nn[1])  # = |y @ nn| exactly: the other terms are (+-)0
                    else:
                        sim = np.abs(y @ nn)
                    np.less(sim, sin_t, out=weights)
                    np.subtract(weights, sim > cos_t, out=weights)
                    near_mask = _within(sim, {cos_t, sin_t}, margin)
                a = prods @ weights
                A = np.array([[a[0], a[1], a[2]], [a[1], a[3], a[4]], [a[2], a[4], a[5]]])
                near = np.flatnonzero(near_mask)
                band_n, band_w = np.take(nn, near, axis=1), np.take(weights, near)
                drift = 0.0
            else:
                sim = np.abs(y @ band_n)
                new_w = (sim < sin_t).astype(np.float64) - (sim > cos_t)
                moved = np.flatnonzero(new_w != band_w)
                if moved.size:
                    m = band_n[:, moved]
                    A = A + (m * (new_w[moved] - band_w[moved])) @ m.T
                band_w = new_w
            vals, vecs = np.linalg.eigh(A)
            new = vecs[:, int(np.argmin(vals))]
            sgn = np.sign(y @ new)
            new = new * (sgn if sgn != 0 else 1.0)
            drift += float(np.linalg.norm(new - y))
            y = new
    return y


def _rotation_to(y_dir: np.ndarray) -> np.ndarray:
    """getRMatrix.m: the rotation taking [0, 1, 0] to ``y_dir`` (identity under 0.1 degrees)."""
    yi = np.array([0.0, 1.0, 0.0])
    yf = y_dir / np.linalg.norm(y_dir)
    ax = np.cross(yi, yf)
    nax = np.linalg.norm(ax)
    phi = np.degrees(np.arccos(min(1.0, abs(float(yi @ yf)))))
    if abs(phi) <= 0.1 or nax == 0:
        return np.eye(3)
    ax = ax / nax
    phi = np.radians(phi)
    S = np.array([[0.0, -ax[2], ax[1]], [ax[2], 0.0, -ax[0]], [-ax[1], ax[0], 0.0]])
    return np.eye(3) + np.sin(phi) * S + (1 - np.cos(phi)) * (S @ S)


def _process(depth, intrinsics: Intrinsics, missing, gravity, camera_height,
             _force_general: bool = False, _ws: _Workspace | None = None) -> dict:
    """processDepthImage.m in centimetres; returns the arrays the encoder and :func:`geocentric` use.

    Given a workspace ``_ws``, the returned arrays are its scratch arrays too (valid while the
    caller holds it): for :func:`encode_hha`, which keeps none of them. Otherwise they are fresh.
    """
    if _ws is None:
        with _workspace() as ws:
            return _process_in(ws, _fresh, depth, intrinsics, missing, gravity, camera_height,
                               _force_general)
    return _process_in(_ws, _ws, depth, intrinsics, missing, gravity, camera_height, _force_general)


def _process_in(ws: _Workspace, new, depth, intrinsics: Intrinsics, missing, gravity, camera_height,
                force_general: bool) -> dict:
    """:func:`_process` with scratch arrays from ``ws`` and returned arrays from ``new``."""
    d = _check_depth(depth, intrinsics)
    mask = _check_mask(missing, d.shape)
    up = _check_gravity(gravity)
    cam_h = _check_height(camera_height)

    shape = d.shape
    z = np.multiply(d, 100.0, out=new("z", shape))  # centimetres, as the MATLAB code wants
    with np.errstate(invalid="ignore"):
        if np.isfinite(z.max()):  # NaN and inf propagate to the max: one pass rules them out
            has_depth = z > 0
        else:
            has_depth = np.isfinite(z) & (z > 0)
    if not has_depth.all():
        z[~has_depth] = 0.0
    valid = has_depth if mask is None else has_depth & ~mask

    xr = ((np.arange(intrinsics.width, dtype=np.float64) - intrinsics.cx) / intrinsics.fx)[None, :]
    yr = ((np.arange(intrinsics.height, dtype=np.float64) - intrinsics.cy) / intrinsics.fy)[:, None]
    px = np.multiply(xr, z, out=new("px", shape))
    py = np.multiply(yr, z, out=new("py", shape))
    all_valid = bool(valid.all())
    separable = all_valid and not force_general
    terms = ws("terms", ((3,) if separable else (9,)) + shape)
    inv_z = terms[-1]
    if all_valid:
        np.divide(1.0, z, out=inv_z)
    else:
        inv_z.fill(0.0)
        np.divide(1.0, z, out=inv_z, where=valid)

    pts = (px, py, z)
    normals = new("normals", (3,) + shape)
    angle = new("angle", shape)
    sums = ws("sums", terms.shape)
    # The gravity estimate comes first, so that the angles are computed band by band with the normals.
    if separable:
        np.multiply(xr, inv_z, out=terms[0])
        np.multiply(yr, inv_z, out=terms[1])
        if up is None:
            prods = ws("prods", (6 * z.size,)).reshape(6, z.size)
            near = np.empty(z.size, bool)
            wide = _solve_separable(xr, yr, _box(terms, _GRAVITY_WINDOW_RADIUS, sums), _GRAVITY_WINDOW_RADIUS,
                                    prods=prods, out=ws("wide", (3,) + shape),
                                    first=(ws("weights", (z.size,)), near))
            down = _estimate_down(wide, prods, ws, near)
        else:
            down = -up
        nx, ny, nz = _solve_separable(xr, yr, _box(terms, _ANGLE_WINDOW_RADIUS, sums), _ANGLE_WINDOW_RADIUS,
                                      pts, out=normals, angle=angle, down=down)
    else:
        _moments(xr, yr, valid, terms)
        if up is None:
            down = _estimate_down(_solve(_box(terms, _GRAVITY_WINDOW_RADIUS, sums),
                                         out=ws("wide", (3,) + shape)), ws=ws)
        else:
            down = -up
        nx, ny, nz = _solve(_box(terms, _ANGLE_WINDOW_RADIUS, sums), pts, out=normals, angle=angle, down=down)

    # h = -(R' P)_y = -(R e_y).P with P = Z (xr, yr, 1): only R's second column is needed, and the
    # bracket is an outer sum of a row and a column. getRMatrix.m's R takes e_y to the estimate
    # except within 0.1 degrees of e_y (then R = I) or past 90 degrees (it uses |cos|); the estimate
    # keeps those quirks to match MATLAB, a given gravity is used exactly.
    col = _rotation_to(down)[:, 1] if up is None else down
    h = np.add(xr * -col[0], yr * -col[1] - col[2], out=new("h", shape))
    h *= z
    if cam_h is None:
        # prctile(h(:), 0) over every pixel, holes (P = 0, h = 0) included, as in the MATLAB code.
        y_min = float(h.min())
        if y_min > FLOOR_DROP_THRESHOLD_CM:
            y_min = DEFAULT_FLOOR_DROP_CM
    else:
        y_min = -100.0 * cam_h
    h -= y_min

    disparity = np.maximum(z, MIN_DEPTH_CM, out=new("disparity", shape))
    np.divide(DISPARITY_CONSTANT, disparity, out=disparity)
    return {
        "px": px, "py": py, "z": z, "normals": (nx, ny, nz), "down": down, "h": h, "angle": angle,
        "disparity": disparity, "has_depth": has_depth, "y_min": y_min, "estimated": up is None,
    }


_HALF_DOWN = 0.49999999999999994  # the largest double below 0.5


def _to_uint8(x: np.ndarray, overwrite: bool = False) -> np.ndarray:
    """MATLAB ``uint8`` of a NaN-free array: round half away from zero, saturate to 0..255.

    For x >= 0, ``floor(x + 0.49999999999999994)`` is exactly MATLAB's ``round``: ``floor(x + 0.5)``
    would round 0.49999999999999994 up (the sum rounds to 1.0), and for every other x the two agree
    (x = k + 0.5 still rounds up because the sum rounds to k + 1). Negative values clip to 0 either way.
    ``overwrite`` lets it use ``x`` as its scratch space.
    """
    t = np.add(x, _HALF_DOWN, out=x if overwrite else None)
    np.clip(t, 0.0, 255.0, out=t)
    return t.astype(np.uint8)  # truncation = floor for t >= 0


def _check_holes(holes: str) -> str:
    if holes not in _HOLE_MODES:
        raise InputError(f"holes: expected one of {list(_HOLE_MODES)}, got {holes!r}")
    return holes


# ----------------------------------------------------------------------------------------------
# public API


def tune_malloc(trim_threshold: int = 256 << 20, mmap_threshold: int = 32 << 20) -> bool:
    """Make glibc keep freed memory for reuse instead of returning it to the OS, process-wide.

    An HHA frame needs a few dozen full-frame float64 temporaries (2.4-15 MB each at 640x480).
    :func:`encode_hha` keeps them in a reused workspace (:class:`_Workspace`), so it no longer pays
    for fresh memory on every frame, but :func:`geocentric` returns fresh arrays, and the rest of a
    program allocates too. With glibc's default, adaptive thresholds much freed memory goes back to
    the OS and is faulted in again on the next frame (before the workspace, measured here: 5000-9000
    page faults per hole-free frame and 21000 per frame with a missing mask, 20-35% of the time). This raises
    ``M_MMAP_THRESHOLD`` and ``M_TRIM_THRESHOLD`` (``mallopt``), as the ``MALLOC_MMAP_THRESHOLD_`` /
    ``MALLOC_TRIM_THRESHOLD_`` environment variables would; the cost is that the process keeps its
    peak heap (about 0.2 GB for 640x480 frames). It is not done on import because it affects the
    whole process: the ``synthrgbd hha`` command calls it, and so may any long-running encoder.

    Parameters
    ----------
    trim_threshold, mmap_threshold : int
        Bytes: free heap kept before trimming; allocations above this are mmap'ed.

    Returns
    -------
    bool
        True if glibc accepted both settings (False elsewhere, e.g. on macOS or musl).
    """
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3  # glibc <malloc.h>
    return bool(mallopt(m_mmap_threshold, int(mmap_threshold))) and bool(
        mallopt(m_trim_threshold, int(trim_threshold)))


def geocentric(depth: np.ndarray, intrinsics: Intrinsics, missing: np.ndarray | None = None, *,
               gravity: np.ndarray | None = None, camera_height: float | None = None) -> Geocentric:
    """Points, normals, gravity, height and angle of a depth map, as the HHA encoder computes them.

    Parameters
    ----------
    depth : (H, W) array
        z-depth in metres; 0 or NaN = no measurement.
    intrinsics : Intrinsics
        The camera (0-based principal point; see :func:`matlab_intrinsics`).
    missing : (H, W) bool array, optional
        True where the measurement is missing even though ``depth`` holds a value (a filled depth map
        with its raw map's zeros). Masked pixels are left out of the normal fits only.
    gravity : (3,) array, optional
        The world up direction in the camera frame (``Camera.gravity_in_camera()``); estimated from
        the normals when absent.
    camera_height : float, optional
        The camera's height above the floor in metres; when absent the floor is the lowest point of
        the frame, or 1.3 m below the camera when that point is less than 0.9 m below it.

    Returns
    -------
    Geocentric
        See the class for the fields and their units.
    """
    r = _process(depth, intrinsics, missing, gravity, camera_height)
    return Geocentric(
        points=np.stack([r["px"], r["py"], r["z"]], axis=-1) / 100.0,
        normals=np.stack(r["normals"], axis=-1),
        gravity=-r["down"],
        height=r["h"] / 100.0,
        angle=r["angle"],
        disparity=r["disparity"],
        valid=r["has_depth"],
        floor_offset=-r["y_min"] / 100.0,
        estimated_gravity=r["estimated"],
    )


def encode_hha(depth: np.ndarray, intrinsics: Intrinsics, missing: np.ndarray | None = None, *,
               gravity: np.ndarray | None = None, camera_height: float | None = None,
               holes: str = "zero") -> np.ndarray:
    """HHA image of a depth map: R = disparity, G = height above the floor, B = angle with gravity.

    Parameters
    ----------
    depth : (H, W) array
        z-depth in metres; 0 or NaN = no measurement. For a raw + filled pair pass the filled map here
        and the raw map's zeros as ``missing``.
    intrinsics : Intrinsics
        The camera, 0-based; a crop's intrinsics (``Intrinsics.crop``) carry the shifted principal point.
    missing : (H, W) bool array, optional
        True = the measurement is missing (left out of the normal fits; the geometry still comes from
        ``depth``).
    gravity : (3,) array, optional
        World up in the camera frame; estimated as the authors do when absent.
    camera_height : float, optional
        Camera height above the floor in metres; estimated as the authors do when absent.
    holes : {"zero", "matlab"}
        What pixels without depth become: ``"zero"`` writes (0, 0, 0); ``"matlab"`` writes what the
        MATLAB code would for a zero depth (disparity 255, the height of the camera, the angle of the
        neighbours' plane).

    Returns
    -------
    (H, W, 3) uint8
        Channels in the authors' order (R, G, B) = (disparity, height in cm, angle + 38 degrees).
    """
    holes = _check_holes(holes)
    import cv2

    with _workspace() as ws:
        r = _process(depth, intrinsics, missing, gravity, camera_height, _ws=ws)
        angle = r["angle"]
        angle += ANGLE_OFFSET  # the workspace's array, free to overwrite
        out = cv2.merge([_to_uint8(r["disparity"], True), _to_uint8(r["h"], True), _to_uint8(angle, True)])
    if holes == "zero":
        has_depth = r["has_depth"]
        if not has_depth.all():
            out[~has_depth] = 0
    return out


def encode_disparity(depth: np.ndarray, intrinsics: Intrinsics | None = None,
                     missing: np.ndarray | None = None, *, holes: str = "zero") -> np.ndarray:
    """The paper's disparity-only baseline: ``31000 / max(Z_cm, 100)`` in all three channels.

    Parameters
    ----------
    depth : (H, W) array
        z-depth in metres; 0 or NaN = no measurement.
    intrinsics : Intrinsics, optional
        Only checked against the depth's shape (disparity needs no camera).
    missing : (H, W) bool array, optional
        Accepted for symmetry with :func:`encode_hha`; disparity is a per-pixel function of the
        (filled) depth, so the mask changes nothing.
    holes : {"zero", "matlab"}
        Pixels without depth become 0 (``"zero"``) or 255 (``"matlab"``: a zero depth clamps to 1 m).

    Returns
    -------
    (H, W, 3) uint8
    """
    holes = _check_holes(holes)
    d = _check_depth(depth, intrinsics)
    _check_mask(missing, d.shape)
    with np.errstate(invalid="ignore"):
        has_depth = np.isfinite(d) & (d > 0)
    z = np.where(has_depth, d * 100.0, 0.0)
    disp = _to_uint8(DISPARITY_CONSTANT / np.maximum(z, MIN_DEPTH_CM))
    if holes == "zero":
        disp[~has_depth] = 0
    return np.repeat(disp[..., None], 3, axis=2)
