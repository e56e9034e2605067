"""The embedded default backend: one ray through each pixel centre, traced with Embree (embreex).

Deterministic and free of system libraries. Embree reports hits in float32; the depth is then
recomputed in float64 from the hit triangle's plane, so it is exact to rounding.
"""

from __future__ import annotations

import numpy as np

from ..camera import Camera
from ..scene.model import Scene
from .base import Frame, GeometryCache, orient_normals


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

    def render(self, scene: Scene, camera: Camera) -> Frame:
        prep: _Prepared = self._cache.get(scene, _Prepared)
        K = camera.intrinsics
        H, W = K.shape
        R, t = camera.pose[:3, :3], camera.pose[:3, 3]
        rays_cam = K.rays().reshape(-1, 3)  # z = 1: the hit distance along it is the z-depth
        dirs = rays_cam @ R.T
        depth = np.zeros(H * W, dtype=np.float64)
        inst = np.zeros(H * W, dtype=np.int32)
        normals = np.zeros((H * W, 3), dtype=np.float32)
        if len(prep.face_instance):
            origins = np.broadcast_to(t.astype(np.float32), dirs.shape)
            res = prep.scene.run(np.ascontiguousarray(origins), dirs.astype(np.float32), output=1)
            prim = res["primID"]
            hit = prim >= 0
            f = prim[hit]
            n_w = prep.normals[f]
            denom = np.einsum("ij,ij->i", n_w, dirs[hit])
            with np.errstate(divide="ignore", invalid="ignore"):
                t_exact = (prep.plane_d[f] - n_w @ t) / denom
            t_f32 = res["tfar"][hit].astype(np.float64)
            # grazing hits: the plane solve is ill-conditioned; keep Embree's distance there
            ok = np.isfinite(t_exact) & (np.abs(t_exact - t_f32) < 1e-3 * np.maximum(t_f32, 1.0))
            depth[hit] = np.where(ok, t_exact, t_f32)
            inst[hit] = prep.face_instance[f]
            normals[hit] = orient_normals(n_w @ R, rays_cam[hit])
        depth = depth.reshape(H, W).astype(np.float32)
        inst = inst.reshape(H, W)
        return Frame(depth=depth, instance=inst, class_id=prep.class_lut[inst].astype(np.int32),
                     normals=normals.reshape(H, W, 3), instances=list(prep.geometry.instances),
                     camera=camera, renderer=self.name)
