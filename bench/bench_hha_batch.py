"""Batch ``synthrgbd hha`` with one worker, read + encode + write included: ms per frame.

Makes 40 sensor depth PNGs (gupta2014 on the shipped scenes' cameras and a few more poses), then:

1. the CLI, ``synthrgbd hha DIR --out OUT --workers 1``, on 40 frames and on 1 frame, in fresh
   processes: per frame = (t40 - t1) / 39, so start-up (imports, numba cache loads) is subtracted;
   both wall time and the children's CPU time (the steadier figure on a shared machine; with the
   read-ahead and write-behind threads it counts both cores' work). Issue 13's target: <= 30 ms
   per frame wall;
2. with ``--baseline DIR`` (another checkout, e.g. ``git archive 69dd80c | tar -x -C DIR``) the
   same CLI measurement of that tree, alternating with this one, the ratios, and whether the two
   trees wrote the same HHA pixels;
3. in this process, one thread, CPU ms per frame of each stage: reading the 16-bit PNG,
   ``encode_hha``, the HHA PNG encode, the file write (what the pipeline overlaps).

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_hha_batch.py [--frames 40] [--repeats 3] [--baseline DIR]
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


def run_cli(inputs: list[Path], out: Path, tree: Path = REPO) -> tuple[float, float]:
    """(wall s, children CPU s) of one ``synthrgbd hha`` batch run of checkout ``tree`` in a fresh
    process."""
    src = out.parent / f"in_{len(inputs)}"
    shutil.rmtree(src, ignore_errors=True)
    src.mkdir()
    for p in inputs:
        os.link(p, src / p.name)
    shutil.rmtree(out, ignore_errors=True)
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    cmd = [sys.executable, "-m", "synthrgbd.cli", "hha", str(src), "--out", str(out), "--workers", "1"]
    subprocess.run(cmd, check=True, env=env, capture_output=True, cwd=tree)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def cli_per_frame(inputs: list[Path], tmp: Path, tree: Path) -> tuple[float, float]:
    """(wall, CPU) seconds per frame of the CLI of ``tree``: ``len(inputs)`` frames vs 1."""
    w1, c1 = run_cli(inputs[:1], tmp / "out1", tree)
    wn, cn = run_cli(inputs, tmp / "outn", tree)
    n = len(inputs)
    return (wn - w1) / (n - 1), (cn - c1) / (n - 1)


def stages(inputs: list[Path], tmp: Path) -> dict[str, float]:
    """CPU seconds per frame of each stage of one frame, in this thread."""
    from synthrgbd.commands._options import camera_spec
    from synthrgbd.commands.hha import _encode, _load
    from synthrgbd.imageio import encode_png

    options = {"depth_scale": 1000.0, "holes": "zero", "disparity": False, "gravity": None,
               "camera_height": None, "estimator": "gupta2014", "camera": camera_spec("nyu")}
    out = {"read": 0.0, "encode_hha": 0.0, "png_encode": 0.0, "write": 0.0}
    for k, p in enumerate([inputs[0]] + inputs):  # the first frame warms up, not counted
        c0 = time.thread_time()
        loaded = _load(str(p), None, options)
        c1 = time.thread_time()
        img = _encode(str(p), *loaded, options)
        c2 = time.thread_time()
        data = encode_png(img)
        c3 = time.thread_time()
        atomic_write_bytes(tmp / "stage.png", data)
        c4 = time.thread_time()
        if k:
            for name, dt in zip(out, (c1 - c0, c2 - c1, c3 - c2, c4 - c3), strict=True):
                out[name] += dt / len(inputs)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=3, help="runs of each measurement (median)")
    ap.add_argument("--baseline", type=Path, default=None, help="another checkout to run side by side")
    args = ap.parse_args(argv)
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
        trees = {"this": REPO}
        if args.baseline is not None:
            trees["baseline"] = args.baseline.resolve()
        res: dict[str, list] = {name: [] for name in trees}
        for tree in trees.values():  # warm-up: fills each tree's numba cache (a compile is seconds)
            run_cli(inputs[:2], tmp / "warm", tree)
        for _ in range(args.repeats):
            for name, tree in trees.items():
                res[name].append(cli_per_frame(inputs, tmp, tree))
                if name == "this":
                    shutil.copytree(tmp / "outn", tmp / "kept_this", dirs_exist_ok=True)
        print(f"CLI `synthrgbd hha DIR --out OUT --workers 1`, {n} frames vs 1, start-up subtracted, "
              f"median of {args.repeats}{', alternating with the baseline' if len(trees) > 1 else ''}:")
        med = {}
        for name, runs in res.items():
            med[name] = (float(np.median([r[0] for r in runs])), float(np.median([r[1] for r in runs])))
            print(f"  {name:8s} {1000 * med[name][0]:6.1f} ms/frame wall, "
                  f"{1000 * med[name][1]:6.1f} ms/frame CPU  (target <= 30 ms wall: ratio to target "
                  f"{med[name][0] / 0.030:.2f}; CPU {med[name][1] / 0.030:.2f})")
        if "baseline" in med:
            same = all(np.array_equal(cv2.imread(str(tmp / "kept_this" / p.name), cv2.IMREAD_UNCHANGED),
                                      cv2.imread(str(tmp / "outn" / p.name), cv2.IMREAD_UNCHANGED))
                       for p in inputs)
            size = {k: sum((tmp / d / p.name).stat().st_size for p in inputs) / n / 1024
                    for k, d in (("this", "kept_this"), ("baseline", "outn"))}
            print(f"  baseline/this: wall {med['baseline'][0] / med['this'][0]:.2f}x, "
                  f"CPU {med['baseline'][1] / med['this'][1]:.2f}x; HHA pixels identical: {same}; "
                  f"HHA PNG {size['baseline']:.0f} -> {size['this']:.0f} KiB")
        st = stages(inputs, tmp)
        print("this tree in one thread, CPU ms per frame by stage (the sum is what one core would do; "
              "the CLI overlaps read and write with encode_hha): "
              + ", ".join(f"{k} {1000 * v:.1f}" for k, v in st.items())
              + f"; sum {1000 * sum(st.values()):.1f}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
