"""Novel viewpoint sampling: hand-held Kinect poses inside a room that see enough labelled objects.

Defaults follow NYUD2's capture: camera 1.0 to 1.7 m above the floor, pitch -35 to -5 degrees
(looking down), roll within 5 degrees. A pose is kept when the camera is inside the room, at
least ``clearance`` from every wall, the ceiling and the footprint of every object's oriented
bounding box (a person holds it, so it is never above furniture), and
the rendered view shows at least ``min_instances`` detection instances (or all the scene has, when
it has fewer) with ``min_pixels`` visible pixels each. Sampling is bounded rejection: at most
``max_tries`` candidates per view.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from .annotate import scaled_min_area
from .camera import Camera, Intrinsics, pose_from_angles
from .config import Config, Instance, Interval, Pair
from .errors import InputError
from .renderers.base import Frame
from .scene.model import Cuboid, Scene


@dataclass(frozen=True)
class ViewpointConfig(Config):
    """Parameters of the sampler (angles in degrees, lengths in metres)."""

    height: tuple[float, float] = (1.0, 1.7)
    pitch_deg: tuple[float, float] = (-35.0, -5.0)
    roll_deg: tuple[float, float] = (-5.0, 5.0)
    yaw_jitter_deg: float = 25.0
    clearance: float = 0.3
    min_instances: int = 3
    min_pixels: int = 500  # at 640x480, scaled with the image area
    max_tries: int = 60
    near_original: tuple[float, float] | None = None  # (max translation m, max rotation deg) from camera 0

    _section: ClassVar[str] = "viewpoints."
    _constraints: ClassVar[dict] = {
        "height": Pair(Interval(float, 0, None, closed="neither")),
        "pitch_deg": Pair(Interval(float, -90, 90)),
        "roll_deg": Pair(Interval(float, -180, 180)),
        "yaw_jitter_deg": Interval(float, 0, None),
        "clearance": Interval(float, 0, None),
        "min_instances": Interval(int, 0, None),
        "min_pixels": Interval(int, 1, None),
        "max_tries": Interval(int, 1, None),
        "near_original": (Instance((type(None),)), Pair(Interval(float, 0, None))),
    }

    def __post_init__(self) -> None:
        for name in ("height", "pitch_deg", "roll_deg", "near_original"):
            v = getattr(self, name)
            if isinstance(v, list):  # from JSON
                object.__setattr__(self, name, tuple(v))
        super().__post_init__()


def object_boxes(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Oriented boxes (centres (N,3), rotations (N,3,3), half extents (N,3)) of every object.

    A cuboid is its own box; a mesh gets the box of its vertices in the axes of its transform."""
    centers, rots, halves = [], [], []
    for obj in scene.objects:
        if isinstance(obj.shape, Cuboid):
            R = np.asarray(obj.shape.rotation)
            centers.append(np.asarray(obj.shape.center, float))
            halves.append(np.asarray(obj.shape.size, float) / 2)
        else:
            R = np.asarray(obj.shape.transform)[:3, :3]
            local = obj.world_mesh().vertices @ R
            lo, hi = local.min(axis=0), local.max(axis=0)
            centers.append(R @ ((lo + hi) / 2))
            halves.append((hi - lo) / 2)
        rots.append(R)
    if not centers:
        return np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 3))
    return np.array(centers), np.array(rots), np.array(halves)


def _footprint_distance(p: np.ndarray, centers, rots, halves) -> np.ndarray:
    """Horizontal distance from ``p`` to each box: a hand-held camera cannot stand above furniture."""
    q = np.broadcast_to(p, centers.shape).copy()
    q[:, 2] = centers[:, 2]
    local = np.einsum("nji,nj->ni", rots, q - centers)
    return np.linalg.norm(np.maximum(np.abs(local) - halves, 0.0), axis=1)


def _point_in_polygon(p: np.ndarray, poly: np.ndarray) -> bool:
    x, y = p
    xs, ys = poly[:, 0], poly[:, 1]
    xn, yn = np.roll(xs, -1), np.roll(ys, -1)
    crosses = ((ys > y) != (yn > y)) & (x < (xn - xs) * (y - ys) / np.where(yn == ys, 1e-300, yn - ys) + xs)
    return bool(np.count_nonzero(crosses) % 2)


def _distance_to_edges(p: np.ndarray, poly: np.ndarray) -> float:
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0, 1)
    return float(np.min(np.linalg.norm(a + t[:, None] * ab - p, axis=1)))


