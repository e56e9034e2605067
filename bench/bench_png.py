"""PNG encoding of a generated frame's images: the toolkit's writer against OpenCV's, side by side.

Renders frames of the shipped scenes (raycast, gupta2014, 640x480), makes the images a set frame
holds (depth and sensor depth as uint16 mm, HHA and disparity as RGB, instance and class maps as
uint16) and encodes each with

* ``pngcodec``: ``synthrgbd.pngcodec.encode`` (numba Paeth filter + libdeflate level 1; what
  ``imageio.encode_png`` uses now),
* ``opencv``: ``cv2.imencode`` with level 1, Paeth, zlib's RLE strategy (what it used before),

in this process, alternating, one thread: CPU ms per image (min over repeats, then the mean over
frames), file size, the ratio, and a check that both files decode to the same pixels.

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_png.py [--frames 6] [--repeats 7]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from _timing import thread_ms  # noqa: E402 - bench/ is the script's own folder


def opencv_png(img: np.ndarray) -> bytes:
    """The toolkit's PNG before its own writer (level 1, Paeth, zlib RLE; BGR order for OpenCV)."""
    if img.ndim == 3:
        img = np.ascontiguousarray(img[..., ::-1])
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1,
                                         cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_PAETH,
                                         cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE])
    assert ok
    return buf.tobytes()


def frame_images(n: int) -> list[dict[str, np.ndarray]]:
    from synthrgbd.hha import encode_disparity, encode_hha
    from synthrgbd.imageio import depth_to_mm
    from synthrgbd.renderers import make_renderer
    from synthrgbd.scene import load_scene
    from synthrgbd.sensor import get_model

    renderer, model = make_renderer("raycast"), get_model("gupta2014")
    views = [(load_scene(p), c) for p in sorted((REPO / "scenes").glob("*.json")) for c in range(1)]
    out = []
    for i in range(n):
        scene, c = views[i % len(views)]
        cam = scene.cameras[c]
        f = renderer.render(scene, cam)
        noisy = model.apply(f.depth, rng=np.random.default_rng(i), camera=cam.intrinsics, normals=f.normals)
        out.append({"depth": depth_to_mm(f.depth), "sensor_depth": depth_to_mm(noisy),
                    "hha": encode_hha(noisy, cam.intrinsics), "disparity": encode_disparity(noisy),
                    "instance": f.instance.astype(np.uint16), "class": f.class_id.astype(np.uint16)})
    return out


def cpu_ms(fn, repeats: int) -> float:
    """Least CPU ms of this thread per call (``_timing.thread_ms``)."""
    return thread_ms(fn, repeats, reduce=min)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    from synthrgbd import pngcodec
    from synthrgbd.hostinfo import describe

    cv2.setNumThreads(1)
    print(describe())
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; deflate "
          f"{pngcodec.libdeflate_version()}, OpenCV {cv2.__version__}")
    frames = frame_images(args.frames)
    print(f"{len(frames)} frames, 640x480, CPU ms per image (min of {args.repeats}, mean over frames):")
    print(f"  {'image':13s} {'pngcodec':>9s} {'opencv':>9s} {'ratio':>6s}   {'KiB':>7s} {'KiB':>7s}")
    tot = {"pngcodec": 0.0, "opencv": 0.0}
    for name in frames[0]:
        ms = {"pngcodec": [], "opencv": []}
        size = {"pngcodec": [], "opencv": []}
        for f in frames:
            img = f[name]
            for enc, fn in (("pngcodec", pngcodec.encode), ("opencv", opencv_png)):
                ms[enc].append(cpu_ms(lambda: fn(img), args.repeats))  # noqa: B023 - called at once
                data = fn(img)
                size[enc].append(len(data) / 1024)
                back = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
                back = back[..., ::-1] if back.ndim == 3 else back
                assert np.array_equal(back, img), f"{enc} {name}: pixels differ"
        a, b = float(np.mean(ms["pngcodec"])), float(np.mean(ms["opencv"]))
        tot["pngcodec"] += a
        tot["opencv"] += b
        print(f"  {name:13s} {a:9.2f} {b:9.2f} {b / a:5.2f}x   {np.mean(size['pngcodec']):7.1f} "
              f"{np.mean(size['opencv']):7.1f}")
    ratio = tot["opencv"] / tot["pngcodec"]
    print(f"  {'all six':13s} {tot['pngcodec']:9.2f} {tot['opencv']:9.2f} {ratio:5.2f}x"
          "   (every file decodes to the same pixels)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
