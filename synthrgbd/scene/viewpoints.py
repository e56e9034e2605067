"""Viewpoint sampling: the one sampler of camera poses in a scene, with scoring policies.

Every camera the toolkit places comes from :class:`ViewpointSampler`: a policy proposes a pose
(position and angles drawn from the generator), the clearance rules below keep it away from walls,
ceiling and furniture, and the policy scores it. Two ways to use the scores:

- :meth:`ViewpointSampler.sample`: the first proposal the policy accepts, at most ``max_tries``
  proposals (``generate``'s novel views);
- :meth:`ViewpointSampler.best`: draw candidates, score them all, keep the best ones 1 m apart
  (the cameras :func:`synthrgbd.scene.rooms.random_room` stores in a scene file).

Policies:

:class:`VisibilityPolicy` (``"visibility"``, generate's rule)
    NYUD2's hand-held capture: camera 1.0 to 1.7 m above the floor, pitch -35 to -5 degrees, roll
    within 5 degrees, looking at a random labelled object (yaw jitter 25 degrees). The camera is
    inside the room, at least ``clearance`` from every wall, the ceiling and the footprint of every
    object's oriented bounding box (a person holds it, so it is never above furniture). The view,
    rendered with the given renderer, must show at least ``min_instances`` detection instances (or
    all the scene has, when it has fewer) with ``min_pixels`` visible pixels each.
:class:`PlacementPolicy` (``"placement"``, random_room's rule)
    Candidates 1.0-1.6 m high, 0.3 m from walls and 0.45 m from floor furniture (0.3 or 0.15 m in a
    room too crowded for that), looking slightly down (pitch -5..-30 degrees) towards the objects.
    Each is ray cast at a quarter of the resolution and scored by the number of detection-class
    instances it sees with at least 200 pixels (scaled to 640x480), plus the share of the image
    they cover, less penalties for views of which more than 5 % lies closer than 0.8 m (the
    Kinect's useful range starts at 0.5-0.8 m) and for views where one object covers more than
    30 % of the image. Its numerics avoid BLAS (:mod:`synthrgbd.portable`): the poses are written
    to the shipped scene files, which are byte-pinned across CPUs.

The two policies keep their own draws in their own order, so a seed gives the same poses as before
they shared this module.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any, ClassVar

import numpy as np

from ..camera import Camera, Intrinsics, pose_from_angles, scaled_min_area
from ..config import Config, Instance, Interval, Pair
from ..errors import InputError
from ..portable import dot_last, matmul, norm_last, transform_points
from .model import Cuboid, Scene, SceneObject

MIN_VISIBLE_PX = 200  # at 640x480: the placement rule (the shipped scenes' cameras)


@dataclass(frozen=True)
class ViewpointConfig(Config):
    """Parameters of the visibility policy (angles in degrees, lengths in metres)."""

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


# ---- geometry and clearance (both policies' rules) ----------------------------------------------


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


def world_bounds(obj: SceneObject) -> np.ndarray:
    """(2, 3) world bounds of an object's vertices, computed without BLAS (synthrgbd.portable):
    camera targets come from them and camera poses are written to the scene file."""
    s = obj.shape
    if isinstance(s, Cuboid):
        signs = np.array(
            [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64
        )
        v = matmul(signs * (np.asarray(s.size, dtype=np.float64) / 2.0), np.asarray(s.rotation).T) + s.center
    else:
        v = np.asarray(s.mesh.vertices, dtype=np.float64)
        if s.scale != 1.0:
            v = v * s.scale
        v = transform_points(v, s.transform)
    return np.stack([v.min(axis=0), v.max(axis=0)])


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


def near_any(p: np.ndarray, rects: np.ndarray, dist: float) -> bool:
    """Whether point p lies inside, or within ``dist`` of, any of the convex quadrilaterals (F, 4, 2)."""
    if len(rects) == 0:
        return False
    a, b = rects, np.roll(rects, -1, axis=1)
    e, ap = b - a, p - a
    t = np.clip(dot_last(ap, e) / np.maximum(dot_last(e, e), 1e-12), 0.0, 1.0)
    d = norm_last(ap - t[..., None] * e).min(axis=1)
    cross = e[..., 0] * ap[..., 1] - e[..., 1] * ap[..., 0]
    inside = (cross >= 0).all(axis=1) | (cross <= 0).all(axis=1)  # either winding
    return bool((inside | (d < dist)).any())


# the placement rule's wall check: a small ring of radius 0.3 m round the candidate must be inside
_RING = 0.3 * np.array([[1, 0], [-1, 0], [0, 1], [0, -1], [0.7, 0.7], [-0.7, -0.7], [0.7, -0.7], [-0.7, 0.7]])


# ---- the sampler ---------------------------------------------------------------------------------


class ViewpointSampler:
    """Proposes, checks and scores camera poses in one scene.

    Parameters
    ----------
    scene : Scene
    intrinsics : Intrinsics
    policy : ViewpointConfig, VisibilityPolicy or PlacementPolicy
        How poses are proposed and scored. A ``ViewpointConfig`` means ``VisibilityPolicy(config,
        renderer)``.
    renderer : object with ``render(scene, camera) -> Frame``, optional
        The visibility policy's renderer (when ``policy`` is a config).
    """

    def __init__(self, scene: Scene, intrinsics: Intrinsics, policy: Any, renderer: Any = None) -> None:
        if isinstance(policy, ViewpointConfig):
            policy = VisibilityPolicy(policy, renderer)
        if not isinstance(policy, (VisibilityPolicy, PlacementPolicy)):
            raise InputError(
                f"ViewpointSampler: policy: expected a ViewpointConfig, VisibilityPolicy or PlacementPolicy, "
                f"got {type(policy).__name__}"
            )
        self.scene, self.intrinsics, self.policy = scene, intrinsics, policy
        self.config = getattr(policy, "config", None)
        policy.bind(self)

    @cached_property
    def boxes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every object's oriented box (:func:`object_boxes`)."""
        return object_boxes(self.scene)

    @property
    def min_pixels(self) -> float:
        """Visible pixels an instance needs to count (the policy's rule at this image size)."""
        return self.policy.min_pixels

    @property
    def min_instances(self) -> int:
        """Visible instances a view needs (0: the policy ranks views instead)."""
        return self.policy.min_instances

    def position_ok(self, p: np.ndarray) -> bool:
        """Whether a camera at ``p`` keeps the policy's clearance."""
        return self.policy.position_ok(p, self.policy.clearances[0])

    def sample(self, rng: np.random.Generator) -> tuple[Camera, Any, int] | None:
        """The first accepted view: (camera, what the score saw, tries used), or None after ``max_tries``.

        Under the visibility policy, what the score saw is the rendered frame, so it need not be
        rendered again."""
        policy = self.policy
        for k in range(1, policy.max_tries + 1):
            cam = policy.propose(rng, policy.clearances[0])
            if cam is None:
                continue
            score, seen = policy.score(cam)
            if policy.accepts(score):
                return cam, seen, k
        return None

    def best(
        self, rng: np.random.Generator, n_cameras: int = 1, spacing: float = 1.0
    ) -> list[tuple[Camera, float]]:
        """The ``n_cameras`` best-scoring cameras, ``spacing`` metres apart where the candidates allow.

        Each clearance of the policy, in turn, gives up to ``n_candidates`` candidates (at most four
        proposals each) until there are ``n_cameras``; all of them are scored.

        Returns
        -------
        list of (Camera, score), best first
        """
        policy = self.policy
        cands: list[Camera] = []
        # crowded rooms: relax the distance kept from furniture until there is room for the cameras
        for clearance in policy.clearances:
            if len(cands) >= n_cameras:
                break
            found = 0
            for _ in range(policy.n_candidates * 4):
                if found >= policy.n_candidates:
                    break
                cam = policy.propose(rng, clearance)
                if cam is not None:
                    cands.append(cam)
                    found += 1
        scored = [(policy.score(cam)[0], cam) for cam in cands]
        if not scored:
            raise InputError(f"viewpoints: scene {self.scene.id!r}: no free place for a camera in the room")
        order = sorted(range(len(scored)), key=lambda i: -scored[i][0])
        chosen: list[int] = []
        for i in order:
            if len(chosen) >= n_cameras:
                break
            pi = scored[i][1].position[:2]
            if all(norm_last(pi - scored[j][1].position[:2]) >= spacing for j in chosen):
                chosen.append(i)
        for i in order:  # fewer well-separated candidates than asked: take the next best
            if len(chosen) >= n_cameras:
                break
            if i not in chosen:
                chosen.append(i)
        return [(scored[i][1], scored[i][0]) for i in chosen]


