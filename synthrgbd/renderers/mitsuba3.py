"""Mitsuba 3 backend: an independent geometry engine (its own BVH and ray-triangle code) and
physically based RGB.

* Variant: ``llvm_ad_rgb`` (vectorised, multi-threaded) when Dr.Jit finds LLVM >= 16, else
  ``scalar_rgb``; the choice is in :attr:`MitsubaRenderer.variant` and ``Frame.extra``. With the
  LLVM 15 of a stock Debian 12 the llvm variant loads and even renders depth, but its ``direct`` /
  ``path`` integrators abort the whole process (``LLVM ERROR: Cannot select ... fmaximum``), which
  no ``try`` can catch: the version is therefore checked before the variant is used.
* Depth and labels: one ray through each pixel centre, ``scene.ray_intersect``; z-depth = hit
  distance times the ray's z component (unit rays), instance = the per-face id of the hit
  primitive (the whole scene is one Mitsuba mesh, so the primitive index is the face index of
  :func:`~synthrgbd.scene.geometry.scene_geometry`). Normals are the face normals, as in ``raycast``.
* ``depth="aov"`` instead takes depth from Mitsuba's ``aov`` integrator (``dd.y:depth``), which is
  *not* z-depth: it is the distance along the ray from the near-clip plane, ``(z - near) * |d|``
  with ``d = (x', y', 1)``; :func:`aov_to_zdepth` converts it. Its samples fall anywhere in the
  pixel, so it is a pixel average, not the value at the centre.
* RGB: the ``direct`` integrator, one diffuse BSDF whose reflectance is a per-face colour
  (:mod:`~synthrgbd.renderers.materials`), lit by a point light at the camera; ``spp`` samples per
  pixel with a box filter; the same ``seed`` gives the same image.
* Camera: Mitsuba's perspective sensor has square pixels, a field of view and a principal-point
  offset in units of the image size, with signs opposite to intuition (measured):
  ``offset_x = -(cx + 0.5 - W/2) / W``. Its camera frame has x to the left and y up, so the
  sensor pose is the OpenCV pose turned 180 degrees about the optical axis. ``fx != fy`` cannot be
  expressed (it refuses scale in the pose): the image is rendered with ``fx`` for both axes and its
  rows are resampled to ``fy`` (a sub-pixel shift: 0.3 px at the border for the NYUD2 camera).
"""

from __future__ import annotations

import numpy as np

from ..camera import Camera, Intrinsics
from ..errors import InputError
from ..scene.model import Scene
from .base import Frame
from .materials import Lighting, instance_albedo, linear_to_srgb8
from .pyrender_gl import camera_face_normals

INSTALL_HINT = ("pip install mitsuba (>= 3.5); for the fast llvm_ad_rgb variant also the system "
                "library libllvm19 (apt-get install -y libllvm19)")

_VARIANT_CACHE: dict[str, str] = {}


def _import_mitsuba():
    try:
        import drjit as dr
        import mitsuba as mi
    except ImportError as exc:  # pragma: no cover - exercised only where mitsuba is absent
        raise RuntimeError(f"the mitsuba renderer needs Mitsuba 3: {INSTALL_HINT} ({exc})") from exc
    return mi, dr


