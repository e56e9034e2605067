"""Benchmark: ``synthrgbd.hha.encode_hha`` vs a straightforward implementation of the same algorithm.

The straightforward one (below) is the authors' MATLAB code transcribed line by line, with the box
sums done by ``scipy.signal.convolve2d`` as the popular Python port does. Both run here, in one
process, on one thread, on the oracle frame (``../shared/data/real_depth/nyu_labeled_depth2hha/0.png``,
NYU colour camera, no missing mask), and both are checked against the authors' MATLAB image.

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_hha.py [--repeats 15] [--baseline-repeats 2]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from scipy import signal  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
DEPTH = SHARED / "real_depth" / "nyu_labeled_depth2hha" / "0.png"
RAW = SHARED / "real_depth" / "nyu_labeled_depth2hha" / "0_raw.png"
ORACLE = SHARED / "reference_hha" / "matlab_hha.png"
# The MATLAB camera matrix (1-based principal point), as saveHHA.m was given it.
C = np.array([[518.85790117450188, 0, 325.58244941119034],
              [0, 519.46961112127485, 253.73616633400465],
              [0, 0, 1]])


# ------------------------------------------------------------------------------------------------
# the straightforward implementation (processDepthImage.m & co., transcribed)


def _point_cloud(Z, C):
    H, W = Z.shape
    xx, yy = np.meshgrid(np.arange(1, W + 1), np.arange(1, H + 1))  # MATLAB's 1-based pixels
    return (xx - C[0, 2]) * Z / C[0, 0], (yy - C[1, 2]) * Z / C[1, 1], Z


def _filter2(f, r):
    B = np.ones((2 * r + 1, 2 * r + 1))
    return signal.convolve2d(f, B, mode="same", boundary="fill", fillvalue=0)


def _normals(depth_m, missing, r, C):
    X, Y, Z = _point_cloud(depth_m * 100, C)
    Xf, Yf, Zf = X.copy(), Y.copy(), Z.copy()
    X, Y, Z = X.copy(), Y.copy(), Z.copy()
    X[missing] = Y[missing] = Z[missing] = np.nan
    with np.errstate(divide="ignore", invalid="ignore"):
        one = np.where(np.isnan(Z), np.nan, 1.0)
        raw = [(X / Z) ** 2, X / Z * Y / Z, X / Z, (Y / Z) ** 2, Y / Z, one, X / (Z * Z), Y / (Z * Z), 1 / Z]
        s = [_filter2(np.nan_to_num(f, nan=0.0), r) for f in raw]
        a = s[:6]
        b = s[6:]
        A = a[3] * a[5] - a[4] * a[4]
        D = -(a[1] * a[5] - a[2] * a[4])
        G = a[1] * a[4] - a[2] * a[3]
        E = a[0] * a[5] - a[2] * a[2]
        Hh = -(a[0] * a[4] - a[1] * a[2])
        K = a[0] * a[3] - a[1] * a[1]
        N = np.stack([A * b[0] + D * b[1] + G * b[2], D * b[0] + E * b[1] + Hh * b[2],
                      G * b[0] + Hh * b[1] + K * b[2]], axis=2)
        N = N / np.sqrt((N ** 2).sum(axis=2, keepdims=True))
        SN = np.sign(N[..., 2])
        SN[SN == 0] = 1
        N = N * SN[..., None]
        sn = np.sign((N * np.stack([Xf, Yf, Zf], axis=2)).sum(axis=2))
        sn[np.isnan(sn)] = 1
        sn[sn == 0] = 1
    return N * sn[..., None]


def _ydir(N):
    nn = N.reshape(-1, 3)
    nn = nn[~np.isnan(nn[:, 0])]
    y = np.array([0.0, 1.0, 0.0])
    for thresh, iters in ((45, 5), (15, 5)):
        for _ in range(iters):
            sim = nn @ y
            F = np.abs(sim) > np.cos(np.radians(thresh))
            W = np.abs(sim) < np.sin(np.radians(thresh))
            A = nn[W].T @ nn[W] - nn[F].T @ nn[F]
            w, v = np.linalg.eig(A)
            new = np.real(v[:, np.argmin(np.real(w))])
            y = new * np.sign(y @ new)
    return y


def _rmatrix(yi, yf):
    yi, yf = yi / np.linalg.norm(yi), yf / np.linalg.norm(yf)
    ax = np.cross(yi, yf)
    ax = ax / np.linalg.norm(ax)
    phi = np.degrees(np.arccos(min(1.0, abs(yi @ yf))))
    if abs(phi) <= 0.1:
        return np.eye(3)
    phi = np.radians(phi)
    S = np.array([[0, -ax[2], ax[1]], [ax[2], 0, -ax[0]], [-ax[1], ax[0], 0]])
    return np.eye(3) + np.sin(phi) * S + (1 - np.cos(phi)) * S @ S


def straightforward_hha(depth_m, missing, C):
    N = _normals(depth_m, missing, 3, C)
    yDir = _ydir(_normals(depth_m, missing, 10, C))
    R = _rmatrix(np.array([0.0, 1.0, 0.0]), yDir)
    X, Y, Z = _point_cloud(depth_m * 100, C)
    pcRot = np.stack([X, Y, Z], axis=2).reshape(-1, 3) @ R  # (R' p)^T = p^T R
    h = -pcRot[:, 1].reshape(Z.shape)
    y_min = h.min()
    if y_min > -90:
        y_min = -130
    h = h - y_min
    with np.errstate(invalid="ignore"):
        angle = np.degrees(np.arccos(np.fmin(1, np.fmax(-1, (N * yDir).sum(axis=2)))))
    I = np.stack([31000 / np.maximum(Z, 100), h, angle + 128 - 90], axis=2)
    return np.clip(np.floor(I + 0.5), 0, 255).astype(np.uint8)


# ------------------------------------------------------------------------------------------------


def _times(fn, repeats):
    """(result, wall seconds, CPU seconds of this process) per run. CPU time is less disturbed by the
    other processes that share this machine's cores than wall time."""
    out, ts, cs = None, [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        ts.append(time.perf_counter() - t)
        cs.append(time.process_time() - c)
    return out, np.array(ts), np.array(cs)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15, help="timed runs of encode_hha")
    ap.add_argument("--baseline-repeats", type=int, default=2, help="timed runs of the scipy implementation")
    args = ap.parse_args()
    for p in (DEPTH, RAW, ORACLE):
        if not p.exists():
            print(f"needs {p}", file=sys.stderr)
            return 2
    cv2.setNumThreads(1)
    from synthrgbd.hha import NYU_MATLAB, encode_hha, tune_malloc

    depth = cv2.imread(str(DEPTH), cv2.IMREAD_UNCHANGED).astype(np.float64) / 10000.0
    raw = cv2.imread(str(RAW), cv2.IMREAD_UNCHANGED)
    oracle = cv2.cvtColor(cv2.imread(str(ORACLE)), cv2.COLOR_BGR2RGB)
    none = np.zeros(depth.shape, bool)

    load0 = os.getloadavg()
    t0 = time.perf_counter()
    encode_hha(depth, NYU_MATLAB)  # warm-up: loads (or, the first time, compiles) the numba kernels
    encode_hha(depth, NYU_MATLAB, raw == 0)
    t_warm = time.perf_counter() - t0
    fast, t_fast, c_fast = _times(lambda: encode_hha(depth, NYU_MATLAB), args.repeats)
    base, t_base, c_base = _times(lambda: straightforward_hha(depth, none, C), args.baseline_repeats)
    # encode_hha again after the baseline, so that both see the same machine
    fast2, t_fast2, c_fast2 = _times(lambda: encode_hha(depth, NYU_MATLAB), args.repeats)
    _, t_mask, c_mask = _times(lambda: encode_hha(depth, NYU_MATLAB, raw == 0), args.repeats)
    t_fast, c_fast = np.concatenate([t_fast, t_fast2]), np.concatenate([c_fast, c_fast2])
    # Then with glibc told to keep freed memory (what `synthrgbd hha` does); it cannot be undone, so
    # it comes last.
    tuned = tune_malloc()
    _, t_tuned, c_tuned = _times(lambda: encode_hha(depth, NYU_MATLAB), 2 * args.repeats)
    _, t_tmask, c_tmask = _times(lambda: encode_hha(depth, NYU_MATLAB, raw == 0), args.repeats)

    def agree(img):
        return int((img != oracle).any(axis=2).sum())

    def row(name, t, c):
        print(f"{name:42s} wall min {t.min() * 1e3:8.1f} median {np.median(t) * 1e3:8.1f} ms | "
              f"CPU min {c.min() * 1e3:8.1f} median {np.median(c) * 1e3:8.1f} ms ({len(t)} runs)")

    print(f"frame: {DEPTH.name} {depth.shape[1]}x{depth.shape[0]}, cv2 threads {cv2.getNumThreads()}, "
          f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}, {os.cpu_count()} cores, load average "
          f"{load0[0]:.1f} at start, {os.getloadavg()[0]:.1f} at end (other processes share the cores)")
    print(f"first calls (numba kernels loaded from the cache, or compiled once): {t_warm:.2f} s")
    print(f"pixels differing from the MATLAB oracle: encode_hha {agree(fast)}, "
          f"straightforward {agree(base)}, between them {int((fast != base).any(axis=2).sum())}")
    row("straightforward (scipy.signal.convolve2d)", t_base, c_base)
    row("encode_hha (no missing mask)", t_fast, c_fast)
    row("encode_hha (raw-depth mask, 24% masked)", t_mask, c_mask)
    if tuned:
        row("encode_hha, tune_malloc() (no mask)", t_tuned, c_tuned)
        row("encode_hha, tune_malloc() (raw-depth mask)", t_tmask, c_tmask)
    print(f"ratio straightforward / encode_hha: wall {t_base.min() / t_fast.min():.1f}x (min/min), "
          f"{np.median(t_base) / np.median(t_fast):.1f}x (median/median); "
          f"CPU {c_base.min() / c_fast.min():.1f}x (min/min), "
          f"{np.median(c_base) / np.median(c_fast):.1f}x (median/median)")
    if tuned:
        print(f"ratio with tune_malloc(): wall {t_base.min() / t_tuned.min():.1f}x (min/min), "
              f"{np.median(t_base) / np.median(t_tuned):.1f}x (median/median); "
              f"CPU {c_base.min() / c_tuned.min():.1f}x (min/min), "
              f"{np.median(c_base) / np.median(c_tuned):.1f}x (median/median)")
    best_t, best_c = (t_tuned, c_tuned) if tuned else (t_fast, c_fast)
    label = ", tune_malloc()" if tuned else ""
    print(f"ms per 640x480 frame, one thread{label}: wall {best_t.min() * 1e3:.1f} "
          f"(min) {np.median(best_t) * 1e3:.1f} (median), CPU {best_c.min() * 1e3:.1f} (min) "
          f"{np.median(best_c) * 1e3:.1f} (median); targets: <= 40 ms, ratio >= 100")
    assert agree(fast2) == agree(fast)
    return 0


if __name__ == "__main__":
    sys.exit(main())
