"""N x augmentation sets: sample views, render, apply a sensor model, encode HHA, annotate, write.

The job is split into *chunks* of views of one scene. A chunk is computed by a worker (in this
process, in local processes, or as Ray tasks) and returns the encoded files of its frames; only
the driver writes, each frame into a temporary folder renamed into place, so an interrupted run
leaves no partial frame and a re-run resumes. Every random draw is seeded from (seed, scene id,
view index), so the files are byte-identical whatever the worker count or executor.

Layout of a set: see docs/architecture.md ("Augmentation sets").
"""

from __future__ import annotations

import glob
import hashlib
import json
import os
import re
import shutil
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from . import __version__
from .annotate import SET_FORMAT, annotate, encode_rle, scaled_min_area, write_set_index
from .camera import Intrinsics
from .errors import InputError
from .imageio import depth_to_mm, encode_png, write_json
from .scene import Scene, load_scene
from .seeding import STREAM_SENSOR, STREAM_VIEWPOINT, rng_for
from .viewpoints import ViewpointConfig, ViewpointSampler

EXECUTORS = ("local", "ray")
SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class GenerateConfig:
    """What a set is made of. Two runs with equal configs (and scenes) make byte-identical sets.

    Parameters
    ----------
    ratio : int
        Views per scene (the paper's "N x": N synthetic views per real image).
    seed : int
        Global seed.
    renderer : str
        Renderer backend name.
    sensor : str
        Sensor preset name (``synthrgbd noise --list``); ``sensor_params`` override its parameters.
    cuboids : bool
        Render the cuboidified scene (every object replaced by its oriented box; the paper's setup).
    size : (width, height) or None
        Image size; the intrinsics (the scene's first camera, else NYUD2's) are rescaled to it.
    hha_gravity : "pose", "estimate" or "floor"
        HHA with the gravity and camera height known from the pose, estimated from depth as the
        authors do for real frames (``estimate``), or that estimate refined by a floor-plane fit
        (``floor``; :func:`synthrgbd.hha.encode_hha`'s ``estimator``).
    split : "train", "val" or "test"
        The split written into every frame's ``frame.json`` and the COCO index (what
        :class:`synthrgbd.datasets.RGBDSet` reads).
    depth_fill : "none", "holes" or "colorization"
        Also write ``sensor_depth_filled.png``, the sensor depth with its holes filled by the NYU
        toolbox's colorization fill (``colorization``) or its fast stand-in (``holes``;
        :func:`synthrgbd.sensor.fill.fill_depth`), and encode HHA from it with the holes as the mask,
        as NYUD2's HHA was made from ``depths`` + ``rawDepths``. ``none``: HHA of the raw depth.
    """

    ratio: int = 2
    seed: int = 0
    renderer: str = "raycast"
    sensor: str = "gupta2014"
    sensor_params: dict = field(default_factory=dict)
    cuboids: bool = False
    size: tuple[int, int] | None = None
    hha_gravity: str = "pose"
    min_area: int = 200
    viewpoints: ViewpointConfig = field(default_factory=ViewpointConfig)
    split: str = "train"
    depth_fill: str = "none"

    def __post_init__(self) -> None:
        if self.split not in SPLITS:
            raise InputError(f"split: expected one of {', '.join(SPLITS)}, got {self.split!r}")
        if int(self.ratio) != self.ratio or self.ratio < 1:
            raise InputError(f"ratio: expected a positive integer, got {self.ratio!r}")
        if self.hha_gravity not in ("pose", "estimate", "floor"):
            raise InputError(
                f"hha_gravity: expected 'pose', 'estimate' or 'floor', got {self.hha_gravity!r}"
            )
        if self.depth_fill not in ("none", "holes", "colorization"):
            raise InputError(
                f"depth_fill: expected 'none', 'holes' or 'colorization', got {self.depth_fill!r}"
            )
        if self.size is not None:
            w, h = self.size
            if int(w) != w or int(h) != h or w < 16 or h < 16:
                raise InputError(f"size: expected WxH with integers >= 16, got {self.size!r}")
            object.__setattr__(self, "size", (int(w), int(h)))
        if isinstance(self.viewpoints, dict):
            object.__setattr__(self, "viewpoints", ViewpointConfig(**_tuples(self.viewpoints)))

    def to_dict(self) -> dict:
        d = asdict(self)
        d["size"] = list(self.size) if self.size else None
        d["viewpoints"] = self.viewpoints.to_dict()
        if d["depth_fill"] == "none":  # sets made before the option existed keep their identity
            del d["depth_fill"]
        return json.loads(json.dumps(d))

    @classmethod
    def from_dict(cls, d: dict, source: str = "config") -> GenerateConfig:
        known = {f for f in cls.__dataclass_fields__}
        unknown = sorted(set(d) - known)
        if unknown:
            raise InputError(
                f"{source}: unknown field(s) {', '.join(unknown)}: "
                f"expected some of {', '.join(sorted(known))}"
            )
        d = dict(d)
        if d.get("size") is not None:
            d["size"] = tuple(d["size"])
        if "viewpoints" in d:
            try:
                d["viewpoints"] = ViewpointConfig(**_tuples(d["viewpoints"]))
            except TypeError as exc:
                raise InputError(f"{source}: viewpoints: {exc}") from None
        return cls(**d)


