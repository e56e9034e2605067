"""Procedural rooms: a rectangular or L-shaped room furnished with parametric furniture, plus
Kinect-like cameras.

:func:`random_room` draws everything from ``numpy.random.default_rng(seed)``: the same seed gives the
same scene. Objects either stand on the floor (against a wall where they belong: beds, dressers,
counters, doors, ...) or rest on a support where they belong (lamps on night-stands, tables, desks or
dressers; monitors on desks; televisions on dressers, tables or counters; pillows on beds and
sofas). Footprints are oriented rectangles kept apart by a clearance, inside the room polygon; an
object on a support lies inside the support's free top surface (see
:func:`synthrgbd.scene.furniture.support_surface`), so no two objects interpenetrate. The floor
0.9 m in front of a door is kept free.

Cameras stand 1.0-1.6 m above the floor, away from furniture, looking slightly down (pitch -5 to
-30 degrees) towards the furniture; the candidate that sees the most detection-class instances
(ray cast at a quarter of the resolution) wins.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh

from ..camera import Intrinsics
from ..errors import InputError
from ..portable import dot_last, matmul, norm_last
from .furniture import make_furniture, size_range, styles, support_surface
from .model import Cuboid, MeshShape, Room, Scene, SceneObject, yaw_matrix

# random_room's cameras come from the one viewpoint sampler (its placement policy)
from .viewpoints import kinect_viewpoints
from .viewpoints import near_any as _near_any

ROOM_KINDS: tuple[str, ...] = ("bedroom", "living_room", "office", "kitchen", "bathroom", "classroom")

# core: placed first (in order, as many as n_objects allows); extra: weights for the rest.
_KINDS: dict[str, dict] = {
    "bedroom": {
        "area": (10.0, 18.0),
        "n": (7, 16),
        "core": ["bed", "pillow", "night-stand", "lamp", "pillow", "dresser", "door"],
        "extra": {
            "night-stand": 1.0,
            "lamp": 1.0,
            "chair": 1.0,
            "box": 0.8,
            "garbage-bin": 0.7,
            "bookshelf": 0.7,
            "desk": 0.5,
            "television": 0.7,
            "pillow": 0.7,
            "monitor": 0.3,
        },
        "styles": {"table": ("pedestal",), "lamp": ("table",)},
    },
    "living_room": {
        "area": (14.0, 26.0),
        "n": (7, 18),
        "core": ["sofa", "pillow", "table", "television", "dresser", "lamp", "chair"],
        "extra": {
            "chair": 1.5,
            "bookshelf": 1.0,
            "table": 0.7,
            "box": 0.6,
            "pillow": 1.0,
            "garbage-bin": 0.4,
            "door": 0.4,
            "lamp": 1.0,
            "sofa": 0.4,
        },
        "styles": {"table": ("coffee", "pedestal"), "chair": ("armchair", "four_leg")},
    },
    "office": {
        "area": (10.0, 22.0),
        "n": (6, 20),
        "core": ["desk", "chair", "monitor", "bookshelf", "garbage-bin", "box"],
        "extra": {
            "desk": 1.0,
            "chair": 1.5,
            "monitor": 1.0,
            "box": 0.8,
            "garbage-bin": 0.5,
            "lamp": 0.5,
            "table": 0.5,
            "door": 0.4,
            "bookshelf": 0.7,
        },
        "styles": {"chair": ("office", "four_leg"), "desk": ("four_leg", "pedestal", "panel")},
    },
    "kitchen": {
        "area": (9.0, 18.0),
        "n": (6, 16),
        "core": ["counter", "sink", "table", "chair", "chair", "garbage-bin"],
        "extra": {
            "chair": 1.5,
            "counter": 0.8,
            "garbage-bin": 0.4,
            "box": 1.0,
            "door": 0.4,
            "television": 0.3,
            "lamp": 0.3,
            "table": 0.3,
        },
        "styles": {"table": ("four_leg", "pedestal"), "sink": ("vanity",), "chair": ("four_leg",)},
    },
    "bathroom": {
        "area": (5.0, 9.0),
        "n": (5, 9),
        "core": ["toilet", "sink", "bathtub", "garbage-bin", "door"],
        "extra": {"box": 1.0, "garbage-bin": 0.3, "counter": 0.5, "sink": 0.5, "lamp": 0.3, "toilet": 0.2},
        "styles": {"counter": ("cabinet",), "lamp": ("table",)},
    },
    "classroom": {
        "area": (25.0, 45.0),
        "n": (10, 25),
        "core": ["desk", "chair", "table", "chair", "chair", "bookshelf", "door"],
        "extra": {
            "chair": 3.0,
            "table": 1.5,
            "desk": 1.2,
            "bookshelf": 0.5,
            "monitor": 0.4,
            "garbage-bin": 0.4,
            "box": 0.5,
            "television": 0.2,
        },
        "styles": {"chair": ("four_leg",), "table": ("four_leg",), "desk": ("four_leg", "panel")},
    },
}

_WALL_CLASSES = {
    "bed",
    "bookshelf",
    "dresser",
    "counter",
    "toilet",
    "bathtub",
    "sink",
    "door",
    "desk",
    "sofa",
    "night-stand",
    "television",
}
_SUPPORTS = {
    "lamp": ("night-stand", "table", "desk", "dresser"),
    "monitor": ("desk", "table"),
    "television": ("dresser", "table", "counter"),
    "pillow": ("bed", "sofa"),
    "box": ("table", "desk", "dresser"),
}
_ALWAYS_SUPPORTED = {"monitor", "pillow"}  # never on the floor
# placement order: wall furniture, then the rest of the floor, then what stands on supports
_ORDER = [
    "bed",
    "counter",
    "bathtub",
    "sofa",
    "bookshelf",
    "dresser",
    "desk",
    "toilet",
    "sink",
    "door",
    "night-stand",
    "table",
    "chair",
    "garbage-bin",
    "monitor",
    "television",
    "pillow",
    "lamp",
    "box",
]
_FILLERS = ("box", "garbage-bin", "chair")
_CAPS = {
    "bed": 2,
    "bathtub": 1,
    "toilet": 2,
    "door": 2,
    "sofa": 3,
    "counter": 4,
    "sink": 3,
    "dresser": 3,
    "pillow": 4,
    "night-stand": 3,
}
_CLEARANCE = 0.05  # between floor footprints (m)
_DOOR_SWING = 0.9  # free floor in front of a door (m)
_WALL_GAP = 0.01  # between a wall and the back of what stands against it (m)
_DOOR_GAP = 0.008  # a door stands closer, yet clear of the 5 mm margin that every footprint keeps


@dataclass
class _Placed:
    id: str
    cls: str
    style: str
    mesh: trimesh.Trimesh
    size: np.ndarray
    x: float
    y: float
    yaw: float
    z: float = 0.0
    support: str | None = None
    cuboid: bool = False

    def corners(self, margin: float = 0.0) -> np.ndarray:
        return _rect(self.x, self.y, self.size[0] / 2 + margin, self.size[1] / 2 + margin, self.yaw)

    def keep_out(self, margin: float = 0.0) -> np.ndarray:
        """The footprint other floor objects must stay out of: a door's reaches 0.9 m in front of it,
        so that nothing blocks it."""
        if self.cls != "door":
            return self.corners(margin)
        R = yaw_matrix(self.yaw)[:2, :2]
        cx, cy = matmul(R, [0.0, _DOOR_SWING / 2]) + [self.x, self.y]
        return _rect(cx, cy, self.size[0] / 2 + margin, self.size[1] / 2 + _DOOR_SWING / 2 + margin, self.yaw)

    def top(self) -> dict | None:
        """The free top surface in the local frame, or None."""
        s = support_surface(self.mesh)
        if not self.cuboid or s is None:
            return s
        # a cuboid's top is its whole lid, at the model's full height: a surface to rest on only where
        # the model's own top is that high (a table, not a bed with a headboard or a sofa with a back)
        w, d, h = self.size
        return {"rect": [-w / 2, w / 2, -d / 2, d / 2], "z": float(h)} if s["z"] >= h - 1e-6 else None


def _rect(x: float, y: float, a: float, b: float, yaw_deg: float) -> np.ndarray:
    """(4, 2) corners of a rectangle with half-sides a (local x) and b (local y)."""
    R = yaw_matrix(yaw_deg)[:2, :2]
    return matmul(np.array([[-a, -b], [a, -b], [a, b], [-a, b]]), R.T) + [x, y]


def _rects_overlap(c1: np.ndarray, c2: np.ndarray) -> bool:
    """Separating-axis test for two convex quadrilaterals (touching counts as apart)."""
    for c in (c1, c2):
        for k in range(4):
            e = c[(k + 1) % 4] - c[k]
            axis = np.array([-e[1], e[0]])
            p1, p2 = dot_last(c1, axis), dot_last(c2, axis)
            if p1.max() <= p2.min() + 1e-12 or p2.max() <= p1.min() + 1e-12:
                return False
    return True


def random_room(
    seed: int,
    n_objects: int | None = None,
    *,
    kind: str | None = None,
    n_cameras: int = 1,
    cuboid_fraction: float = 0.25,
    intrinsics: Intrinsics | None = None,
    scene_id: str | None = None,
    shape: str | None = None,
) -> Scene:
    """A furnished room (a rectangle or an L) with Kinect-like cameras.

    Parameters
    ----------
    seed : int
        Seed of the only random generator used; the same seed (and arguments) gives the same scene.
    n_objects : int, optional
        Number of objects, 1 to 40; when None, drawn from the kind's range (within 5..25).
    kind : str, optional
        One of :data:`ROOM_KINDS`; drawn when None. It sets the room size and the class mix.
    n_cameras : int
        Number of cameras stored in the scene (1 to 8), the best-scoring of the candidates.
    cuboid_fraction : float
        Share of objects built as :class:`Cuboid` instead of a mesh (0..1). With two or more objects
        the scene always holds at least one of each.
    intrinsics : Intrinsics, optional
        The cameras' intrinsics; the NYUD2 colour camera by default.
    scene_id : str, optional
        The scene id; ``f"{kind}_{seed}"`` by default.
    shape : {"rect", "L"}, optional
        The floor plan: a rectangle, or a rectangle with one corner cut away (25-45 % of each side).
        Drawn when None: an L for a third of the rooms of 12 m^2 or more.

    Returns
    -------
    Scene
        Mesh objects are in-memory :class:`MeshShape` (``path`` None) in their model's local frame
        with a rigid ``transform``; ``metadata`` records the generator, seed, kind, floor plan
        (``shape``), per object the style and the id of its support (None = the floor), the
        ``[asked, placed]`` class pairs of objects that did not fit and were replaced by a filler
        (box, garbage-bin or chair), and the cameras' viewpoint scores.

    Raises
    ------
    InputError
        For an invalid argument.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"random_room: seed: expected a non-negative integer, got {seed!r}")
    if n_objects is not None and (
        isinstance(n_objects, bool)
        or not isinstance(n_objects, (int, np.integer))
        or not 1 <= n_objects <= 40
    ):
        raise InputError(
            f"random_room: n_objects: expected an integer from 1 to 40 or None, got {n_objects!r}"
        )
    if kind is not None and kind not in _KINDS:
        raise InputError(
            f"random_room: kind: unknown room kind {kind!r}; expected one of {', '.join(ROOM_KINDS)}"
        )
    if isinstance(n_cameras, bool) or not isinstance(n_cameras, (int, np.integer)) or not 1 <= n_cameras <= 8:
        raise InputError(f"random_room: n_cameras: expected an integer from 1 to 8, got {n_cameras!r}")
    if not (isinstance(cuboid_fraction, (int, float)) and 0.0 <= cuboid_fraction <= 1.0):
        raise InputError(
            f"random_room: cuboid_fraction: expected a number in [0, 1], got {cuboid_fraction!r}"
        )
    if shape not in (None, "rect", "L"):
        raise InputError(f"random_room: shape: expected 'rect', 'L' or None, got {shape!r}")
    rng = np.random.default_rng(int(seed))
    if kind is None:
        kind = ROOM_KINDS[int(rng.integers(len(ROOM_KINDS)))]
    spec = _KINDS[kind]
    n = int(rng.integers(spec["n"][0], spec["n"][1] + 1)) if n_objects is None else int(n_objects)
    classes = _class_list(spec, n, rng)
    flags = rng.random(n) < cuboid_fraction
    if "pillow" in classes:  # a cuboid bed or sofa has no seat or mattress to rest pillows on
        beds = [i for i, c in enumerate(classes) if c in ("bed", "sofa")]
        if beds:
            flags[beds[0]] = False
    if n >= 2 and (flags.all() or not flags.any()):
        flags[int(rng.integers(n))] ^= True

    floor_area = sum(
        float(np.prod(size_range(c)[:2].mean(axis=1))) for c in classes if c not in _ALWAYS_SUPPORTED
    )
    area = max(rng.uniform(*spec["area"]), 2.8 * floor_area + 4.0)
    height = round(float(rng.uniform(2.5, 3.0)), 4)
    draw = rng.random()  # drawn either way, so that naming the plan changes nothing else
    if shape is None:
        shape = "L" if area >= 12.0 and draw < 1.0 / 3.0 else "rect"
    for _attempt in range(8):
        plan = _FloorPlan(_floor_polygon(area, rng.uniform(1.0, 1.6), shape, rng))
        placed = _furnish(classes, flags, spec, plan, height, rng)
        if placed is not None:
            break
        area *= 1.25
    else:  # pragma: no cover - the area grows until everything fits
        raise RuntimeError(f"random_room: could not place {n} objects (seed {seed})")

    objects = []
    for p in placed:
        if p.cuboid:
            geom = Cuboid(
                np.array([p.x, p.y, p.z + p.size[2] / 2]), p.size.copy(), yaw_matrix(p.yaw), float(p.yaw)
            )
        else:
            T = np.eye(4)
            T[:3, :3] = yaw_matrix(p.yaw)
            T[:3, 3] = [p.x, p.y, p.z]
            geom = MeshShape(p.mesh, None, T, 1.0)
        objects.append(SceneObject(p.id, p.cls, geom))
    room = Room(plan.poly.copy(), height)
    meta = {
        "generator": "synthrgbd.scene.rooms.random_room",
        "seed": int(seed),
        "kind": kind,
        "shape": shape,
        "objects": {p.id: {"style": p.style, "support": p.support} for p in placed},
        # [asked, placed] where an object did not fit and a small filler took its place
        "substituted": [[c, p.cls] for c, p in zip(classes, placed, strict=True) if c != p.cls],
    }
    scene = Scene(scene_id or f"{kind}_{int(seed)}", room, objects, metadata=meta)
    cams = kinect_viewpoints(
        scene,
        rng,
        n_cameras,
        intrinsics or Intrinsics(),
        footprints=[p.corners() for p in placed if p.support is None],
    )
    scene.cameras = [c for c, _ in cams]
    scene.camera_names = [f"kinect{i}" for i in range(len(cams))]
    scene.metadata["camera_scores"] = [round(float(s), 4) for _, s in cams]
    return scene


