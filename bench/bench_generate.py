"""End-to-end generation throughput and worker memory.

Prints frames/s for the shipped scenes at 640x480 with 2 workers (raycast, gupta2014, HHA, PNG
writes, COCO), the time per frame of each stage (summed over workers: viewpoint sampling including
its rejected renders, the accepted render, sensor model, HHA + disparity encoding, PNG encoding,
annotations, and the driver's writes), and the peak resident memory of the workers sampled over
the run, split into the first and the last fifth of the frames: it must not grow with the frame
count. Issue 13's target: >= 20 frames/s with 2 workers on a 2-core machine.

    .venv/bin/python bench/bench_generate.py [--frames 500] [--workers 2]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

import psutil

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from synthrgbd.generate import STAGES, GenerateConfig, expand_scene_args, generate  # noqa: E402
from synthrgbd.hostinfo import describe  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=500)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    print(describe())
    import os

    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    scenes = expand_scene_args([str(REPO / "scenes")])
    ratio = max(1, -(-args.frames // len(scenes)))
    out = Path(tempfile.mkdtemp(prefix="bench_generate_")) / "set"
    samples: list[tuple[int, float]] = []
    stop = threading.Event()
    me = psutil.Process()

    def sample():
        while not stop.is_set():
            frames = len(list((out / "frames").glob("*__v*"))) if (out / "frames").exists() else 0
            rss = [c.memory_info().rss for c in me.children(recursive=True) if c.is_running()]
            if rss:
                samples.append((frames, max(rss) / 2**20))
            time.sleep(0.25)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    t0 = time.perf_counter()
    summary = generate(scenes, out, GenerateConfig(ratio=ratio, seed=0), workers=args.workers, progress=True)
    dt = time.perf_counter() - t0
    stop.set()
    th.join()
    n = summary.written
    print(f"scenes: {len(scenes)}, views per scene: {ratio}, frames written: {n}, workers: {args.workers}")
    print(
        f"end-to-end: {n / dt:.2f} frames/s ({dt:.1f} s; target >= 20 frames/s; "
        f"ratio to target {n / dt / 20:.2f})"
    )
    st = summary.stage_seconds
    total = sum(st.get(k, 0.0) for k in STAGES)
    if n and total:
        print("per frame, summed over workers (ms, share of the stages' total):")
        for k in STAGES:
            v = st.get(k, 0.0)
            print(f"  {k:12s} {1000 * v / n:7.1f} ms  {100 * v / total:5.1f}%")
        print(f"  {'all stages':12s} {1000 * total / n:7.1f} ms; wall per frame x workers "
              f"{1000 * dt * args.workers / n:.1f} ms")
    if samples:
        total = max(f for f, _ in samples) or 1
        early = [m for f, m in samples if f <= 0.2 * total] or [samples[0][1]]
        late = [m for f, m in samples if f >= 0.8 * total] or [samples[-1][1]]
        print(
            f"worker peak RSS: first fifth {max(early):.0f} MiB, last fifth {max(late):.0f} MiB "
            f"(growth {max(late) - max(early):+.0f} MiB over {total} frames)"
        )
    shutil.rmtree(out.parent, ignore_errors=True)


if __name__ == "__main__":
    main()