def _tuples(d: dict) -> dict:
    return {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}


@dataclass
class Summary:
    """What a run did."""

    out: Path
    written: int = 0
    resumed: int = 0
    failed_views: list[str] = field(default_factory=list)
    bad_scenes: list[tuple[str, str]] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.bad_scenes

    def lines(self) -> list[str]:
        fps = self.written / self.seconds if self.seconds > 0 else 0.0
        out = [
            f"{self.written} frames written ({fps:.1f} frames/s), {self.resumed} already present, "
            f"{len(self.failed_views)} views without a valid viewpoint, {len(self.bad_scenes)} bad scenes "
            f"-> {self.out}"
        ]
        out += [f"  no valid viewpoint: {v}" for v in self.failed_views]
        out += [f"  bad scene {p}: {why}" for p, why in self.bad_scenes]
        return out


def expand_scene_args(args: list[str]) -> list[Path]:
    """Scene files from files, folders (their *.json) and globs, sorted, without duplicates."""
    paths: list[Path] = []
    for a in args:
        p = Path(a)
        if p.is_dir():
            paths += sorted(p.glob("*.json"))
        elif any(ch in a for ch in "*?["):
            paths += [Path(x) for x in sorted(glob.glob(a))]
        else:
            paths.append(p)
    seen, out = set(), []
    for p in paths:
        key = str(p.resolve())
        if key not in seen:
            seen.add(key)
            out.append(p)
    return out


_SAFE = re.compile(r"[^A-Za-z0-9._-]+")


def frame_name(scene_id: str, view_index: int) -> str:
    return f"{_SAFE.sub('_', scene_id)}__v{view_index:04d}"


# ----------------------------------------------------------------------------- worker side

_WORKER: dict = {}


def _worker_tools(config: GenerateConfig):
    key = json.dumps(config.to_dict(), sort_keys=True)
    if _WORKER.get("key") != key:
        from .renderers import make_renderer
        from .sensor import get_model

        _WORKER.update(
            key=key,
            renderer=make_renderer(config.renderer),
            sensor=get_model(config.sensor, **config.sensor_params),
        )
    return _WORKER["renderer"], _WORKER["sensor"]


def intrinsics_for(scene: Scene, config: GenerateConfig) -> Intrinsics:
    K = scene.cameras[0].intrinsics if scene.cameras else Intrinsics()
    if config.size is not None and (K.width, K.height) != tuple(config.size):
        K = K.scaled(*config.size)
    return K