def _class_list(spec: dict, n: int, rng: np.random.Generator) -> list[str]:
    classes = list(spec["core"][:n])
    names = list(spec["extra"])
    w = np.array([spec["extra"][c] for c in names])
    while len(classes) < n:
        c = names[int(rng.choice(len(names), p=w / w.sum()))]
        if classes.count(c) < _CAPS.get(c, 99):
            classes.append(c)
        else:
            w = np.where(np.array(names) == c, 0.0, w)
            if w.sum() == 0:  # every extra is capped: boxes have no cap
                names, w = ["box"], np.ones(1)
    return classes


def _pick_style(cls: str, spec: dict, rng: np.random.Generator, floor: bool | None = None) -> str:
    allowed = list(spec["styles"].get(cls, styles(cls)))
    if cls == "lamp" and floor is not None:
        allowed = ["floor"] if floor else ["table"]
    return allowed[int(rng.integers(len(allowed)))]


def _floor_polygon(area: float, aspect: float, shape: str, rng: np.random.Generator) -> np.ndarray:
    """A counter-clockwise floor polygon of the given area (m^2), rounded to 0.1 mm."""
    W, D = math.sqrt(area * aspect), math.sqrt(area / aspect)
    if shape == "rect":
        return np.round(np.array([[0.0, 0.0], [W, 0.0], [W, D], [0.0, D]]), 4)
    fx, fy = rng.uniform(0.25, 0.45, size=2)
    k = 1.0 / math.sqrt(1.0 - fx * fy)  # keep the area once the corner is cut away
    W, D = W * k, D * k
    cw, cd = fx * W, fy * D
    poly = np.array([[0.0, 0.0], [W, 0.0], [W, D - cd], [W - cw, D - cd], [W - cw, D], [0.0, D]])
    corner = int(rng.integers(4))  # which corner is cut: mirror the plan, keeping it counter-clockwise
    if corner & 1:
        poly[:, 0] = W - poly[:, 0]
    if corner & 2:
        poly[:, 1] = D - poly[:, 1]
    if corner in (1, 2):
        poly = poly[::-1]
    return np.round(poly, 4)