def choose_variant(requested: str | None = None) -> str:
    """The Mitsuba variant this backend will use.

    Parameters
    ----------
    requested : str or None
        ``"llvm_ad_rgb"``, ``"scalar_rgb"`` or None (= the fastest that works here).

    Returns
    -------
    str
        The variant name.

    Raises
    ------
    RuntimeError
        When the requested variant cannot work here (the message says what to install).
    """
    mi, dr = _import_mitsuba()
    if requested not in (None, "llvm_ad_rgb", "scalar_rgb"):
        raise InputError(f"MitsubaRenderer variant must be 'llvm_ad_rgb', 'scalar_rgb' or None, "
                         f"got {requested!r}")
    key = requested or "auto"
    if key in _VARIANT_CACHE:
        return _VARIANT_CACHE[key]
    llvm_ok = False
    reason = ""
    if "llvm_ad_rgb" in mi.variants():
        try:
            mi.set_variant("llvm_ad_rgb")
            version = tuple(dr.detail.llvm_version())
            llvm_ok = version[0] >= 16
            reason = f"Dr.Jit found LLVM {'.'.join(map(str, version))}"
        except Exception as exc:  # no libLLVM at all: set_variant raises ImportError/RuntimeError
            reason = f"llvm_ad_rgb did not load: {exc}"
    else:
        reason = "this Mitsuba build has no llvm_ad_rgb variant"
    if requested == "llvm_ad_rgb" and not llvm_ok:
        raise RuntimeError(f"Mitsuba variant llvm_ad_rgb cannot render RGB here ({reason}; LLVM >= 16 is "
                           f"needed): apt-get install -y libllvm19, or set DRJIT_LIBLLVM_PATH")
    variant = "llvm_ad_rgb" if llvm_ok and requested != "scalar_rgb" else "scalar_rgb"
    _VARIANT_CACHE[key] = variant
    return variant


def aov_to_zdepth(aov_depth: np.ndarray, intrinsics: Intrinsics, near_clip: float) -> np.ndarray:
    """Convert Mitsuba ``aov`` depth (distance along the ray from the near plane) to z-depth.

    Parameters
    ----------
    aov_depth : (H, W) array
        The ``dd.y:depth`` channel; 0 where nothing was hit.
    intrinsics : Intrinsics
        The camera (rays at pixel centres).
    near_clip : float
        The sensor's ``near_clip`` in metres.

    Returns
    -------
    numpy.ndarray
        (H, W) float32 z-depth, 0 where nothing was hit.
    """
    d = np.asarray(aov_depth, dtype=np.float64)
    norm = np.linalg.norm(intrinsics.rays(), axis=-1)
    z = d / norm + near_clip
    return np.where(d > 0, z, 0.0).astype(np.float32)


def sensor_dict(camera: Camera, *, near_clip: float = 0.01, far_clip: float = 1000.0,
                rfilter: str = "box") -> dict:
    """A Mitsuba ``perspective`` sensor matching an OpenCV camera (x intrinsics; see the module notes).

    Parameters
    ----------
    camera : Camera
        Intrinsics and camera-to-world pose.
    near_clip, far_clip : float
        Clip distances in metres.
    rfilter : str
        Reconstruction filter of the film (``box`` keeps each sample in its own pixel).

    Returns
    -------
    dict
        For ``mitsuba.load_dict``.
    """
    mi, _ = _import_mitsuba()
    K = camera.intrinsics
    W, H = K.width, K.height
    to_world = camera.pose @ np.diag([-1.0, -1.0, 1.0, 1.0])
    return {
        "type": "perspective",
        "fov": float(np.degrees(2.0 * np.arctan(W / 2.0 / K.fx))),
        "fov_axis": "x",
        "principal_point_offset_x": float(-(K.cx + 0.5 - W / 2.0) / W),
        "principal_point_offset_y": float(-(K.cy + 0.5 - H / 2.0) / H),
        "near_clip": float(near_clip),
        "far_clip": float(far_clip),
        "to_world": mi.ScalarTransform4f(to_world.tolist()),
        "film": {"type": "hdrfilm", "width": int(W), "height": int(H), "rfilter": {"type": rfilter},
                 "pixel_format": "rgb"},
    }


