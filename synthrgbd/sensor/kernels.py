"""Compiled per-pixel kernels of the kinect_v1 components (numba, ``nopython``, no fast-math).

Each kernel fuses what was a chain of whole-frame numpy passes (issue 28). ``shadow_lit``,
``cos_incidence`` and ``drop_coherent`` do the same IEEE float32 operations in the same order as the
numpy expressions they replace (no fast-math, so no reassociation or fused multiply-adds, and every
constant typed float32 where numpy's was), so their output is bit for bit that of the numpy code;
tests/_reference_sensor.py keeps that code and tests/test_sensor_kernels.py checks it.
``table_normal`` and ``lateral_resample`` are the new lateral-shift path (``LateralNoise(method=
"compiled")``): a different draw and exact bilinear weights, not a copy of the OpenCV path.
``cache`` keeps the machine code between processes.
"""

from __future__ import annotations

import numpy as np
from llvmlite import binding as _llvm
from numba import njit, types
from numba.extending import get_cython_function_address

_jit = njit(cache=True, nogil=True, error_model="numpy")

# scipy's own normal CDF (the double instance of cython_special.ndtr, the code behind the ufunc
# scipy.special.ndtr): calling it keeps the drop decisions identical to ndtr(g) < p. Bound by symbol
# name (not a ctypes pointer) so that the kernels calling it can be cached.
_llvm.add_symbol("synthrgbd_scipy_ndtr",
                 get_cython_function_address("scipy.special.cython_special", "__pyx_fuse_1ndtr"))
_ndtr = types.ExternalFunction("synthrgbd_scipy_ndtr", types.float64(types.float64))


@_jit
def _project_row(zr, rx, ryi, bx, by, bz, fx, fy, cx, cy, H, iu, iv):
    """One row's nearest projector pixels (``iu``, ``iv``), ``iu = -W - 1`` for a pixel that is
    missing, behind the projector or outside ``[-W, 2W) x [-H, 2H)``: selects, not branches, so
    that the loop vectorises."""
    W = zr.shape[0]
    eps = np.float32(1e-6)
    one = np.float32(1)
    for j in range(W):
        zz = zr[j]
        qz = zz - bz
        inv = one / qz
        fu = np.rint((rx[j] * zz - bx) * inv * fx + cx)
        fv = np.rint((ryi * zz - by) * inv * fy + cy)
        ok = (zz > 0) & (qz > eps) & (fu >= -W) & (fu < 2 * W) & (fv >= -H) & (fv < 2 * H)
        iu[j] = np.int32(fu) if ok else np.int32(-W - 1)
        iv[j] = np.int32(fv) if ok else np.int32(0)


@_jit
def shadow_lit(z, rx, ry, bx, by, bz, fx, fy, cx, cy, tol1):
    """ProjectorShadow.lit: project every valid pixel into the projector (nearest pixel), z-buffer
    there, and keep the points within ``tol1`` (``1 + tolerance``) of their pixel's nearest one.

    ``z`` (H, W) float32 depth; ``rx`` (W,), ``ry`` (H,) float32 ray slopes; the other arguments
    float32 scalars. Points projecting outside ``[-W, 2W) x [-H, 2H)`` stay lit (as before); the
    z-buffer covers only the bounding box of the projected pixels, not that whole 3W x 3H grid."""
    H, W = z.shape
    iu = np.empty((H, W), np.int32)
    iv = np.empty((H, W), np.int32)
    for i in range(H):
        _project_row(z[i], rx, ry[i], bx, by, bz, fx, fy, cx, cy, H, iu[i], iv[i])
    u_lo, u_hi, v_lo, v_hi = 2 * W, -W - 1, 2 * H, -H - 1
    for i in range(H):
        for j in range(W):
            u = iu[i, j]
            if u >= -W:
                v = iv[i, j]
                u_lo, u_hi, v_lo, v_hi = min(u_lo, u), max(u_hi, u), min(v_lo, v), max(v_hi, v)
    lit = np.empty((H, W), np.bool_)
    for i in range(H):
        for j in range(W):
            lit[i, j] = z[i, j] > 0
    if u_hi < u_lo:
        return lit
    bw = u_hi - u_lo + 1
    zbuf = np.full((v_hi - v_lo + 1) * bw, np.inf, np.float32)
    for i in range(H):
        for j in range(W):
            if iu[i, j] >= -W:
                k = (iv[i, j] - v_lo) * bw + (iu[i, j] - u_lo)
                q = z[i, j] - bz
                if q < zbuf[k]:
                    zbuf[k] = q
    for i in range(H):
        for j in range(W):
            if iu[i, j] >= -W:
                k = (iv[i, j] - v_lo) * bw + (iu[i, j] - u_lo)
                lit[i, j] = z[i, j] - bz <= zbuf[k] * tol1
    return lit