class _FloorPlan:
    """A floor polygon with what placement asks of it: edges, inward normals, reflex corners."""

    def __init__(self, poly: np.ndarray) -> None:
        from matplotlib.path import Path as _MplPath

        self.poly = np.asarray(poly, dtype=np.float64)
        self.a = self.poly
        self.b = np.roll(self.poly, -1, axis=0)
        e = self.b - self.a
        self.length = norm_last(e)
        self.u = e / self.length[:, None]
        self.n = np.column_stack([-self.u[:, 1], self.u[:, 0]])  # left of each edge: the inside (CCW)
        prev = np.roll(e, 1, axis=0)
        turn = prev[:, 0] * e[:, 1] - prev[:, 1] * e[:, 0]
        self.reflex = self.poly[turn < 0]
        self.path = _MplPath(self.poly)
        self.lo, self.hi = self.poly.min(axis=0), self.poly.max(axis=0)

    def fits(self, corners: np.ndarray, margin: float) -> bool:
        """Whether a convex footprint lies inside, ``margin`` metres from every wall."""
        if not self.path.contains_points(corners).all():
            return False
        ap = corners[:, None, :] - self.a[None]  # (4, E, 2)
        t = np.clip(dot_last(ap, self.u[None]), 0.0, self.length)
        d = norm_last(ap - t[..., None] * self.u[None])
        if d.min() < margin:
            return False
        # a reflex corner of the wall must not poke into the footprint
        return not any(_near_any(r, corners[None], margin) for r in self.reflex)


