"""The scene model: a room layout and objects (cuboids or meshes), plus optional cameras.

World frame: right-handed, metres, +z up, floor at z = 0. Geometry is plain numpy arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import trimesh

from ..camera import Camera
from ..classes import canonical_name, detection_category, nyu40_id
from ..portable import rot_z


def yaw_matrix(yaw_deg: float) -> np.ndarray:
    """Rotation by ``yaw_deg`` degrees about +z."""
    # libm, not numpy's per-CPU kernels: rotations are written to scene files (synthrgbd.portable)
    return rot_z(yaw_deg)


@dataclass
class Cuboid:
    """An oriented box: ``center`` (3,), full ``size`` (3,) along its local axes, ``rotation`` (3, 3)
    local-to-world. ``yaw_deg`` records the yaw the rotation came from (None for a full matrix), so that
    saving writes back what was loaded."""

    center: np.ndarray
    size: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    yaw_deg: float | None = None

    type: str = "cuboid"

    def to_mesh(self) -> trimesh.Trimesh:
        mesh = trimesh.creation.box(extents=np.asarray(self.size, dtype=np.float64))
        T = np.eye(4)
        T[:3, :3] = self.rotation
        T[:3, 3] = self.center
        mesh.apply_transform(T)
        return mesh

    def corners(self) -> np.ndarray:
        """(8, 3) world corners."""
        signs = np.array(
            [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64
        )
        return (signs * (np.asarray(self.size) / 2.0)) @ np.asarray(self.rotation).T + self.center


@dataclass
class MeshShape:
    """A triangle mesh. World vertices = ``transform @ (scale * v)``.

    ``path`` is relative to the scene file (None for an in-memory mesh, written out on save)."""

    mesh: trimesh.Trimesh
    path: str | None = None
    transform: np.ndarray = field(default_factory=lambda: np.eye(4))
    scale: float = 1.0

    type: str = "mesh"

    def to_mesh(self) -> trimesh.Trimesh:
        mesh = self.mesh.copy()
        if self.scale != 1.0:
            mesh.apply_scale(self.scale)
        mesh.apply_transform(self.transform)
        return mesh


Shape = Cuboid | MeshShape


@dataclass
class SceneObject:
    """One object: an ``id`` unique in the scene, a class name and a shape."""

    id: str
    class_name: str
    shape: Shape

    @property
    def nyu40(self) -> int:
        return nyu40_id(self.class_name)

    @property
    def category(self) -> str | None:
        """The detection category (one of the paper's 19) or None."""
        return detection_category(self.class_name)

    @property
    def canonical_class(self) -> str:
        return canonical_name(self.class_name) or self.class_name

    def world_mesh(self) -> trimesh.Trimesh:
        return self.shape.to_mesh()


@dataclass
class Room:
    """The layout: a floor polygon (N, 2) at z = 0, counter-clockwise seen from above, and a wall
    height. ``walls`` and ``ceiling`` say which surfaces are built (an imported scene may know only
    its floor)."""

    floor: np.ndarray
    height: float
    walls: bool = True
    ceiling: bool = True


@dataclass
class Scene:
    """A room, its objects and optional cameras (original viewpoints of annotated images)."""

    id: str
    room: Room | None
    objects: list[SceneObject]
    cameras: list[Camera] = field(default_factory=list)
    camera_names: list[str] = field(default_factory=list)
    source: str | None = None
    metadata: dict = field(default_factory=dict)

    def object(self, object_id: str) -> SceneObject:
        for obj in self.objects:
            if obj.id == object_id:
                return obj
        raise KeyError(object_id)

    def with_objects(self, objects: list[SceneObject]) -> Scene:
        return replace(self, objects=list(objects))

    def bounds(self) -> np.ndarray:
        """(2, 3) axis-aligned bounds of the room and all objects."""
        pts = [obj.world_mesh().bounds for obj in self.objects]
        if self.room is not None:
            f = np.asarray(self.room.floor)
            pts.append(
                np.array(
                    [[f[:, 0].min(), f[:, 1].min(), 0.0], [f[:, 0].max(), f[:, 1].max(), self.room.height]]
                )
            )
        allp = np.concatenate(pts, axis=0)
        return np.stack([allp.min(axis=0), allp.max(axis=0)])