@_jit
def cos_incidence(n, r, clean):
    """|cos| of the angle between the normal ``n`` (H, W, 3) float32 and the ray ``r`` (H, W, 3)
    float32 (z = 1), 1 where the normal is unknown (zero) or the cosine not finite; ``clean``:
    non-finite normal components count as 0 (Context._normals_f32's cleaning, done here)."""
    H, W = n.shape[0], n.shape[1]
    out = np.empty((H, W), np.float32)
    one = np.float32(1)
    zero = np.float32(0)
    for i in range(H):
        for j in range(W):
            n0, n1, n2 = n[i, j, 0], n[i, j, 1], n[i, j, 2]
            if clean:
                n0 = n0 if np.isfinite(n0) else zero
                n1 = n1 if np.isfinite(n1) else zero
                n2 = n2 if np.isfinite(n2) else zero
            r0, r1 = r[i, j, 0], r[i, j, 1]
            dot = abs(n0 * r0 + n1 * r1 + n2)
            nn = n0 * n0 + n1 * n1 + n2 * n2
            rn = r0 * r0 + r1 * r1 + one
            c = dot / np.sqrt(nn * rn)
            out[i, j] = min(c, one) if nn > 0 and np.isfinite(c) else one
    return out


@_jit
def _ndtr_f32(g):
    """scipy.special.ndtr of a float32 (its 'f->f' loop: the double function, rounded once)."""
    return np.float32(_ndtr(np.float64(g)))


@_jit
def drop_coherent(z, p, g, lo, hi, nbins):
    """``where(ndtr(g) < p, 0, z)`` for float32 ``z``, ``p``, ``g`` (H, W), calling the CDF only near
    the decision boundary: for ``p`` in bin ``b = int(p * nbins)`` (``p`` in [b, b + 1) / nbins)
    a pixel with ``g >= hi[b]`` is kept and one with ``g < lo[b]`` dropped without it, where
    ``lo[b] < ndtri(b / nbins)`` and ``hi[b] > ndtri((b + 1) / nbins)`` by a margin far above the
    CDF's rounding error (:func:`drop_thresholds`). ``p >= 1`` drops, ``p <= 0`` keeps."""
    H, W = z.shape
    out = np.empty((H, W), np.float32)
    zero = np.float32(0)
    for i in range(H):
        for j in range(W):
            pp = p[i, j]
            x = z[i, j]
            if pp > 0:
                b = min(np.int64(pp * nbins), nbins)
                gg = g[i, j]
                if gg < lo[b]:
                    x = zero
                elif gg < hi[b] and _ndtr_f32(gg) < pp:
                    x = zero
            out[i, j] = x
    return out


