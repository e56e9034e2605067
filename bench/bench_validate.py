"""Benchmark and figures of synthrgbd.validate on the real frames in ../shared/data/real_depth.

Prints: per-frame statistics of the real frames; timings of each stage at full resolution; the
batched tile-plane fit against a per-tile Python loop (np.linalg.lstsq, same tiles) side by side;
the distance table of every preset on all real frames; and a short --fit of one preset.

    .venv/bin/python bench/bench_validate.py [--fit-model gupta2014] [--fit-evals 30] [--crop 320x240]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real_depth"
RAW_FRAMES = ["open3d_testdata/NYU_depth.pgm", "open3d_testdata/TUM_depth.png",
              "open3d_testdata/SUN_depth.png",
              *[f"7scenes_redkitchen_tsdf_fusion/frame-{i:06d}.depth.png" for i in range(150, 160)]]
LABELED = "nyu_labeled_depth2hha/0_raw.png"


def best_of(fn, repeat=3):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def loop_tile_fit(depth: np.ndarray, tile: int = 16) -> list:
    """The same robust IRLS (dominant plane only), one tile at a time in a Python loop."""
    from synthrgbd.validate.planes import _irls

    h, w = depth.shape
    g = np.arange(tile) - (tile - 1) / 2.0
    dv, du = np.meshgrid(g, g, indexing="ij")
    X = np.stack([np.ones(tile * tile), du.ravel(), dv.ravel()], 1)
    out = []
    for y in range(0, h - tile + 1, tile):
        for x in range(0, w - tile + 1, tile):
            z = depth[y : y + tile, x : x + tile].ravel().astype(np.float64)
            ok = z > 0
            q = np.where(ok, 1.0 / np.where(ok, z, 1.0), 0.0)
            out.append(_irls(q[None], ok[None], X, 8, tile * tile // 2)[0])
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fit-model", default="gupta2014", help="preset to fit ('' to skip)")
    ap.add_argument("--fit-evals", type=int, default=30, help="evaluations for the fit")
    ap.add_argument("--crop", default="320x240", help="crop for the fit (WxH)")
    args = ap.parse_args()
    if not REAL.is_dir():
        print(f"needs {REAL}")
        return 1

    from synthrgbd.sensor import get_model, list_presets
    from synthrgbd.validate import (
        compute_statistics,
        crop_center,
        fit_clean_surface,
        fit_model,
        fit_tile_planes,
        prepare_frames,
        read_real_depth,
        validate_models,
    )
    from synthrgbd.validate.compare import simulate
    from synthrgbd.validate.distances import STATISTICS

    frames = [read_real_depth(REAL / r) for r in RAW_FRAMES]
    frames.append(read_real_depth(REAL / LABELED, depth_scale=1e-4))

    print("== timings at 640x480 (best of 3, one process; other load on the machine shifts absolute figures)")
    nyu = frames[0]
    t_read, _ = best_of(lambda: read_real_depth(REAL / RAW_FRAMES[0]))
    t_png, _ = best_of(lambda: read_real_depth(REAL / RAW_FRAMES[3]))
    t_surf, surf = best_of(lambda: fit_clean_surface(nyu.depth, nyu.intrinsics))
    t_stats, _ = best_of(lambda: compute_statistics(nyu.depth, nyu.intrinsics, surf))
    t_planes, _ = best_of(lambda: fit_tile_planes(nyu.depth, second_plane=False))
    t_loop, _ = best_of(lambda: loop_tile_fit(nyu.depth), repeat=2)
    print(f"read NYU pgm {t_read * 1e3:.1f} ms, 7-Scenes png {t_png * 1e3:.1f} ms")
    print(f"clean surface fit {t_surf * 1e3:.0f} ms; all statistics of one frame {t_stats * 1e3:.0f} ms")
    print(f"dominant tile planes (robust IRLS, 8 iterations, 1200 tiles): batched {t_planes * 1e3:.0f} ms vs "
          f"the same IRLS per tile in a loop {t_loop * 1e3:.0f} ms: {t_loop / t_planes:.1f}x faster")
    prepared_nyu = prepare_frames([nyu])[0]
    for name in list_presets():
        m = get_model(name)
        t_sim, _ = best_of(lambda m=m: simulate(m, prepared_nyu, 0))
        print(f"simulate {name:<11} {t_sim * 1e3:6.0f} ms")

    print("\n== real frames (full resolution)")
    t0 = time.perf_counter()
    prepared = prepare_frames(frames)
    t_prep = time.perf_counter() - t0
    print(f"{'frame':<24}{'format':>8}{'spacing mm/m^2':>16}{'noise mm':>10}{'missing':>9}"
          f"{'clean err mm':>13}")
    for p in prepared:
        s = p.stats
        v = p.depth > 0
        err = np.median(np.abs(p.surface.depth[v] - p.depth[v])) * 1e3
        print(f"{p.real.name:<24}{p.real.format:>8}{s.level_spacing['overall']:>16.3f}"
              f"{s.noise['overall_mm']:>10.2f}{s.missing['overall']:>9.3f}{err:>13.2f}")
    print(f"prepared {len(prepared)} frames in {t_prep:.1f} s")

    print("\n== every preset on all real frames (mean distance over frames, rank)")
    t0 = time.perf_counter()
    presets = list(list_presets())
    res = validate_models(prepared, [get_model(n) for n in presets], seed=0)
    print(f"({len(presets)} presets x {len(prepared)} frames in {time.perf_counter() - t0:.1f} s)")
    print(f"{'model':<12}" + "".join(f"{s[:14]:>16}" for s in STATISTICS) + f"{'mean rank':>11}")
    for n in presets:
        row = "".join(f"{res.summary[n][s]:>11.4g} ({res.ranks[n][s]})" for s in STATISTICS)
        print(f"{n:<12}{row}{res.ranks[n]['mean_rank']:>11.2f}")

    if args.fit_model:
        cw, ch = (int(t) for t in args.crop.split("x"))
        small = prepare_frames([crop_center(f, cw, ch) for f in frames[:-1]])
        base = validate_models(small, [get_model("clean")], seed=0).summary["clean"]
        t0 = time.perf_counter()
        fit = fit_model(args.fit_model, small, make_model=get_model, baseline=base, seed=0,
                        max_evals=args.fit_evals)
        dt = time.perf_counter() - t0
        print(f"\n== fit {args.fit_model} on {len(small)} raw frames cropped to {cw}x{ch}: "
              f"{fit['evaluations']} evaluations in {dt:.1f} s")
        print(f"objective (mean distance / clean's) {fit['objective_start']:.4f} -> {fit['objective']:.4f}")
        print(f"searched {fit['searched']}")
        print(f"changed {fit['changed']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