# ---- policies ------------------------------------------------------------------------------------


class VisibilityPolicy:
    """generate's rule: hand-held Kinect poses whose rendered view shows enough labelled objects.

    Parameters
    ----------
    config : ViewpointConfig
    renderer : object with ``render(scene, camera) -> Frame``
    """

    name: ClassVar[str] = "visibility"

    def __init__(self, config: ViewpointConfig, renderer: Any) -> None:
        if renderer is None:
            raise InputError("VisibilityPolicy: renderer: expected a renderer to check what a view shows")
        self.config, self.renderer = config, renderer
        self.clearances = (config.clearance,)
        self.max_tries = self.n_candidates = config.max_tries

    def bind(self, sampler: ViewpointSampler) -> None:
        scene, config = sampler.scene, self.config
        self.sampler, self.scene, self.intrinsics = sampler, scene, sampler.intrinsics
        self.boxes = sampler.boxes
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
        self.min_pixels = scaled_min_area(sampler.intrinsics.shape, config.min_pixels)
        # a scene with fewer labelled objects than the rule asks for (an imported image with 2 boxes)
        # can at best show them all
        self.min_instances = min(config.min_instances, sum(o.category is not None for o in scene.objects))

    def position_ok(self, p: np.ndarray, clearance: float) -> bool:
        """Inside the room, ``clearance`` from walls, ceiling, floor and every box's footprint."""
        if not _point_in_polygon(p[:2], self.poly):
            return False
        room = self.scene.room
        if room is not None:
            if room.walls and _distance_to_edges(p[:2], self.poly) < clearance:
                return False
            if room.ceiling and p[2] > room.height - clearance:
                return False
        if p[2] < clearance:
            return False
        if len(self.boxes[0]) and _footprint_distance(p, *self.boxes).min() < clearance:
            return False
        return True

    def propose(self, rng: np.random.Generator, clearance: float) -> Camera | None:
        """One candidate, or None when its position breaks the clearance (no angle is drawn then)."""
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
            return Camera(self.intrinsics, pose) if self.position_ok(p, clearance) else None
        lo, hi = self.poly.min(axis=0), self.poly.max(axis=0)
        p = np.array([rng.uniform(lo[0], hi[0]), rng.uniform(lo[1], hi[1]), rng.uniform(*cfg.height)])
        if not self.position_ok(p, clearance):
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
        pose = pose_from_angles(p, yaw, rng.uniform(*cfg.pitch_deg), rng.uniform(*cfg.roll_deg))
        return Camera(self.intrinsics, pose)

    def visible_instances(self, frame: Any) -> int:
        """Detection instances of ``frame`` with at least ``min_pixels`` visible pixels."""
        counts = np.bincount(frame.instance.ravel(), minlength=len(frame.instances) + 1)
        return sum(
            1
            for info in frame.instances
            if info.category is not None and counts[info.instance_id] >= self.min_pixels
        )

    def score(self, cam: Camera) -> tuple[float, Any]:
        """(visible detection instances, the rendered frame)."""
        frame = self.renderer.render(self.scene, cam)
        return self.visible_instances(frame), frame

    def accepts(self, score: float) -> bool:
        return score >= self.min_instances