def drop_thresholds(nbins: int = 4096, margin: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
    """The ``lo`` / ``hi`` arrays of :func:`drop_coherent` (float32, ``nbins + 1`` bins; the last
    bin holds ``p >= 1``, decided by the CDF itself). ``margin`` (in normal units) dwarfs the
    CDF's error, so the bins decide exactly what ``ndtr(g) < p`` decides."""
    from scipy.special import ndtri

    edges = np.arange(nbins + 2, dtype=np.float64) / nbins
    q = ndtri(np.clip(edges, 0, 1))  # -inf at 0, +inf at >= 1
    lo = (q[:-1] - margin).astype(np.float32)
    hi = (q[1:] + margin).astype(np.float32)
    lo[nbins] = -np.inf  # p >= 1: the CDF decides (ndtr(g) is 1.0 for g above about 8.3)
    hi[nbins] = np.inf
    return lo, hi


@_jit
def table_normal(u, table):
    """``table[u]`` as float32 (the gather of :func:`synthrgbd.sensor.components.fast_standard_normal`)."""
    out = np.empty(u.shape, np.float32)
    uf = u.ravel()
    of = out.ravel()
    for k in range(uf.size):
        of[k] = table[uf[k]]
    return out


def normal_table(bits: int = 16) -> np.ndarray:
    """float32 standard normal quantiles at the centres of ``2**bits`` equal-probability cells:
    ``table[u]`` for uniform integers ``u`` is standard normal up to the cell width (variance
    ``1 - 2.0e-5`` at 16 bits; tails cut at 4.32 sigma)."""
    from scipy.special import ndtri

    n = 1 << bits
    return ndtri((np.arange(n, dtype=np.float64) + 0.5) / n).astype(np.float32)




@_jit
def _sample_valid(z, x, y):
    """``z`` at the clipped point ``(x, y)`` (float32, 0 <= x <= W - 1, 0 <= y <= H - 1) for the
    lateral shifts: bilinearly (exact weights) where the footprint's valid weight exceeds 0.9999,
    otherwise the nearest pixel (``rint``), so holes do not bleed into fake near depths. The valid
    weight is summed without branches: adding 0 where a sample is missing leaves it unchanged."""
    H, W = z.shape
    zero = np.float32(0)
    one = np.float32(1)
    x0 = np.int64(x)  # x >= 0: truncation is floor
    y0 = np.int64(y)
    ax = x - np.float32(x0)
    ay = y - np.float32(y0)
    x1 = min(x0 + 1, W - 1)
    y1 = min(y0 + 1, H - 1)
    w00 = (one - ax) * (one - ay)
    w01 = ax * (one - ay)
    w10 = (one - ax) * ay
    w11 = ax * ay
    a, b, c, d = z[y0, x0], z[y0, x1], z[y1, x0], z[y1, x1]
    wv = zero + (w00 if a > 0 else zero)
    wv = wv + (w01 if b > 0 else zero)
    wv = wv + (w10 if c > 0 else zero)
    wv = wv + (w11 if d > 0 else zero)
    if wv > np.float32(0.9999):
        return w00 * a + w01 * b + w10 * c + w11 * d
    return z[np.int64(np.rint(y)), np.int64(np.rint(x))]


@_jit
def lateral_resample(z, s, sigma, scalar_sigma):
    """LateralNoise's resampling in one pass: pixel (i, j) reads ``z`` at ``x = clip(j + s[0] sig,
    0, W - 1)``, ``y = clip(i + s[1] sig, 0, H - 1)`` (:func:`_sample_valid`). ``z`` float32
    (H, W), ``s`` float32 (2, H, W) standard normal shifts, ``sigma`` float32 (H, W), or (1, 1)
    with ``scalar_sigma``."""
    H, W = z.shape
    out = np.empty((H, W), np.float32)
    zero = np.float32(0)
    xmax = np.float32(W - 1)
    ymax = np.float32(H - 1)
    for i in range(H):
        for j in range(W):
            sg = sigma[0, 0] if scalar_sigma else sigma[i, j]
            x = min(max(np.float32(j) + s[0, i, j] * sg, zero), xmax)
            y = min(max(np.float32(i) + s[1, i, j] * sg, zero), ymax)
            out[i, j] = _sample_valid(z, x, y)
    return out


@_jit
def cos_incidence_sep(n, rx, ry, clean):
    """:func:`cos_incidence` with the rays given by their column and row slopes (``rx`` (W,),
    ``ry`` (H,) float32: ray (i, j) is ``(rx[j], ry[i], 1)``), the same operations in the same
    order. Flat indexing and a branch-free finiteness test (``|c| < inf``: false for NaN and inf,
    as ``isfinite``) let LLVM vectorise the loop: 12x faster than :func:`cos_incidence`."""
    H, W = n.shape[0], n.shape[1]
    out = np.empty((H, W), np.float32)
    nf = n.reshape(H * W * 3)
    of = out.reshape(H * W)
    one = np.float32(1)
    zero = np.float32(0)
    inf = np.float32(np.inf)
    for i in range(H):
        r1 = ry[i]
        base = i * W
        for j in range(W):
            k = 3 * (base + j)
            n0, n1, n2 = nf[k], nf[k + 1], nf[k + 2]
            if clean:
                n0 = n0 if np.isfinite(n0) else zero
                n1 = n1 if np.isfinite(n1) else zero
                n2 = n2 if np.isfinite(n2) else zero
            r0 = rx[j]
            dot = abs(n0 * r0 + n1 * r1 + n2)
            nn = n0 * n0 + n1 * n1 + n2 * n2
            rn = r0 * r0 + r1 * r1 + one
            c = dot / np.sqrt(nn * rn)
            ok = (nn > zero) & (abs(c) < inf)
            of[base + j] = min(c, one) if ok else one
    return out


@_jit
def _jump(z, d, i, j, neighbours):
    """The structuring element's jump at valid pixel (i, j): to its neighbours' largest disparity up
    (missing ones counting as 0) or smallest down (missing ones counting as inf)."""
    zero = np.float32(0)
    c = d[i, j]
    hi, lo = c, c
    for a, b in neighbours:
        v = d[a, b]
        hi = max(hi, v if z[a, b] > 0 else zero)
        lo = min(lo, v)
    return max(hi - c, c - lo)


@_jit
def _pair_jump(z, d, i, j, a1, b1, a2, b2, min_jump):
    """missing.edge_jumps with a 3-pixel line element (the two neighbours ``(a1, b1)``, ``(a2, b2)``)
    at one valid pixel, thresholded as it does: 0 unless above ``min_jump``."""
    jump = _jump(z, d, i, j, ((a1, b1), (a2, b2)))
    return jump if jump > min_jump else np.float32(0)


@_jit
def _cross_jumps(z, d, dlo, out):
    """missing.edge_jumps of every valid pixel (0 at missing ones) into ``out``: the larger of the
    jumps up (to the 4-neighbour cross's largest disparity ``dlo``, missing counting as 0) and down
    (to its smallest ``d``, missing counting as inf), in the float32 operations and order of the
    dilate / erode chain. The interior columns need no clamping, so that loop vectorises."""
    H, W = z.shape
    zero = np.float32(0)
    for i in range(H):
        iu, idn = max(i - 1, 0), min(i + 1, H - 1)
        zc, o = z[i], out[i]
        dc, du, dd = d[i], d[iu], d[idn]
        lc, lu, ld = dlo[i], dlo[iu], dlo[idn]
        for j in (0, W - 1):
            jl, jr = max(j - 1, 0), min(j + 1, W - 1)
            c = dc[j]
            hi = max(max(max(max(c, lu[j]), ld[j]), lc[jl]), lc[jr])
            lo = min(min(min(min(c, du[j]), dd[j]), dc[jl]), dc[jr])
            o[j] = max(hi - c, c - lo) if zc[j] > 0 else zero
        for j in range(1, W - 1):
            c = dc[j]
            hi = max(max(max(max(c, lu[j]), ld[j]), lc[j - 1]), lc[j + 1])
            lo = min(min(min(min(c, du[j]), dd[j]), dc[j - 1]), dc[j + 1])
            o[j] = max(hi - c, c - lo) if zc[j] > 0 else zero


@_jit
def _chamfer_candidates(r2, l2, r1, l1, ct, cl, big, far, diag, hv, forward):
    """The nearest of one row's seven neighbours two rows and one row away (``r2`` / ``r1``:
    distances of padded rows, ``l2`` / ``l1`` their labels) for every pixel of the row, in
    OpenCV's neighbour order, a neighbour taking over only when strictly nearer: ``forward``
    the upper half-window (rows -2, -1), else the lower one (rows +2, +1, mirrored). Nothing in a
    row depends on the row itself, so the loop vectorises; its eight pointers stay under LLVM's
    limit on runtime alias checks (a ninth stops the vectorisation: 8x slower)."""
    W = ct.shape[0]
    if forward:
        for j in range(W):
            t0, l0 = big, np.int32(0)
            t = r2[j + 1] + far; lt = t0 > t; t0 = t if lt else t0; l0 = l2[j + 1] if lt else l0  # noqa: E702
            t = r2[j + 3] + far; lt = t0 > t; t0 = t if lt else t0; l0 = l2[j + 3] if lt else l0  # noqa: E702
            t = r1[j] + far; lt = t0 > t; t0 = t if lt else t0; l0 = l1[j] if lt else l0  # noqa: E702
            t = r1[j + 1] + diag; lt = t0 > t; t0 = t if lt else t0; l0 = l1[j + 1] if lt else l0  # noqa: E702
            t = r1[j + 2] + hv; lt = t0 > t; t0 = t if lt else t0; l0 = l1[j + 2] if lt else l0  # noqa: E702
            t = r1[j + 3] + diag; lt = t0 > t; t0 = t if lt else t0; l0 = l1[j + 3] if lt else l0  # noqa: E702
            t = r1[j + 4] + far; lt = t0 > t; t0 = t if lt else t0; l0 = l1[j + 4] if lt else l0  # noqa: E702
            ct[j], cl[j] = t0, l0
    else:
        for j in range(W):
            t0, l0 = big, np.int32(0)
            t = r2[j + 3] + far; lt = t0 > t; t0 = t if lt else t0; l0 = l2[j + 3] if lt else l0  # noqa: E702
            t = r2[j + 1] + far; lt = t0 > t; t0 = t if lt else t0; l0 = l2[j + 1] if lt else l0  # noqa: E702
            t = r1[j + 4] + far; lt = t0 > t; t0 = t if lt else t0; l0 = l1[j + 4] if lt else l0  # noqa: E702
            t = r1[j + 3] + diag; lt = t0 > t; t0 = t if lt else t0; l0 = l1[j + 3] if lt else l0  # noqa: E702
            t = r1[j + 2] + hv; lt = t0 > t; t0 = t if lt else t0; l0 = l1[j + 2] if lt else l0  # noqa: E702
            t = r1[j + 1] + diag; lt = t0 > t; t0 = t if lt else t0; l0 = l1[j + 1] if lt else l0  # noqa: E702
            t = r1[j] + far; lt = t0 > t; t0 = t if lt else t0; l0 = l1[j] if lt else l0  # noqa: E702
            ct[j], cl[j] = t0, l0


@_jit
def _chamfer_back_row(r0, l0r, ct, cl, hv):
    """The backward pass along one padded row, right to left: the pixel's own distance, then its
    lower neighbours' candidate, then the right neighbour's (the last of OpenCV's order), each
    taking over only when strictly nearer."""
    W = ct.shape[0]
    tp, lp = r0[W + 2], l0r[W + 2]
    for j in range(W - 1, -1, -1):
        t0, l0 = r0[j + 2], l0r[j + 2]
        below = t0 > ct[j]
        t0 = ct[j] if below else t0
        l0 = cl[j] if below else l0
        t = tp + hv
        lt = t0 > t
        tp = t if lt else t0
        lp = lp if lt else l0
        r0[j + 2], l0r[j + 2] = tp, lp


@_jit
def _band_row(r0, l0r, wj, dr, rr, big, big_px, scale):
    """One row's distances (px, float32) and their ratios to the nearest edge's band width."""
    for j in range(dr.shape[0]):
        tv = r0[j + 2]
        r = big_px if tv == big else np.float32(tv) * scale
        dr[j] = r
        rr[j] = r / wj[l0r[j + 2]]


@_jit
def _edge_band_ratio(z, min_jump, fb, width_px, width_per_px, hv, diag, far, big, dmax, orient):
    H, W = z.shape
    inf = np.float32(np.inf)
    zero = np.float32(0)
    d = np.empty((H, W), np.float32)
    dlo = np.empty((H, W), np.float32)
    for i in range(H):
        for j in range(W):
            zz = z[i, j]
            v = fb / zz
            d[i, j] = v if zz > 0 else inf
            dlo[i, j] = v if zz > 0 else zero
    jmp = np.empty((H, W), np.float32)
    _cross_jumps(z, d, dlo, jmp)
    tmp = np.full((H + 4, W + 4), big)
    lab = np.zeros((H + 4, W + 4), np.int32)
    jumps = np.empty(H * W + 1, np.float32)
    upright = np.zeros(H * W + 1 if orient else 1, np.bool_)  # an edge pixel's orientation, by label
    ct = np.empty(W, tmp.dtype)
    cl = np.empty(W, np.int32)
    n = 0
    for i in range(H):
        a = i + 2
        _chamfer_candidates(tmp[a - 2], lab[a - 2], tmp[a - 1], lab[a - 1], ct, cl, big, far, diag, hv, True)
        r0, l0r, jr = tmp[a], lab[a], jmp[i]
        tp, lp = r0[1], l0r[1]
        for j in range(W):  # the left neighbour, last in OpenCV's order: a serial scan
            jump = jr[j]
            if jump > min_jump:
                n += 1
                jumps[n] = jump
                if orient:
                    jx = _pair_jump(z, d, i, j, i, max(j - 1, 0), i, min(j + 1, W - 1), min_jump)
                    jy = _pair_jump(z, d, i, j, max(i - 1, 0), j, min(i + 1, H - 1), j, min_jump)
                    upright[n] = jx >= jy
                tp, lp = big - big, np.int32(n)
            else:
                t = tp + hv
                lt = ct[j] > t
                tp = t if lt else ct[j]
                lp = lp if lt else cl[j]
            r0[j + 2], l0r[j + 2] = tp, lp
    dist = np.empty((H, W), np.float32)
    ratio = np.empty((H, W), np.float32)
    vertical = np.zeros((H, W) if orient else (1, 1), np.bool_)
    if n == 0:
        return dist, ratio, vertical, 0
    scale = np.float32(1.0 / 65536)
    big_px = np.float32(dmax) * scale  # an unreached pixel: OpenCV's 2**32 - 1 - far, converted
    wj = np.empty(n + 1, np.float32)  # the band width by label
    wj[0] = width_px
    for k in range(1, n + 1):
        wj[k] = width_px + width_per_px * jumps[k]
    for i in range(H - 1, -1, -1):
        a = i + 2
        _chamfer_candidates(tmp[a + 2], lab[a + 2], tmp[a + 1], lab[a + 1], ct, cl, big, far, diag, hv, False)
        _chamfer_back_row(tmp[a], lab[a], ct, cl, hv)
        _band_row(tmp[a], lab[a], wj, dist[i], ratio[i], big, big_px, scale)
        if orient:
            l0r = lab[a]
            for j in range(W):
                vertical[i, j] = upright[l0r[j + 2]]
    return dist, ratio, vertical, n


#: int32 chamfer distances (1/65536 px) hold every distance of frames with fewer rows plus
#: columns than this: the forward pass's is at most 2.2 px a row down plus 1 px a column right,
#: under 2**31 / 65536 px; larger frames use int64.
INT32_CHAMFER_MAX = 14000


def edge_band_ratio(z: np.ndarray, min_jump, fb, width_px, width_per_px, hv: int, diag: int, far: int,
                    orient: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """EdgeBand's distances in one compiled transform: the edge pixels of ``missing.edge_jumps``,
    ``cv2.distanceTransformWithLabels(~edge, DIST_L2, 5, labelType=DIST_LABEL_PIXEL)`` and the
    width gather with the division, without the intermediate frames.

    The distance transform is OpenCV's labelled 5x5 chamfer, reproduced bit for bit: integer
    distances in 1/65536 px (``hv``, ``diag``, ``far``: the steps 1, 1.4 and 2.1969 so scaled and
    rounded), a forward raster pass over the upper half of the 5x5 neighbourhood and a backward
    pass over the lower half, a neighbour taking over only when strictly nearer (in the fixed
    neighbour order), the label going with the distance, the out-of-frame border at
    ``2**32 - 1 - far``, and each distance converted to float32 then scaled. Each row's
    neighbours in the rows above (below) are one vectorised loop, its left (right) neighbour a
    serial scan after it: the same order of comparisons. Distances are int32 (border
    ``2**31 - 1 - far``, which no distance reaches, given back as OpenCV's) below
    :data:`INT32_CHAMFER_MAX`. Labels number the edge pixels in raster order; the label's jump
    gives the width ``width_px + width_per_px * jump`` (float32).

    With ``orient``, also whether each pixel's nearest edge pixel lies on a vertical edge: its
    largest thresholded jump to a left / right neighbour at least the one to an upper / lower
    neighbour (``edge_jumps`` with a 1x3 against a 3x1 element, as ``EdgeBand.band_and_orientation``
    compared them).

    Returns ``(dist, dist / width)`` float32 (H, W), the orientation (bool (H, W); (1, 1) without
    ``orient``) and the number of edge pixels (0: no edge, the frames then undefined)."""
    H, W = z.shape
    dmax = (1 << 32) - 1 - far
    it = np.int32 if H + W < INT32_CHAMFER_MAX else np.int64
    big = (1 << 31) - 1 - far if it is np.int32 else dmax
    return _edge_band_ratio(z, np.float32(min_jump), np.float32(fb), np.float32(width_px),
                            np.float32(width_per_px), it(hv), it(diag), it(far), it(big), dmax, bool(orient))


def chamfer_steps() -> tuple[int, int, int]:
    """OpenCV's DIST_L2 5x5 steps (1, 1.4, 2.1969 as float32) in 1/65536 px, rounded (cvRound)."""
    return tuple(int(np.rint(np.float32(m) * np.float32(65536))) for m in (1.0, 1.4, 2.1969))


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _p_three(zz, ev, dv, tv, q):
    """kinect_v1's combined drop probability of one pixel: ``1 - (1 - pe)(1 - pr)(1 - pi)`` with the
    edge band's ``pe`` from ``ev = exp(-(r ** power))`` at distance ``dv``, the range curve ``pr``
    of depth ``zz`` and the incidence curve ``pi`` (power 2) of ``tv`` degrees, in the float32
    operations (and order) of EdgeBand._mask, RangeDropout.curve, IncidenceDropout.curve and
    MissingData.probability. ``q``: the float32 constants (see :func:`missing_probability3`)."""
    one = np.float32(1)
    zero = np.float32(0)
    pe = zero
    if q[0] > zero:  # the frame has edges
        pe = ev * q[1]
        if dv > q[2] or pe < q[3]:
            pe = zero
    near = q[4] * min(max((q[5] - zz) / q[6], zero), one)
    far = q[7] * min(max((zz - q[8]) / q[9], zero), one)
    pr = max(near, far)
    if zz < q[10]:
        pr = one
    if not zz > 0:
        pr = zero
    pi = zero
    if q[11] > zero:  # p90 > 0
        t = min(max((tv - q[12]) / q[13], zero), one)
        pi = q[11] * (t * t)
    keep = (one - pe) * (one - pr)
    keep = keep * (one - pi)
    return one - keep


@_jit
def missing_probability3(z, e, dist, theta, q):
    """The (H, W) float32 drop probability of :func:`_p_three` (MissingData's fast path).

    ``q`` float32: [has_edges, peak, max_px, 1e-3, near_probability, near_m, span, far_probability,
    far_m, far_end_m - far_m, z_min, p90 (0: off), start_deg, 90 - start_deg]; ``e``, ``dist``
    (no edges) and ``theta`` (p90 = 0) may then be (1, 1) placeholders."""
    H, W = z.shape
    out = np.empty((H, W), np.float32)
    qt = (q[0], q[1], q[2], q[3], q[4], q[5], q[6], q[7], q[8], q[9], q[10], q[11], q[12], q[13])
    has_e, has_t = q[0] > 0, q[11] > 0
    zero = np.float32(0)
    for i in range(H):
        for j in range(W):
            ev = e[i, j] if has_e else zero
            dv = dist[i, j] if has_e else zero
            tv = theta[i, j] if has_t else zero
            out[i, j] = _p_three(z[i, j], ev, dv, tv, qt)
    return out


@_jit
def _lateral_resample_table(z, u, table, sigma, scalar_sigma):
    H, W = z.shape
    out = np.empty((H, W), np.float32)
    zero = np.float32(0)
    xmax = np.float32(W - 1)
    ymax = np.float32(H - 1)
    for i in range(H):
        for j in range(W):
            sg = sigma[0, 0] if scalar_sigma else sigma[i, j]
            x = min(max(np.float32(j) + table[u[0, i, j]] * sg, zero), xmax)
            y = min(max(np.float32(i) + table[u[1, i, j]] * sg, zero), ymax)
            out[i, j] = _sample_valid(z, x, y)
    return out


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _pick4(k, v0, v1, v2, v3):
    """``(v0, v1, v2, v3)[k + 2]`` for ``k`` in -2 .. 1, as selects."""
    return (v0 if k == -2 else v1) if k < 0 else (v2 if k == 0 else v3)


@_jit
def _small_shift_row(R0, R1, R2, R3, R4, i, sx, sy, H, out):
    """Row ``i`` of :func:`_sample_valid` at ``(j + sx[j], i + sy[j])`` for shifts under 2 px: the
    four bilinear taps lie in padded rows ``R0 .. R4`` (rows i - 2 .. i + 2 of the replicate-padded
    frame, whose column ``j + 2`` is the frame's ``j``), at most two columns away, so they are
    picked from contiguous loads by selects, not gathered (the loop vectorises). The replicated
    border gives the clamped taps ``min(x0 + 1, W - 1)``; the nearest pixel ``rint`` is one of the
    four: ``x0 + 1`` where the fraction is above one half, or is one half and ``x0`` odd."""
    W = out.shape[0]
    zero = np.float32(0)
    one = np.float32(1)
    half = np.float32(0.5)
    xmax = np.float32(W - 1)
    ymax = np.float32(H - 1)
    fi = np.float32(i)
    for j in range(W):
        x = min(max(np.float32(j) + sx[j], zero), xmax)
        y = min(max(fi + sy[j], zero), ymax)
        x0 = np.int64(x)
        y0 = np.int64(y)
        ax = x - np.float32(x0)
        ay = y - np.float32(y0)
        dx, dy = x0 - j, y0 - i
        a0 = _pick4(dx, R0[j], R0[j + 1], R0[j + 2], R0[j + 3])
        b0 = _pick4(dx, R0[j + 1], R0[j + 2], R0[j + 3], R0[j + 4])
        a1 = _pick4(dx, R1[j], R1[j + 1], R1[j + 2], R1[j + 3])
        b1 = _pick4(dx, R1[j + 1], R1[j + 2], R1[j + 3], R1[j + 4])
        a2 = _pick4(dx, R2[j], R2[j + 1], R2[j + 2], R2[j + 3])
        b2 = _pick4(dx, R2[j + 1], R2[j + 2], R2[j + 3], R2[j + 4])
        a3 = _pick4(dx, R3[j], R3[j + 1], R3[j + 2], R3[j + 3])
        b3 = _pick4(dx, R3[j + 1], R3[j + 2], R3[j + 3], R3[j + 4])
        a4 = _pick4(dx, R4[j], R4[j + 1], R4[j + 2], R4[j + 3])
        b4 = _pick4(dx, R4[j + 1], R4[j + 2], R4[j + 3], R4[j + 4])
        a = _pick4(dy, a0, a1, a2, a3)
        b = _pick4(dy, b0, b1, b2, b3)
        c = _pick4(dy, a1, a2, a3, a4)
        d = _pick4(dy, b1, b2, b3, b4)
        w00 = (one - ax) * (one - ay)
        w01 = ax * (one - ay)
        w10 = (one - ax) * ay
        w11 = ax * ay
        wv = zero + (w00 if a > 0 else zero)
        wv = wv + (w01 if b > 0 else zero)
        wv = wv + (w10 if c > 0 else zero)
        wv = wv + (w11 if d > 0 else zero)
        lin = w00 * a + w01 * b + w10 * c + w11 * d
        right = (ax > half) | ((ax == half) & ((x0 & 1) == 1))
        down = (ay > half) | ((ay == half) & ((y0 & 1) == 1))
        near = (d if right else c) if down else (b if right else a)
        out[j] = lin if wv > np.float32(0.9999) else near


@_jit
def _lateral_small_shifts(z, u, table, sigma, scalar_sigma):
    H, W = z.shape
    zp = np.empty((H + 4, W + 4), np.float32)  # replicate-padded by 2
    for i in range(H + 4):
        src, row = z[min(max(i - 2, 0), H - 1)], zp[i]
        row[2:W + 2] = src
        row[0] = row[1] = src[0]
        row[W + 2] = row[W + 3] = src[W - 1]
    out = np.empty((H, W), np.float32)
    sx = np.empty(W, np.float32)
    sy = np.empty(W, np.float32)
    for i in range(H):
        u0, u1 = u[0, i], u[1, i]
        for j in range(W):  # the table gather: a loop of its own (a gather stops the vectorisation)
            sg = sigma[0, 0] if scalar_sigma else sigma[i, j]
            sx[j] = table[u0[j]] * sg
            sy[j] = table[u1[j]] * sg
        _small_shift_row(zp[i], zp[i + 1], zp[i + 2], zp[i + 3], zp[i + 4], i, sx, sy, H, out[i])
    return out


#: The largest shift (px) of the small-shift path of :func:`lateral_resample_table`: its taps stay
#: within two columns and rows of the pixel for frames under 2**20 px a side (float32 rounding of
#: ``j + s`` under 1/16 px there).
SMALL_SHIFT_PX = 1.5


def lateral_resample_table(z: np.ndarray, u: np.ndarray, table: np.ndarray, sigma: np.ndarray,
                           scalar_sigma: bool) -> np.ndarray:
    """:func:`lateral_resample` of the shifts ``s = table[u]`` (``u`` (2, H, W) uint16, the draw of
    components.fast_standard_normal), gathered in the pass instead of written out first. Where
    every shift is within :data:`SMALL_SHIFT_PX` (kinect_v1's 0.25 px: 1.08 px at most), the
    vectorised :func:`_small_shift_row` does it, 2.5x faster; the same operations, the same bytes."""
    H, W = z.shape
    if z.size and max(H, W) < 1 << 20 \
            and float(np.max(np.abs(table))) * float(np.max(np.abs(sigma))) <= SMALL_SHIFT_PX:
        return _lateral_small_shifts(z, u, table, sigma, scalar_sigma)
    return _lateral_resample_table(z, u, table, sigma, scalar_sigma)


@_jit
def stretch_field(g, g_v, g_h, e, dist, vertical, peak, threshold, max_px):
    """MissingData's edge-stretched field, in place in ``g`` (any layout: indexed in 2-D, since a
    ravel of a strided array would be a copy): where the edge band's probability ``pe = e * peak``
    (float32, zero beyond ``max_px`` or below 1e-3, as EdgeBand._mask) is at least ``threshold``,
    ``g_v`` for a vertical nearest edge, else ``g_h``."""
    H, W = g.shape
    for i in range(H):
        for j in range(W):
            pe = e[i, j] * peak
            if pe >= threshold and not dist[i, j] > max_px and not pe < np.float32(1e-3):
                g[i, j] = g_v[i, j] if vertical[i, j] else g_h[i, j]


@_jit
def zero_below(u, p, z):
    """``where(u < p, 0, z)`` for float32 ``u``, ``z`` (H, W) and scalar ``p`` (SpeckleDropout)."""
    out = np.empty(z.shape, np.float32)
    uf, zf, of = u.ravel(), z.ravel(), out.ravel()
    for k in range(zf.size):
        of[k] = np.float32(0) if uf[k] < p else zf[k]
    return out


__all__ = ["chamfer_steps", "cos_incidence", "cos_incidence_sep", "drop_coherent", "drop_thresholds",
           "edge_band_ratio", "lateral_resample", "lateral_resample_table", "missing_probability3",
           "normal_table", "shadow_lit", "stretch_field", "table_normal", "zero_below"]