class _Prepared:
    """The scene as one Mitsuba mesh with a per-face colour attribute."""

    def __init__(self, geometry, mi, lighting: Lighting) -> None:
        self.geometry = geometry
        tris = geometry.triangles
        v0 = tris[:, 0] if len(tris) else np.zeros((0, 3))
        n = np.cross(tris[:, 1] - v0, tris[:, 2] - v0) if len(tris) else np.zeros((0, 3))
        self.normals = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        self.plane_d = np.einsum("ij,ij->i", self.normals, v0)
        self.face_instance = geometry.face_instance
        self.face_table = np.concatenate([[0], geometry.face_instance]).astype(np.int32)
        self.class_lut = geometry.class_lut()
        self.albedo = instance_albedo(geometry.instances)
        self.objects: dict = {}
        if len(geometry.faces):
            props = mi.Properties()
            props["bsdf"] = mi.load_dict({"type": "diffuse",
                                          "reflectance": {"type": "mesh_attribute", "name": "face_color"}})
            mesh = mi.Mesh("scene", len(geometry.vertices), len(geometry.faces), props=props)
            params = mi.traverse(mesh)
            params["vertex_positions"] = mi.Float(geometry.vertices.astype(np.float32).ravel())
            params["faces"] = mi.UInt32(geometry.faces.astype(np.uint32).ravel())
            colors = self.albedo[geometry.face_instance].astype(np.float32)
            mesh.add_attribute("face_color", 3, mi.Float(colors.ravel()))
            params.update()
            self.objects["mesh"] = mesh
        self.scene = mi.load_dict({"type": "scene", **self.objects})


