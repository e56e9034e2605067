"""The renderer protocol: ``render(scene, camera) -> Frame``.

Every backend returns the same :class:`Frame` for the same scene and camera (up to its documented
tolerance): z-depth in metres at pixel centres, instance ids, NYU-40 class ids and camera-frame
unit normals.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ..camera import Camera
from ..scene.geometry import InstanceInfo, scene_geometry
from ..scene.model import Scene


@dataclass
class Frame:
    """One rendered view.

    Attributes
    ----------
    depth : (H, W) float32
        z-depth in metres (along the optical axis), 0 where nothing is hit.
    instance : (H, W) int32
        Instance ids (see :mod:`synthrgbd.scene.geometry` for the numbering), 0 = none.
    class_id : (H, W) int32
        NYU-40 class ids, 0 = unknown / nothing.
    normals : (H, W, 3) float32
        Unit surface normals in the camera frame, facing the camera; 0 where nothing is hit.
    instances : list of InstanceInfo
        The instance table; ``instances[i - 1]`` describes id ``i`` (detection category included).
    camera : Camera
    renderer : str
    rgb : (H, W, 3) uint8 or None
    """

    depth: np.ndarray
    instance: np.ndarray
    class_id: np.ndarray
    normals: np.ndarray
    instances: list[InstanceInfo]
    camera: Camera
    renderer: str
    rgb: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    def info(self, instance_id: int) -> InstanceInfo:
        return self.instances[instance_id - 1]

    @classmethod
    def empty(cls, camera: Camera, instances: list[InstanceInfo], renderer: str, rgb: bool = False,
              extra: dict | None = None) -> Frame:
        """The frame of a scene with nothing to hit: no depth, no instance, black ``rgb`` if asked."""
        H, W = camera.intrinsics.shape
        return cls(np.zeros((H, W), np.float32), np.zeros((H, W), np.int32), np.zeros((H, W), np.int32),
                   np.zeros((H, W, 3), np.float32), list(instances), camera, renderer,
                   rgb=np.zeros((H, W, 3), np.uint8) if rgb else None, extra=dict(extra or {}))


class Renderer(Protocol):
    name: str

    def render(self, scene: Scene, camera: Camera) -> Frame:
        """Render one view.

        Parameters
        ----------
        scene : Scene
        camera : Camera

        Returns
        -------
        Frame
            z-depth (m, 0 = miss), instance and class ids, camera-frame normals, and ``rgb`` (uint8)
            where the backend draws colour (unless made with ``rgb=False``); ``extra`` holds what the
            backend adds (see each backend's ``render``).
        """
        ...


class GeometryCache:
    """Keeps the triangle soup (and a backend's acceleration structure) of the last scene rendered,
    so that many views of one scene build it once."""

    def __init__(self) -> None:
        self._scene: Scene | None = None
        self._value = None

    def get(self, scene: Scene, build):
        """The prepared value for ``scene``: ``build(scene_geometry(scene))``, made once per scene."""
        if self._scene is not scene:
            self._value = build(scene_geometry(scene))
            self._scene = scene
        return self._value

    @property
    def value(self):
        """The last prepared value (None before the first render)."""
        return self._value
