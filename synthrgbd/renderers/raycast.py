"""The embedded default backend: one ray through each pixel centre, traced with Embree.

Deterministic and free of system libraries: Embree 4 comes inside the embreex wheel, and the rays
go to it in coherent packets as wide as the CPU runs natively (4x4 pixels through
``rtcIntersect16`` on AVX-512, 4x2 through ``rtcIntersect8`` on AVX2, 2x2 on SSE; see
:mod:`synthrgbd.embree_packets`) with watertight (robust) traversal. The packet width changes only the speed:
where packets of different widths report different triangles for a pixel (a ray through the shared
edge of two triangles), the two are coplanar faces of one object with the same plane, so the depth,
instance, class and normal written are the same bits (``tests/test_embree_packets.py``).
Embree reports which triangle each ray hits; the
depth is then recomputed from that triangle's plane (n . (x, y, 1) z = n . (v0 - eye) in the camera
frame), so it is exact to float32 rounding, independent of Embree's intersection arithmetic.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..camera import Camera, Intrinsics
from ..scene.model import Scene
from .base import Frame, GeometryCache

_F32 = np.float32
_TOL, _ONE = _F32(1e-3), _F32(1.0)


@njit(cache=True, nogil=True)
def _shade(face, tfar, n_cam, offset, rx, ry, face_instance, class_lut, depth, inst, class_id, normals):
    """Per pixel, from the hit face: exact depth, instance, class and camera-facing normal.

    The depth solves the face's plane along the pixel's ray, ``n . (x, y, 1) z = n . (v0 - eye)``,
    in float32; a grazing hit, where that solve is ill-conditioned (it disagrees with Embree's
    distance by more than 1e-3 relative), keeps Embree's distance. ``face`` < 0 is a miss: depth 0,
    instance 0, normal 0. One pass, so that no per-pixel temporary reaches memory.
    """
    for p in range(face.shape[0]):
        f = face[p]
        if f < 0:
            depth[p] = 0.0
            inst[p] = 0
            class_id[p] = class_lut[0]
            normals[p, 0] = 0.0
            normals[p, 1] = 0.0
            normals[p, 2] = 0.0
            continue
        nx, ny, nz = n_cam[f, 0], n_cam[f, 1], n_cam[f, 2]
        denom = nx * rx[p] + ny * ry[p] + nz  # n . (x, y, 1): the pixel's ray in the camera frame
        t_exact = offset[f] / denom
        t_e = tfar[p]
        ok = abs(t_exact - t_e) < _TOL * max(t_e, _ONE)
        depth[p] = t_exact if ok else t_e
        # face normals are unit length; flip those facing away from the camera (n . ray > 0)
        sign = _F32(-1.0) if denom > 0 else _ONE
        normals[p, 0] = nx * sign
        normals[p, 1] = ny * sign
        normals[p, 2] = nz * sign
        k = face_instance[f]
        inst[p] = k
        class_id[p] = class_lut[k]


class _Prepared:
    """Embree scene plus per-face tables, each with a sentinel row (index F) for missed rays."""

    def __init__(self, geometry, packet=None, config: str | None = None) -> None:
        from ..embree_packets import RTC_SCENE_FLAG_ROBUST, PacketScene, device_config

        self.geometry = geometry
        tris = geometry.triangles
        F = len(tris)
        # ROBUST: watertight traversal, so that no ray slips between two triangles sharing an edge
        # (without it a pixel on such an edge here and there saw the surface behind); ~25% slower.
        # One build thread: a BVH built the same way every time (ties between coplanar triangles are
        # resolved by traversal order), and for 10^3-10^4 triangles threads would not pay off.
        self.scene = PacketScene(
            tris, flags=RTC_SCENE_FLAG_ROBUST, config=device_config(config), packet=packet
        )
        v0 = tris[:, 0]
        n = np.cross(tris[:, 1] - v0, tris[:, 2] - v0)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        self.normals = np.vstack([n, np.zeros((1, 3))])
        self.plane_d = np.append(np.einsum("ij,ij->i", n, v0), 0.0)
        self.face_instance = np.append(geometry.face_instance, 0).astype(np.int32)
        self.n_faces = F
        self.class_lut = geometry.class_lut()


class RaycastRenderer:
    """Embree ray caster. ``render(scene, camera) -> Frame``.

    Parameters
    ----------
    packet : int, (int, int) or None
        Packet width or shape (see :class:`synthrgbd.embree_packets.PacketScene`); None: from the CPU.
    embree_config : str or None
        Extra ``rtcNewDevice`` settings, e.g. ``"isa=sse4.2"`` to run Embree's SSE kernels on a
        newer CPU (tests and benchmarks do, to check and time what other CPUs would do). Without
        one, ``$SYNTHRGBD_EMBREE_ISA`` (e.g. ``sse4.2``) caps the ISA the same way.
    """

    name = "raycast"

    def __init__(self, packet=None, embree_config: str | None = None) -> None:
        from ..embree_packets import _parse_packet

        self.packet = _parse_packet(packet)
        self.embree_config = embree_config
        self._cache = GeometryCache()
        self._rays_key: Intrinsics | None = None

    def _camera_rays(self, K: Intrinsics):
        if self._rays_key != K:
            rays = K.rays().reshape(-1, 3)  # z = 1: the hit distance along a ray is its z-depth
            self._rx, self._ry = (np.ascontiguousarray(rays[:, k], dtype=np.float32) for k in (0, 1))
            self._rays_key = K
        return self._rx, self._ry

    def render(self, scene: Scene, camera: Camera) -> Frame:
        prep: _Prepared = self._cache.get(
            scene, lambda geometry: _Prepared(geometry, self.packet, self.embree_config)
        )
        K = camera.intrinsics
        H, W = K.shape
        R, t = camera.pose[:3, :3], camera.pose[:3, 3]
        rx, ry = self._camera_rays(K)
        if prep.n_faces == 0:
            return Frame.empty(camera, prep.geometry.instances, self.name)
        face, tfar = prep.scene.trace(R, t, rx, ry, W, H)  # packets of coherent rays, CPU-wide
        # per face, for this camera: the normal in the camera frame and the plane offset n.(v0 - eye)
        # float32 from here: relative error ~1e-7 (under a micrometre at 8 m), half the memory traffic
        n_cam = np.ascontiguousarray((prep.normals @ R).astype(np.float32))
        offset = (prep.plane_d - prep.normals @ t).astype(np.float32)
        depth = np.empty(H * W, np.float32)
        inst = np.empty(H * W, np.int32)
        class_id = np.empty(H * W, np.int32)
        normals = np.empty((H * W, 3), np.float32)
        _shade(face, tfar, n_cam, offset, rx, ry, prep.face_instance, prep.class_lut,
               depth, inst, class_id, normals)
        return Frame(
            depth=depth.reshape(H, W),
            instance=inst.reshape(H, W),
            class_id=class_id.reshape(H, W),
            normals=normals.reshape(H, W, 3),
            instances=list(prep.geometry.instances),
            camera=camera,
            renderer=self.name,
        )