def render_chunk(scene: Scene, views: list[int], config: GenerateConfig) -> list[dict]:
    """Compute the frames of ``views`` of ``scene``: a list of {"name", "files": {name: bytes}} or
    {"name", "failed": reason}. Pure: writes nothing."""
    from .hha import encode_disparity, encode_hha
    from .sensor.fill import fill_depth

    renderer, sensor = _worker_tools(config)
    K = intrinsics_for(scene, config)
    sampler = ViewpointSampler(scene, K, config.viewpoints, renderer)
    results = []
    for view in views:
        name = frame_name(scene.id, view)
        got = sampler.sample(rng_for(config.seed, scene.id, view, STREAM_VIEWPOINT))
        if got is None:
            results.append(
                {"name": name, "failed": f"no valid viewpoint in {config.viewpoints.max_tries} tries"}
            )
            continue
        cam, frame, tries = got
        noisy = sensor.apply(
            frame.depth,
            rng=rng_for(config.seed, scene.id, view, STREAM_SENSOR),
            camera=K,
            normals=frame.normals,
        )
        missing = ~(noisy > 0)
        # NYUD2's recipe: HHA of the filled depth, the raw holes as the mask
        hha_in = noisy if config.depth_fill == "none" else fill_depth(noisy, frame.rgb,
                                                                      method=config.depth_fill)
        if config.hha_gravity == "pose":
            hha = encode_hha(
                hha_in, K, missing, gravity=cam.gravity_in_camera(), camera_height=float(cam.pose[2, 3])
            )
        else:  # what a real frame without a pose gets: the authors' estimate, or its floor-plane fit
            hha = encode_hha(hha_in, K, missing,
                             estimator="floor" if config.hha_gravity == "floor" else "gupta2014")
        files = {
            "depth.png": encode_png(depth_to_mm(frame.depth)),
            "sensor_depth.png": encode_png(depth_to_mm(noisy)),
            "hha.png": encode_png(hha),
            "disparity.png": encode_png(encode_disparity(noisy, K, missing)),
            "instance.png": encode_png(frame.instance.astype(np.uint16)),
            "class.png": encode_png(frame.class_id.astype(np.uint16)),
        }
        if config.depth_fill != "none":
            files["sensor_depth_filled.png"] = encode_png(depth_to_mm(hha_in))
        if frame.rgb is not None:
            files["rgb.png"] = encode_png(frame.rgb)
        anns = []
        for a in annotate(frame, min_area=scaled_min_area(K.shape, config.min_area)):
            anns.append({**a.to_dict(), "segmentation": encode_rle(a.mask)})
        meta = {
            "frame": name,
            "scene_id": scene.id,
            "view_index": view,
            "split": config.split,
            "width": K.width,
            "height": K.height,
            "K": K.K.tolist(),
            "pose": cam.pose.tolist(),
            "renderer": frame.renderer,
            "viewpoint_tries": tries,
            "sensor": {"name": sensor.name, "params": sensor.params()},
            "instances": [i.to_dict() for i in frame.instances],
            "annotations": anns,
            "hashes": {k: hashlib.sha256(v).hexdigest() for k, v in sorted(files.items())},
        }
        files["frame.json"] = (json.dumps(meta, indent=1, sort_keys=True) + "\n").encode()
        results.append({"name": name, "files": files})
    return results


def _chunk_job(args):
    return _chunk_task(*args)


def _chunk_task(scene, views, config_dict):
    # runs in a worker process (local pool or Ray), which does nothing but make frames: keep the
    # steady full-frame temporaries instead of re-faulting them each frame (synthrgbd.hha.tune_malloc)
    if not _WORKER.get("malloc_tuned"):
        from .hha import tune_malloc

        _WORKER["malloc_tuned"] = tune_malloc()
    return render_chunk(scene, views, GenerateConfig.from_dict(config_dict))


# ----------------------------------------------------------------------------- driver side


def _write_frame(frames_dir: Path, result: dict) -> None:
    name = result["name"]
    if "failed" in result:
        write_json(frames_dir / f"{name}.failed.json", {"frame": name, "reason": result["failed"]})
        return
    tmp = frames_dir / f".tmp-{name}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    for fname, data in result["files"].items():
        (tmp / fname).write_bytes(data)
    final = frames_dir / name
    if final.exists():
        shutil.rmtree(tmp)
    else:
        os.rename(tmp, final)


def _frame_complete(fdir: Path) -> bool:
    """A frame folder from an earlier run counts when its frame.json parses and every file it lists
    is there and non-empty; otherwise it is removed and made again (a
    rename survives a killed process, but a power loss may leave files unflushed)."""
    if not fdir.is_dir():
        return False
    try:
        meta = json.loads((fdir / "frame.json").read_text())
        if all((fdir / name).stat().st_size > 0 for name in meta["hashes"]):
            return True
    except (OSError, ValueError, KeyError):
        pass
    shutil.rmtree(fdir, ignore_errors=True)
    return False


def _identity(config: GenerateConfig, scenes: list[tuple[Path, Scene]]) -> dict:
    return {
        "format": SET_FORMAT,
        "config": config.to_dict(),
        "scenes": [{"id": s.id, "file": str(p)} for p, s in scenes],
    }


