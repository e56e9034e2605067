"""What verifying frames against their recorded SHA-256 costs on resume, per frame, side by side
with the check it replaced (every listed file non-empty: one stat each) and with making a frame.

Usage: ``python bench/bench_verify.py [--views 8] [--size 640x480] [--repeat 5]``
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

from synthrgbd.hostinfo import cpu_model

ROOT = Path(__file__).resolve().parents[1]


def stat_check(fdir: Path) -> bool:
    """The previous resume check: frame.json parses and every file it lists is non-empty."""
    meta = json.loads((fdir / "frame.json").read_text())
    return all((fdir / name).stat().st_size > 0 for name in meta["hashes"])


def main() -> None:
    from synthrgbd.generate import GenerateConfig, generate
    from synthrgbd.generate_guard import verify_frame

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    print(f"CPU: {cpu_model()} ({platform.machine()})")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "set"
        t0, c0 = time.perf_counter(), time.process_time()
        s = generate(
            [ROOT / "scenes" / "bedroom.json"],
            out,
            GenerateConfig(ratio=args.views, seed=0, size=(w, h)),
            progress=False,
        )
        make_wall, make_cpu = (time.perf_counter() - t0) / s.written, (time.process_time() - c0) / s.written
        frames = sorted(p for p in (out / "frames").iterdir() if p.is_dir())
        size = sum(f.stat().st_size for p in frames for f in p.iterdir()) / len(frames)
        res = {}
        for name, fn in (("stat (old)", stat_check), ("sha256 (new)", verify_frame)):
            best = float("inf")
            for _ in range(args.repeat):
                c = time.process_time()
                assert all(fn(p) for p in frames)
                best = min(best, (time.process_time() - c) / len(frames))
            res[name] = best
        print(f"{len(frames)} frames of {w}x{h}, {size / 1e6:.2f} MB of files each (page cache warm)")
        for name, t in res.items():
            print(f"  resume check {name}: {1e3 * t:.3f} ms CPU per frame")
        print(
            f"  sha256 / stat: x{res['sha256 (new)'] / res['stat (old)']:.1f}; making a frame: "
            f"{1e3 * make_cpu:.0f} ms CPU ({1e3 * make_wall:.0f} ms wall), so verifying costs "
            f"{100 * res['sha256 (new)'] / make_cpu:.2f}% of making it"
        )


if __name__ == "__main__":
    main()
