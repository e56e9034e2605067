"""Raycast renderer speed: median ms per 640x480 frame (depth, instance, class, normals).

For each shipped scene from its own camera, one thread. Target: <= 40 ms for a 25-object scene.
Also prints the packet trace alone and, side by side in the same run, the same rays through
embreex's per-ray loop (the renderer's former path).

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
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    print("raycast renderer, 640x480, first camera of each shipped scene, one thread; median of 9 runs")
    print("  ms/frame: the whole render (packets + per-pixel shading); trace ms: the packet trace alone")
    print("  embreex ms: the same rays through embreex's per-ray rtcIntersect1 loop (the former path)")
    print(
        f"{'scene':14s} {'objects':>7s} {'triangles':>9s} {'ms/frame':>9s} {'trace ms':>9s} "
        f"{'embreex ms':>10s} {'embreex/trace':>13s} {'ms/frame / 40 ms':>16s}"
    )
    for path in sorted((REPO / "scenes").glob("*.json")):
        scene = load_scene(path)
        cam = scene.cameras[0]
        K = cam.intrinsics
        r = make_renderer("raycast")
        ms = median_ms(lambda r=r, scene=scene, cam=cam: r.render(scene, cam))
        prep = r._cache.value
        rx, ry = r._camera_rays(K)
        R, t = cam.pose[:3, :3], cam.pose[:3, 3]
        trace = median_ms(lambda p=prep, R=R, t=t, rx=rx, ry=ry, W=K.width, H=K.height:
                          p.scene.trace(R, t, rx, ry, W, H))
        tris = scene_geometry(scene).triangles
        legacy = rtcore_scene.EmbreeScene()
        TriangleMesh(legacy, tris.astype(np.float32))
        dirs = K.rays().reshape(-1, 3).astype(np.float32) @ R.T.astype(np.float32)
        orig = np.empty_like(dirs)
        orig[:] = t
        embreex = median_ms(lambda s=legacy, o=orig, d=dirs: s.run(o, d, output=1))
        print(f"{scene.id:14s} {len(scene.objects):7d} {len(tris):9d} {ms:9.1f} {trace:9.1f} "
              f"{embreex:10.1f} {embreex / trace:13.1f} {ms / 40:16.2f}")


if __name__ == "__main__":
    main()
