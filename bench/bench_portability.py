"""How much a generated set differs when the CPU paths differ: the figures of docs/reproducibility.md.

Generates the same small set (shipped scenes, ``--ratio`` views each, seed 0, one worker) in fresh
processes under each switch that stands for another CPU on this one:

* ``numpy-no-avx512`` / ``numpy-no-avx2``: numpy's AVX-512 (or AVX-512 and AVX2/FMA) kernels off
  (``NPY_DISABLE_CPU_FEATURES``, feature names of the running numpy);
* ``openblas-sse``: OpenBLAS on its SSE (Nehalem) kernels, no FMA (``OPENBLAS_CORETYPE``);
* ``embree-sse4.2``: Embree capped at SSE4.2 (``SYNTHRGBD_EMBREE_ISA``), 4-wide packets;

and compares every image of every frame with the unswitched run: identical files, else the number
of pixels that differ and by how much (depth in mm, HHA in levels per channel), plus the poses.

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_portability.py [--ratio 3] [--scenes office_25 kitchen]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.test_portability import SWITCHES  # noqa: E402

RUNS = {"reference": {}, **SWITCHES, "embree-sse4.2": {"SYNTHRGBD_EMBREE_ISA": "sse4.2"}}

CHILD = """
import sys
from synthrgbd.generate import GenerateConfig, generate
scenes, out, ratio = sys.argv[1].split(","), sys.argv[2], int(sys.argv[3])
generate(scenes, out, GenerateConfig(ratio=ratio, seed=0), workers=1, progress=False)
"""


def run(name: str, extra: dict, scenes: list[str], out: Path, ratio: int) -> None:
    env = dict(os.environ)
    env.pop("NPY_DISABLE_CPU_FEATURES", None)
    env.update({k: v for k, v in extra.items() if v})
    env["PYTHONPATH"] = str(REPO)
    env.setdefault("OMP_NUM_THREADS", "1")
    subprocess.run([sys.executable, "-c", CHILD, ",".join(scenes), str(out), str(ratio)], env=env,
                   check=True, capture_output=True)


def compare(ref: Path, other: Path) -> dict:
    """Per image kind: frames identical, pixels differing and the largest difference."""
    out: dict = {}
    poses = []
    for fdir in sorted((ref / "frames").iterdir()):
        if not fdir.is_dir():
            continue
        odir = other / "frames" / fdir.name
        meta_a = json.loads((fdir / "frame.json").read_text())
        meta_b = json.loads((odir / "frame.json").read_text())
        poses.append(float(np.abs(np.array(meta_a["pose"]) - np.array(meta_b["pose"])).max()))
        for name, h in meta_a["hashes"].items():
            rec = out.setdefault(name, {"frames": 0, "identical": 0, "pixels": 0, "differ": 0, "max": 0})
            rec["frames"] += 1
            if meta_b["hashes"].get(name) == h:
                rec["identical"] += 1
                a = cv2.imread(str(fdir / name), cv2.IMREAD_UNCHANGED)
                rec["pixels"] += a.shape[0] * a.shape[1]
                continue
            a = cv2.imread(str(fdir / name), cv2.IMREAD_UNCHANGED).astype(np.int64)
            b = cv2.imread(str(odir / name), cv2.IMREAD_UNCHANGED).astype(np.int64)
            d = np.abs(a - b)
            px = d.reshape(d.shape[0], d.shape[1], -1).max(axis=2)
            rec["pixels"] += px.size
            rec["differ"] += int(np.count_nonzero(px))
            rec["max"] = max(rec["max"], int(px.max()))
    out["_pose_max_abs"] = max(poses) if poses else 0.0
    def meta(p: Path) -> dict:
        return {k: v for k, v in json.loads(p.read_text()).items() if k != "platform"}

    out["_frame_json_identical"] = sum(
        meta(fdir / "frame.json") == meta(other / "frames" / fdir.name / "frame.json")
        for fdir in (ref / "frames").iterdir() if fdir.is_dir()
    )
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ratio", type=int, default=3)
    ap.add_argument("--scenes", nargs="*", default=["office_25", "kitchen", "living_room", "bedroom"])
    args = ap.parse_args(argv)
    from synthrgbd.hostinfo import describe

    print(describe())
    scenes = [str(REPO / "scenes" / f"{s}.json") for s in args.scenes]
    tmp = Path(tempfile.mkdtemp(prefix="bench_portability_"))
    for name, extra in RUNS.items():
        run(name, extra, scenes, tmp / name, args.ratio)
    ref = tmp / "reference"
    print(f"{len(scenes)} scenes x {args.ratio} views, seed 0; each run against the unswitched one")
    for name in RUNS:
        if name == "reference":
            continue
        res = compare(ref, tmp / name)
        print(f"\n{name}: {RUNS[name]}")
        print(f"  poses: max |difference| {res.pop('_pose_max_abs'):.3g}; frame.json identical "
              f"(but for the platform field) in {res.pop('_frame_json_identical')} frames")
        for img, r in sorted(res.items()):
            share = 100 * r["differ"] / max(r["pixels"], 1)
            print(f"  {img:18s} files identical {r['identical']}/{r['frames']}; pixels differing "
                  f"{r['differ']} ({share:.4f}%), largest difference {r['max']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
