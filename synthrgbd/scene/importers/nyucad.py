"""Guo-Hoiem NYUCAD 3D models (``NYUCAD_3D/mat/*.mat``) -> synthrgbd scenes with mesh objects.

Each file holds one ``model`` (MATLAB v5): ``model.objects`` (a cell / struct array) whose entries
carry ``model.label`` (an NYUD2 894-list name), ``model.type``, ``model.surfaces`` (polygons with
``pts`` of ``x, y, z``) and ``mesh.comp`` (one or more components with ``vertices`` N x 3 and 1-based
``faces`` M x 3); and ``model.camera.R``, the rotation from the model's world to an OpenGL-style camera
(x right, y up, looking along -z) centred at the origin. The model's world is Y-up, the floor at
``y = floor_y`` (negative: below the camera).

synthrgbd's world is z-up with the floor at z = 0: ``p_world = M p + (0, 0, -floor_y)`` with
``M = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]`` (``(x, y, z) -> (x, -z, y)``, a proper rotation), and the
camera-to-world rotation is ``M R^T diag(1, -1, -1)`` (OpenCV axes). This is the convention of the
SSCNet-era NYUCAD readers (``floor_y`` = the floor polygon's height).

Objects labelled ``floor``, ``wall`` and ``ceiling`` are the layout: the room's floor polygon is the
convex hull of the floor and wall polygon points seen from above (the annotated layout is that of a
single view, so the hull is the room those surfaces bound), its height the ceiling's (else the walls'
top). Every other object becomes a mesh object (its components merged).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import trimesh

from ...camera import Camera, Intrinsics
from ..model import MeshShape, Room, Scene, SceneObject
from ._common import (
    FALLBACK_CLASS,
    ImportReport,
    ccw_polygon,
    class_of,
    convert_each,
    convex_hull_2d,
    fail,
    intrinsics_from_K,
    safe_id,
    save_scenes,
)
from ._matlab import as_list, load_mat_v5, mfield, mnumeric, mstring, optional_class_mapping

_YUP_TO_ZUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
_GL_TO_CV = np.diag([1.0, -1.0, -1.0])
LAYOUT_LABELS = ("floor", "wall", "ceiling")


def nyucad_class(label: str, nyu894: dict[str, int] | None = None) -> tuple[str, bool]:
    """synthrgbd class of an NYUCAD label (an NYUD2 894-list name).

    Parameters
    ----------
    label : str
    nyu894 : dict, optional
        The NYUD2 894 -> 40 mapping (``_common.read_class_mapping``).

    Returns
    -------
    (class_name, known) : (str, bool)
        The detection category for the 19 names, else the NYU-40 class through ``nyu894``, else a
        synthrgbd class name; ``("otherprop", False)`` when none applies.
    """
    return class_of(label, nyu894)


def _points(pts, file, where: str) -> np.ndarray:
    """(N, 3) points of a polygon's ``pts``: a struct array with x, y, z, or an N x 3 matrix."""
    if isinstance(pts, np.ndarray) and pts.dtype != object:
        return mnumeric(pts, file, where, (-1, 3))
    items = as_list(pts)
    if len(items) == 1 and hasattr(items[0], "_fieldnames"):
        s = items[0]
        xyz = [mnumeric(mfield(s, k, file, where), file, f"{where}.{k}").ravel() for k in "xyz"]
        if not len({a.size for a in xyz}) == 1:
            raise fail(file, where, "expected x, y, z of equal length")
        return np.stack(xyz, axis=1)
    out = []
    for i, p in enumerate(items):
        out.append(
            [
                float(
                    mnumeric(mfield(p, k, file, f"{where}({i + 1})"), file, f"{where}({i + 1}).{k}").ravel()[
                        0
                    ]
                )
                for k in "xyz"
            ]
        )
    if not out:
        raise fail(file, where, "expected polygon points, found none")
    return np.array(out)