def _furnish(classes, flags, spec, plan, H, rng) -> list[_Placed] | None:
    """Place every object, or return None when the room is too small for them."""
    order = sorted(range(len(classes)), key=lambda i: (_ORDER.index(classes[i]), i))
    placed: dict[int, _Placed] = {}
    counts: dict[str, int] = {}
    for i in order:
        cls = classes[i]
        p = None
        fillers = [_FILLERS[k] for k in rng.permutation(len(_FILLERS))]
        for candidate in (cls, *fillers):
            counts[candidate] = counts.get(candidate, 0) + 1
            oid = f"{candidate.replace('-', '_')}{counts[candidate]}"
            p = _place_one(oid, candidate, bool(flags[i]), spec, list(placed.values()), plan, H, rng)
            if p is not None:
                break
            counts[candidate] -= 1
        if p is None:
            return None
        placed[i] = p
    return [placed[i] for i in range(len(classes))]


def _place_one(oid, cls, cuboid, spec, placed, plan, H, rng) -> _Placed | None:
    supports = [q for q in placed if q.cls in _SUPPORTS.get(cls, ()) and q.top() is not None]
    on_support = (
        cls in _ALWAYS_SUPPORTED
        or (bool(supports) and cls in ("lamp", "television") and rng.random() < 0.85)
        or (bool(supports) and cls == "box" and rng.random() < 0.3)
    )
    if on_support:
        p = _on_support(oid, cls, cuboid, spec, placed, supports, H, rng)
        if p is not None or cls in _ALWAYS_SUPPORTED:
            return p
    style = _pick_style(cls, spec, rng, floor=True)
    mesh = make_furniture(cls, rng, style=style)
    size = np.array(mesh.metadata["size"])
    floor = [q for q in placed if q.support is None]
    for _try in range(60):
        pose = _floor_pose(cls, size, floor, plan, rng)
        if pose is None:
            continue
        p = _Placed(oid, cls, style, mesh, size, *pose, cuboid=cuboid)
        if not plan.fits(p.corners(), 0.005):
            continue
        cm = p.keep_out(_CLEARANCE / 2)
        if any(_rects_overlap(cm, q.keep_out(_CLEARANCE / 2)) for q in floor):
            continue
        return p
    return None


