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


_BAND_ROWS = 16  # rows per block of the per-pixel solve: the temporaries stay in cache


def _moments(xr: np.ndarray, yr: np.ndarray, inv_z: np.ndarray, valid: np.ndarray) -> list[np.ndarray]:
    """The nine per-pixel terms of the plane fit: AtA = [x2, xy, x, y2, y, 1] w, Atb = [x, y, 1] / Z.

    ``xr = (u - cx) / fx`` is a (1, W) row and ``yr = (v - cy) / fy`` an (H, 1) column (X/Z and Y/Z do
    not depend on depth); ``w`` is 1 at valid pixels and ``inv_z`` is 0 elsewhere, so missing pixels
    drop out of every sum as MATLAB's NaN -> 0 makes them. (Summing rows first and scaling by yr
    before the column pass needs fewer passes on paper but measured slower with cv2 here.)
    """
    w = valid.astype(np.float64)
    wx = xr * w
    wy = yr * w
    return [wx * xr, wx * yr, wx, wy * yr, wy, w, xr * inv_z, yr * inv_z, inv_z]


def _box(terms: list[np.ndarray], radius: int) -> list[np.ndarray]:
    """Unnormalised (2r+1)^2 box sums with zero padding: MATLAB ``filter2(ones(2r+1), f)``."""
    import cv2

    k = 2 * radius + 1
    # One 2-D call per term: faster than one interleaved multi-channel image here.
    return [cv2.boxFilter(t, -1, (k, k), normalize=False, borderType=cv2.BORDER_CONSTANT) for t in terms]