class PlacementPolicy:
    """random_room's rule: Kinect-like cameras scored by a quarter-resolution ray cast.

    Parameters
    ----------
    footprints : list of (4, 2) arrays, optional
        Floor footprints to keep clear of; by default every object's axis-aligned box from above.
    n_candidates : int
        Candidates drawn per clearance (0.45, 0.3, then 0.15 m).
    """

    name: ClassVar[str] = "placement"
    clearances: ClassVar[tuple[float, ...]] = (0.45, 0.3, 0.15)

    def __init__(self, footprints: list[np.ndarray] | None = None, n_candidates: int = 48) -> None:
        if int(n_candidates) < 1:
            raise InputError(f"PlacementPolicy: n_candidates: expected an integer >= 1, got {n_candidates!r}")
        self.footprints, self.n_candidates = footprints, int(n_candidates)
        self.max_tries = self.n_candidates * 4
        self.min_instances = 0

    def bind(self, sampler: ViewpointSampler) -> None:
        from matplotlib.path import Path as _MplPath

        from .geometry import scene_geometry

        scene, K = sampler.scene, sampler.intrinsics
        if scene.room is None:
            raise InputError(f"viewpoints: scene {scene.id!r}: room: expected a room to place cameras in")
        self.K = K
        floor = np.asarray(scene.room.floor, dtype=np.float64)
        footprints = self.footprints
        if footprints is None:
            footprints = []
            for obj in scene.objects:
                lo, hi = world_bounds(obj)
                footprints.append(np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]]))
        self.polygon = _MplPath(floor)
        self.rects = np.asarray(footprints, dtype=np.float64).reshape(-1, 4, 2)
        self.geo = scene_geometry(scene)
        # one tracer path: the raycast renderer's Embree 4 packet tracer (a primitive below this
        # layer), whose ISA $SYNTHRGBD_EMBREE_ISA can cap, so tests/test_portability.py regenerates
        # the shipped scenes under Embree's SSE kernels as well. Imported here: numba loads slowly
        from ..embree_packets import PacketScene, device_config

        self.tracer = PacketScene(self.geo.triangles, config=device_config())
        self.det = np.array([False] + [i.category is not None for i in self.geo.instances])
        self.is_obj = np.array([False] + [i.kind == "object" for i in self.geo.instances])
        small = K.scaled(max(K.width // 4, 1), max(K.height // 4, 1))
        self.min_pixels = MIN_VISIBLE_PX * small.width * small.height / (K.width * K.height)
        self.rays = small.rays().reshape(-1, 3)
        centres = (
            np.array([world_bounds(obj).mean(axis=0) for obj in scene.objects])
            if scene.objects
            else floor.mean(axis=0)[None].repeat(1, 0)
        )
        if centres.shape[1] == 2:
            centres = np.column_stack([centres, np.full(len(centres), 0.5)])
        self.centres = centres
        self.lo, self.hi = floor.min(axis=0), floor.max(axis=0)

    def position_ok(self, p: np.ndarray, clearance: float) -> bool:
        """0.3 m from the walls (a ring round ``p`` inside) and ``clearance`` from every footprint."""
        xy = np.asarray(p, dtype=np.float64)[:2]
        inside = bool(self.polygon.contains_points(xy + _RING).all())
        return inside and not near_any(xy, self.rects, clearance)

    def propose(self, rng: np.random.Generator, clearance: float) -> Camera | None:
        """One candidate, or None when its position breaks the clearance (no height or angle drawn)."""
        xy = rng.uniform(self.lo, self.hi)
        if not self.position_ok(xy, clearance):
            return None
        z = rng.uniform(1.0, 1.6)
        centres = self.centres
        target = centres[int(rng.integers(len(centres)))] * 0.5 + centres.mean(axis=0) * 0.5
        delta = target - [xy[0], xy[1], z]
        yaw = math.degrees(math.atan2(delta[1], delta[0])) + rng.normal(0.0, 10.0)
        pitch = math.degrees(math.atan2(delta[2], math.hypot(delta[0], delta[1])))
        pitch = float(np.clip(pitch + rng.normal(0.0, 4.0), -30.0, -5.0))
        roll = rng.normal(0.0, 1.5)
        return Camera(self.K, pose_from_angles([xy[0], xy[1], z], yaw, pitch, roll))

    def score(self, cam: Camera) -> tuple[float, None]:
        from ..embree_packets import trace_rays

        rays = self.rays
        R, t = cam.pose[:3, :3], cam.pose[:3, 3]
        dirs = matmul(rays, R.T)
        origins = np.ascontiguousarray(np.broadcast_to(t, dirs.shape), dtype=np.float32)
        prim, tfar = trace_rays(self.tracer, origins, dirs, coherent=True)
        hit = prim >= 0
        inst = np.zeros(len(rays), dtype=np.int64)
        inst[hit] = self.geo.face_instance[prim[hit]]
        # the rays have camera z = 1, so the ray parameter is the z-depth
        depth = np.where(hit, tfar, 0.0)
        counts = np.bincount(inst, minlength=len(self.det))
        visible = int(np.count_nonzero((counts >= self.min_pixels) & self.det))
        cover = float(counts[self.is_obj].sum()) / len(rays)
        near = float(np.count_nonzero((depth > 0) & (depth < 0.8))) / len(rays)
        # one object filling the view (standing over the bed) hides the rest of the room
        dominant = float(counts[self.is_obj].max(initial=0)) / len(rays)
        return visible + cover - 10.0 * max(near - 0.05, 0.0) - 10.0 * max(dominant - 0.3, 0.0), None

    def accepts(self, score: float) -> bool:
        return True


def kinect_viewpoints(
    scene: Scene,
    rng: np.random.Generator,
    n_cameras: int = 1,
    intrinsics: Intrinsics | None = None,
    *,
    footprints: list[np.ndarray] | None = None,
    n_candidates: int = 48,
) -> list[tuple[Camera, float]]:
    """Kinect-like cameras for a furnished room, best first (:class:`PlacementPolicy`).

    Parameters
    ----------
    scene : Scene
        A scene with a room (its floor polygon bounds the candidates' positions).
    rng : numpy.random.Generator
    n_cameras : int
        How many to return; later ones keep 1 m from earlier ones where the candidates allow.
    intrinsics : Intrinsics, optional
        NYUD2 colour camera by default.
    footprints : list of (4, 2) arrays, optional
        Floor footprints to keep clear of; by default every object's axis-aligned box from above.
    n_candidates : int
        Candidates drawn per clearance.

    Returns
    -------
    list of (Camera, score)
    """
    policy = PlacementPolicy(footprints, n_candidates)
    return ViewpointSampler(scene, intrinsics or Intrinsics(), policy).best(rng, n_cameras)


__all__ = [
    "MIN_VISIBLE_PX", "PlacementPolicy", "ViewpointConfig", "ViewpointSampler", "VisibilityPolicy",
    "kinect_viewpoints", "near_any", "object_boxes", "world_bounds",
]
