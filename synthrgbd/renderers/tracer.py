"""Rays against a scene's triangles without a camera image: which instance each ray hits, how far.

The cheap tracer behind viewpoint scoring (``synthrgbd.scene.rooms.kinect_viewpoints`` casts a
quarter-resolution view per candidate pose). It lives here so that every ray the toolkit casts goes
through :mod:`synthrgbd.renderers`; it uses embreex's ``rtcore_scene`` (Embree's single-ray path),
whose results the shipped scenes' cameras were chosen with, so they are unchanged.
"""

from __future__ import annotations

import numpy as np

from ..scene.geometry import SceneGeometry


class InstanceTracer:
    """Cast rays against ``geometry`` (a :func:`synthrgbd.scene.geometry.scene_geometry`).

    Parameters
    ----------
    geometry : SceneGeometry
        Triangles and their instance numbers (``face_instance``).
    """

    def __init__(self, geometry: SceneGeometry) -> None:
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self.geometry = geometry
        self._scene = rtcore_scene.EmbreeScene()
        TriangleMesh(self._scene, geometry.triangles.astype(np.float32))

    def trace(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Instance ids (N,) int64 (0 = miss) and the ray parameter of each hit (N,) (0 = miss).

        ``directions`` need not be unit length: the parameter is in their units (with camera rays of
        z = 1 it is the z-depth).
        """
        res = self._scene.run(np.ascontiguousarray(origins, dtype=np.float32),
                              np.ascontiguousarray(directions, dtype=np.float32), output=1)
        hit = res["primID"] >= 0
        inst = np.zeros(len(hit), dtype=np.int64)
        inst[hit] = self.geometry.face_instance[res["primID"][hit]]
        return inst, np.where(hit, res["tfar"], 0.0)
