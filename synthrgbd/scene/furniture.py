"""Parametric furniture: seeded, low-polygon trimesh models of the paper's 19 detection classes.

Every model is assembled from closed primitives (boxes, cylinders, frusta, ellipsoids), so each
part is watertight and the union is watertight as a triangle set. The local frame of a model:

* metres; the base rests on z = 0 and the model is centred on x = y = 0;
* ``size = (width, depth, height)`` are the exact extents along local x, y and z;
* the front (seat of a chair, drawers of a dresser, screen of a monitor, foot end of a bed) faces
  **+y**; the back (the side that goes against a wall) is at -y.

Models whose top carries other objects (tables, desks, beds, sofas, ...) record that surface in
``mesh.metadata["support"]`` as ``{"rect": [x0, x1, y0, y1], "z": z}`` in the local frame: the region
that is free of other parts of the model (a bed's mattress between headboard and footboard, a
sofa's seat between the arms).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import trimesh

from ..classes import DETECTION_CLASSES, canonical_name
from ..errors import InputError
from ..portable import matmul

FURNITURE_CLASSES: tuple[str, ...] = DETECTION_CLASSES

# (width, depth, height) ranges in metres per class and style, from typical catalogue sizes.
# A style whose entry has "round" draws width == depth.
_Range = tuple[tuple[float, float], tuple[float, float], tuple[float, float]]
_SPECS: dict[str, dict[str, _Range]] = {
    "bathtub": {
        "built_in": ((1.50, 1.80), (0.70, 0.85), (0.45, 0.60)),
        "clawfoot": ((1.40, 1.70), (0.70, 0.80), (0.55, 0.70)),
    },
    "bed": {
        "headboard": ((0.95, 1.90), (1.95, 2.20), (0.90, 1.20)),
        "plain": ((0.95, 1.90), (1.95, 2.15), (0.45, 0.60)),
        "footboard": ((0.95, 1.90), (1.95, 2.20), (0.90, 1.20)),
    },
    "bookshelf": {
        "open": ((0.60, 1.20), (0.25, 0.40), (0.90, 2.10)),
        "cabinet": ((0.70, 1.20), (0.30, 0.45), (1.50, 2.10)),
        "low": ((0.80, 1.60), (0.28, 0.40), (0.60, 0.95)),
    },
    "box": {
        "closed": ((0.20, 0.70), (0.20, 0.60), (0.15, 0.60)),
        "open": ((0.25, 0.70), (0.20, 0.60), (0.15, 0.50)),
    },
    "chair": {
        "four_leg": ((0.40, 0.52), (0.42, 0.55), (0.78, 0.98)),
        "armchair": ((0.60, 0.85), (0.60, 0.85), (0.75, 0.95)),
        "office": ((0.55, 0.68), (0.55, 0.68), (0.85, 1.15)),
    },
    "counter": {
        "cabinet": ((1.20, 3.00), (0.58, 0.70), (0.86, 0.95)),
        "bar": ((1.20, 2.40), (0.45, 0.65), (0.90, 1.10)),
    },
    "desk": {
        "four_leg": ((1.00, 1.60), (0.60, 0.80), (0.72, 0.78)),
        "pedestal": ((1.10, 1.60), (0.60, 0.80), (0.72, 0.78)),
        "panel": ((1.00, 1.60), (0.60, 0.80), (0.72, 0.78)),
    },
    "door": {
        "slab": ((0.75, 0.95), (0.05, 0.09), (1.95, 2.10)),
        "framed": ((0.85, 1.10), (0.07, 0.12), (2.00, 2.20)),
    },
    "dresser": {
        "legs": ((0.80, 1.60), (0.42, 0.60), (0.75, 1.00)),
        "plinth": ((0.70, 1.40), (0.42, 0.60), (0.80, 1.30)),
    },
    "garbage-bin": {
        "round": ((0.25, 0.45), (0.25, 0.45), (0.30, 0.75)),
        "square": ((0.25, 0.45), (0.22, 0.40), (0.30, 0.75)),
    },
    "lamp": {
        "table": ((0.20, 0.45), (0.20, 0.45), (0.35, 0.70)),
        "floor": ((0.30, 0.50), (0.30, 0.50), (1.40, 1.80)),
    },
    "monitor": {
        "stand": ((0.45, 0.70), (0.15, 0.25), (0.35, 0.55)),
        "crt": ((0.38, 0.48), (0.38, 0.45), (0.35, 0.45)),
    },
    "night-stand": {
        "drawer": ((0.40, 0.60), (0.35, 0.50), (0.45, 0.70)),
        "open_shelf": ((0.40, 0.60), (0.35, 0.50), (0.45, 0.70)),
    },
    "pillow": {
        "rect": ((0.45, 0.75), (0.30, 0.50), (0.10, 0.20)),
        "puffy": ((0.45, 0.75), (0.30, 0.50), (0.12, 0.22)),
    },
    "sink": {
        "pedestal": ((0.45, 0.65), (0.40, 0.55), (0.80, 0.92)),
        "vanity": ((0.60, 1.20), (0.45, 0.60), (0.80, 0.92)),
    },
    "sofa": {
        "arms": ((1.50, 2.40), (0.80, 1.00), (0.75, 0.95)),
        "armless": ((1.20, 2.00), (0.75, 0.95), (0.70, 0.90)),
        "loveseat": ((1.20, 1.60), (0.80, 0.95), (0.75, 0.90)),
    },
    "table": {
        "four_leg": ((0.80, 1.80), (0.70, 1.00), (0.70, 0.78)),
        "pedestal": ((0.60, 1.10), (0.60, 1.10), (0.70, 0.76)),
        "coffee": ((0.80, 1.30), (0.45, 0.70), (0.38, 0.48)),
    },
    "television": {
        "flat": ((0.80, 1.45), (0.20, 0.32), (0.50, 0.95)),
        "crt": ((0.50, 0.80), (0.40, 0.55), (0.42, 0.65)),
    },
    "toilet": {
        "tank": ((0.36, 0.45), (0.62, 0.75), (0.72, 0.85)),
        "low_tank": ((0.36, 0.45), (0.60, 0.72), (0.60, 0.72)),
    },
}
_ROUND = {("table", "pedestal"), ("lamp", "table"), ("lamp", "floor"), ("garbage-bin", "round")}

_SECTIONS = 12  # cylinder facets: a multiple of 4, so a cylinder's extents are exactly 2r


def _resolve_class(class_name: str) -> str:
    canon = None
    if isinstance(class_name, str):
        # "night stand" is also an NYU-40 name, so canonical_name keeps the space: try the hyphen too
        for cand in (canonical_name(class_name), canonical_name(class_name.strip().replace(" ", "-"))):
            if cand in _SPECS:
                canon = cand
                break
    if canon not in _SPECS:
        raise InputError(
            f"make_furniture: class_name: unknown furniture class {class_name!r}; "
            f"expected one of {', '.join(FURNITURE_CLASSES)}"
        )
    return canon


def styles(class_name: str) -> tuple[str, ...]:
    """The style variants of a furniture class.

    Parameters
    ----------
    class_name : str
        One of :data:`FURNITURE_CLASSES` (aliases such as ``"night stand"`` are accepted).

    Returns
    -------
    tuple of str
    """
    return tuple(_SPECS[_resolve_class(class_name)])


def size_range(class_name: str, style: str | None = None) -> np.ndarray:
    """Real-world (width, depth, height) range of a class, or of one of its styles.

    Parameters
    ----------
    class_name : str
        One of :data:`FURNITURE_CLASSES`.
    style : str, optional
        One of :func:`styles`; None gives the union over all styles.

    Returns
    -------
    (3, 2) float ndarray
        ``[[w_min, w_max], [d_min, d_max], [h_min, h_max]]`` in metres.
    """
    cls = _resolve_class(class_name)
    if style is not None:
        return np.array(_SPECS[cls][_check_style(cls, style)], dtype=np.float64)
    r = np.array(list(_SPECS[cls].values()), dtype=np.float64)  # (S, 3, 2)
    return np.stack([r[:, :, 0].min(axis=0), r[:, :, 1].max(axis=0)], axis=1)


def _check_style(cls: str, style: str) -> str:
    if style not in _SPECS[cls]:
        raise InputError(
            f"make_furniture: style: unknown style {style!r} for {cls!r}; "
            f"expected one of {', '.join(_SPECS[cls])}"
        )
    return style


def support_surface(mesh: trimesh.Trimesh) -> dict | None:
    """The free top surface recorded by :func:`make_furniture`, or None.

    Returns
    -------
    dict or None
        ``{"rect": [x0, x1, y0, y1], "z": z}`` in the model's local frame.
    """
    s = mesh.metadata.get("support") if isinstance(mesh.metadata, dict) else None
    return None if s is None else {"rect": list(s["rect"]), "z": float(s["z"])}


def make_furniture(
    class_name: str, rng: np.random.Generator, style: str | None = None, size=None
) -> trimesh.Trimesh:
    """Build one furniture model.

    Parameters
    ----------
    class_name : str
        One of :data:`FURNITURE_CLASSES` (aliases accepted).
    rng : numpy.random.Generator
        The only source of randomness: the style (when None), the size (when None) and the
        proportions of the parts. The same generator state gives the same mesh.
    style : str, optional
        One of :func:`styles` (class_name); drawn from ``rng`` when None.
    size : sequence of 3 floats, optional
        Exact (width, depth, height) extents in metres; drawn uniformly from the style's real-world
        range (:func:`size_range`) when None.

    Returns
    -------
    trimesh.Trimesh
        In the local frame described in the module docstring (base on z = 0, centred in x/y, front
        towards +y). ``mesh.metadata`` holds ``class``, ``style``, ``size`` and ``support``.

    Raises
    ------
    InputError
        Unknown class or style, a size that is not 3 positive finite numbers, or ``rng`` not a
        numpy Generator.
    """
    cls = _resolve_class(class_name)
    if not isinstance(rng, np.random.Generator):
        raise InputError(f"make_furniture: rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    if style is None:
        names = list(_SPECS[cls])
        style = names[int(rng.integers(len(names)))]
    style = _check_style(cls, style)
    if size is None:
        r = np.array(_SPECS[cls][style])
        dims = rng.uniform(r[:, 0], r[:, 1])
        if (cls, style) in _ROUND:
            dims[1] = dims[0]
    else:
        try:
            dims = np.asarray(size, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise InputError(
                f"make_furniture: size: expected 3 numbers (width, depth, height), got {size!r}"
            ) from None
        if dims.shape != (3,) or not np.isfinite(dims).all() or (dims <= 0).any():
            raise InputError(
                f"make_furniture: size: expected 3 positive finite numbers "
                f"(width, depth, height) in metres, got {size!r}"
            )
    w, d, h = (float(v) for v in dims)
    parts, support = _BUILDERS[cls](style, w, d, h, rng)
    mesh = trimesh.util.concatenate(parts)
    # Parts are laid out to the nominal extents; this exact fit removes the last rounding (and the
    # few millimetres by which polygonal or rotated parts miss them).
    lo, hi = mesh.bounds
    scale = dims / np.maximum(hi - lo, 1e-12)
    shift = -np.array([(lo[0] + hi[0]) / 2 * scale[0], (lo[1] + hi[1]) / 2 * scale[1], lo[2] * scale[2]])
    mesh.vertices = mesh.vertices * scale + shift
    meta = {"class": cls, "style": style, "size": [w, d, h], "support": None}
    if support is not None:
        x0, x1, y0, y1, z = support
        meta["support"] = {
            "rect": [
                float(x0 * scale[0] + shift[0]),
                float(x1 * scale[0] + shift[0]),
                float(y0 * scale[1] + shift[1]),
                float(y1 * scale[1] + shift[1]),
            ],
            "z": float(z * scale[2] + shift[2]),
        }
    mesh.metadata.clear()  # concatenate copies the first primitive's ("shape": "box", ...)
    mesh.metadata.update(meta)
    return mesh


# --- primitives -------------------------------------------------------------------------------


def _box(x0: float, x1: float, y0: float, y1: float, z0: float, z1: float) -> trimesh.Trimesh:
    ext = np.maximum([x1 - x0, y1 - y0, z1 - z0], 1e-4)
    m = trimesh.creation.box(extents=ext)
    m.apply_translation([(x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2])
    return m


def _cyl(
    r: float,
    z0: float,
    z1: float,
    x: float = 0.0,
    y: float = 0.0,
    ry: float | None = None,
    top_scale: float = 1.0,
) -> trimesh.Trimesh:
    """A vertical (elliptic) cylinder or frustum: radius ``r`` along x, ``ry`` along y, and the top
    ring scaled by ``top_scale``."""
    height = max(z1 - z0, 1e-4)
    m = trimesh.creation.cylinder(radius=1.0, height=height, sections=_SECTIONS)
    half = abs(float(height)) / 2.0
    _libm_revolution(m, [(0.0, -half), (1.0, -half), (1.0, half), (0.0, half)], _SECTIONS)
    v = m.vertices.copy()
    top = v[:, 2] > 0
    v[top, :2] *= top_scale
    v[:, 0] *= r
    v[:, 1] *= r if ry is None else ry
    v[:, 2] += (z0 + z1) / 2
    v[:, 0] += x
    v[:, 1] += y
    m.vertices = v
    return m


def _libm_revolution(m: trimesh.Trimesh, profile: list[tuple[float, float]], sections: int) -> None:
    """Recompute, in place, the vertices of a ``trimesh.creation.revolve`` surface with libm's
    cos/sin (synthrgbd.portable): revolve uses numpy's, whose last bit depends on the CPU, and the
    furniture's extents (hence placements and scene files) depend on these vertices.

    ``profile`` holds the revolved (radius, height) points, ``sections`` the number of slices.
    Each vertex is matched to its profile point and slice; the expression is revolve's own
    (``cos(k * step) * radius``, ``sin(k * step) * radius``, ``height``), so on a CPU where numpy's
    trigonometry is libm's the vertices do not change.
    """
    v = np.array(m.vertices, dtype=np.float64)
    prof = np.asarray(profile, dtype=np.float64)
    step = (2.0 * math.pi) / sections  # np.linspace(0, 2 pi, sections + 1)'s step
    rr = np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1])
    which = np.argmin((rr[:, None] - prof[None, :, 0]) ** 2 + (v[:, 2:3] - prof[None, :, 1]) ** 2, axis=1)
    for i in range(len(v)):
        r, z = prof[which[i]]
        if r == 0.0:  # an axis point: revolve wrote (+-0, +-0, height) exactly
            continue
        k = int(round(math.atan2(v[i, 1], v[i, 0]) / step)) % sections
        v[i] = (math.cos(k * step) * r, math.sin(k * step) * r, z)
    m.vertices = v


def _ring(r_out: float, r_in: float, z0: float, z1: float) -> trimesh.Trimesh:
    height = max(z1 - z0, 1e-4)
    m = trimesh.creation.annulus(r_min=r_in, r_max=r_out, height=height, sections=_SECTIONS)
    half = abs(float(height)) / 2.0
    r_in, r_out = abs(float(r_in)), abs(float(r_out))
    _libm_revolution(m, [(r_in, -half), (r_out, -half), (r_out, half), (r_in, half)], _SECTIONS)
    m.apply_translation([0, 0, (z0 + z1) / 2])
    return m


def _tray(x0, x1, y0, y1, z0, z1, wall, floor) -> list[trimesh.Trimesh]:
    """An open-topped box: a floor slab and four walls (a tub, a basin, an open box)."""
    return [
        _box(x0, x1, y0, y1, z0, z0 + floor),
        _box(x0, x0 + wall, y0, y1, z0 + floor, z1),
        _box(x1 - wall, x1, y0, y1, z0 + floor, z1),
        _box(x0 + wall, x1 - wall, y0, y0 + wall, z0 + floor, z1),
        _box(x0 + wall, x1 - wall, y1 - wall, y1, z0 + floor, z1),
    ]


def _legs(w, d, z1, t, inset=0.0, z0=0.0) -> list[trimesh.Trimesh]:
    xs = (-w / 2 + inset, w / 2 - inset - t)
    ys = (-d / 2 + inset, d / 2 - inset - t)
    return [_box(x, x + t, y, y + t, z0, z1) for x in xs for y in ys]


def _fronts(x0, x1, z0, z1, y0, y1, rows, cols, gap=0.006) -> list[trimesh.Trimesh]:
    """A grid of drawer / door fronts on the face y0..y1."""
    out = []
    xs = np.linspace(x0, x1, cols + 1)
    zs = np.linspace(z0, z1, rows + 1)
    for i in range(cols):
        for j in range(rows):
            out.append(
                _box(xs[i] + gap / 2, xs[i + 1] - gap / 2, y0, y1, zs[j] + gap / 2, zs[j + 1] - gap / 2)
            )
    return out


_Parts = tuple[list[trimesh.Trimesh], tuple[float, float, float, float, float] | None]


# --- builders: (style, w, d, h, rng) -> (parts, support rect (x0, x1, y0, y1, z) or None) ----------


def _chair(style, w, d, h, rng) -> _Parts:
    if style == "office":
        sh = min(rng.uniform(0.44, 0.52), 0.55 * h)
        parts = []
        for k in range(5):
            spoke = _box(0.0, w / 2, -0.025, 0.025, 0.03, 0.07)
            # trimesh.transformations.rotation_matrix(a, +z) with libm's cos/sin, applied as an
            # ordered product, not trimesh's np.dot (BLAS): see synthrgbd.portable
            a = np.pi / 2 + k * 2 * np.pi / 5
            c, sn = math.cos(a), math.sin(a)
            R = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, c + (1.0 - c)]])
            spoke.vertices = matmul(spoke.vertices, R.T)
            parts.append(spoke)
        parts += [
            _cyl(0.03, 0.0, 0.03, *_polar(w / 2 - 0.03, np.pi / 2 + k * 2 * np.pi / 5)) for k in range(5)
        ]
        parts.append(_cyl(0.03, 0.07, sh - 0.08))
        sw, sd = 0.85 * w, 0.8 * d
        parts.append(_box(-sw / 2, sw / 2, -sd / 2 + 0.05, sd / 2, sh - 0.08, sh))
        parts.append(_box(-0.4 * w, 0.4 * w, -d / 2, -d / 2 + 0.06, sh + 0.05, h))
        parts.append(_box(-0.03, 0.03, -d / 2 + 0.02, -sd / 2 + 0.05, sh - 0.06, sh + 0.1))
        return parts, None
    if style == "armchair":
        sh = min(rng.uniform(0.40, 0.46), 0.6 * h)
        aw, bd, lh = rng.uniform(0.10, 0.16), rng.uniform(0.14, 0.22), rng.uniform(0.06, 0.12)
        parts = _legs(w, d, lh, 0.05, inset=0.03)
        parts.append(_box(-w / 2, w / 2, -d / 2, d / 2, lh, sh - 0.1))
        parts.append(_box(-w / 2 + aw, w / 2 - aw, -d / 2 + bd, d / 2, sh - 0.1, sh))  # cushion
        parts.append(_box(-w / 2, w / 2, -d / 2, -d / 2 + bd, sh - 0.1, h))
        ah = min(sh + rng.uniform(0.16, 0.24), h)
        parts += [
            _box(-w / 2, -w / 2 + aw, -d / 2 + bd, d / 2, sh - 0.1, ah),
            _box(w / 2 - aw, w / 2, -d / 2 + bd, d / 2, sh - 0.1, ah),
        ]
        return parts, None
    sh = min(rng.uniform(0.43, 0.48), 0.6 * h)
    t, st, bt = rng.uniform(0.03, 0.045), rng.uniform(0.03, 0.05), rng.uniform(0.02, 0.04)
    parts = _legs(w, d, sh - st, t)
    parts.append(_box(-w / 2, w / 2, -d / 2, d / 2, sh - st, sh))
    # the back: two posts and a rail (slats read as holes in depth, as real chair backs do)
    parts += [
        _box(-w / 2, -w / 2 + t, -d / 2, -d / 2 + bt, sh, h),
        _box(w / 2 - t, w / 2, -d / 2, -d / 2 + bt, sh, h),
    ]
    rail = rng.uniform(0.12, 0.25)
    parts.append(_box(-w / 2 + t, w / 2 - t, -d / 2, -d / 2 + bt, h - rail, h))
    return parts, None


def _polar(r, a):
    return r * math.cos(a), r * math.sin(a)


def _table(style, w, d, h, rng) -> _Parts:
    tt = rng.uniform(0.025, 0.05)
    if style == "pedestal":
        r = w / 2
        parts = [
            _cyl(r, h - tt, h, ry=d / 2),
            _cyl(rng.uniform(0.04, 0.07), 0.04, h - tt),
            _cyl(min(0.3 * w, 0.3), 0.0, 0.04),
        ]
        k = 0.68  # the largest axis-aligned rectangle in an ellipse has half-sides r / sqrt(2)
        return parts, (-k * w / 2, k * w / 2, -k * d / 2, k * d / 2, h)
    t = rng.uniform(0.04, 0.07)
    inset = rng.uniform(0.0, 0.06)
    parts = [_box(-w / 2, w / 2, -d / 2, d / 2, h - tt, h)] + _legs(w, d, h - tt, t, inset=inset)
    if style == "coffee":
        parts.append(_box(-w / 2 + inset, w / 2 - inset, -d / 2 + inset, d / 2 - inset, 0.08, 0.1))
    else:
        ah = rng.uniform(0.06, 0.1)
        parts += [
            _box(
                -w / 2 + inset + t,
                w / 2 - inset - t,
                -d / 2 + inset,
                -d / 2 + inset + 0.02,
                h - tt - ah,
                h - tt,
            ),
            _box(
                -w / 2 + inset + t,
                w / 2 - inset - t,
                d / 2 - inset - 0.02,
                d / 2 - inset,
                h - tt - ah,
                h - tt,
            ),
        ]
    return parts, (-w / 2, w / 2, -d / 2, d / 2, h)


def _desk(style, w, d, h, rng) -> _Parts:
    tt = rng.uniform(0.025, 0.04)
    parts = [_box(-w / 2, w / 2, -d / 2, d / 2, h - tt, h)]
    if style == "panel":
        pt = rng.uniform(0.02, 0.03)
        parts += [
            _box(-w / 2, -w / 2 + pt, -d / 2, d / 2, 0, h - tt),
            _box(w / 2 - pt, w / 2, -d / 2, d / 2, 0, h - tt),
            _box(-w / 2 + pt, w / 2 - pt, -d / 2, -d / 2 + pt, 0.25 * h, h - tt),
        ]
    elif style == "pedestal":
        pw = rng.uniform(0.38, 0.45)
        side = 1 if rng.random() < 0.5 else -1
        x0, x1 = (w / 2 - pw, w / 2) if side > 0 else (-w / 2, -w / 2 + pw)
        parts.append(_box(x0, x1, -d / 2, d / 2 - 0.02, 0, h - tt))
        parts += _fronts(x0 + 0.01, x1 - 0.01, 0.02, h - tt - 0.01, d / 2 - 0.02, d / 2, 3, 1)
        t = 0.05
        lx = -w / 2 if side > 0 else w / 2 - t
        parts += [
            _box(lx, lx + t, -d / 2, -d / 2 + t, 0, h - tt),
            _box(lx, lx + t, d / 2 - t, d / 2, 0, h - tt),
        ]
        parts.append(_box(min(lx, x1), max(lx + t, x0), -d / 2, -d / 2 + 0.02, 0.35 * h, h - tt))
    else:
        t = rng.uniform(0.04, 0.06)
        parts += _legs(w, d, h - tt, t)
        parts.append(_box(-w / 2 + t, w / 2 - t, -d / 2, -d / 2 + 0.02, 0.4 * h, h - tt))
    return parts, (-w / 2, w / 2, -d / 2, d / 2, h)


def _bed(style, w, d, h, rng) -> _Parts:
    lh = rng.uniform(0.08, 0.15)
    mh = h if style == "plain" else min(rng.uniform(0.45, 0.60), h - 0.25)
    mt = min(rng.uniform(0.15, 0.25), mh - lh - 0.05)
    hb = 0.0 if style == "plain" else rng.uniform(0.05, 0.08)
    fb = rng.uniform(0.04, 0.06) if style == "footboard" else 0.0
    parts = _legs(w, d, lh, 0.06)
    parts.append(_box(-w / 2, w / 2, -d / 2 + hb, d / 2 - fb, lh, mh - mt))  # frame
    inset = 0.02
    parts.append(
        _box(-w / 2 + inset, w / 2 - inset, -d / 2 + hb, d / 2 - fb - inset, mh - mt, mh)
    )  # mattress
    if hb:
        parts.append(_box(-w / 2, w / 2, -d / 2, -d / 2 + hb, 0, h))
    if fb:
        parts.append(_box(-w / 2, w / 2, d / 2 - fb, d / 2, 0, min(h, mh + rng.uniform(0.08, 0.2))))
    return parts, (-w / 2 + inset, w / 2 - inset, -d / 2 + hb, d / 2 - fb - inset, mh)


def _sofa(style, w, d, h, rng) -> _Parts:
    lh = rng.uniform(0.05, 0.1)
    sh = min(rng.uniform(0.40, 0.47), 0.6 * h)
    bd = rng.uniform(0.18, 0.26)
    aw = 0.0 if style == "armless" else rng.uniform(0.12, 0.2)
    ct = rng.uniform(0.08, 0.14)
    parts = _legs(w, d, lh, 0.05, inset=0.04)
    parts.append(_box(-w / 2, w / 2, -d / 2, d / 2, lh, sh - ct))
    parts.append(_box(-w / 2, w / 2, -d / 2, -d / 2 + bd, sh - ct, h))
    n = 2 if style == "loveseat" or w < 1.5 else 3
    xs = np.linspace(-w / 2 + aw, w / 2 - aw, n + 1)
    parts += [_box(xs[i] + 0.005, xs[i + 1] - 0.005, -d / 2 + bd, d / 2, sh - ct, sh) for i in range(n)]
    if aw:
        ah = min(sh + rng.uniform(0.15, 0.25), h)
        parts += [
            _box(-w / 2, -w / 2 + aw, -d / 2 + bd, d / 2, sh - ct, ah),
            _box(w / 2 - aw, w / 2, -d / 2 + bd, d / 2, sh - ct, ah),
        ]
    return parts, (-w / 2 + aw, w / 2 - aw, -d / 2 + bd, d / 2, sh)


def _bookshelf(style, w, d, h, rng) -> _Parts:
    t = rng.uniform(0.018, 0.03)
    base = rng.uniform(0.04, 0.1)
    parts = [
        _box(-w / 2, -w / 2 + t, -d / 2, d / 2, 0, h),
        _box(w / 2 - t, w / 2, -d / 2, d / 2, 0, h),
        _box(-w / 2 + t, w / 2 - t, -d / 2, d / 2, h - t, h),
        _box(-w / 2 + t, w / 2 - t, -d / 2, d / 2, 0, base),
        _box(-w / 2 + t, w / 2 - t, -d / 2, -d / 2 + 0.01, base, h - t),
    ]
    z0 = base
    if style == "cabinet":
        dh = rng.uniform(0.35, 0.45) * h
        parts += _fronts(-w / 2 + t, w / 2 - t, base, dh, d / 2 - 0.02, d / 2, 1, 2)
        parts.append(_box(-w / 2 + t, w / 2 - t, -d / 2 + 0.01, d / 2 - 0.02, dh - t, dh))
        z0 = dh
    n = max(1, int(round((h - t - z0) / rng.uniform(0.28, 0.38))))
    for z in np.linspace(z0, h - t, n + 1)[1:-1]:
        parts.append(_box(-w / 2 + t, w / 2 - t, -d / 2 + 0.01, d / 2, z - t, z))
    return parts, (-w / 2, w / 2, -d / 2, d / 2, h)


def _dresser(style, w, d, h, rng) -> _Parts:
    ft = 0.018
    if style == "legs":
        lh = rng.uniform(0.08, 0.18)
        parts = _legs(w, d - ft, lh, 0.05)
        for p in parts:
            p.apply_translation([0, -ft / 2, 0])
    else:
        lh = rng.uniform(0.05, 0.1)
        parts = [_box(-w / 2 + 0.03, w / 2 - 0.03, -d / 2, d / 2 - ft - 0.03, 0, lh)]
    parts.append(_box(-w / 2, w / 2, -d / 2, d / 2 - ft, lh, h))
    rows = int(rng.integers(3, 6))
    cols = 2 if w > 1.0 else 1
    parts += _fronts(-w / 2 + 0.02, w / 2 - 0.02, lh + 0.02, h - 0.03, d / 2 - ft, d / 2, rows, cols)
    return parts, (-w / 2, w / 2, -d / 2, d / 2 - ft, h)


def _night_stand(style, w, d, h, rng) -> _Parts:
    ft = 0.015
    lh = rng.uniform(0.05, 0.15)
    parts = _legs(w, d - ft, lh, 0.04)
    for p in parts:
        p.apply_translation([0, -ft / 2, 0])
    if style == "drawer":
        parts.append(_box(-w / 2, w / 2, -d / 2, d / 2 - ft, lh, h))
        parts += _fronts(
            -w / 2 + 0.02, w / 2 - 0.02, lh + 0.02, h - 0.03, d / 2 - ft, d / 2, int(rng.integers(1, 3)), 1
        )
        return parts, (-w / 2, w / 2, -d / 2, d / 2 - ft, h)
    t = 0.02
    parts += [
        _box(-w / 2, -w / 2 + t, -d / 2, d / 2, lh, h),
        _box(w / 2 - t, w / 2, -d / 2, d / 2, lh, h),
        _box(-w / 2 + t, w / 2 - t, -d / 2, d / 2, h - t, h),
        _box(-w / 2 + t, w / 2 - t, -d / 2, d / 2, lh, lh + t),
        _box(-w / 2 + t, w / 2 - t, -d / 2, -d / 2 + 0.01, lh + t, h - t),
    ]
    zm = (lh + h) / 2
    parts.append(_box(-w / 2 + t, w / 2 - t, -d / 2 + 0.01, d / 2, zm - t / 2, zm + t / 2))
    return parts, (-w / 2, w / 2, -d / 2, d / 2, h)


def _counter(style, w, d, h, rng) -> _Parts:
    tt = rng.uniform(0.03, 0.05)
    parts = [_box(-w / 2, w / 2, -d / 2, d / 2, h - tt, h)]
    if style == "bar":
        parts.append(_box(-w / 2 + 0.05, w / 2 - 0.05, -d / 2, -d / 2 + rng.uniform(0.08, 0.15), 0, h - tt))
        parts.append(_box(-w / 2 + 0.05, w / 2 - 0.05, -d / 2, d / 2 - 0.15, 0, 0.02))
        return parts, (-w / 2, w / 2, -d / 2, d / 2, h)
    kick, ov = rng.uniform(0.08, 0.12), rng.uniform(0.02, 0.04)
    parts.append(_box(-w / 2, w / 2, -d / 2, d / 2 - ov - 0.07, 0, kick))
    parts.append(_box(-w / 2, w / 2, -d / 2, d / 2 - ov - 0.018, kick, h - tt))
    doors = max(1, int(round(w / rng.uniform(0.45, 0.65))))
    parts += _fronts(-w / 2, w / 2, kick, h - tt, d / 2 - ov - 0.018, d / 2 - ov, 1, doors)
    return parts, (-w / 2, w / 2, -d / 2, d / 2, h)


def _toilet(style, w, d, h, rng) -> _Parts:
    seat = rng.uniform(0.38, 0.44)
    td = rng.uniform(0.16, 0.22)
    tank_z = seat + 0.02 if style == "tank" else seat - 0.1
    bowl_d = d - td
    cy = -d / 2 + td + bowl_d / 2
    parts = [
        _cyl(0.13, 0.0, seat - 0.12, y=cy - 0.04, ry=0.2, top_scale=1.3),
        _cyl(w / 2 * 0.92, seat - 0.14, seat - 0.02, y=cy, ry=bowl_d / 2 * 0.95, top_scale=1.08),
        _cyl(w / 2 * 0.92, seat - 0.02, seat, y=cy, ry=bowl_d / 2),
    ]
    parts.append(_box(-w / 2, w / 2, -d / 2, -d / 2 + td, tank_z, h))
    parts.append(_box(-0.1, 0.1, -d / 2 + 0.02, -d / 2 + td, seat - 0.14, tank_z))
    return parts, None


def _bathtub(style, w, d, h, rng) -> _Parts:
    wall = rng.uniform(0.06, 0.12) if style == "built_in" else rng.uniform(0.04, 0.06)
    if style == "built_in":
        return _tray(-w / 2, w / 2, -d / 2, d / 2, 0, h, wall, rng.uniform(0.1, 0.15)), None
    fh = rng.uniform(0.1, 0.16)
    parts = [
        _cyl(0.04, 0.0, fh, x, y, top_scale=0.7)
        for x in (-w / 2 + 0.15, w / 2 - 0.15)
        for y in (-d / 2 + 0.12, d / 2 - 0.12)
    ]
    parts += _tray(-w / 2, w / 2, -d / 2, d / 2, fh, h, wall, 0.06)
    return parts, None


def _sink(style, w, d, h, rng) -> _Parts:
    bh = rng.uniform(0.14, 0.2)
    rim = h - rng.uniform(0.05, 0.09)  # the faucet stands above the rim
    if style == "pedestal":
        parts = [_cyl(rng.uniform(0.07, 0.1), 0.0, rim - bh, y=-0.05, ry=0.08, top_scale=1.2)]
        parts += _tray(-w / 2, w / 2, -d / 2, d / 2, rim - bh, rim, 0.05, 0.04)
        parts.append(_box(-w / 2 + 0.05, w / 2 - 0.05, -d / 2, -d / 2 + 0.1, rim - 0.05, rim))  # back ledge
    else:
        top = rim - 0.03
        parts = [
            _box(-w / 2, w / 2, -d / 2, d / 2 - 0.02, 0.08, top),
            _box(-w / 2 + 0.04, w / 2 - 0.04, -d / 2, d / 2 - 0.06, 0.0, 0.08),
        ]
        parts += _fronts(-w / 2, w / 2, 0.08, top - 0.02, d / 2 - 0.02, d / 2, 1, 2 if w > 0.75 else 1)
        bw, bd = min(0.45, 0.7 * w), 0.6 * d
        y0 = -d / 2 + 0.12
        # counter top with the basin hole: four slabs round it, and a basin hanging below
        parts += [
            _box(-w / 2, w / 2, -d / 2, y0, top, rim),
            _box(-w / 2, w / 2, y0 + bd, d / 2, top, rim),
            _box(-w / 2, -bw / 2, y0, y0 + bd, top, rim),
            _box(bw / 2, w / 2, y0, y0 + bd, top, rim),
        ]
        parts += _tray(-bw / 2, bw / 2, y0, y0 + bd, top - bh + 0.03, top, 0.01, 0.01)
    fy = -d / 2 + 0.05
    parts += [_cyl(0.015, rim, h, y=fy), _box(-0.012, 0.012, fy, fy + 0.1, h - 0.025, h)]
    return parts, None


def _lamp(style, w, d, h, rng) -> _Parts:
    shade_h = rng.uniform(0.3, 0.45) * (h if style == "table" else 0.6)
    base_r = rng.uniform(0.25, 0.4) * w
    top = rng.uniform(0.55, 0.8)
    stem = rng.uniform(0.01, 0.02)
    parts = [
        _cyl(base_r, 0.0, 0.03, ry=base_r * d / w),
        _cyl(stem, 0.03, h - shade_h * 0.8),
        _cyl(w / 2, h - shade_h, h, ry=d / 2, top_scale=top),
    ]
    return parts, None


def _screen(w, d, h, rng, base_w) -> list[trimesh.Trimesh]:
    """A flat screen on a neck and a foot that spans the depth."""
    st = rng.uniform(0.02, 0.05)
    sh = min(w * rng.uniform(0.56, 0.65), h - 0.06)
    parts = [
        _box(-base_w / 2, base_w / 2, -d / 2, d / 2, 0, 0.02),
        _box(-0.03, 0.03, -st / 2 - 0.03, -st / 2, 0.02, h - sh * 0.5),
        _box(-w / 2, w / 2, -st / 2, st / 2, h - sh, h),
    ]
    return parts


def _monitor(style, w, d, h, rng) -> _Parts:
    if style == "crt":
        fd = rng.uniform(0.12, 0.2)
        return [
            _box(-w / 2, w / 2, d / 2 - fd, d / 2, 0.02, h),
            _box(-0.35 * w, 0.35 * w, -d / 2, d / 2 - fd, 0.06, h - 0.06),
            _box(-0.3 * w, 0.3 * w, -0.3 * d, 0.3 * d, 0, 0.02),
        ], None
    return _screen(w, d, h, rng, rng.uniform(0.3, 0.45) * w), None


def _television(style, w, d, h, rng) -> _Parts:
    if style == "crt":
        fd = rng.uniform(0.15, 0.25)
        return [
            _box(-w / 2, w / 2, d / 2 - fd, d / 2, 0, h),
            _box(-0.38 * w, 0.38 * w, -d / 2, d / 2 - fd, 0.05, h - 0.05),
        ], None
    return _screen(w, d, h, rng, rng.uniform(0.35, 0.6) * w), None


def _pillow(style, w, d, h, rng) -> _Parts:
    if style == "puffy":
        m = trimesh.creation.uv_sphere(radius=1.0, count=[6, 10])
        # uv_sphere: a half circle of 6 points (theta = linspace(0, pi, 6)) revolved in 20 sections
        theta = [i * (math.pi / 5) for i in range(5)] + [math.pi]
        _libm_revolution(m, [(math.sin(t) * 1.0, -math.cos(t) * 1.0) for t in theta], 20)
        m.vertices = m.vertices * [w / 2, d / 2, h / 2] + [0, 0, h / 2]
        return [m], None
    return [_box(-w / 2, w / 2, -d / 2, d / 2, 0, h)], None


def _box_obj(style, w, d, h, rng) -> _Parts:
    if style == "open":
        return _tray(-w / 2, w / 2, -d / 2, d / 2, 0, h, rng.uniform(0.005, 0.012), 0.01), None
    return [_box(-w / 2, w / 2, -d / 2, d / 2, 0, h)], None


def _garbage_bin(style, w, d, h, rng) -> _Parts:
    wall = rng.uniform(0.006, 0.012)
    if style == "round":
        ring = _ring(w / 2, w / 2 - wall, 0.0, h)
        ring.vertices[:, 1] *= d / w
        return [ring, _cyl(w / 2 - wall, 0.0, 0.02, ry=d / 2 - wall)], None
    return _tray(-w / 2, w / 2, -d / 2, d / 2, 0, h, wall, 0.02), None


def _door(style, w, d, h, rng) -> _Parts:
    hd = rng.uniform(0.04, 0.06)  # the handle stands out of the slab
    hz = rng.uniform(0.9, 1.05)
    if style == "framed":
        fw, ft = rng.uniform(0.05, 0.08), rng.uniform(0.015, 0.025)
        sd = d - hd - ft
        parts = [
            _box(-w / 2, -w / 2 + fw, -d / 2, -d / 2 + sd + ft, 0, h),
            _box(w / 2 - fw, w / 2, -d / 2, -d / 2 + sd + ft, 0, h),
            _box(-w / 2 + fw, w / 2 - fw, -d / 2, -d / 2 + sd + ft, h - fw, h),
            _box(-w / 2 + fw, w / 2 - fw, -d / 2, -d / 2 + sd, 0.005, h - fw),
        ]
        x0 = w / 2 - fw - 0.1
    else:
        sd = d - hd
        parts = [_box(-w / 2, w / 2, -d / 2, -d / 2 + sd, 0, h)]
        x0 = w / 2 - 0.1
    y0 = -d / 2 + sd
    parts += [
        _box(x0 - 0.015, x0 + 0.015, y0, y0 + hd - 0.02, hz - 0.015, hz + 0.015),
        _box(x0 - 0.12, x0 + 0.015, y0 + hd - 0.02, y0 + hd, hz - 0.012, hz + 0.012),
    ]
    return parts, None


_BUILDERS: dict[str, Callable[..., _Parts]] = {
    "bathtub": _bathtub,
    "bed": _bed,
    "bookshelf": _bookshelf,
    "box": _box_obj,
    "chair": _chair,
    "counter": _counter,
    "desk": _desk,
    "door": _door,
    "dresser": _dresser,
    "garbage-bin": _garbage_bin,
    "lamp": _lamp,
    "monitor": _monitor,
    "night-stand": _night_stand,
    "pillow": _pillow,
    "sink": _sink,
    "sofa": _sofa,
    "table": _table,
    "television": _television,
    "toilet": _toilet,
}

__all__ = ["FURNITURE_CLASSES", "make_furniture", "size_range", "styles", "support_surface"]
