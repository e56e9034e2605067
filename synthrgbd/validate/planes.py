"""Robust piecewise-planar fitting of depth maps in tiles.

A plane ``n . X = d`` seen by a pinhole camera has an inverse depth that is *linear* in the pixel
coordinates: ``1/z = alpha u + beta v + gamma``. Fitting ``q = 1/z`` with a linear model per tile is
therefore an exact plane fit, and it is linear least squares, so every tile of an image is solved
at once with batched 3x3 normal equations (no per-pixel or per-tile Python loops). Kinect v1 depth
levels are uniform in disparity, hence in ``q``, so residuals in ``q`` treat all depths alike.

Robustness: iteratively reweighted least squares with Tukey's biweight, started from the tile's
median (a flat plane), so that a tile that straddles two surfaces converges to its majority surface
instead of a compromise between both. The scale is each tile's MAD, floored by the image's typical
scale (so that quantized flat tiles keep their neighbouring levels as inliers). The pixels that the
first plane rejects are fitted again, which gives up to two planes per tile (a tile across a depth
edge).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Intrinsics

_TUKEY_C = 4.685
_MAD_TO_SIGMA = 1.4826
# The image-wide scale floor uses the 75th percentile of |r| (1.1503 sigma for a Gaussian).
_SCALE_QUANTILE = 0.75
_QUANTILE_TO_SIGMA = 1.0 / 1.1503
#: Fraction of smallest residuals kept by :func:`trimmed_sigma`.
TRIM_KEEP = 0.9


@dataclass
class TilePlanes:
    """Per-tile planes and per-pixel results of :func:`fit_tile_planes`.

    Attributes
    ----------
    tile : int
        Tile size in pixels.
    coef : (Ty, Tx, 2, 3) float64
        Plane coefficients ``(a, b, c)`` with ``q = a + b (u - uc) + c (v - vc)`` about each tile's
        centre ``(uc, vc)``; index 0 is the dominant plane, 1 the second (NaN where none).
    support : (Ty, Tx, 2) int
        Inlier count of each plane.
    sigma_z : (Ty, Tx) float64
        Robust standard deviation (:func:`trimmed_sigma`) of the dominant plane's z residuals in
        metres (NaN if unfit).
    depth_tile : (Ty, Tx) float64
        Median depth of the dominant plane's inliers (NaN if unfit).
    residual_z : (H, W) float64
        z minus the dominant plane's z, for that plane's inliers; NaN elsewhere.
    assign : (H, W) int8
        The plane that explains each valid pixel (0 or 1), -1 where missing or an outlier to both.
    """

    tile: int
    coef: np.ndarray
    support: np.ndarray
    sigma_z: np.ndarray
    depth_tile: np.ndarray
    residual_z: np.ndarray
    assign: np.ndarray
    shape: tuple[int, int]

    def tile_centres(self) -> tuple[np.ndarray, np.ndarray]:
        ty, tx = self.coef.shape[:2]
        uc = np.arange(tx) * self.tile + (self.tile - 1) / 2.0
        vc = np.arange(ty) * self.tile + (self.tile - 1) / 2.0
        return np.broadcast_to(uc[None, :], (ty, tx)), np.broadcast_to(vc[:, None], (ty, tx))

    def plane_inverse_depth(self, which: int = 0) -> np.ndarray:
        """(H, W) inverse depth predicted by plane ``which`` of each pixel's tile (NaN where unfit)."""
        h, w = self.shape
        t = self.tile
        ty, tx = self.coef.shape[:2]
        a, b, c = (np.repeat(np.repeat(self.coef[:, :, which, k], t, 0), t, 1) for k in range(3))
        v, u = np.mgrid[0 : ty * t, 0 : tx * t].astype(np.float64)
        du = (u % t) - (t - 1) / 2.0
        dv = (v % t) - (t - 1) / 2.0
        return (a + b * du + c * dv)[:h, :w]


