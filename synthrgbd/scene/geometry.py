"""A scene as one triangle soup with a per-face instance id: what every renderer consumes.

Instance numbering (stable, documented in docs/architecture.md):

* objects are 1..N in the order of ``scene.objects``;
* then the layout: floor = N + 1, ceiling = N + 2 (when built), walls N + 3, N + 4, ... one per
  edge of the floor polygon, in polygon order;
* 0 means "nothing hit".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..classes import CEILING, FLOOR, WALL
from .model import Room, Scene


@dataclass(frozen=True)
class InstanceInfo:
    """What an instance id stands for."""

    instance_id: int
    object_id: str
    class_name: str
    nyu40: int
    category: str | None  # one of the 19 detection categories, or None
    kind: str  # "object" or "layout"

    def to_dict(self) -> dict:
        return {
            "instance_id": self.instance_id,
            "object_id": self.object_id,
            "class": self.class_name,
            "nyu40": self.nyu40,
            "category": self.category,
            "kind": self.kind,
        }


@dataclass
class SceneGeometry:
    """Triangles of a whole scene: ``vertices`` (V, 3) float64, ``faces`` (F, 3) int64,
    ``face_instance`` (F,) int32 and the instance table (index = instance id - 1)."""

    vertices: np.ndarray
    faces: np.ndarray
    face_instance: np.ndarray
    instances: list[InstanceInfo]

    @property
    def triangles(self) -> np.ndarray:
        """(F, 3, 3) triangle corners."""
        return self.vertices[self.faces]

    def class_lut(self) -> np.ndarray:
        """NYU-40 id per instance id (index 0 = nothing = 0)."""
        return np.array([0] + [i.nyu40 for i in self.instances], dtype=np.int32)


def triangulate_polygon(poly: np.ndarray) -> np.ndarray:
    """Ear-clipping triangulation of a simple counter-clockwise polygon; (T, 3) vertex indices."""
    poly = np.asarray(poly, dtype=np.float64)
    idx = list(range(len(poly)))
    tris = []

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    guard = 0
    while len(idx) > 3 and guard < 10 * len(poly) ** 2:
        guard += 1
        for k in range(len(idx)):
            i0, i1, i2 = idx[k - 1], idx[k], idx[(k + 1) % len(idx)]
            a, b, c = poly[i0], poly[i1], poly[i2]
            if cross(a, b, c) <= 1e-12:
                continue
            inside = False
            for j in idx:
                if j in (i0, i1, i2):
                    continue
                p = poly[j]
                if cross(a, b, p) >= 0 and cross(b, c, p) >= 0 and cross(c, a, p) >= 0:
                    inside = True
                    break
            if not inside:
                tris.append((i0, i1, i2))
                idx.pop(k)
                break
        else:
            raise ValueError("floor polygon is not simple (self-intersecting or degenerate)")
    tris.append(tuple(idx))
    return np.array(tris, dtype=np.int64)


def layout_meshes(room: Room) -> list[tuple[str, int, np.ndarray, np.ndarray]]:
    """(name, nyu40, vertices, faces) of the floor, ceiling and walls, each facing into the room."""
    floor = np.asarray(room.floor, dtype=np.float64)
    n = len(floor)
    tri = triangulate_polygon(floor)
    out = []
    v0 = np.column_stack([floor, np.zeros(n)])
    out.append(("floor", FLOOR, v0, tri))  # CCW from above: normal +z
    if room.ceiling:
        out.append(("ceiling", CEILING, np.column_stack([floor, np.full(n, room.height)]), tri[:, ::-1]))
    if room.walls:
        for k in range(n):
            a, b = floor[k], floor[(k + 1) % n]
            v = np.array(
                [[a[0], a[1], 0.0], [b[0], b[1], 0.0], [b[0], b[1], room.height], [a[0], a[1], room.height]]
            )
            # CCW polygon: the interior lies to the left of a->b; these windings face it.
            out.append((f"wall{k}", WALL, v, np.array([[0, 2, 1], [0, 3, 2]])))
    return out


def scene_geometry(scene: Scene) -> SceneGeometry:
    """Assemble every object and layout surface of ``scene`` into one :class:`SceneGeometry`."""
    verts, faces, fids, infos = [], [], [], []
    offset = 0

    def add(v, f, info):
        nonlocal offset
        verts.append(np.asarray(v, dtype=np.float64))
        faces.append(np.asarray(f, dtype=np.int64) + offset)
        fids.append(np.full(len(f), info.instance_id, dtype=np.int32))
        infos.append(info)
        offset += len(v)

    for obj in scene.objects:
        mesh = obj.world_mesh()
        add(
            mesh.vertices,
            mesh.faces,
            InstanceInfo(len(infos) + 1, obj.id, obj.canonical_class, obj.nyu40, obj.category, "object"),
        )
    if scene.room is not None:
        for name, nyu40, v, f in layout_meshes(scene.room):
            add(
                v,
                f,
                InstanceInfo(
                    len(infos) + 1, name, "wall" if name.startswith("wall") else name, nyu40, None, "layout"
                ),
            )
    if not verts:
        return SceneGeometry(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.int32), [])
    return SceneGeometry(np.concatenate(verts), np.concatenate(faces), np.concatenate(fids), infos)