def _check_or_claim(out: Path, identity: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "frames").mkdir(exist_ok=True)
    marker = out / "config.json"
    if marker.exists():
        try:
            old = json.loads(marker.read_text())
        except json.JSONDecodeError as exc:
            raise InputError(f"{marker}: unreadable ({exc}); this folder is not a synthrgbd set") from None
        if old != identity:
            diff = sorted(
                k
                for k in set(old.get("config", {})) | set(identity["config"])
                if old.get("config", {}).get(k) != identity["config"].get(k)
            )
            if old.get("scenes") != identity["scenes"]:
                diff.append("scenes")
            raise InputError(
                f"{out}: this set was made with another configuration (differs in: "
                f"{', '.join(diff) or 'format'}); use another --out folder or delete it"
            )
    elif any((out / "frames").iterdir()):
        raise InputError(
            f"{out}: holds frames but no config.json: not a set this tool made; use another --out"
        )
    else:
        write_json(marker, identity)
    for stale in (out / "frames").glob(".tmp-*"):
        shutil.rmtree(stale, ignore_errors=True)


def load_scenes(paths: list[Path], cuboids: bool, summary: Summary) -> list[tuple[Path, Scene]]:
    """Load every scene; bad ones are reported in ``summary`` and skipped. Scene ids must be unique."""
    from .scene.cuboids import cuboidify

    out, ids = [], {}
    for p in paths:
        try:
            scene = load_scene(p)
        except InputError as exc:
            summary.bad_scenes.append((str(p), str(exc)))
            continue
        if scene.id in ids:
            summary.bad_scenes.append(
                (str(p), f"$.id: scene id {scene.id!r} is also used by {ids[scene.id]}")
            )
            continue
        ids[scene.id] = p
        out.append((p, cuboidify(scene) if cuboids else scene))
    return out


def generate(
    scene_paths: list[str | os.PathLike],
    out: str | os.PathLike,
    config: GenerateConfig,
    *,
    workers: int = 1,
    executor: str = "local",
    ray_address: str | None = None,
    chunk_size: int | None = None,
    progress: bool = True,
) -> Summary:
    """Make (or resume) an augmentation set.

    Parameters
    ----------
    scene_paths : list of path-like
        Scene files (use :func:`expand_scene_args` for folders and globs).
    out : path-like
        The set's folder. A folder made with another config is refused.
    config : GenerateConfig
    workers : int
        Parallel workers (local processes, or Ray CPUs when starting a local Ray).
    executor : "local" or "ray"
    ray_address : str, optional
        Address of a running Ray cluster ("auto" for the one on this machine).
    chunk_size : int, optional
        Views per task (default: 4 with several workers).
    progress : bool
        Show a progress bar (frames/s, ETA) on stderr.

    Returns
    -------
    Summary
    """
    if executor not in EXECUTORS:
        raise InputError(f"--executor: expected one of {', '.join(EXECUTORS)}, got {executor!r}")
    if int(workers) != workers or workers < 1:
        raise InputError(f"--workers: expected an integer >= 1, got {workers!r}")
    from .sensor import get_model

    get_model(config.sensor, **config.sensor_params)  # fail early on a bad preset or parameter
    out = Path(out)
    summary = Summary(out)
    t0 = time.perf_counter()
    scenes = load_scenes([Path(p) for p in scene_paths], config.cuboids, summary)
    _check_or_claim(out, _identity(config, scenes))
    frames_dir = out / "frames"

    todo: list[tuple[Scene, list[int]]] = []
    # in-process: one view a chunk, so each frame is written (and safe) as soon as it is made
    size = chunk_size or (4 if workers > 1 or executor == "ray" else 1)
    n_todo = 0
    for _, scene in scenes:
        views = [
            v
            for v in range(config.ratio)
            if not _frame_complete(frames_dir / frame_name(scene.id, v))
            and not (frames_dir / f"{frame_name(scene.id, v)}.failed.json").exists()
        ]
        summary.resumed += config.ratio - len(views)
        n_todo += len(views)
        for i in range(0, len(views), size):
            todo.append((scene, views[i : i + size]))

    bar = _progress(n_todo, progress)
    try:
        for results in _run(todo, config, workers, executor, ray_address):
            for r in results:
                _write_frame(frames_dir, r)
                if "failed" in r:
                    summary.failed_views.append(r["name"])
                else:
                    summary.written += 1
            bar.update(len(results))
    finally:
        bar.close()
    _assemble(out, config, scenes, summary)
    summary.seconds = time.perf_counter() - t0
    return summary