class MitsubaRenderer:
    """Mitsuba 3 renderer. ``render(scene, camera) -> Frame`` with depth, labels, normals and RGB.

    Parameters
    ----------
    variant : str or None
        ``"llvm_ad_rgb"``, ``"scalar_rgb"`` or None (= llvm when it works here, else scalar).
    spp : int
        Samples per pixel of the RGB image.
    seed : int
        Seed of the RGB sampler: the same seed gives the same image.
    rgb : bool
        Render the RGB image (False: depth, labels and normals only).
    depth : str
        ``"rays"`` (exact z-depth at pixel centres, the default) or ``"aov"`` (Mitsuba's aov
        integrator converted to z-depth; a pixel average).
    lighting : Lighting or None
        Headlight intensity (the ambient term is not used by this backend).
    near_clip : float
        Near clip of the sensor in metres.
    """

    name = "mitsuba"

    def __init__(self, variant: str | None = None, spp: int = 16, seed: int = 0, rgb: bool = True,
                 depth: str = "rays", lighting: Lighting | None = None, near_clip: float = 0.01) -> None:
        if int(spp) != spp or spp < 1:
            raise InputError(f"MitsubaRenderer spp must be a positive integer, got {spp!r}")
        if depth not in ("rays", "aov"):
            raise InputError(f"MitsubaRenderer depth must be 'rays' or 'aov', got {depth!r}")
        if not near_clip > 0:
            raise InputError(f"MitsubaRenderer near_clip must be > 0, got {near_clip!r}")
        self.mi, self.dr = _import_mitsuba()
        self.variant = choose_variant(variant)
        self.spp = int(spp)
        self.seed = int(seed)
        self.rgb = bool(rgb)
        self.depth_mode = depth
        self.lighting = lighting or Lighting()
        self.near_clip = float(near_clip)
        self._scene_key = None
        self._prep: _Prepared | None = None

    def _prepare(self, scene: Scene) -> _Prepared:
        # mi.set_variant is process-wide: set it on every call in case another user switched it.
        self.mi.set_variant(self.variant)
        if self._scene_key is not scene or self._prep is None:
            from ..scene.geometry import scene_geometry

            self._prep = _Prepared(scene_geometry(scene), self.mi, self.lighting)
            self._scene_key = scene
        return self._prep

    def render(self, scene: Scene, camera: Camera) -> Frame:
        """Render one view.

        Parameters
        ----------
        scene : Scene
        camera : Camera

        Returns
        -------
        Frame
            z-depth, instance and class ids, normals, and ``rgb`` (uint8) unless ``rgb=False``.
        """
        mi = self.mi
        prep = self._prepare(scene)
        K = camera.intrinsics
        H, W = K.shape
        R, t = camera.pose[:3, :3], camera.pose[:3, 3]
        rays_cam = K.rays().reshape(-1, 3)
        norm = np.linalg.norm(rays_cam, axis=1)
        dirs = (rays_cam / norm[:, None]) @ R.T
        prim = np.zeros(H * W, dtype=np.int64)  # face index + 1, 0 = nothing hit
        z = np.zeros(H * W, dtype=np.float64)
        if len(prep.face_instance):
            o = np.broadcast_to(t, dirs.shape).astype(np.float32)
            d = dirs.astype(np.float32)
            ray = mi.Ray3f(mi.Point3f(o[:, 0], o[:, 1], o[:, 2]), mi.Vector3f(d[:, 0], d[:, 1], d[:, 2]))
            si = prep.scene.ray_intersect(ray)
            hit = np.array(si.is_valid(), dtype=bool).reshape(-1)
            dist = np.array(si.t, dtype=np.float64).reshape(-1)
            index = np.array(si.prim_index, dtype=np.int64).reshape(-1)
            prim = np.where(hit, index + 1, 0)
            z = np.where(hit, dist / norm, 0.0)  # unit ray: z = t * d_z, d_z = 1 / |(x', y', 1)|
        prim = prim.reshape(H, W)
        depth = z.reshape(H, W).astype(np.float32)
        inst = prep.face_table[prim]
        normals = camera_face_normals(prep.normals, prep.plane_d, camera)[prim]
        extra = {"variant": self.variant}
        if self.depth_mode == "aov":
            depth = self._aov_depth(prep, camera)
        rgb = self._rgb(prep, camera) if self.rgb else None
        if rgb is not None:
            extra["spp"] = self.spp
            extra["seed"] = self.seed
        return Frame(depth=depth, instance=inst, class_id=prep.class_lut[inst].astype(np.int32),
                     normals=normals, instances=list(prep.geometry.instances),
                     camera=camera, renderer=self.name, rgb=rgb, extra=extra)

    def _scene_with(self, prep: _Prepared, camera: Camera, integrator: dict, emitters: dict):
        return self.mi.load_dict({"type": "scene", **prep.objects, **emitters, "integrator": integrator,
                                  "sensor": sensor_dict(camera, near_clip=self.near_clip)})

    def _aov_depth(self, prep: _Prepared, camera: Camera) -> np.ndarray:
        K = camera.intrinsics
        if not prep.objects:
            return np.zeros(K.shape, np.float32)
        sc = self._scene_with(prep, camera, {"type": "aov", "aovs": "dd.y:depth"}, {})
        img = np.array(self.mi.render(sc, spp=max(self.spp, 4), seed=self.seed))
        return aov_to_zdepth(img[..., 0], K, self.near_clip)

    def _rgb(self, prep: _Prepared, camera: Camera) -> np.ndarray:
        K = camera.intrinsics
        H, W = K.shape
        if not prep.objects or self.lighting.headlight <= 0:
            return np.zeros((H, W, 3), np.uint8)
        light = {"light": {"type": "point", "position": [float(x) for x in camera.pose[:3, 3]],
                           "intensity": {"type": "rgb", "value": float(self.lighting.headlight)}}}
        sc = self._scene_with(prep, camera, {"type": "direct"}, light)
        img = np.array(self.mi.render(sc, spp=self.spp, seed=self.seed), dtype=np.float64)[..., :3]
        if abs(K.fx - K.fy) > 1e-9 * K.fx:
            img = _resample_rows(img, K)
        return linear_to_srgb8(img)


def _resample_rows(img: np.ndarray, K: Intrinsics) -> np.ndarray:
    """Resample an image rendered with focal ``fx`` on both axes to the vertical focal ``fy``."""
    import cv2

    H, W = img.shape[:2]
    v = np.arange(H, dtype=np.float64)
    src_v = K.cy + (v - K.cy) * (K.fx / K.fy)  # the row of the fx image that looks where row v must
    map_y = np.broadcast_to(src_v[:, None], (H, W)).astype(np.float32)
    map_x = np.broadcast_to(np.arange(W, dtype=np.float32)[None, :], (H, W))
    return cv2.remap(img.astype(np.float32), np.ascontiguousarray(map_x), np.ascontiguousarray(map_y),
                     interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