def _floor_pose(cls, size, floor, plan, rng) -> tuple[float, float, float] | None:
    w, d = size[0], size[1]
    partner = None
    if cls == "night-stand":  # mostly beside a bed; else (both sides taken) against any wall
        partner = [q for q in floor if q.cls == "bed"] if rng.random() < 0.75 else []
    elif cls == "chair":
        partner = [q for q in floor if q.cls in ("desk", "table")] if rng.random() < 0.8 else []
    if partner:
        q = partner[int(rng.integers(len(partner)))]
        R = yaw_matrix(q.yaw)[:2, :2]
        if cls == "night-stand":  # beside the bed, against the same wall
            side = 1 if rng.random() < 0.5 else -1
            local = np.array(
                [
                    side * (q.size[0] / 2 + w / 2 + rng.uniform(0.03, 0.12)),
                    -q.size[1] / 2 + d / 2 + rng.uniform(0.0, 0.02),
                ]
            )
            yaw = q.yaw
        else:  # at a side of the desk or table, facing it
            side = 0 if q.cls == "desk" else int(rng.integers(4))
            gap = rng.uniform(0.06, 0.25)
            slide = rng.uniform(-0.35, 0.35)
            if side in (0, 2):
                sgn = 1 if side == 0 else -1
                local = np.array([slide * max(q.size[0] - w, 0.0), sgn * (q.size[1] / 2 + d / 2 + gap)])
                yaw = q.yaw + (180.0 if side == 0 else 0.0)
            else:
                sgn = 1 if side == 1 else -1
                local = np.array([sgn * (q.size[0] / 2 + d / 2 + gap), slide * max(q.size[1] - w, 0.0)])
                yaw = q.yaw + (90.0 if side == 1 else -90.0)
            yaw += rng.normal(0.0, 8.0)
        xy = matmul(R, local) + [q.x, q.y]
        return float(xy[0]), float(xy[1]), float(yaw % 360.0)
    if cls in _WALL_CLASSES:
        wall = int(rng.integers(len(plan.poly)))
        length = plan.length[wall]
        if length < w + 0.02:
            return None
        s = rng.uniform(w / 2 + 0.01, length - w / 2 - 0.01)
        off = d / 2 + (_DOOR_GAP if cls == "door" else _WALL_GAP)
        n = plan.n[wall]
        x, y = plan.a[wall] + s * plan.u[wall] + off * n
        yaw = math.degrees(math.atan2(n[1], n[0])) - 90.0  # the model's front (+y) along the inward normal
        return float(x), float(y), float(yaw % 360.0)
    x, y = rng.uniform(plan.lo, plan.hi)
    if cls in ("table", "desk", "bookshelf", "dresser"):
        yaw = 90.0 * int(rng.integers(4)) + rng.normal(0.0, 4.0)
    else:
        yaw = rng.uniform(0.0, 360.0)
    return float(x), float(y), float(yaw % 360.0)


