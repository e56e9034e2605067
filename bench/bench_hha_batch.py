"""Batch ``synthrgbd hha`` with one worker, read + encode + write included: ms per frame.

Makes 40 sensor depth PNGs (gupta2014 on the shipped scenes' cameras and a few more poses), then:

1. the CLI, ``synthrgbd hha DIR --out OUT --workers 1``, on 40 frames and on 1 frame, in fresh
   processes: per frame = (t40 - t1) / 39, so start-up (imports, numba cache loads) is subtracted;
   both wall time and the children's CPU time (the steadier figure on a shared machine; with the
   I/O threads it counts both cores' work);
2. in this process, side by side on the same 40 files: the batch loop as before issue 13 (one frame
   after the other, PNG level 1 + Paeth, zlib's default strategy) and as now (zlib RLE strategy;
   reading the next frame and writing the last from two threads while this one encodes).

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_hha_batch.py [--frames 40] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from synthrgbd.camera import Camera, pose_from_angles  # noqa: E402
from synthrgbd.imageio import atomic_write_bytes, write_depth_png  # noqa: E402
from synthrgbd.renderers import make_renderer  # noqa: E402
from synthrgbd.scene import load_scene  # noqa: E402
from synthrgbd.sensor import get_model  # noqa: E402


def make_inputs(folder: Path, n: int) -> list[Path]:
    renderer = make_renderer("raycast")
    model = get_model("gupta2014")
    views = []
    for path in sorted((REPO / "scenes").glob("*.json")):
        scene = load_scene(path)
        for cam in scene.cameras:
            views.append((scene, cam))
            # two more poses per camera: turned left and right by 20 degrees
            pos, fwd = cam.position, cam.pose[:3, 2]
            yaw = np.degrees(np.arctan2(fwd[1], fwd[0]))
            pitch = np.degrees(np.arcsin(np.clip(fwd[2], -1, 1)))
            for dy in (-20.0, 20.0):
                views.append((scene, Camera(cam.intrinsics, pose_from_angles(pos, yaw + dy, pitch))))
    out = []
    for i in range(n):
        scene, cam = views[i % len(views)]
        depth = model.apply(renderer.render(scene, cam).depth, rng=np.random.default_rng(i),
                            camera=cam.intrinsics)
        p = folder / f"{i:03d}.png"
        write_depth_png(p, depth)
        out.append(p)
    return out


def run_cli(inputs: list[Path], out: Path) -> tuple[float, float]:
    """(wall s, children CPU s) of one ``synthrgbd hha`` batch run in a fresh process."""
    src = out.parent / f"in_{len(inputs)}"
    shutil.rmtree(src, ignore_errors=True)
    src.mkdir()
    for p in inputs:
        os.link(p, src / p.name)
    shutil.rmtree(out, ignore_errors=True)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    cmd = [sys.executable, "-m", "synthrgbd.cli", "hha", str(src), "--out", str(out), "--workers", "1"]
    subprocess.run(cmd, check=True, env=env, capture_output=True)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def before_loop(jobs, options) -> None:
    """The batch loop before issue 13: sequential, zlib's default strategy."""
    from synthrgbd.commands.hha import _encode, _load

    for src, dst, raw in jobs:
        img = _encode(src, *_load(src, raw, options), options)
        bgr = np.ascontiguousarray(img[..., ::-1])
        ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1,
                                             cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_PAETH])
        atomic_write_bytes(dst, buf.tobytes())


def now_loop(jobs, options) -> None:
    from synthrgbd.commands.hha import _pipelined

    class _Bar:
        def update(self, n):
            pass

    failures = []
    _pipelined(jobs, options, lambda src, exc: failures.append((src, exc)), _Bar())
    if failures:
        raise RuntimeError(failures)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=3, help="runs of each measurement (median)")
    args = ap.parse_args(argv)
    from synthrgbd.commands._options import camera_spec
    from synthrgbd.hha import tune_malloc
    from synthrgbd.hostinfo import describe

    cv2.setNumThreads(1)
    tune_malloc()
    print(describe())
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    tmp = Path(tempfile.mkdtemp(prefix="bench_hha_batch_"))
    try:
        inputs = make_inputs(tmp, args.frames)
        n = len(inputs)
        walls, cpus = [], []
        for _ in range(args.repeats):
            w1, c1 = run_cli(inputs[:1], tmp / "out1")
            wn, cn = run_cli(inputs, tmp / "outn")
            walls.append((wn - w1) / (n - 1))
            cpus.append((cn - c1) / (n - 1))
        print(f"CLI `synthrgbd hha DIR --out OUT --workers 1`, {n} frames vs 1, start-up subtracted, "
              f"median of {args.repeats}:")
        print(f"  {1000 * np.median(walls):.1f} ms/frame wall, {1000 * np.median(cpus):.1f} ms/frame CPU "
              f"(target <= 30 ms; wall ratio to target {np.median(walls) / 0.030:.2f})")
        options = {"depth_scale": 1000.0, "holes": "zero", "disparity": False, "gravity": None,
                   "camera_height": None, "estimator": "gupta2014",
                   "camera": camera_spec("nyu")}
        res = {}
        for name, fn in (("before", before_loop), ("now", now_loop)):
            out = tmp / f"loop_{name}"
            out.mkdir()
            jobs = [(str(p), str(out / p.name), None) for p in inputs]
            fn(jobs[:2], options)  # warm-up (numba cache loads)
            ts, cs = [], []
            for _ in range(args.repeats):
                t, c = time.perf_counter(), time.process_time()
                fn(jobs, options)
                ts.append((time.perf_counter() - t) / n)
                cs.append((time.process_time() - c) / n)
            size = sum((out / p.name).stat().st_size for p in inputs) / n / 1024
            res[name] = (float(np.median(ts)), float(np.median(cs)), size)
        same = all(np.array_equal(cv2.imread(str(tmp / "loop_before" / p.name), cv2.IMREAD_UNCHANGED),
                                  cv2.imread(str(tmp / "loop_now" / p.name), cv2.IMREAD_UNCHANGED))
                   for p in inputs)
        print(f"in one process, the same {n} files, median of {args.repeats} "
              "(ms/frame wall, CPU; HHA PNG size):")
        for name, (w, c, size) in res.items():
            print(f"  {name:7s} {1000 * w:6.1f} wall  {1000 * c:6.1f} CPU  {size:6.1f} KiB")
        print(f"  before/now wall {res['before'][0] / res['now'][0]:.2f}; HHA pixels identical: {same}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
