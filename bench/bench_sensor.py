"""Sensor-model speed: ms per 640x480 frame for every preset and component, on one thread.

    .venv/bin/python bench/bench_sensor.py [--repeats 15] [--no-reference] [--kinect-only]

Prints the median (and min) over ``--repeats`` runs after one warm-up (which fills the dot-pattern
caches), the ratio to the targets (gupta2014 <= 6 ms, issue 13; handa2014 <= 60 ms), and, side by side,
a direct loop transcription of simkinect's ``filterDisp`` (the per-window Python loop that makes the
original take about a second per frame) against the vectorised dot-window filter.

Issue 28: kinect_v1 against gupta2014 on ``scenes/office_25.json`` camera 0 (640x480), today's code,
the code before the issue (``tests/_reference_sensor.kinect_v1_before_issue28``, the numpy passes
kept verbatim) and before its second speed round (``kinect_v1_before_round2``: the compiled path
before the fused kernels, "round 1") in one run, interleaved, with the time of every step and of
the parts of the missing-data step (``--kinect-only`` prints only this), and the fourth round's
kernels each against the code it must equal, with the bytes compared. Target: kinect_v1 <= 3x
gupta2014.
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

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from _timing import thread_ms  # noqa: E402 - bench/ is the script's own folder

from synthrgbd.camera import Camera, Intrinsics, pose_from_angles  # noqa: E402
from synthrgbd.renderers import make_renderer  # noqa: E402
from synthrgbd.scene import Cuboid, Room, Scene, SceneObject, load_scene, yaw_matrix  # noqa: E402
from synthrgbd.sensor import components as C  # noqa: E402
from synthrgbd.sensor import get_model, list_components, list_presets  # noqa: E402
from tests._reference_sensor import (  # noqa: E402
    _Before,
    _Round1,
    apply_as_before,
    drop_before,
    kinect_v1_before_issue28,
    kinect_v1_before_round2,
    missing_probability_before,
    missing_probability_round1,
    simkinect_filter_disp,
)

TARGETS_MS = {"gupta2014": 6.0, "handa2014": 60.0, "kinect_v1": 60.0}  # gupta2014: issue 13 (was 10)


def kinect_v1_before_issue17():
    """The kinect_v1 preset as it was before the fitted missing-data model (issue 17): range clip,
    projector shadow, grazing dropout 75-85 deg, 1-px edge dropout at 50%, lateral shifts, gupta2014
    noise, quantization. Timed side by side with today's preset (and drawn in the docs' figures)."""
    from synthrgbd.sensor.presets import SensorModel

    lat = C.DisparityLattice()
    steps = [C.RangeClip(), C.ProjectorShadow(), C.GrazingDropout(75.0, 85.0), C.EdgeDropout(0.05, 1, 0.5),
             C.LateralNoise(0.25),
             C.Quantize(lat, (C.LowResDisparityNoise(0.12, 0.2), C.DisparityNoise(0.0))),
             C.RangeClip()]
    return SensorModel("kinect_v1 (before #17)", {}, steps)


def interleaved(models, frame, repeats: int) -> list[tuple[float, float]]:
    """(median wall ms, median CPU ms) of each model, the models' runs alternating so that a change
    of machine load hits them alike."""
    kw = dict(camera=frame.camera.intrinsics, normals=frame.normals)
    for m in models:
        m.apply(frame.depth, rng=np.random.default_rng(0), **kw)
    wall = [[] for _ in models]
    cpu = [[] for _ in models]
    for i in range(repeats):
        for k, m in enumerate(models):
            t, c = time.perf_counter(), time.process_time()
            m.apply(frame.depth, rng=np.random.default_rng(i), **kw)
            wall[k].append(time.perf_counter() - t)
            cpu[k].append(time.process_time() - c)
    return [(1000 * float(np.median(w)), 1000 * float(np.median(c))) for w, c in zip(wall, cpu, strict=True)]


def frame_for_bench():
    path = REPO / "scenes" / "living_room.json"
    if path.exists():
        scene = load_scene(path)
        cam = scene.cameras[0]
        label = f"scenes/{path.name} camera 0"
    else:
        scene = Scene("b", Room(np.array([[0, 0], [5, 0], [5, 4], [0, 4]], float), 2.6),
                      [SceneObject("b1", "bed", Cuboid(np.array([2.5, 2, 0.3]), np.array([2, 1.5, 0.6]),
                                                       yaw_matrix(20), 20.0))])
        cam = Camera(Intrinsics(), pose_from_angles([0.5, 0.5, 1.4], 35, -20, 0))
        label = "a bed in a room (built in code)"
    return make_renderer("raycast").render(scene, cam), label


def office_frame():
    scene = load_scene(REPO / "scenes" / "office_25.json")
    return make_renderer("raycast").render(scene, scene.cameras[0]), "scenes/office_25.json camera 0"


def per_step(model, frame, repeats: int) -> dict[str, float]:
    """Median CPU ms of each step of ``model`` (and of the parts of its missing-data step, each
    part's probability alone, and the drop), in the order apply runs them. CPU time of this process,
    not wall time: on the shared machine it does not count the waits for a core."""
    from synthrgbd.sensor import missing as M

    times: dict[str, list[float]] = {}
    for i in range(repeats + 1):
        z = np.asarray(frame.depth, np.float32).copy()
        z[~(z > 0) | ~np.isfinite(z)] = 0
        ctx = C.Context(np.random.default_rng(i), frame.camera.intrinsics, frame.normals, z)
        for s in model.steps:
            step = getattr(s, "step", s)  # the before-models wrap today's component
            if isinstance(step, M.MissingData):
                # each model's own probability and drop: as at 78ff28a, at 1f42420, or today's
                prob, drop = {_Before: (missing_probability_before, drop_before),
                              _Round1: (missing_probability_round1, M.drop)}.get(
                    type(s), (lambda md, zz, c: md.probability(zz, c),
                              lambda zz, p, r, b, md=step: M.drop(zz, p, r, b, md.draw)))
                c2 = C.Context(np.random.default_rng(i), frame.camera.intrinsics, frame.normals, z)
                t = time.process_time()
                p = prob(step, z, c2)
                times.setdefault("  missing_data: probability", []).append(time.process_time() - t)
                for part in step.parts:
                    c3 = C.Context(np.random.default_rng(i), frame.camera.intrinsics, frame.normals, z)
                    t = time.process_time()
                    if s is not step:
                        prob(M.MissingData((part,), step.blob_px), z, c3)
                    else:
                        part.probability(z, c3)
                    times.setdefault(f"    {part.kind}", []).append(time.process_time() - t)
                t = time.process_time()
                drop(z, p, np.random.default_rng(i), step.blob_px)
                times.setdefault("  missing_data: coherent draw + drop", []).append(time.process_time() - t)
            t = time.process_time()
            z = s(z, ctx)
            key = step.kind
            while key in times and len(times[key]) > i:
                key += "'"  # the second range_clip
            times.setdefault(key, []).append(time.process_time() - t)
    return {k: 1000 * float(np.median(v[1:])) for k, v in times.items()}


def kinect_section(repeats: int) -> None:
    frame, label = office_frame()
    H, W = frame.depth.shape
    models = [get_model("gupta2014"), kinect_v1_before_issue28(), kinect_v1_before_round2(),
              get_model("kinect_v1")]
    (g, g_cpu), (kb, kb_cpu), (k1, k1_cpu), (kn, kn_cpu) = interleaved(models, frame, repeats)
    print(f"issue 28: {label}, {W}x{H}, one thread, interleaved medians of {repeats} runs, wall ms (CPU ms)")
    print(f"  gupta2014 {g:.2f} ms ({g_cpu:.2f}); kinect_v1 before the issue {kb:.2f} ms ({kb_cpu:.2f}), "
          f"before round 2 {k1:.2f} ms ({k1_cpu:.2f}), now {kn:.2f} ms ({kn_cpu:.2f})")
    print(f"  before/now {kb / kn:.2f} wall, {kb_cpu / kn_cpu:.2f} CPU; before round 2 / now "
          f"{k1 / kn:.2f} wall, {k1_cpu / kn_cpu:.2f} CPU")
    print(f"  kinect_v1 / gupta2014: before {kb / g:.1f}x wall ({kb_cpu / g_cpu:.1f}x CPU), before round 2 "
          f"{k1 / g:.1f}x wall ({k1_cpu / g_cpu:.1f}x CPU), now {kn / g:.1f}x wall "
          f"({kn_cpu / g_cpu:.1f}x CPU);\n  targets <= 3x: ratio {kn_cpu / g_cpu / 3:.2f} (CPU); "
          f"<= 9 ms: ratio {kn / 9:.2f} wall, "
          f"{kn_cpu / 9:.2f} CPU")
    steps = [per_step(m, frame, repeats) for m in models[1:]]
    print("  kinect_v1 by step (CPU ms):       before  round 1      now   round 1/now")
    for k in steps[-1]:
        b, r1, now = (s.get(k, float("nan")) for s in steps)
        print(f"    {k:32s} {b:7.2f}  {r1:7.2f}  {now:7.2f}   {r1 / now:6.2f}")


def kernel_section(repeats: int) -> None:
    """Issue 28's fourth round, kernel by kernel against the code each one must equal, interleaved
    in pairs, with the bytes compared: the edge band's compiled chamfer against
    ``cv2.distanceTransformWithLabels`` + the numpy gather, the lateral shifts' small-shift path
    against the gather kernel (still used for shifts over 1.5 px), the float32 degrees factor
    against ``np.degrees``."""
    from synthrgbd.sensor import kernels
    from synthrgbd.sensor import missing as M

    frame, _ = office_frame()
    z = np.ascontiguousarray(np.where(np.isfinite(frame.depth) & (frame.depth > 0), frame.depth, 0),
                             np.float32)
    band = next(s for s in get_model("kinect_v1").steps if isinstance(s, M.MissingData)).parts[0]
    u = C._uniform16(np.random.default_rng(0), (2,) + z.shape, True)
    table, sig = C._normal_table16(), np.full((1, 1), 0.25, np.float32)
    theta = np.arccos(C.Context(np.random.default_rng(0), frame.camera.intrinsics, frame.normals,
                                z).cos_incidence())

    def opencv_band():
        dist, width = band.distance_and_width(z)
        return dist, dist / width

    pairs = [("edge band: distance, ratio", opencv_band, lambda: band.distance_and_ratio(z)),
             ("lateral resampling, 0.25 px", lambda: kernels._lateral_resample_table(z, u, table, sig, True),
              lambda: kernels.lateral_resample_table(z, u, table, sig, True)),
             ("incidence angle in degrees", lambda: np.degrees(theta), lambda: theta * C.DEG_F32)]
    print(f"  {'kernels against the code they equal (thread CPU ms):':64s}reference      now   ratio  bytes")
    for name, ref, now in pairs:
        a, b = (x if isinstance(x, tuple) else (x,) for x in (ref(), now()))
        same = all(x.tobytes() == y.tobytes() for x, y in zip(a, b, strict=True))
        t_ref, t_now = [], []
        for _ in range(3):  # alternating blocks
            t_ref.append(thread_ms(ref, max(repeats // 3, 3)))
            t_now.append(thread_ms(now, max(repeats // 3, 3)))
        r, n = float(np.median(t_ref)), float(np.median(t_now))
        print(f"    {name:60s} {r:9.2f} {n:8.2f} {r / n:7.2f}  {'same' if same else 'DIFFER'}")


def time_model(model, frame, repeats: int, before: bool = False) -> tuple[float, float]:
    """(median wall ms, median CPU ms) per apply. The CPU time of this process is the steadier figure
    on a shared machine: it does not count the time the process waits for a core."""
    kw = dict(camera=frame.camera.intrinsics, normals=frame.normals)
    fn = (lambda d, **k: apply_as_before(model, d, **k)) if before else model.apply
    fn(frame.depth, rng=np.random.default_rng(0), **kw)  # warm-up: caches
    wall, cpu = [], []
    for i in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn(frame.depth, rng=np.random.default_rng(i), **kw)
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return 1000 * float(np.median(wall)), 1000 * float(np.median(cpu))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=15, help="timed runs per model")
    ap.add_argument("--no-reference", action="store_true", help="skip the simkinect loop reference")
    ap.add_argument("--kinect-only", action="store_true", help="only the issue-28 kinect_v1 section")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    from synthrgbd.hostinfo import describe

    if args.kinect_only:
        print(describe())
        print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
        kinect_section(args.repeats)
        kernel_section(args.repeats)
        return 0
    frame, label = frame_for_bench()
    H, W = frame.depth.shape
    print(describe())
    print(f"frame: {label}, {W}x{H}; one thread (OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}, "
          f"cv2 threads {cv2.getNumThreads()}); medians of {args.repeats} runs: wall ms (CPU ms); "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    print("  now: this code; before: apply() as before issue 13 (normals to float64 up front), same run")
    print("presets:")
    for name in list_presets():
        med, cpu = time_model(get_model(name), frame, args.repeats)
        old, old_cpu = time_model(get_model(name), frame, args.repeats, before=True)
        extra = ""
        if name in TARGETS_MS:
            extra = (f"   target <= {TARGETS_MS[name]:.0f} ms: ratio {med / TARGETS_MS[name]:.2f} wall, "
                     f"{cpu / TARGETS_MS[name]:.2f} CPU")
        print(f"  {name:24s} now {med:7.1f} ms ({cpu:.1f})  before {old:7.1f} ms ({old_cpu:.1f})  "
              f"before/now {old / med:5.2f}{extra}")
    old, new = interleaved([kinect_v1_before_issue17(), get_model("kinect_v1")], frame, args.repeats)
    print(f"kinect_v1 before issue 17 (grazing + 1-px edge dropout) vs now (fitted missing data), "
          f"interleaved runs: {old[0]:.1f} ms ({old[1]:.1f}) vs {new[0]:.1f} ms ({new[1]:.1f}): "
          f"{new[0] / old[0]:.2f}x wall, {new[1] / old[1]:.2f}x CPU; target <= 60 ms: ratio "
          f"{new[0] / 60:.2f} wall, {new[1] / 60:.2f} CPU")
    kinect_section(args.repeats)
    kernel_section(args.repeats)
    print("components alone:")
    for name in list_components():
        med, cpu = time_model(get_model(name), frame, args.repeats)
        old, old_cpu = time_model(get_model(name), frame, args.repeats, before=True)
        print(f"  {name:24s} now {med:7.1f} ms ({cpu:.1f})  before {old:7.1f} ms ({old_cpu:.1f})  "
              f"before/now {old / med:5.2f}")
    if not args.no_reference:
        f = C.DotWindowFilter()
        d = f.focal_baseline / np.where(frame.depth > 0, frame.depth, np.inf)
        d = (np.rint(d * 8) / 8).astype(np.float32)
        pat = C.dot_pattern((H, W), f.dot_spacing, f.dot_seed)
        t = time.perf_counter()
        ref = simkinect_filter_disp(d.astype(np.float64), pat)
        t_loop = time.perf_counter() - t
        f.filter_disparity(d)
        ts = []
        for _ in range(args.repeats):
            t = time.perf_counter()
            got = f.filter_disparity(d)
            ts.append(time.perf_counter() - t)
        t_vec = float(np.median(ts))
        same = float(np.mean(np.isclose(got, ref, rtol=1e-6, atol=1e-6)))
        print(f"dot-window filter, {W}x{H}: simkinect-style loop {1000 * t_loop:.0f} ms (one run), "
              f"vectorised {1000 * t_vec:.1f} ms: {t_loop / t_vec:.0f}x faster; "
              f"identical on {100 * same:.3f}% of pixels")
    return 0


if __name__ == "__main__":
    sys.exit(main())
