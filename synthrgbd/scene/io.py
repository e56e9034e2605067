"""Reading and writing the scene format ``synthrgbd.scene/1`` (documented in scenes/README.md).

Loading validates every field; each problem raises :class:`SceneError` naming the file, the JSON
path of the field and what was expected.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from ..camera import Camera, Intrinsics
from ..classes import is_known
from ..imageio import atomic_write_bytes
from .errors import SceneError
from .model import Cuboid, MeshShape, Room, Scene, SceneObject, yaw_matrix

FORMAT = "synthrgbd.scene/1"


class _Ctx:
    def __init__(self, file: str | None) -> None:
        self.file = file

    def fail(self, field: str, expected: str) -> SceneError:
        return SceneError(self.file, field, expected)

    def get(self, d: dict, key: str, path: str, required: bool = True, default: Any = None) -> Any:
        if not isinstance(d, dict):
            raise self.fail(path, f"expected an object, got {type(d).__name__}")
        if key not in d:
            if required:
                raise self.fail(f"{path}.{key}", "missing required field")
            return default
        return d[key]

    def number(self, value: Any, path: str, positive: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(path, f"expected a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise self.fail(path, f"expected a finite number, got {value!r}")
        if positive and value <= 0:
            raise self.fail(path, f"expected a number > 0, got {value!r}")
        return value

    def array(self, value: Any, path: str, shape: tuple, positive: bool = False) -> np.ndarray:
        try:
            arr = np.array(value, dtype=object)
        except Exception as exc:  # ragged nesting
            raise self.fail(path, f"expected an array of shape {_shape(shape)}: {exc}") from None
        wrong = arr.ndim != len(shape) or any(
            s is not None and s != a for s, a in zip(shape, arr.shape, strict=True)
        )
        if wrong:
            raise self.fail(path, f"expected an array of shape {_shape(shape)}, got {_describe(value)}")
        flat = [self.number(v, f"{path}{_index(arr.shape, i)}", positive) for i, v in enumerate(arr.ravel())]
        return np.array(flat, dtype=np.float64).reshape(arr.shape)

    def rotation(self, value: Any, path: str) -> np.ndarray:
        R = self.array(value, path, (3, 3))
        err = np.abs(R @ R.T - np.eye(3)).max()
        det = np.linalg.det(R)
        if err > 1e-5 or abs(det - 1.0) > 1e-5:
            raise self.fail(
                path,
                f"expected a rotation matrix (orthonormal, det = +1); "
                f"max |R R^T - I| = {err:.3g}, det = {det:.6g}",
            )
        return R

    def rigid(self, value: Any, path: str) -> np.ndarray:
        T = self.array(value, path, (4, 4))
        if np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-9:
            raise self.fail(path, f"expected a 4x4 transform with last row [0, 0, 0, 1], got {T[3].tolist()}")
        self.rotation(T[:3, :3].tolist(), f"{path}[0:3][0:3]")
        return T


# the largest coordinate or size a scene may hold, in metres: an indoor scene is tens of metres; values
# like 1e30 overflow the renderers' arithmetic (documented in scenes/README.md and docs/reliability.md)
MAX_EXTENT_M = 1000.0


def _within(ctx: _Ctx, values, path: str) -> None:
    """``values`` (metres) must lie within +-MAX_EXTENT_M."""
    arr = np.abs(np.asarray(values, dtype=np.float64))
    if arr.size and arr.max() > MAX_EXTENT_M:
        k = int(np.argmax(arr))
        where = path + (_index(arr.shape, k) if arr.ndim else "")
        raise ctx.fail(
            where,
            f"expected at most {MAX_EXTENT_M:g} m in magnitude (an indoor scene), got {arr.ravel()[k]:.6g}",
        )


def _shape(shape: tuple) -> str:
    return "x".join("N" if s is None else str(s) for s in shape)


def _describe(value: Any) -> str:
    if isinstance(value, list):
        inner = f" of {_describe(value[0])}" if value and isinstance(value[0], list) else ""
        return f"a list of {len(value)}{inner}"
    return repr(value)


def _index(shape: tuple, flat: int) -> str:
    return "".join(f"[{i}]" for i in np.unravel_index(flat, shape))


def load_scene(path: str | os.PathLike, *, allow_root: str | os.PathLike | None = None) -> Scene:
    """Load and validate a scene file.

    Parameters
    ----------
    path : path-like
        The scene JSON file.
    allow_root : path-like, optional
        Mesh paths must stay inside the scene file's folder, or inside this folder when given.

    Returns
    -------
    Scene

    Raises
    ------
    SceneError
        For malformed JSON or any invalid field; the message names the file and the JSON path.
    """
    path = Path(path)
    ctx = _Ctx(str(path))
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ctx.fail("$", "file not found") from None
    except OSError as exc:
        raise ctx.fail("$", f"cannot read the file: {exc}") from None
    try:
        data = json.loads(text, parse_constant=lambda c: _reject_constant(ctx, c))
    except json.JSONDecodeError as exc:
        raise ctx.fail("$", f"malformed JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    except RecursionError:
        raise ctx.fail("$", "JSON nested too deeply to read; expected a scene object") from None
    return scene_from_dict(data, file=str(path), base_dir=path.parent, allow_root=allow_root)


def _reject_constant(ctx: _Ctx, constant: str):
    raise ctx.fail("$", f"malformed JSON: {constant} is not allowed (expected finite numbers)")


def scene_from_dict(
    data: Any,
    *,
    file: str | None = None,
    base_dir: str | os.PathLike | None = None,
    allow_root: str | os.PathLike | None = None,
) -> Scene:
    """Validate a parsed scene document and build a :class:`Scene`. See :func:`load_scene`."""
    ctx = _Ctx(file)
    if not isinstance(data, dict):
        raise ctx.fail("$", f"expected a JSON object, got {type(data).__name__}")
    fmt = ctx.get(data, "format", "$")
    if fmt != FORMAT:
        raise ctx.fail("$.format", f"expected {FORMAT!r}, got {fmt!r}")
    scene_id = ctx.get(data, "id", "$")
    if not isinstance(scene_id, str) or not scene_id:
        raise ctx.fail("$.id", f"expected a non-empty string, got {scene_id!r}")
    base = Path(base_dir) if base_dir is not None else Path.cwd()
    root = Path(allow_root) if allow_root is not None else base

    room = None
    room_d = ctx.get(data, "room", "$", required=False)
    if room_d is not None:
        room = _room(ctx, room_d)

    objs_d = ctx.get(data, "objects", "$")
    if not isinstance(objs_d, list):
        raise ctx.fail("$.objects", f"expected a list, got {type(objs_d).__name__}")
    objects, seen = [], set()
    for i, od in enumerate(objs_d):
        p = f"$.objects[{i}]"
        oid = ctx.get(od, "id", p)
        if not isinstance(oid, str) or not oid:
            raise ctx.fail(f"{p}.id", f"expected a non-empty string, got {oid!r}")
        if oid in seen:
            raise ctx.fail(f"{p}.id", f"expected a unique id, {oid!r} is used twice")
        seen.add(oid)
        cls = ctx.get(od, "class", p)
        if not isinstance(cls, str) or not is_known(cls):
            raise ctx.fail(
                f"{p}.class",
                f"unknown class {cls!r}: expected one of the 19 detection "
                "categories or an NYU-40 class name (see synthrgbd.classes)",
            )
        objects.append(
            SceneObject(oid, cls, _shape_from(ctx, ctx.get(od, "shape", p), f"{p}.shape", base, root))
        )

    cameras, names = [], []
    cams_d = ctx.get(data, "cameras", "$", required=False, default=[])
    if not isinstance(cams_d, list):
        raise ctx.fail("$.cameras", f"expected a list, got {type(cams_d).__name__}")
    for i, cd in enumerate(cams_d):
        p = f"$.cameras[{i}]"
        cameras.append(
            Camera(
                _intrinsics(ctx, ctx.get(cd, "intrinsics", p), f"{p}.intrinsics"),
                _pose_within(ctx, ctx.rigid(ctx.get(cd, "pose", p), f"{p}.pose"), f"{p}.pose"),
            )
        )
        name = ctx.get(cd, "name", p, required=False, default=f"camera{i}")
        names.append(str(name))
    metadata = ctx.get(data, "metadata", "$", required=False, default={})
    if not isinstance(metadata, dict):
        raise ctx.fail("$.metadata", f"expected an object, got {type(metadata).__name__}")
    return Scene(scene_id, room, objects, cameras, names, source=file, metadata=metadata)


def _pose_within(ctx: _Ctx, T: np.ndarray, path: str) -> np.ndarray:
    _within(ctx, T[:3, 3], f"{path}[0:3][3]")
    return T


def _room(ctx: _Ctx, d: Any) -> Room:
    floor = ctx.array(ctx.get(d, "floor", "$.room"), "$.room.floor", (None, 2))
    if len(floor) < 3:
        raise ctx.fail("$.room.floor", f"expected a polygon of at least 3 points, got {len(floor)}")
    x, y = floor[:, 0], floor[:, 1]
    area = 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    if abs(area) < 1e-6:
        raise ctx.fail("$.room.floor", "expected a polygon with non-zero area")
    if area < 0:
        raise ctx.fail(
            "$.room.floor", "expected a counter-clockwise polygon (seen from above), got a clockwise one"
        )
    height = ctx.number(ctx.get(d, "height", "$.room"), "$.room.height", positive=True)
    _within(ctx, floor, "$.room.floor")
    _within(ctx, height, "$.room.height")
    walls = ctx.get(d, "walls", "$.room", required=False, default=True)
    ceiling = ctx.get(d, "ceiling", "$.room", required=False, default=True)
    for name, v in (("walls", walls), ("ceiling", ceiling)):
        if not isinstance(v, bool):
            raise ctx.fail(f"$.room.{name}", f"expected true or false, got {v!r}")
    return Room(floor, height, walls, ceiling)


def _intrinsics(ctx: _Ctx, d: Any, p: str) -> Intrinsics:
    vals = {
        k: ctx.number(ctx.get(d, k, p), f"{p}.{k}", positive=k in ("fx", "fy", "width", "height"))
        for k in ("fx", "fy", "cx", "cy", "width", "height")
    }
    for k in ("width", "height"):
        if vals[k] != int(vals[k]):
            raise ctx.fail(f"{p}.{k}", f"expected a positive integer, got {vals[k]!r}")
    return Intrinsics(vals["fx"], vals["fy"], vals["cx"], vals["cy"], int(vals["width"]), int(vals["height"]))


def _shape_from(ctx: _Ctx, d: Any, p: str, base: Path, root: Path):
    kind = ctx.get(d, "type", p)
    if kind == "cuboid":
        center = ctx.array(ctx.get(d, "center", p), f"{p}.center", (3,))
        size = ctx.array(ctx.get(d, "size", p), f"{p}.size", (3,), positive=True)
        _within(ctx, center, f"{p}.center")
        _within(ctx, size, f"{p}.size")
        has_yaw, has_rot = "yaw_deg" in d, "rotation" in d
        if has_yaw and has_rot:
            raise ctx.fail(p, "expected either yaw_deg or rotation, not both")
        if has_rot:
            return Cuboid(center, size, ctx.rotation(d["rotation"], f"{p}.rotation"), None)
        yaw = ctx.number(d["yaw_deg"], f"{p}.yaw_deg") if has_yaw else 0.0
        return Cuboid(center, size, yaw_matrix(yaw), yaw if has_yaw else None)
    if kind == "mesh":
        rel = ctx.get(d, "path", p)
        if not isinstance(rel, str) or not rel:
            raise ctx.fail(f"{p}.path", f"expected a file path relative to the scene file, got {rel!r}")
        transform = ctx.rigid(d.get("transform", np.eye(4).tolist()), f"{p}.transform")
        scale = ctx.number(d.get("scale", 1.0), f"{p}.scale", positive=True)
        full = (base / rel).resolve()
        root_r = root.resolve()
        if full != root_r and root_r not in full.parents:
            raise ctx.fail(
                f"{p}.path",
                f"mesh path {rel!r} leads outside {root_r} (pass allow_root to permit another folder)",
            )
        if not full.is_file():
            raise ctx.fail(f"{p}.path", f"mesh file not found: {full}")
        try:
            mesh = trimesh.load(full, force="mesh", process=False)
        except Exception as exc:
            raise ctx.fail(
                f"{p}.path", f"mesh file {full} failed to load: {type(exc).__name__}: {exc}"
            ) from None
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise ctx.fail(f"{p}.path", f"mesh file {full} holds no triangles")
        if not np.isfinite(mesh.vertices).all():
            raise ctx.fail(f"{p}.path", f"mesh file {full} has non-finite vertices")
        _within(ctx, transform[:3, 3], f"{p}.transform[0:3][3]")
        reach = float(np.abs(mesh.vertices).max()) * scale
        if reach > MAX_EXTENT_M:
            raise ctx.fail(
                f"{p}.scale",
                f"mesh file {full} scaled by {scale:g} reaches {reach:.6g} m; expected at most "
                f"{MAX_EXTENT_M:g} m (an indoor scene)",
            )
        return MeshShape(mesh, rel, transform, scale)
    raise ctx.fail(f"{p}.type", f"expected 'cuboid' or 'mesh', got {kind!r}")


def scene_to_dict(scene: Scene) -> dict:
    """The JSON document of a scene. In-memory meshes (path None) must have been given paths first
    (:func:`save_scene` does it)."""
    out: dict[str, Any] = {"format": FORMAT, "id": scene.id}
    if scene.room is not None:
        r = scene.room
        out["room"] = {
            "floor": np.asarray(r.floor).tolist(),
            "height": float(r.height),
            "walls": bool(r.walls),
            "ceiling": bool(r.ceiling),
        }
    objs = []
    for obj in scene.objects:
        s = obj.shape
        if isinstance(s, Cuboid):
            sd: dict[str, Any] = {
                "type": "cuboid",
                "center": np.asarray(s.center).tolist(),
                "size": np.asarray(s.size).tolist(),
            }
            if s.yaw_deg is not None:
                sd["yaw_deg"] = float(s.yaw_deg)
            else:
                sd["rotation"] = np.asarray(s.rotation).tolist()
        else:
            if s.path is None:
                raise ValueError(f"object {obj.id!r}: an in-memory mesh needs a path before saving")
            sd = {
                "type": "mesh",
                "path": s.path,
                "transform": np.asarray(s.transform).tolist(),
                "scale": float(s.scale),
            }
        objs.append({"id": obj.id, "class": obj.class_name, "shape": sd})
    out["objects"] = objs
    if scene.cameras:
        cams = []
        for i, cam in enumerate(scene.cameras):
            k = cam.intrinsics
            name = scene.camera_names[i] if i < len(scene.camera_names) else f"camera{i}"
            cams.append(
                {
                    "name": name,
                    "intrinsics": {
                        "fx": k.fx,
                        "fy": k.fy,
                        "cx": k.cx,
                        "cy": k.cy,
                        "width": k.width,
                        "height": k.height,
                    },
                    "pose": np.asarray(cam.pose).tolist(),
                }
            )
        out["cameras"] = cams
    if scene.metadata:
        out["metadata"] = scene.metadata
    return out


def save_scene(scene: Scene, path: str | os.PathLike, *, mesh_dir: str = "meshes") -> Path:
    """Write a scene file (atomically). In-memory meshes are exported as OBJ files under ``mesh_dir``
    beside it. Loading the result gives the same scene."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    for obj in scene.objects:
        s = obj.shape
        if isinstance(s, MeshShape) and s.path is None:
            rel = f"{mesh_dir}/{scene.id}__{obj.id}.obj"
            (path.parent / mesh_dir).mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(
                path.parent / rel,
                trimesh.exchange.obj.export_obj(
                    s.mesh, include_normals=False, include_texture=False, digits=6
                ).encode(),
            )
            s.path = rel
            s.mesh = trimesh.load(path.parent / rel, force="mesh", process=False)
    text = json.dumps(scene_to_dict(scene), indent=1, allow_nan=False)
    atomic_write_bytes(path, (text + "\n").encode())
    return path