def _surface_points(model, file, where: str) -> list[np.ndarray]:
    polys = []
    for i, surf in enumerate(as_list(mfield(model, "surfaces", file, where, required=False))):
        w = f"{where}.surfaces({i + 1})"
        for j, poly in enumerate(as_list(mfield(surf, "polygon", file, w))):
            wp = f"{w}.polygon({j + 1})"
            polys.append(_points(mfield(poly, "pts", file, wp), file, f"{wp}.pts"))
    return polys


def _mesh(obj, file, where: str) -> tuple[np.ndarray, np.ndarray]:
    mesh = mfield(obj, "mesh", file, where)
    comps = as_list(mfield(mesh, "comp", file, f"{where}.mesh"))
    verts, faces, offset = [], [], 0
    for c, comp in enumerate(comps):
        w = f"{where}.mesh.comp({c + 1})"
        v = mnumeric(mfield(comp, "vertices", file, w), file, f"{w}.vertices", (-1, 3))
        f = mnumeric(mfield(comp, "faces", file, w), file, f"{w}.faces", (-1, 3))
        if len(f) and (f != np.round(f)).any():
            raise fail(file, f"{w}.faces", "expected integer vertex indices")
        if len(f) and (f.min() < 1 or f.max() > len(v)):
            raise fail(
                file,
                f"{w}.faces",
                f"expected 1-based vertex indices in 1..{len(v)}, got {int(f.min())}..{int(f.max())}",
            )
        verts.append(v)
        faces.append(f.astype(np.int64) - 1 + offset)
        offset += len(v)
    if not comps or offset == 0 or sum(len(f) for f in faces) == 0:
        raise fail(file, f"{where}.mesh.comp", "expected at least one component with triangles")
    return np.concatenate(verts), np.concatenate(faces)


