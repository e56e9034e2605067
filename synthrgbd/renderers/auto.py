"""``make_renderer("auto")``: the fastest backend that works on this machine, measured, not guessed.

Which backend is fastest depends on the machine: EGL on a GPU beats everything, EGL on Mesa's
llvmpipe is still fast, Mitsuba's llvm variant needs LLVM >= 16, and ``raycast`` always works. So
each candidate that loads renders the same small probe room at the requested resolution once to
warm up and then a few timed frames, and the fastest wins. The outcome is printed (stderr) and kept
on the renderer as ``auto_report``; the choice is cached for the process, so later calls build and
warm only the picked backend (the first call's probe of every candidate took about 1-2 s here).
"""

from __future__ import annotations

import inspect
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from ..camera import Camera, Intrinsics, pose_from_angles
from ..errors import InputError
from ..scene.model import Cuboid, Room, Scene, SceneObject, yaw_matrix

# (label, backend name, fixed constructor options); EGL before OSMesa: one process gets one.
CANDIDATES: tuple[tuple[str, str, dict], ...] = (
    ("pyrender-egl", "pyrender", {"platform": "egl"}),
    ("pyrender-osmesa", "pyrender", {"platform": "osmesa"}),
    ("mitsuba", "mitsuba", {}),
    ("raycast", "raycast", {}),
)
RGB_CAPABLE = {"pyrender", "mitsuba"}


@dataclass
class AutoReport:
    """What ``auto`` measured: ms per frame of each working candidate and why the others failed."""

    picked: str
    rgb: bool
    ms_per_frame: dict[str, float] = field(default_factory=dict)
    unavailable: dict[str, str] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)

    def summary(self) -> str:
        ranked = sorted(self.ms_per_frame.items(), key=lambda kv: kv[1])
        timed = ", ".join(f"{k} {v:.1f} ms" for k, v in ranked)
        text = f"renderer auto: picked {self.picked} ({'rgb + ' if self.rgb else ''}depth+labels: {timed})"
        if self.unavailable:
            text += "; unavailable: " + "; ".join(f"{k}: {v}" for k, v in self.unavailable.items())
        if self.skipped:
            text += "; not tried: " + "; ".join(f"{k} ({v})" for k, v in self.skipped.items())
        return text


_CACHE: dict[tuple, AutoReport] = {}


def probe_scene() -> Scene:
    """A 5 x 4 m room with a dozen boxes: the scene every candidate renders for timing."""
    rng = np.random.default_rng(0)
    objects = []
    for k in range(12):
        size = rng.uniform(0.3, 1.2, 3)
        center = np.array([rng.uniform(0.8, 4.2), rng.uniform(0.8, 3.2), size[2] / 2])
        yaw = float(rng.uniform(0, 90))
        objects.append(SceneObject(f"o{k}", "box", Cuboid(center, size, yaw_matrix(yaw), yaw)))
    return Scene("auto-probe", Room(np.array([[0, 0], [5, 0], [5, 4], [0, 4]], float), 2.6), objects)


def _accepted(cls, options: dict) -> dict:
    params = inspect.signature(cls.__init__).parameters
    return {k: v for k, v in options.items() if k in params}


def pick_auto(*, rgb: bool = False, intrinsics: Intrinsics | None = None, candidates=None,
              frames: int = 2, verbose: bool = True, **options):
    """Build the fastest renderer that works here.

    Parameters
    ----------
    rgb : bool
        Whether RGB is needed: then only RGB-capable backends compete, timed with their RGB pass.
    intrinsics : Intrinsics or None
        Resolution to time at (default: the NYUD2 640x480 camera).
    candidates : sequence of str or None
        Labels from :data:`CANDIDATES` to consider (default: all).
    frames : int
        Timed frames per candidate after one warm-up frame.
    verbose : bool
        Print the choice and the timings to stderr.
    **options
        Backend options; each is passed to the backends whose constructor takes it (``spp``, ``seed``,
        ``lighting``, ...). ``rgb`` is passed to backends that take it.

    Returns
    -------
    Renderer
        The chosen renderer, warm, with an ``auto_report`` attribute (:class:`AutoReport`).

    Raises
    ------
    InputError
        For an unknown candidate label or an option no candidate takes.
    RuntimeError
        When no candidate works (the message lists each failure).
    """
    from . import make_renderer
    from .raycast import RaycastRenderer

    if isinstance(frames, bool) or int(frames) != frames or frames < 1:
        raise InputError(f"renderer auto: frames must be a positive integer, got {frames!r}")
    labels = [c[0] for c in CANDIDATES]
    wanted = list(candidates) if candidates is not None else labels
    for label in wanted:
        if label not in labels:
            raise InputError(f"renderer auto: unknown candidate {label!r}: expected some of "
                             f"{', '.join(labels)}")
    pool = [c for c in CANDIDATES if c[0] in wanted and (not rgb or c[1] in RGB_CAPABLE)]
    if not pool:
        raise InputError("renderer auto: no candidate can render RGB among " + ", ".join(wanted))
    known = {"rgb"} | {p for c in (RaycastRenderer,) for p in inspect.signature(c.__init__).parameters}
    for mod, cls in (("pyrender_gl", "PyrenderRenderer"), ("mitsuba3", "MitsubaRenderer")):
        module = __import__(f"{__package__}.{mod}", fromlist=[cls])
        known |= set(inspect.signature(getattr(module, cls).__init__).parameters)
    unknown = sorted(set(options) - known)
    if unknown:
        raise InputError(f"renderer auto: unknown option(s) {', '.join(unknown)}")
    K = intrinsics or Intrinsics()
    key = (rgb, K, tuple(c[0] for c in pool), frames, repr(sorted(options.items())))
    cached = _CACHE.get(key)
    scene = probe_scene()
    camera = Camera(K, pose_from_angles([0.4, 0.4, 1.5], 38, -22, 0))
    report = AutoReport(picked="", rgb=rgb)
    best = None
    for label, name, fixed in pool:
        if cached is not None and label != cached.picked:
            continue
        if label == "pyrender-osmesa" and "pyrender-egl" in report.ms_per_frame:
            report.skipped[label] = "pyrender-egl works, and PyOpenGL allows one platform per process"
            continue
        opts = {**options, **fixed, "rgb": rgb}
        try:
            from . import _BACKENDS

            module, cls_name = _BACKENDS[name]
            cls = getattr(__import__(module, fromlist=[cls_name]), cls_name)
            renderer = make_renderer(name, **_accepted(cls, opts))
            renderer.render(scene, camera)
            t0 = time.perf_counter()
            for _ in range(frames):
                renderer.render(scene, camera)
            ms = (time.perf_counter() - t0) / frames * 1e3
        except Exception as exc:  # a backend that cannot run here is a candidate lost, not an error
            report.unavailable[label] = f"{type(exc).__name__}: {exc}"
            continue
        report.ms_per_frame[label] = ms
        if best is None or ms < best[0]:
            if best is not None:
                _close(best[2])
            best = (ms, label, renderer)
        else:
            _close(renderer)
    if best is None:
        raise RuntimeError("renderer auto: no backend works here: "
                           + "; ".join(f"{k}: {v}" for k, v in report.unavailable.items()))
    if cached is not None:
        report = cached
    else:
        report.picked = best[1]
        _CACHE[key] = report
    renderer = best[2]
    renderer.auto_report = report
    if verbose:
        print(report.summary(), file=sys.stderr)  # noqa: T201 - asked for with verbose=True
    return renderer


def _close(renderer) -> None:
    close = getattr(renderer, "close", None)
    if close is not None:
        close()
