"""Renderer backends behind one protocol, imported lazily so the package loads without heavy ones.

``make_renderer(name)`` returns an object with ``render(scene, camera) -> Frame``. Names:
``raycast`` (default, Embree), ``pyrender`` (OpenGL via EGL/OSMesa), ``mitsuba`` (Mitsuba 3),
``auto`` (the fastest that works here).
"""

from __future__ import annotations

import importlib

from ..errors import InputError
from .base import Frame, Renderer


class RendererUnavailable(InputError, RuntimeError):
    """A renderer name that is unknown, or whose libraries are missing here (an :class:`InputError`,
    and a RuntimeError for callers that catch that)."""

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
    RendererUnavailable
        For an unknown name, or when the backend's libraries are missing (the message says what
        to install).
    """
    if name == "auto":
        from .auto import pick_auto

        return pick_auto(**options)
    mod, cls = _backend(name)
    return getattr(mod, cls)(**options)


def _backend(name: str):
    if name not in _BACKENDS:
        raise RendererUnavailable(
            f"renderer: unknown renderer {name!r}: expected one of {', '.join(RENDERERS)}"
        )
    module, cls = _BACKENDS[name]
    try:
        return importlib.import_module(module), cls
    except ModuleNotFoundError as exc:
        raise RendererUnavailable(f"renderer {name!r} is not available: {exc}") from exc


def check_renderer(name: str) -> str:
    """``name`` if it is a renderer whose backend module imports here, else :class:`RendererUnavailable`
    (what a job checks before it writes anything; building one may cost a GL context)."""
    if name != "auto":
        _backend(name)
    return name


def render(scene, camera, renderer: str = "raycast") -> Frame:
    """Render one view with a fresh renderer (use :func:`make_renderer` to reuse one for many views)."""
    return make_renderer(renderer).render(scene, camera)


__all__ = [
    "RENDERERS", "Frame", "Renderer", "RendererUnavailable", "check_renderer", "make_renderer", "render",
]