def scene_from_nyucad(
    path: str | os.PathLike,
    *,
    scene_id: str | None = None,
    report: ImportReport | None = None,
    nyu894: dict[str, int] | None = None,
) -> Scene:
    """The scene of one NYUCAD ``.mat`` file.

    Parameters
    ----------
    path : path-like
    scene_id : str, optional
        Default ``nyucad_<file stem>``.
    report : ImportReport, optional
        Receives labels that fell back to ``otherprop``.
    nyu894 : dict, optional
        The NYUD2 894 -> 40 mapping, for the labels (see :func:`nyucad_class`).

    Returns
    -------
    Scene
        Mesh objects (in-memory; :func:`save_scene` writes them as OBJ), the room, the original camera.

    Raises
    ------
    InputError
        For a missing / corrupt file or a bad field (the message names the MATLAB field).
    """
    path = Path(path)
    data = load_mat_v5(path, required=("model",))
    model = data["model"]
    camera_s = mfield(model, "camera", path, "model")
    R = mnumeric(mfield(camera_s, "R", path, "model.camera"), path, "model.camera.R", (3, 3))
    err = float(np.abs(R @ R.T - np.eye(3)).max())
    if err > 1e-3 or np.linalg.det(R) <= 0:
        raise fail(
            path,
            "model.camera.R",
            f"expected a rotation matrix (orthonormal, det +1); "
            f"max |R R^T - I| = {err:.3g}, det = {np.linalg.det(R):.4g}",
        )
    u, _, vt = np.linalg.svd(R)
    R = u @ vt
    K = mfield(camera_s, "K", path, "model.camera", required=False)
    K = None if K is None or np.asarray(K).size == 0 else mnumeric(K, path, "model.camera.K", (3, 3))

    layout: dict[str, list[np.ndarray]] = {k: [] for k in LAYOUT_LABELS}
    raw_objects = []
    for i, obj in enumerate(as_list(mfield(model, "objects", path, "model"))):
        where = f"model.objects{{{i + 1}}}"
        inner = mfield(obj, "model", path, where)
        label = mstring(mfield(inner, "label", path, f"{where}.model"), path, f"{where}.model.label")
        otype = mfield(inner, "type", path, f"{where}.model", required=False)
        otype = otype if isinstance(otype, str) else None
        key = label.strip().lower()
        if key in LAYOUT_LABELS:
            layout[key].extend(_surface_points(inner, path, f"{where}.model"))
            continue
        raw_objects.append((i, label, otype, _mesh(obj, path, where)))

    if not layout["floor"]:
        raise fail(
            path, "model.objects", "expected a 'floor' object with a surface polygon (the floor height)"
        )
    floor_y = float(np.concatenate(layout["floor"])[:, 1].mean())
    shift = np.array([0.0, 0.0, -floor_y])

    def to_world(p: np.ndarray) -> np.ndarray:
        return np.asarray(p, dtype=np.float64) @ _YUP_TO_ZUP.T + shift

    objects, originals = [], {}
    for i, label, otype, (v, f) in raw_objects:
        cls, known = nyucad_class(label, nyu894)
        if not known and report is not None:
            report.count(f"labels mapped to {FALLBACK_CLASS}", label)
        oid = f"{i:03d}_{safe_id(label)}"
        mesh = trimesh.Trimesh(to_world(v), f, process=False)
        objects.append(SceneObject(oid, cls, MeshShape(mesh)))
        originals[oid] = {"label": label, "type": otype}

    floor_pts = [to_world(p) for p in layout["floor"] + layout["wall"]]
    allxy = np.concatenate(floor_pts)[:, :2]
    try:
        polygon = ccw_polygon(convex_hull_2d(allxy))
    except Exception:  # qhull: fewer than 3 distinct points or all collinear
        raise fail(path, "model.objects", "expected floor / wall polygons that span an area") from None
    if layout["ceiling"]:
        height = float(np.concatenate([to_world(p) for p in layout["ceiling"]])[:, 2].mean())
    elif layout["wall"]:
        height = float(np.concatenate([to_world(p) for p in layout["wall"]])[:, 2].max())
    else:
        tops = [o.shape.mesh.vertices[:, 2].max() for o in objects] + [-floor_y]
        height = float(max(tops)) + 0.3
    if height <= 0.1:
        raise fail(
            path,
            "model.objects",
            f"expected the ceiling above the floor, got a room height of {height:.3f} m",
        )
    room = Room(polygon, height, walls=bool(layout["wall"]), ceiling=bool(layout["ceiling"]))

    pose = np.eye(4)
    pose[:3, :3] = _YUP_TO_ZUP @ R.T @ _GL_TO_CV
    pose[:3, 3] = shift
    intr = Intrinsics() if K is None else intrinsics_from_K(K, 640, 480, path, "model.camera.K")
    sid = scene_id or f"nyucad_{safe_id(path.stem)}"
    meta = {
        "importer": "nyucad",
        "source_file": str(path),
        "floor_y": floor_y,
        "original_labels": originals,
        "layout_from": {k: len(v) for k, v in layout.items()},
    }
    return Scene(sid, room, objects, [Camera(intr, pose)], ["original"], source=str(path), metadata=meta)


def import_nyucad(
    source: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    mapping: str | os.PathLike | None = None,
    limit: int | None = None,
    show_progress: bool = False,
) -> ImportReport:
    """Convert NYUCAD model files into scene files ``out_dir/<scene_id>.json`` (meshes under ``meshes/``).

    Parameters
    ----------
    source : path-like
        A ``.mat`` file or a folder of them (e.g. ``NYUCAD_3D/mat``).
    out_dir : path-like
    mapping : path-like, optional
        NYUD2 ``classMapping40.mat``: maps every 894-list label to its NYU-40 class (without it,
        labels that are not synthrgbd class names fall back to ``otherprop``).
    limit : int, optional
    show_progress : bool

    Returns
    -------
    ImportReport
        A bad file is skipped with its reason; the batch goes on.
    """
    source, out = Path(source), Path(out_dir)
    if source.is_dir():
        files = sorted(source.glob("*.mat"))
        if not files:
            raise fail(source, "$", "expected NYUCAD .mat files in this folder, found none")
    elif source.is_file():
        files = [source]
    else:
        raise fail(source, "$", "not found: expected an NYUCAD .mat file or a folder of them")
    files = files[:limit]
    nyu894 = optional_class_mapping(mapping)
    report = ImportReport("nyucad", str(source), str(out))
    results = convert_each(files, str, lambda f: scene_from_nyucad(f, report=report, nyu894=nyu894))
    return save_scenes(results, len(files), out, report, show_progress)
