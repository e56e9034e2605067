"""The embedded default backend: one ray through each pixel centre, traced with Embree (embreex).

Deterministic and free of system libraries. Embree reports hits in float32; the depth is then
recomputed in float64 from the hit triangle's plane, so it is exact to rounding.
"""

from __future__ import annotations

import numpy as np

from ..camera import Camera
from ..scene.model import Scene
from .base import Frame, GeometryCache


class _Prepared:
    def __init__(self, geometry) -> None:
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self.geometry = geometry
        tris = geometry.triangles
        self.scene = rtcore_scene.EmbreeScene()
        if len(tris):
            TriangleMesh(self.scene, tris.astype(np.float32))
        v0 = tris[:, 0]
        n = np.cross(tris[:, 1] - v0, tris[:, 2] - v0)
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        self.normals = n / np.maximum(norm, 1e-300)
        self.plane_d = np.einsum("ij,ij->i", self.normals, v0)
        self.face_instance = geometry.face_instance
        self.class_lut = geometry.class_lut()


class RaycastRenderer:
    """Embree ray caster. ``render(scene, camera) -> Frame``."""

    name = "raycast"

    def __init__(self) -> None:
        self._cache = GeometryCache()
        self._rays_key = None
        self._rays = None

    def _camera_rays(self, K) -> np.ndarray:
        if self._rays_key != K:
            self._rays = K.rays().reshape(-1, 3)  # z = 1: the hit distance along a ray is its z-depth
            self._rays_key = K
        return self._rays

    def render(self, scene: Scene, camera: Camera) -> Frame:
        prep: _Prepared = self._cache.get(scene, _Prepared)
        K = camera.intrinsics
        H, W = K.shape
        R, t = camera.pose[:3, :3], camera.pose[:3, 3]
        rays_cam = self._camera_rays(K)
        dirs = rays_cam @ R.T
        depth = np.zeros(H * W, dtype=np.float32)
        inst = np.zeros(H * W, dtype=np.int32)
        normals = np.zeros((H * W, 3), dtype=np.float32)
        if len(prep.face_instance):
            origins = np.empty(dirs.shape, dtype=np.float32)
            origins[:] = t
            res = prep.scene.run(origins, dirs.astype(np.float32), output=1)
            prim = res["primID"]
            hit = np.flatnonzero(prim >= 0)
            f = prim[hit]
            # per face, for this camera: the normal in the camera frame and the plane offset n.(v0 - eye)
            n_cam = (prep.normals @ R)[f]
            offset = (prep.plane_d - prep.normals @ t)[f]
            # the ray of pixel i is (x_i, y_i, 1) in the camera frame
            denom = n_cam[:, 0] * rays_cam[hit, 0] + n_cam[:, 1] * rays_cam[hit, 1] + n_cam[:, 2]
            with np.errstate(divide="ignore", invalid="ignore"):
                t_exact = offset / denom
            t_f32 = res["tfar"][hit]
            # grazing hits make the plane solve ill-conditioned: keep Embree's distance there
            ok = np.abs(t_exact - t_f32) < 1e-3 * np.maximum(t_f32, 1.0)
            depth[hit] = np.where(ok, t_exact, t_f32)
            inst[hit] = prep.face_instance[f]
            # face normals are unit length; flip those facing away from the camera (n . ray > 0)
            n_cam *= np.where(denom > 0, -1.0, 1.0)[:, None]
            normals[hit] = n_cam
        inst = inst.reshape(H, W)
        return Frame(depth=depth.reshape(H, W), instance=inst, class_id=prep.class_lut[inst].astype(np.int32),
                     normals=normals.reshape(H, W, 3), instances=list(prep.geometry.instances),
                     camera=camera, renderer=self.name)
