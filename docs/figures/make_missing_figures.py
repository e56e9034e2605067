"""Figures and numbers of docs/sensor.md, "Missing data" (issue #17).

    .venv/bin/python docs/figures/make_missing_figures.py [--out docs/figures] [--skip-validate]

* ``missing_contact_sheet.png``: the real NYU raw frame (and a 7-Scenes frame) next to simulations of
  their clean surfaces by ``kinect_v1`` before the fitted missing-data model and after it, and one
  rendered view of a shipped scene through both; missing pixels black.
* ``missing_hha.png`` + printed numbers: HHA of the NYUD2 labeled frame as the authors made it (the
  toolbox-filled ``depths`` with the ``rawDepths`` holes as the mask) against HHA of the raw frame
  filled by :func:`synthrgbd.sensor.fill.fill_depth` (``holes`` and ``colorization``) with the same
  mask, and against HHA of the raw frame alone (holes 0).
* ``missing/<statistic>.png``: the pooled validation plots of the held-out 7-Scenes frames 155-159
  (clean, gupta2014, kinect_v1 before and after).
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

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from bench_sensor import frame_for_bench, kinect_v1_before_issue17  # noqa: E402

from synthrgbd.hha import NYU_MATLAB, encode_hha  # noqa: E402
from synthrgbd.imageio import atomic_write_bytes, encode_png  # noqa: E402
from synthrgbd.sensor import get_model  # noqa: E402
from synthrgbd.sensor.fill import fill_depth  # noqa: E402
from synthrgbd.validate import prepare_frames, read_real_depth, validate_models  # noqa: E402
from synthrgbd.validate.compare import simulate  # noqa: E402
from synthrgbd.validate.report import write_plots  # noqa: E402
from synthrgbd.viz import colorize_depth, grid, titled  # noqa: E402

REAL = REPO.parent / "shared" / "data" / "real_depth"
SEVEN = REAL / "7scenes_redkitchen_tsdf_fusion"


def _tile(depth, title, vmin, vmax, scale=0.5):
    img = colorize_depth(depth, vmin, vmax)
    img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    miss = float(np.mean(~(np.nan_to_num(depth) > 0)))
    return titled(img, f"{title}  ({100 * miss:.1f}% missing)")


def contact_sheet(out: Path) -> None:
    old, new = kinect_v1_before_issue17(), get_model("kinect_v1")
    tiles = []
    for path, label in ((REAL / "open3d_testdata" / "NYU_depth.pgm", "NYU raw"),
                        (SEVEN / "frame-000157.depth.png", "7-Scenes 157")):
        fr = prepare_frames([read_real_depth(str(path))])[0]
        v = fr.depth[fr.depth > 0]
        lo, hi = np.percentile(v, 1), np.percentile(v, 99)
        tiles += [_tile(fr.depth, f"real {label}", lo, hi),
                  _tile(simulate(old, fr, 0), "kinect_v1 before", lo, hi),
                  _tile(simulate(new, fr, 0), "kinect_v1 fitted", lo, hi)]
    frame, label = frame_for_bench()
    kw = dict(camera=frame.camera.intrinsics, normals=frame.normals)
    v = frame.depth[frame.depth > 0]
    lo, hi = np.percentile(v, 1), np.percentile(v, 99)
    tiles += [_tile(frame.depth, "rendered (clean)", lo, hi),
              _tile(old.apply(frame.depth, rng=np.random.default_rng(0), **kw), "kinect_v1 before", lo, hi),
              _tile(get_model("kinect_v1").apply(frame.depth, rng=np.random.default_rng(0), **kw),
                    "kinect_v1 fitted", lo, hi)]
    sheet = grid(tiles, 3)
    atomic_write_bytes(out / "missing_contact_sheet.png", encode_png(sheet))
    print(f"wrote {out / 'missing_contact_sheet.png'} (rows: NYU raw, 7-Scenes 157 with their clean-surface "
          f"twins; {label})")


def hha_check(out: Path) -> None:
    d = REAL / "nyu_labeled_depth2hha"
    raw = cv2.imread(str(d / "0_raw.png"), cv2.IMREAD_UNCHANGED).astype(np.float64) / 1e4
    filled = cv2.imread(str(d / "0.png"), cv2.IMREAD_UNCHANGED).astype(np.float64) / 1e4
    holes = raw == 0
    authors = encode_hha(filled, NYU_MATLAB, holes)
    rows = [titled(authors, "authors: toolbox fill + raw mask")]
    crop = (slice(44, 471), slice(40, 601))  # the standard NYU crop (outside it: unprojected border)
    print(f"NYUD2 labeled frame 0: {100 * holes.mean():.1f}% holes ({100 * holes[crop].mean():.1f}% in the "
          "NYU crop); HHA mean |difference| from the authors' (per channel H, H, A; grey levels 0-255):")
    for method in ("holes", "colorization"):
        t = time.perf_counter()
        ours = fill_depth(raw, method=method)
        dt = time.perf_counter() - t
        hha = encode_hha(ours, NYU_MATLAB, holes)
        diff = np.abs(hha.astype(int) - authors.astype(int))
        in_crop = np.zeros_like(holes)
        in_crop[crop] = True
        derr = np.abs(ours - filled)[holes & in_crop]
        print(f"  fill {method:12s} ({dt:5.1f} s): hole depth |error| vs toolbox in the crop: median "
              f"{1e3 * np.median(derr):.0f} mm; HHA all pixels {diff.reshape(-1, 3).mean(0).round(2)}, "
              f"hole pixels {diff[holes].mean(0).round(2)}, "
              f"NYU crop {diff[crop].reshape(-1, 3).mean(0).round(2)}")
        rows.append(titled(hha, f"fill '{method}' + raw mask"))
    rawonly = encode_hha(raw, NYU_MATLAB, holes)
    diff = np.abs(rawonly.astype(int) - authors.astype(int))
    print(f"  raw alone (holes 0)          : HHA all pixels {diff.reshape(-1, 3).mean(0).round(2)}, "
          "hole pixels "
          f"{diff[holes].mean(0).round(2)}, NYU crop {diff[crop].reshape(-1, 3).mean(0).round(2)}")
    rows.append(titled(rawonly, "raw alone: holes (0, 0, 0)"))
    small = [cv2.resize(r, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA) for r in rows]
    atomic_write_bytes(out / "missing_hha.png", encode_png(grid(small, 4)))
    print(f"wrote {out / 'missing_hha.png'}")


def validation_plots(out: Path) -> None:
    frames = [read_real_depth(str(SEVEN / f"frame-{i:06d}.depth.png")) for i in range(155, 160)]
    frames += [read_real_depth(str(REAL / "open3d_testdata" / n)) for n in ("NYU_depth.pgm",)]
    prep = prepare_frames(frames)
    models = [get_model("clean"), get_model("gupta2014"), kinect_v1_before_issue17(), get_model("kinect_v1")]
    res = validate_models(prep, models, seed=0)
    (out / "missing").mkdir(parents=True, exist_ok=True)
    write_plots(res, out / "missing")
    for n, row in res.summary.items():
        print(f"  {n:24s} " + " ".join(f"{k} {v:.3f}" for k, v in row.items()))
    print(f"wrote {out / 'missing' / 'plots'}/*.png (7-Scenes 155-159 pooled, NYU raw)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(REPO / "docs" / "figures"))
    ap.add_argument("--skip-validate", action="store_true", help="no validation plots")
    ap.add_argument("--skip-hha", action="store_true", help="no HHA check (the colorization solve is slow)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    contact_sheet(out)
    if not args.skip_hha:
        hha_check(out)
    if not args.skip_validate:
        validation_plots(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