def _progress(total: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(
        total=total,
        unit="frame",
        disable=not enabled or total == 0,
        file=sys.stderr,
        dynamic_ncols=True,
        desc="generate",
    )


def _run(todo, config: GenerateConfig, workers: int, executor: str, ray_address: str | None):
    """Yield the results of every chunk, in completion order (the driver's writes are order-free)."""
    cfg = config.to_dict()
    if executor == "ray":
        yield from _run_ray(todo, cfg, workers, ray_address)
    elif workers == 1:
        for scene, views in todo:
            yield render_chunk(scene, views, config)
    else:
        import multiprocessing as mp

        # spawn: a forked child would inherit the driver's threads (OpenCV, Embree) in unknown states
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
            pending = {pool.submit(_chunk_job, (scene, views, cfg)) for scene, views in todo}
            try:
                while pending:
                    done, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in done:
                        yield fut.result()
            except BaseException:
                for fut in pending:
                    fut.cancel()
                raise


def _run_ray(todo, cfg: dict, workers: int, ray_address: str | None):
    try:
        import ray
    except ModuleNotFoundError:
        raise InputError("--executor ray needs Ray: pip install 'synthrgbd[ray]'") from None
    started = False
    if not ray.is_initialized():
        kwargs = {"address": ray_address} if ray_address else {"num_cpus": workers}
        ray.init(include_dashboard=False, ignore_reinit_error=True, log_to_driver=False, **kwargs)
        started = True
    try:
        # top-level arguments: Ray resolves an ObjectRef only there
        task = ray.remote(num_cpus=1)(_chunk_task)
        scene_refs = {}
        refs = []
        for scene, views in todo:
            if id(scene) not in scene_refs:
                scene_refs[id(scene)] = ray.put(scene)
            refs.append(task.remote(scene_refs[id(scene)], views, cfg))
        pending = refs
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        if started:
            ray.shutdown()


def _assemble(out: Path, config: GenerateConfig, scenes, summary: Summary) -> None:
    """Write annotations.json (COCO) and manifest.json from the frames on disk, in a fixed order."""
    images, annotations, frames = [], [], []
    for path, scene in scenes:
        for view in range(config.ratio):
            name = frame_name(scene.id, view)
            meta_path = out / "frames" / name / "frame.json"
            if not meta_path.exists():
                continue
            meta = json.loads(meta_path.read_text())
            image_id = len(images) + 1
            images.append(
                {
                    "id": image_id,
                    "file_name": f"frames/{name}/hha.png",
                    "width": meta["width"],
                    "height": meta["height"],
                    "frame_dir": f"frames/{name}",
                    "scene_id": scene.id,
                    "view_index": view,
                    "split": meta["split"],
                }
            )
            for a in meta["annotations"]:
                annotations.append(
                    {
                        "id": len(annotations) + 1,
                        "image_id": image_id,
                        "category_id": a["category_id"],
                        "bbox": a["bbox"],
                        "area": a["area"],
                        "iscrowd": 0,
                        "segmentation": a["segmentation"],
                        "instance_id": a["instance_id"],
                        "truncated": a["truncated"],
                    }
                )
            frames.append(
                {
                    "frame": name,
                    "scene_id": scene.id,
                    "scene_file": str(path),
                    "view_index": view,
                    "pose": meta["pose"],
                    "K": meta["K"],
                    "sensor": meta["sensor"],
                    "renderer": meta["renderer"],
                    "files": meta["hashes"],
                }
            )
    write_set_index(
        out,
        kind="synthetic",
        description="synthrgbd augmentation set",
        images=images,
        annotations=annotations,
        manifest={
            "config": config.to_dict(),
            "seed": config.seed,
            "versions": _versions(),
            "frames": frames,
            "scenes": [
                {"id": s.id, "file": str(p), "sha256": hashlib.sha256(Path(p).read_bytes()).hexdigest()}
                for p, s in scenes
            ],
            "failed_views": sorted(
                p.name[: -len(".failed.json")] for p in (out / "frames").glob("*.failed.json")
            ),
        },
    )


def _versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    out = {"synthrgbd": __version__, "python": ".".join(map(str, sys.version_info[:3]))}
    for pkg in ("numpy", "trimesh", "embreex", "opencv-python-headless", "pycocotools"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = None
    return out