class ViewpointSampler:
    """Samples and checks poses for one scene.

    Parameters
    ----------
    scene : Scene
    intrinsics : Intrinsics
    config : ViewpointConfig
    renderer : object with ``render(scene, camera) -> Frame``
        Used for the visibility check; the accepted frame is returned so it need not be rendered again.
    """

    def __init__(self, scene: Scene, intrinsics: Intrinsics, config: ViewpointConfig, renderer) -> None:
        self.scene, self.intrinsics, self.config, self.renderer = scene, intrinsics, config, renderer
        self.boxes = object_boxes(scene)
        targets = [i for i, o in enumerate(scene.objects) if o.category is not None]
        self.targets = np.array(targets or list(range(len(scene.objects))), dtype=int)
        if scene.room is not None:
            self.poly = np.asarray(scene.room.floor, float)
        else:
            c = self.boxes[0]
            if not len(c):
                raise InputError(f"scene {scene.id}: no room and no objects: nowhere to place a camera")
            lo, hi = c.min(axis=0)[:2] - 2.0, c.max(axis=0)[:2] + 2.0
            self.poly = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
        self.min_pixels = scaled_min_area(intrinsics.shape, config.min_pixels)
        # a scene with fewer labelled objects than the rule asks for (an imported image with 2 boxes)
        # can at best show them all
        self.min_instances = min(config.min_instances, sum(o.category is not None for o in scene.objects))

    def position_ok(self, p: np.ndarray) -> bool:
        cfg = self.config
        if not _point_in_polygon(p[:2], self.poly):
            return False
        if self.scene.room is not None:
            if self.scene.room.walls and _distance_to_edges(p[:2], self.poly) < cfg.clearance:
                return False
            if self.scene.room.ceiling and p[2] > self.scene.room.height - cfg.clearance:
                return False
        if p[2] < cfg.clearance:
            return False
        if len(self.boxes[0]) and _footprint_distance(p, *self.boxes).min() < cfg.clearance:
            return False
        return True

    def _candidate(self, rng: np.random.Generator) -> np.ndarray | None:
        cfg = self.config
        orig = self.scene.cameras[0].pose if (cfg.near_original and self.scene.cameras) else None
        if orig is not None and cfg.near_original is not None:
            max_t, max_r = cfg.near_original
            d = rng.normal(size=3)
            p = orig[:3, 3] + d / np.linalg.norm(d) * max_t * rng.uniform() ** (1 / 3)
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            ang = np.radians(rng.uniform(-max_r, max_r))
            Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
            Rd = np.eye(3) + np.sin(ang) * Kx + (1 - np.cos(ang)) * Kx @ Kx
            pose = np.eye(4)
            pose[:3, :3] = Rd @ orig[:3, :3]
            pose[:3, 3] = p
            return pose if self.position_ok(p) else None
        lo, hi = self.poly.min(axis=0), self.poly.max(axis=0)
        p = np.array([rng.uniform(lo[0], hi[0]), rng.uniform(lo[1], hi[1]), rng.uniform(*cfg.height)])
        if not self.position_ok(p):
            return None
        target = (
            self.boxes[0][rng.choice(self.targets)]
            if len(self.targets)
            else np.r_[self.poly.mean(axis=0), 0.5]
        )
        yaw = (
            np.degrees(np.arctan2(target[1] - p[1], target[0] - p[0]))
            + rng.uniform(-1, 1) * cfg.yaw_jitter_deg
        )
        return pose_from_angles(p, yaw, rng.uniform(*cfg.pitch_deg), rng.uniform(*cfg.roll_deg))

    def visible_ok(self, frame: Frame) -> bool:
        counts = np.bincount(frame.instance.ravel(), minlength=len(frame.instances) + 1)
        n = sum(
            1
            for info in frame.instances
            if info.category is not None and counts[info.instance_id] >= self.min_pixels
        )
        return n >= self.min_instances

    def sample(self, rng: np.random.Generator) -> tuple[Camera, Frame, int] | None:
        """One accepted view: (camera, its rendered frame, tries used), or None after ``max_tries``."""
        for k in range(1, self.config.max_tries + 1):
            pose = self._candidate(rng)
            if pose is None:
                continue
            cam = Camera(self.intrinsics, pose)
            frame = self.renderer.render(self.scene, cam)
            if self.visible_ok(frame):
                return cam, frame, k
        return None