def _on_support(oid, cls, cuboid, spec, placed, supports, H, rng) -> _Placed | None:
    if not supports:
        return None
    style = _pick_style(cls, spec, rng, floor=False)
    mesh = make_furniture(cls, rng, style=style)
    size = np.array(mesh.metadata["size"])
    for _try in range(40):
        q = supports[int(rng.integers(len(supports)))]
        top = q.top()
        x0, x1, y0, y1 = top["rect"]
        w, d = size[0], size[1]
        lx = rng.uniform(x0, x1)
        if cls == "pillow":  # side by side at the head of the bed / against the back of the sofa
            dyaw = rng.normal(0.0, 4.0)
            row = 0 if _try < 25 else 1  # the head row full: a second row in front of it
            ly = y0 + d / 2 + rng.uniform(0.02, 0.06) + row * (d + 0.05)
            slots = max(int((x1 - x0) // (w + 0.04)), 1)
            lx = x0 + (x1 - x0) * (int(rng.integers(slots)) + 0.5) / slots + rng.uniform(-0.02, 0.02)
        elif cls in ("monitor", "television"):  # towards the back, screen to the front
            dyaw = rng.normal(0.0, 10.0)
            ly = y0 + max(w, d) / 2 + rng.uniform(0.0, 0.15)
        else:
            dyaw = rng.uniform(0.0, 360.0)
            ly = rng.uniform(y0, y1)
        R = yaw_matrix(q.yaw)[:2, :2]
        xy = matmul(R, [lx, ly]) + [q.x, q.y]
        p = _Placed(
            oid,
            cls,
            style,
            mesh,
            size,
            float(xy[0]),
            float(xy[1]),
            float((q.yaw + dyaw) % 360.0),
            z=q.z + top["z"],
            support=q.id,
            cuboid=cuboid,
        )
        if p.z + size[2] > H - 0.05:
            continue
        local = matmul(p.corners() - [q.x, q.y], R)  # into the support's frame
        m = 0.005
        if (
            local[:, 0].min() < x0 + m
            or local[:, 0].max() > x1 - m
            or local[:, 1].min() < y0 + m
            or local[:, 1].max() > y1 - m
        ):
            continue
        if any(o.support == q.id and _rects_overlap(p.corners(0.01), o.corners(0.01)) for o in placed):
            continue
        return p
    return None


__all__ = ["ROOM_KINDS", "kinect_viewpoints", "random_room"]