def _axis_sums(coord: np.ndarray, radius: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Window sums of 1, c and c^2 along one axis (zero padding), for the separable no-hole path."""
    k = np.ones(2 * radius + 1)
    return (np.convolve(np.ones_like(coord), k, "same"), np.convolve(coord, k, "same"),
            np.convolve(coord * coord, k, "same"))


def _finish(x, y, z, pts, out, sl) -> None:
    """Normalise the unnormalised normals of one band and orient them as MATLAB does.

    Orientation: Nz > 0 first, then N.P >= 0 with P the unmasked point; a zero or NaN sign counts as
    +1. Without ``pts`` the normals stay unoriented (gravity uses only n n^T and |n.y|).
    """
    import cv2

    inv = 1.0 / cv2.magnitude(cv2.magnitude(x, y), z)
    if pts is not None:
        # Flipping to Nz > 0 and then to N.P >= 0 multiplies by sign(N.P) alone, except where N.P is
        # exactly 0: there only the first flip acts.
        dot = x * pts[0][sl] + y * pts[1][sl] + z * pts[2][sl]
        flip = dot < 0
        tie = dot == 0
        if tie.any():
            flip |= tie & (z < 0)
        inv = np.where(flip, -inv, inv)
    np.multiply(x, inv, out=out[0][sl])
    np.multiply(y, inv, out=out[1][sl])
    np.multiply(z, inv, out=out[2][sl])


def _solve(sums: list[np.ndarray], pts=None) -> np.ndarray:
    """Unit plane normals from the nine box sums (the closed-form 3x3 solve of the MATLAB code).

    The unnormalised solution adj(AtA) Atb has the direction of inv(AtA) Atb up to the sign of
    det(AtA), which the orientation fixes, so no division by the determinant is needed. A window
    with fewer than two valid pixels gives NaN, as in MATLAB. Returns (3, H, W): nx, ny, nz.
    """
    shape = sums[0].shape
    out = np.empty((3,) + shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        for r0 in range(0, shape[0], _BAND_ROWS):
            sl = slice(r0, r0 + _BAND_ROWS)
            a1, a2, a3, a4, a5, a6, b1, b2, b3 = (t[sl] for t in sums)
            A = a4 * a6 - a5 * a5
            D = a3 * a5 - a2 * a6
            G = a2 * a5 - a3 * a4
            E = a1 * a6 - a3 * a3
            Hh = a2 * a3 - a1 * a5
            K = a1 * a4 - a2 * a2
            x = A * b1 + D * b2 + G * b3
            # a6 counts the window's valid pixels (exact: sums of 0/1). With 0 or 1 of them MATLAB's
            # direct sums make adj(AtA) exactly 0 and N = 0/0 = NaN; cv2's running sums can leave a
            # 1e-17 residue there instead, so the NaN is set explicitly.
            x[a6 < 1.5] = np.nan
            _finish(x, D * b1 + E * b2 + Hh * b3, G * b1 + Hh * b2 + K * b3, pts, out, sl)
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


def _solve_separable(xr: np.ndarray, yr: np.ndarray, bsums: list[np.ndarray], radius: int,
                     pts=None) -> np.ndarray:
    """:func:`_solve` for a frame without holes: AtA's six sums factor into row and column sums.

    With every pixel valid, the window sum of f(u) g(v) is (sum of f over the columns) x (sum of g
    over the rows), so AtA needs no 2-D filtering and its adjugate simplifies (its (1, 2) entry is
    exactly 0; the others are products of row and column factors, see :func:`_separable_planes`).
    Only the three Atb terms, which carry 1/Z, are box-filtered.
    """
    su0, su1, sv0, sv1, cx, cy, k, c1, c2 = _separable_planes(xr, yr, radius)
    shape = bsums[0].shape
    out = np.empty((3,) + shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        for r0 in range(0, shape[0], _BAND_ROWS):
            sl = slice(r0, r0 + _BAND_ROWS)
            b1, b2, b3 = (t[sl] for t in bsums)
            v0, v1 = sv0[sl], sv1[sl]
            x = su0 * b1
            x -= su1 * b3
            x *= cx[sl]
            y = v0 * b2
            y -= v1 * b3
            y *= cy[sl]
            z = k[sl] * b3
            z -= c1[sl] * b1
            z -= c2[sl] * b2
            _finish(x, y, z, pts, out, sl)
    return out


# |n.y| margins of the normals re-examined between full passes of getYDir, per stage: wide enough
# that a typical stage needs one full pass (its later steps add up to less), narrow enough to keep the
# re-examined set small. Any value gives the same result; only the number of full passes changes.
_BAND_MARGINS = (0.06, 0.03)


def _within(sim: np.ndarray, centres, margin: float) -> np.ndarray:
    """|sim - t| < margin for any t in ``centres``, for 0 <= sim <= 1 (bounds outside it are skipped)."""
    out = None
    for t in sorted(centres):
        lo, hi = t - margin, t + margin
        if lo <= 0 and hi > 1 + 1e-9:
            m = np.ones(sim.shape, bool)
        elif hi > 1 + 1e-9:
            m = sim > lo
        elif lo <= 0:
            m = sim < hi
        else:
            m = (sim > lo) & (sim < hi)
        out = m if out is None else out | m
    return out


def _estimate_down(normals: np.ndarray) -> np.ndarray:
    """getYDir.m: the downward direction from the normals, starting from the camera's +y.

    Exactly the MATLAB iteration (every valid normal, 2 stages x 5 iterations), made cheap by a
    bound: a step of y by d changes every |n.y| by at most |d|. After a full pass the normals whose
    |n.y| lies within a margin of a threshold are kept aside; while the summed steps stay under the
    margin no other normal can change set, so later iterations re-test only those and update A by
    the normals that moved. A full pass is made again whenever the bound no longer holds.

    ``normals`` is (3, H, W) (NaN = no normal).
    """
    nn = normals.reshape(3, -1)
    ok = ~np.isnan(nn[0])
    if not ok.all():
        nn = nn[:, ok]
    y = np.array([0.0, 1.0, 0.0])
    if nn.shape[1] == 0:
        return y
    # The six distinct entries of every n n^T, so that a full pass's A is one matrix-vector product.
    prods = np.empty((6, nn.shape[1]))
    for row, (i, j) in enumerate(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))):
        np.multiply(nn[i], nn[j], out=prods[row])
    for (thresh, iters), margin in zip(_GRAVITY_STAGES, _BAND_MARGINS, strict=True):
        cos_t, sin_t = np.cos(np.radians(thresh)), np.sin(np.radians(thresh))
        drift = np.inf
        for _ in range(iters):
            if drift + 1e-9 >= margin:
                sim = np.abs(y @ nn)
                # +1 perpendicular set, -1 parallel set, 0 neither: A = sum_i w_i n_i n_i^T
                weights = (sim < sin_t).astype(np.float64) - (sim > cos_t)
                a = prods @ weights
                A = np.array([[a[0], a[1], a[2]], [a[1], a[3], a[4]], [a[2], a[4], a[5]]])
                near = np.flatnonzero(_within(sim, {cos_t, sin_t}, margin))
                band_n, band_w = nn[:, near], weights[near]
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
             _force_general: bool = False) -> dict:
    """processDepthImage.m in centimetres; returns the arrays the encoder and :func:`geocentric` use."""
    d = _check_depth(depth, intrinsics)
    mask = _check_mask(missing, d.shape)
    up = _check_gravity(gravity)
    cam_h = _check_height(camera_height)

    z = d * 100.0  # centimetres, as the MATLAB code wants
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
    px, py = xr * z, yr * z
    all_valid = bool(valid.all())
    if all_valid:
        inv_z = 1.0 / z
    else:
        inv_z = np.divide(1.0, z, out=np.zeros_like(z), where=valid)

    pts = (px, py, z)
    if all_valid and not _force_general:
        bterms = [xr * inv_z, yr * inv_z, inv_z]
        nx, ny, nz = _solve_separable(xr, yr, _box(bterms, _ANGLE_WINDOW_RADIUS), _ANGLE_WINDOW_RADIUS, pts)
        if up is None:
            down = _estimate_down(_solve_separable(xr, yr, _box(bterms, _GRAVITY_WINDOW_RADIUS),
                                                   _GRAVITY_WINDOW_RADIUS))
    else:
        terms = _moments(xr, yr, inv_z, valid)
        nx, ny, nz = _solve(_box(terms, _ANGLE_WINDOW_RADIUS), pts)
        if up is None:
            down = _estimate_down(_solve(_box(terms, _GRAVITY_WINDOW_RADIUS)))
    if up is not None:
        down = -up

    # h = -(R' P)_y = -(R e_y).P with P = Z (xr, yr, 1): only R's second column is needed, and the
    # bracket is an outer sum of a row and a column. getRMatrix.m's R takes e_y to the estimate
    # except within 0.1 degrees of e_y (then R = I) or past 90 degrees (it uses |cos|); the estimate
    # keeps those quirks to match MATLAB, a given gravity is used exactly.
    col = _rotation_to(down)[:, 1] if up is None else down
    h = (xr * -col[0] + (yr * -col[1] - col[2])) * z
    if cam_h is None:
        # prctile(h(:), 0) over every pixel, holes (P = 0, h = 0) included, as in the MATLAB code.
        y_min = float(h.min())
        if y_min > FLOOR_DROP_THRESHOLD_CM:
            y_min = DEFAULT_FLOOR_DROP_CM
    else:
        y_min = -100.0 * cam_h
    h -= y_min

    cos_a = nx * down[0] + ny * down[1] + nz * down[2]
    # MATLAB's max(-1, NaN) is -1 (max ignores NaN), and so is np.fmax: an undefined normal ends up
    # at 180 degrees.
    np.fmax(cos_a, -1.0, out=cos_a)
    np.minimum(cos_a, 1.0, out=cos_a)
    angle = np.arccos(cos_a, out=cos_a)
    angle *= 180.0 / np.pi
    disparity = DISPARITY_CONSTANT / np.maximum(z, MIN_DEPTH_CM)
    return {
        "px": px, "py": py, "z": z, "normals": (nx, ny, nz), "down": down, "h": h, "angle": angle,
        "disparity": disparity, "has_depth": has_depth, "y_min": y_min, "estimated": up is None,
    }


_HALF_DOWN = 0.49999999999999994  # the largest double below 0.5


def _to_uint8(x: np.ndarray) -> np.ndarray:
    """MATLAB ``uint8`` of a NaN-free array: round half away from zero, saturate to 0..255.

    For x >= 0, ``floor(x + 0.49999999999999994)`` is exactly MATLAB's ``round``: ``floor(x + 0.5)``
    would round 0.49999999999999994 up (the sum rounds to 1.0), and for every other x the two agree
    (x = k + 0.5 still rounds up because the sum rounds to k + 1). Negative values clip to 0 either way.
    """
    t = x + _HALF_DOWN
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

    An HHA frame allocates and frees a few dozen full-frame float64 temporaries (2.4-15 MB each at
    640x480). With glibc's default, adaptive thresholds much of that memory goes back to the OS
    and is faulted in again on the next frame: measured here, 5000-9000 page faults per hole-free
    frame and 21000 per frame with a missing mask, 20-35% of the time. This raises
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
    r = _process(depth, intrinsics, missing, gravity, camera_height)
    import cv2

    out = cv2.merge([_to_uint8(r["disparity"]), _to_uint8(r["h"]), _to_uint8(r["angle"] + ANGLE_OFFSET)])
    if holes == "zero":
        out[~r["has_depth"]] = 0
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
