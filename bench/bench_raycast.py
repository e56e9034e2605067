"""Raycast renderer speed: median ms per 640x480 frame (depth, instance, class, normals).

For each shipped scene from its own camera, one thread. Target: <= 40 ms for a 25-object scene.
Also prints how much of the frame is the Embree call itself, measured in the same run.

    .venv/bin/python bench/bench_raycast.py
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from synthrgbd.renderers import make_renderer  # noqa: E402
from synthrgbd.scene import load_scene  # noqa: E402
from synthrgbd.scene.geometry import scene_geometry  # noqa: E402


def median_ms(fn, repeats: int = 9) -> float:
    fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts) * 1000)


def main() -> None:
    print(
        f"{'scene':14s} {'objects':>7s} {'triangles':>9s} {'ms/frame':>9s} {'embree ms':>9s} "
        f"{'ratio to 40 ms':>14s}"
    )
    for path in sorted((REPO / "scenes").glob("*.json")):
        scene = load_scene(path)
        cam = scene.cameras[0]
        r = make_renderer("raycast")
        ms = median_ms(lambda r=r, scene=scene, cam=cam: r.render(scene, cam))
        prep = r._cache.value
        dirs = r._rays @ cam.pose[:3, :3].T.astype(np.float32)
        orig = np.empty_like(dirs)
        orig[:] = cam.pose[:3, 3]
        embree = median_ms(lambda prep=prep, orig=orig, dirs=dirs: prep.scene.run(orig, dirs, output=1))
        tris = len(scene_geometry(scene).faces)
        print(f"{scene.id:14s} {len(scene.objects):7d} {tris:9d} {ms:9.1f} {embree:9.1f} {ms / 40:14.2f}")


if __name__ == "__main__":
    main()
