"""Raycast renderer speed: median ms per 640x480 frame (depth, instance, class, normals).

For each shipped scene from its own camera, one thread. Prints the CPU, its ISA and the packet
width chosen from it, the packet trace alone at every packet shape side by side, and the same rays
through embreex's per-ray loop (the renderer's former path) in the same run, with the ratio
(issue 13's target: >= 2.5 on AVX2). ``--isa sse4.2`` (default) and ``--isa avx2`` also time
Embree capped at that ISA, i.e. what an older CPU would run.

    .venv/bin/python bench/bench_raycast.py [--repeats 9] [--isa avx2 --isa sse4.2] [--scenes office_25]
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
from _timing import thread_ms  # noqa: E402 - bench/ is the script's own folder

from synthrgbd.renderers import make_renderer  # noqa: E402
from synthrgbd.scene import load_scene  # noqa: E402
from synthrgbd.scene.geometry import scene_geometry  # noqa: E402


def median_ms(fn, repeats: int = 9) -> float:
    """Median CPU ms of the tracing thread per call (``_timing.thread_ms``): after a BVH build Embree's
    TBB worker threads spin for a while, and on a 2-core machine the process's clock counted their
    spinning too (up to 2x the trace, depending on scene order)."""
    return thread_ms(fn, repeats)


def main(argv=None) -> int:
    import argparse

    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    from synthrgbd import embree_packets as ep
    from synthrgbd.hostinfo import describe

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--isa", action="append", default=None,
                    help="Embree ISA caps to time besides the machine's own (e.g. avx2, sse4.2); repeatable")
    ap.add_argument("--scenes", nargs="*", default=None, help="scene stems (default: all shipped)")
    args = ap.parse_args(argv)
    isas = [None] + (args.isa if args.isa is not None else ["sse4.2"])
    print(describe())
    print("raycast renderer, 640x480, first camera of each shipped scene, one thread; "
          f"median CPU ms of {args.repeats}")
    print("  ms/frame: the whole render at the chosen packet; WxH: the packet trace alone at that shape;")
    print("  embreex: the same rays through embreex's per-ray rtcIntersect1 loop (the former path), same run")
    print("  the renderer's scene is ROBUST (watertight traversal, embreex's is not): 'plain' is the chosen")
    print("  packet on a scene without that flag, for a like-for-like ratio (embreex/plain)")
    shapes = list(ep.PACKETS)
    paths = sorted((REPO / "scenes").glob("*.json"))
    if args.scenes:
        paths = [p for p in paths if p.stem in args.scenes]
    # warm-up: the first scene timed in a process ran up to 1.8x slower than when timed again later
    # (clock ramp-up or page faults, on this VM); a second of tracing first removes that
    if paths:
        warm = load_scene(paths[0])
        wr = make_renderer("raycast")
        t_end = time.perf_counter() + 1.0
        while time.perf_counter() < t_end:
            wr.render(warm, warm.cameras[0])
    for isa in isas:
        cfg = "threads=1" + (f",isa={isa}" if isa else "")
        probe = ep.PacketScene(np.zeros((0, 3, 3)), config=cfg)
        print(f"\nEmbree ISA cap: {isa or 'none (this CPU)'}; native packets "
              f"{probe.native_packet_support()}; chosen packet {probe.packet[0]}x{probe.packet[1]}")
        head = " ".join(f"{f'{w}x{h}':>7s}" for w, h in shapes)
        print(f"{'scene':12s} {'tris':>6s} {'ms/frame':>8s} {head} {'embreex':>8s} {'embreex/chosen':>14s} "
              f"{'chosen/(4x4)':>12s} {'plain':>6s} {'embreex/plain':>13s}")
        for path in paths:
            scene = load_scene(path)
            cam = scene.cameras[0]
            K = cam.intrinsics
            r = make_renderer("raycast", embree_config=f"isa={isa}" if isa else None)
            ms = median_ms(lambda r=r, scene=scene, cam=cam: r.render(scene, cam), args.repeats)
            prep = r._cache.value
            rx, ry = r._camera_rays(K)
            R, t = cam.pose[:3, :3], cam.pose[:3, 3]
            per = {}
            for shape in shapes:
                per[shape] = median_ms(lambda p=prep, R=R, t=t, rx=rx, ry=ry, W=K.width, H=K.height, s=shape:
                                       p.scene.trace(R, t, rx, ry, W, H, packet=s), args.repeats)
            tris = scene_geometry(scene).triangles
            legacy = rtcore_scene.EmbreeScene()
            TriangleMesh(legacy, tris.astype(np.float32))
            dirs = K.rays().reshape(-1, 3).astype(np.float32) @ R.T.astype(np.float32)
            orig = np.empty_like(dirs)
            orig[:] = t
            embreex = median_ms(lambda s=legacy, o=orig, d=dirs: s.run(o, d, output=1), args.repeats)
            chosen = per[prep.scene.packet]
            plain_scene = ep.PacketScene(tris, config=cfg)
            plain = median_ms(lambda p=plain_scene, R=R, t=t, rx=rx, ry=ry, W=K.width, H=K.height:
                              p.trace(R, t, rx, ry, W, H), args.repeats)
            plain_scene.close()
            cols = " ".join(f"{per[s]:7.1f}" for s in shapes)
            print(f"{scene.id:12s} {len(tris):6d} {ms:8.1f} {cols} {embreex:8.1f} {embreex / chosen:14.2f} "
                  f"{chosen / per[(4, 4)]:12.2f} {plain:6.1f} {embreex / plain:13.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
