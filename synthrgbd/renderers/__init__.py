"""Renderer backends behind one protocol, imported lazily so the package loads without heavy ones.

``make_renderer(name)`` returns an object with ``render(scene, camera) -> Frame``. Names:
``raycast`` (default, Embree), ``pyrender`` (OpenGL via EGL/OSMesa), ``mitsuba`` (Mitsuba 3),
``auto`` (the fastest that works here).
"""

from __future__ import annotations

import importlib

from .base import Frame, Renderer

_BACKENDS = {
    "raycast": ("synthrgbd.renderers.raycast", "RaycastRenderer"),
    "pyrender": ("synthrgbd.renderers.pyrender_gl", "PyrenderRenderer"),
    "mitsuba": ("synthrgbd.renderers.mitsuba3", "MitsubaRenderer"),
}

RENDERERS = tuple(_BACKENDS) + ("auto",)


def make_renderer(name: str = "raycast", **options) -> Renderer:
    """Build a renderer by name.

    Parameters
    ----------
    name : str
        One of :data:`RENDERERS`.
    **options
        Backend options (for example ``platform="osmesa"`` for pyrender).

    Raises
    ------
    ValueError
        For an unknown name.
    RuntimeError
        When the backend's libraries are missing; the message says what to install.
    """
    if name == "auto":
        from .auto import pick_auto

        return pick_auto(**options)
    if name not in _BACKENDS:
        raise ValueError(f"unknown renderer {name!r}: expected one of {', '.join(RENDERERS)}")
    module, cls = _BACKENDS[name]
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        raise RuntimeError(f"renderer {name!r} is not available: {exc}") from exc
    return getattr(mod, cls)(**options)


def render(scene, camera, renderer: str = "raycast") -> Frame:
    """Render one view with a fresh renderer (use :func:`make_renderer` to reuse one for many views)."""
    return make_renderer(renderer).render(scene, camera)


__all__ = ["RENDERERS", "Frame", "Renderer", "make_renderer", "render"]