def _to_tiles(img: np.ndarray, t: int, fill) -> np.ndarray:
    h, w = img.shape
    ty, tx = -(-h // t), -(-w // t)
    pad = np.full((ty * t, tx * t), fill, dtype=img.dtype)
    pad[:h, :w] = img
    return pad.reshape(ty, t, tx, t).transpose(0, 2, 1, 3).reshape(ty, tx, t * t)


def _from_tiles(tiles: np.ndarray, t: int, shape: tuple[int, int]) -> np.ndarray:
    ty, tx = tiles.shape[:2]
    return tiles.reshape(ty, tx, t, t).transpose(0, 2, 1, 3).reshape(ty * t, tx * t)[: shape[0], : shape[1]]


def _masked_quantile(x: np.ndarray, mask: np.ndarray, qtl: float = 0.5) -> np.ndarray:
    """Quantile (lower order statistic; the median averages the middle two) over the last axis of
    ``x`` where ``mask``; NaN where the mask is empty.

    Sorting with masked entries set to +inf is several times faster than ``np.nanquantile``.
    """
    # float32 halves the sort time; the quantiles only set scales and starting points.
    y = np.sort(np.where(mask, x, np.inf).astype(np.float32), axis=-1).astype(np.float64)
    cnt = mask.sum(-1)
    top = x.shape[-1] - 1
    lo = np.clip(np.floor(qtl * (cnt - 1)).astype(np.int64), 0, top)
    hi = np.clip(np.ceil(qtl * (cnt - 1)).astype(np.int64), 0, top)
    val = 0.5 * (np.take_along_axis(y, lo[..., None], -1)[..., 0]
                 + np.take_along_axis(y, hi[..., None], -1)[..., 0])
    return np.where(cnt > 0, val, np.nan)


def _nanmedian_masked(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    return _masked_quantile(x, mask, 0.5)


def trimmed_sigma(r: np.ndarray, mask: np.ndarray, keep: float = TRIM_KEEP) -> np.ndarray:
    """Gaussian-consistent standard deviation from the RMS of the ``keep`` fraction of smallest
    ``|r|`` over the last axis (NaN where fewer than 4 values).

    Unlike the MAD it does not collapse to 0 on quantized data, where more than half of a tile's
    residuals can sit exactly on one depth level; trimming the largest 10% keeps it robust.
    """
    a = np.sort(np.where(mask, np.abs(r), np.inf).astype(np.float32), axis=-1).astype(np.float64)
    cnt = mask.sum(-1)
    k = np.maximum(np.floor(keep * cnt).astype(np.int64), 1)
    cs = np.cumsum(np.where(np.isfinite(a), a * a, 0.0), axis=-1)
    ms = np.take_along_axis(cs, np.clip(k - 1, 0, a.shape[-1] - 1)[..., None], -1)[..., 0] / k
    return np.where(cnt >= 4, np.sqrt(ms) * _trim_consistency(keep), np.nan)


def _trim_consistency(keep: float) -> float:
    """1 / sqrt(E[r^2 | |r| < a] / sigma^2) for a Gaussian, with P(|r| < a) = keep."""
    from statistics import NormalDist

    nd = NormalDist()
    a = nd.inv_cdf(0.5 + keep / 2.0)
    return float(1.0 / np.sqrt(1.0 - 2.0 * a * nd.pdf(a) / keep))


def _irls(q: np.ndarray, valid: np.ndarray, X: np.ndarray, iters: int, min_points: int):
    """Batched robust fit of ``q ~ X @ coef`` over the last axis; returns coef (N,3) and weights."""
    n = q.shape[0]
    coef = np.zeros((n, 3))
    coef[:, 0] = _nanmedian_masked(q, valid)
    ok = valid.sum(-1) >= min_points
    coef[~ok] = np.nan
    w = valid.astype(np.float64)
    # Products of the design columns: A = w @ XX gives every tile's normal matrix with one BLAS call.
    XX = (X[:, :, None] * X[:, None, :]).reshape(len(X), 9)
    XT = np.ascontiguousarray(X.T)  # a contiguous (3, P) operand makes coef @ X.T a fast BLAS call
    qv = np.where(valid, q, 0.0)
    floor = 0.0
    for it in range(iters):
        r = q - np.dot(np.nan_to_num(coef), XT)
        absr = np.abs(r)
        scale = _MAD_TO_SIGMA * _nanmedian_masked(absr, w > 0)
        if it == 1 and ok.any():
            # The image's typical scale (after one least-squares pass) floors every tile's MAD. On
            # quantized depth more than half of a flat tile's pixels can sit on one level, which
            # collapses its MAD and would reject the neighbouring levels; a depth edge, far above the
            # typical scale, is still rejected. Inverse depth suits a global floor: Kinect disparity
            # steps and noise are (nearly) the same at every depth.
            p75 = _QUANTILE_TO_SIGMA * _masked_quantile(absr[ok], valid[ok], _SCALE_QUANTILE)
            floor = float(np.nanmedian(p75)) if np.isfinite(p75).any() else 0.0
        # The last term keeps exactly planar (noise-free) tiles from dividing by zero.
        scale = np.maximum(np.nan_to_num(scale, nan=0.0),
                           np.maximum(floor, 1e-9 * np.abs(np.nan_to_num(coef[:, 0])) + 1e-12))
        x = absr / (_TUKEY_C * scale[:, None])
        w = 1.0 - x * x
        np.maximum(w, 0.0, out=w)
        w *= w
        w[~valid] = 0.0
        A = (w @ XX).reshape(n, 3, 3)
        bvec = (w * qv) @ X
        good = ok & ((w > 0).sum(-1) >= min_points)
        A[~good] = np.eye(3)
        bvec[~good] = 0.0
        A += np.eye(3) * 1e-12 * np.trace(A, axis1=1, axis2=2)[:, None, None]
        new = np.linalg.solve(A, bvec[..., None])[..., 0]
        coef = np.where(good[:, None], new, np.nan)
        ok = good
    return coef, w


def fit_tile_planes(
    depth: np.ndarray,
    *,
    tile: int = 16,
    iters: int = 8,
    min_fraction: float = 0.5,
    second_plane: bool = True,
) -> TilePlanes:
    """Fit up to two robust planes per ``tile x tile`` block of a depth map.

    Parameters
    ----------
    depth : (H, W) float array
        z-depth in metres; 0 or NaN = missing.
    tile : int
        Tile size in pixels.
    iters : int
        IRLS iterations.
    min_fraction : float
        A plane needs at least this fraction of the tile's pixels as inliers.
    second_plane : bool
        Fit a second plane to the first plane's outliers.

    Returns
    -------
    TilePlanes
    """
    depth = np.asarray(depth, dtype=np.float64)
    h, w = depth.shape
    valid = np.isfinite(depth) & (depth > 0)
    q = np.where(valid, 1.0 / np.where(valid, depth, 1.0), 0.0)
    qt = _to_tiles(q, tile, 0.0)
    vt = _to_tiles(valid, tile, False)
    ty, tx, p = qt.shape
    g = (np.arange(tile) - (tile - 1) / 2.0).astype(np.float64)
    dv, du = np.meshgrid(g, g, indexing="ij")
    X = np.stack([np.ones(p), du.ravel(), dv.ravel()], axis=1)
    min_points = max(4, int(np.ceil(min_fraction * p)))
    qf, vf = qt.reshape(-1, p), vt.reshape(-1, p)

    coef0, w0 = _irls(qf, vf, X, iters, min_points)
    inl0 = w0 > 0
    coefs = [coef0]
    inliers = [inl0]
    if second_plane:
        rest = vf & ~inl0
        # The second surface of an edge tile is a minority: accept it with a quarter of the pixels.
        coef1, w1 = _irls(qf, rest, X, iters, max(4, min_points // 2))
        coefs.append(coef1)
        inliers.append(w1 > 0)
    else:
        coefs.append(np.full_like(coef0, np.nan))
        inliers.append(np.zeros_like(inl0))
    coef = np.stack(coefs, axis=1).reshape(ty, tx, 2, 3)
    support = np.stack([i.sum(-1) for i in inliers], axis=1).reshape(ty, tx, 2)

    zt = _to_tiles(depth, tile, 0.0).reshape(-1, p)
    pred0 = np.dot(np.nan_to_num(coef0), np.ascontiguousarray(X.T))
    with np.errstate(divide="ignore", invalid="ignore"):
        rz = np.where(inl0 & (pred0 > 0), zt - 1.0 / pred0, np.nan)
    fit0 = np.isfinite(coef0[:, 0])
    rz[~fit0] = np.nan
    sigma = np.where(fit0, trimmed_sigma(rz, np.isfinite(rz)), np.nan)
    dmed = np.where(fit0, _nanmedian_masked(zt, inl0), np.nan)
    assign = np.full(qf.shape, -1, np.int8)
    assign[inl0 & fit0[:, None]] = 0
    has1 = np.isfinite(coefs[1][:, 0])
    assign[inliers[1] & has1[:, None] & (assign < 0)] = 1
    return TilePlanes(
        tile=tile,
        coef=coef,
        support=support,
        sigma_z=sigma.reshape(ty, tx),
        depth_tile=dmed.reshape(ty, tx),
        residual_z=_from_tiles(rz.reshape(ty, tx, p), tile, (h, w)),
        assign=_from_tiles(assign.reshape(ty, tx, p), tile, (h, w)),
        shape=(h, w),
    )


def plane_normals(planes: TilePlanes, intrinsics: Intrinsics, which: int = 0) -> np.ndarray:
    """Camera-frame unit normals (Ty, Tx, 3) of each tile's plane ``which``, facing the camera.

    From ``q = alpha u + beta v + gamma`` the plane ``n . X = d`` has
    ``n / d = (alpha fx, beta fy, gamma + alpha cx + beta cy)``.
    """
    uc, vc = planes.tile_centres()
    a, b, c = (planes.coef[:, :, which, k] for k in range(3))
    gamma = a - b * uc - c * vc
    n = np.stack([b * intrinsics.fx, c * intrinsics.fy, gamma + b * intrinsics.cx + c * intrinsics.cy], -1)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = n / norm
    # n/d with d > 0 for a plane in front of the camera points away from it: flip to face the camera.
    ray = np.stack([(uc - intrinsics.cx) / intrinsics.fx, (vc - intrinsics.cy) / intrinsics.fy,
                    np.ones_like(uc)], -1)
    flip = np.einsum("...i,...i->...", n, ray) > 0
    return np.where(flip[..., None], -n, n)
