"""Packet ray tracing of pinhole primary rays with Embree 4's ``rtcIntersect16`` (or 4/8).

embreex's ``EmbreeScene.run`` calls ``rtcIntersect1`` once per ray from a Cython loop. Primary
camera rays are coherent, which is what Embree's packet API is for: 16 neighbouring pixels share
one BVH traversal. embreex binds no packet types, so this module talks to the Embree library
that the embreex wheel bundles (``embreex.libs/libembree4-*.so.4``) through ctypes, and runs the
loop over packets in a numba kernel that calls ``rtcIntersect16`` through a ctypes function
pointer (numba compiles such calls into direct native calls, no Python in the loop).

Layout facts taken from Embree 4's public headers (``include/embree4/rtcore_ray.h``,
``rtcore_common.h``, ``rtcore_buffer.h``, ``rtcore_geometry.h``, ``rtcore_scene.h``) and checked
empirically by ``tests/test_embree_packets.py``:

* ``RTCRayHitN`` is ``RTCRayN`` followed by ``RTCHitN``, both structure-of-arrays of N 32-bit
  lanes. Ray: org_x, org_y, org_z, tnear, dir_x, dir_y, dir_z, time, tfar, mask, id, flags
  (12 N-lane rows); hit: Ng_x, Ng_y, Ng_z, u, v, primID, geomID, instID[L] (and, in builds with
  instance arrays, instPrimID[L]) where L = RTC_MAX_INSTANCE_LEVEL_COUNT (1 by default). So
  tfar is float row 8, primID is row 12 + 5 and geomID row 12 + 6. The bundled 4.4 writes
  exactly rows 12..20 of active lanes (L = 1 with instPrimID: 21 rows, 1344 bytes for N = 16).
  Only rows up to geomID are read here; the buffer is over-allocated (4 KiB) regardless.
* ``rtcIntersect16`` needs the packet aligned to 64 bytes (32 for 8, 16 for 4); the valid mask
  (-1 active, 0 inactive per lane) is aligned the same way, as Embree loads it as one vector.
* Embree 4's signature is ``rtcIntersect16(const int* valid, RTCScene, RTCRayHit16*,
  RTCIntersectArguments* args)``; ``args`` may be NULL (the C++ header defaults it to nullptr and
  the library then uses default arguments).
* ``RTCIntersectArguments.flags = RTC_RAY_QUERY_FLAG_COHERENT`` (1 << 16) is what makes packets
  pay off: with Embree's default (incoherent) flags rtcIntersect16 was only ~2x faster than
  embreex's rtcIntersect1 loop here, with the coherent flag ~6x.
* Shared vertex buffers must be readable with a 16-byte load at the last element: a float3
  buffer needs at least 4 bytes of padding at its end (we add 16).
"""

from __future__ import annotations

import ctypes
import glob
import os
import weakref

import numpy as np
from numba import njit

# --- enum values (rtcore_buffer.h, rtcore_common.h, rtcore_geometry.h, rtcore_scene.h) ----------
RTC_BUFFER_TYPE_INDEX = 0
RTC_BUFFER_TYPE_VERTEX = 1
RTC_FORMAT_UINT3 = 0x5003
RTC_FORMAT_FLOAT3 = 0x9003
RTC_GEOMETRY_TYPE_TRIANGLE = 0
RTC_INVALID_GEOMETRY_ID = 0xFFFFFFFF

RTC_SCENE_FLAG_NONE = 0
RTC_SCENE_FLAG_DYNAMIC = 1 << 0
RTC_SCENE_FLAG_COMPACT = 1 << 1
RTC_SCENE_FLAG_ROBUST = 1 << 2

RTC_BUILD_QUALITY_LOW = 0
RTC_BUILD_QUALITY_MEDIUM = 1  # Embree's default
RTC_BUILD_QUALITY_HIGH = 2

RTC_DEVICE_PROPERTY_VERSION = 0
RTC_DEVICE_PROPERTY_NATIVE_RAY4_SUPPORTED = 32
RTC_DEVICE_PROPERTY_NATIVE_RAY8_SUPPORTED = 33
RTC_DEVICE_PROPERTY_NATIVE_RAY16_SUPPORTED = 34

RTC_ERRORS = {
    0: "RTC_ERROR_NONE",
    1: "RTC_ERROR_UNKNOWN",
    2: "RTC_ERROR_INVALID_ARGUMENT",
    3: "RTC_ERROR_INVALID_OPERATION",
    4: "RTC_ERROR_OUT_OF_MEMORY",
    5: "RTC_ERROR_UNSUPPORTED_CPU",
    6: "RTC_ERROR_CANCELLED",
}

# --- packet layout (float/uint32 lane rows of RTCRayHitN, see the module docstring) -------------
ROW_ORG_X, ROW_ORG_Y, ROW_ORG_Z, ROW_TNEAR = 0, 1, 2, 3
ROW_DIR_X, ROW_DIR_Y, ROW_DIR_Z, ROW_TIME = 4, 5, 6, 7
ROW_TFAR, ROW_MASK, ROW_ID, ROW_FLAGS = 8, 9, 10, 11
ROW_NG_X, ROW_NG_Y, ROW_NG_Z, ROW_U, ROW_V = 12, 13, 14, 15, 16
ROW_PRIM_ID, ROW_GEOM_ID, ROW_INST_ID = 17, 18, 19
#: rows of RTCRayHitN with L = 1 and instPrimID present (12 ray + 9 hit); 20 without instPrimID
RAYHIT_ROWS = 21
#: the packet buffer: 64 rows of 16 lanes (4 KiB), three times what Embree 4.4 with L = 1 needs,
#: so a wrong guess about instance levels cannot make Embree write outside it
PACKET_FLOATS = 64 * 16
#: the valid mask sits after that, in its own 64-byte-aligned row
VALID_OFFSET = PACKET_FLOATS
#: then RTCIntersectArguments (rtcore_scene.h, Embree >= 4.1): RTCRayQueryFlags flags;
#: RTCFeatureFlags feature_mask; RTCRayQueryContext* context; RTCFilterFunctionN filter;
#: RTCIntersectFunctionN intersect; [float minWidthDistanceFactor] - at most 40 bytes, given 64
ARGS_OFFSET = PACKET_FLOATS + 16
BUFFER_FLOATS = PACKET_FLOATS + 32

RTC_RAY_QUERY_FLAG_INCOHERENT = 0
RTC_RAY_QUERY_FLAG_COHERENT = 1 << 16
RTC_FEATURE_FLAGS_ALL = 0xFFFFFFFF

#: packet shapes (tile width, tile height) -> the rtcIntersectN that traces them
PACKETS = {(4, 4): 16, (16, 1): 16, (4, 2): 8, (8, 1): 8, (2, 2): 4, (4, 1): 4}
#: the shape used for each width: the squarest tile (the most coherent rays). On the AMD EPYC
#: (AVX2) machine of issue 13, office_25 camera 0: (4, 2) 18.1 ms, (8, 1) 18.8 ms, (2, 2) 28.3 ms,
#: and (4, 4) 50.7 ms, since rtcIntersect16 is emulated (two 8-wide passes) without AVX-512.
WIDTH_PACKET = {16: (4, 4), 8: (4, 2), 4: (2, 2)}
#: the widest packet, used where the CPU runs it natively (AVX-512); see PacketScene.packet
DEFAULT_PACKET = (4, 4)
#: environment override of the automatic choice: a width (4, 8, 16) or a shape "WxH" (e.g. "8x1")
PACKET_ENV = "SYNTHRGBD_EMBREE_PACKET"
#: environment cap on Embree's ISA for the raycast renderer (e.g. "sse4.2", "avx2"): what an older
#: CPU would run, for reproducibility checks (docs/reproducibility.md)
ISA_ENV = "SYNTHRGBD_EMBREE_ISA"


def device_config(extra: str | None = None) -> str:
    """The raycast renderer's ``rtcNewDevice`` string: one build thread, ``extra`` settings, and
    ``isa=$SYNTHRGBD_EMBREE_ISA`` when that is set and ``extra`` names no ISA."""
    parts = ["threads=1"] + ([extra] if extra else [])
    isa = os.environ.get(ISA_ENV, "").strip()
    if isa and "isa=" not in (extra or ""):
        parts.append(f"isa={isa}")
    return ",".join(parts)

_LIB: ctypes.CDLL | None = None
_INTERSECT: dict[int, object] = {}


def library_path() -> str:
    """Path of the Embree 4 shared library bundled in the embreex wheel."""
    try:
        import embreex
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("synthrgbd.embree_packets needs embreex (pip install embreex)") from exc
    site = os.path.dirname(os.path.dirname(os.path.abspath(embreex.__file__)))
    pattern = os.path.join(site, "embreex.libs", "libembree4*.so*")
    found = sorted(glob.glob(pattern))
    if not found:
        raise ImportError(f"no Embree 4 library matching {pattern} (the embreex wheel should bundle it)")
    return found[0]


def _load() -> ctypes.CDLL:
    """Load libembree4 once and declare the prototypes used here."""
    global _LIB
    if _LIB is not None:
        return _LIB
    path = library_path()
    try:
        lib = ctypes.CDLL(path)
    except OSError as exc:
        raise ImportError(f"cannot load the Embree library {path}: {exc}") from exc
    vp, u32, i32, sz = ctypes.c_void_p, ctypes.c_uint, ctypes.c_int, ctypes.c_size_t
    protos = {
        "rtcNewDevice": (vp, [ctypes.c_char_p]),
        "rtcReleaseDevice": (None, [vp]),
        "rtcGetDeviceError": (i32, [vp]),
        "rtcGetDeviceProperty": (ctypes.c_ssize_t, [vp, i32]),
        "rtcNewScene": (vp, [vp]),
        "rtcReleaseScene": (None, [vp]),
        "rtcSetSceneFlags": (None, [vp, i32]),
        "rtcSetSceneBuildQuality": (None, [vp, i32]),
        "rtcCommitScene": (None, [vp]),
        "rtcNewGeometry": (vp, [vp, i32]),
        "rtcSetSharedGeometryBuffer": (None, [vp, i32, u32, i32, vp, sz, sz, sz]),
        "rtcCommitGeometry": (None, [vp]),
        "rtcAttachGeometry": (u32, [vp, vp]),
        "rtcReleaseGeometry": (None, [vp]),
    }
    for name, (res, args) in protos.items():
        try:
            fn = getattr(lib, name)
        except AttributeError as exc:
            raise ImportError(f"{path} does not export {name}: not an Embree 4 library?") from exc
        fn.restype, fn.argtypes = res, args
    # For the numba kernel every argument is a plain uintp (pointer-sized integer): numba passes
    # integers to a ctypes function without conversions, and on the x86-64 / AArch64 C ABIs a
    # pointer and a size_t travel identically. The prototype is a CFUNCTYPE object passed to the
    # kernel as an argument (not a global) so that the kernel's on-disk cache holds no address.
    proto = ctypes.CFUNCTYPE(None, sz, sz, sz, sz)
    for n in (4, 8, 16):
        sym = getattr(lib, f"rtcIntersect{n}", None)
        if sym is None:
            raise ImportError(f"{path} does not export rtcIntersect{n}")
        _INTERSECT[n] = proto(ctypes.cast(sym, ctypes.c_void_p).value)
    _LIB = lib
    return lib


def embree_version() -> int:
    """RTC_DEVICE_PROPERTY_VERSION of the bundled library, e.g. 40400 for 4.4.0."""
    lib = _load()
    dev = lib.rtcNewDevice(None)
    if not dev:
        raise RuntimeError(f"rtcNewDevice failed: {_error_name(lib.rtcGetDeviceError(None))}")
    try:
        return int(lib.rtcGetDeviceProperty(dev, RTC_DEVICE_PROPERTY_VERSION))
    finally:
        lib.rtcReleaseDevice(dev)


def _error_name(code: int) -> str:
    return f"{RTC_ERRORS.get(code, 'unknown error')} ({code})"


def _release(lib: ctypes.CDLL, scene: int, device: int, keep_alive: tuple) -> None:
    """Finalizer: the scene first (it references the device and the shared buffers)."""
    if scene:
        lib.rtcReleaseScene(scene)
    if device:
        lib.rtcReleaseDevice(device)
    del keep_alive  # the shared vertex/index arrays may go only after the scene


@njit(nogil=True, cache=True, inline="always")
def _packet_buffer(query_flags):
    """A zeroed packet buffer (float32 ``f`` with its uint32 view ``u``) and valid mask, 64-byte
    aligned (NRT's allocation is not guaranteed to be), with the RTCIntersectArguments set. Made per
    call, so concurrent calls (the kernels release the GIL) share nothing Embree could write to."""
    buf = np.empty(BUFFER_FLOATS + 16, np.float32)
    skip = ((64 - buf.ctypes.data % 64) % 64) // 4
    f = buf[skip : skip + BUFFER_FLOATS]
    u = f.view(np.uint32)
    valid = f[VALID_OFFSET : VALID_OFFSET + 16].view(np.int32)
    f[:] = 0.0  # also: NULL context, filter and intersect pointers in the arguments
    u[ARGS_OFFSET] = np.uint32(query_flags)
    u[ARGS_OFFSET + 1] = np.uint32(RTC_FEATURE_FLAGS_ALL)
    return f, u, valid


@njit(nogil=True, cache=True)
def _trace_kernel(
    intersect, n, scene, query_flags, R, t, rx, ry, width, height, tile_w, tile_h, prim, tfar
):
    """Trace every pixel in packets of ``n = tile_w * tile_h`` rays; fill ``prim`` and ``tfar``.

    ``intersect`` is ``rtcIntersect{n}`` (ctypes prototype of four uintp), ``query_flags`` the
    RTCRayQueryFlags of the RTCIntersectArguments passed with every packet (:func:`_packet_buffer`).
    """
    f, u, valid = _packet_buffer(query_flags)
    packet_addr = f.ctypes.data
    valid_addr = valid.ctypes.data
    args_addr = f[ARGS_OFFSET:].ctypes.data
    r00, r01, r02 = np.float32(R[0, 0]), np.float32(R[0, 1]), np.float32(R[0, 2])
    r10, r11, r12 = np.float32(R[1, 0]), np.float32(R[1, 1]), np.float32(R[1, 2])
    r20, r21, r22 = np.float32(R[2, 0]), np.float32(R[2, 1]), np.float32(R[2, 2])
    ox, oy, oz = np.float32(t[0]), np.float32(t[1]), np.float32(t[2])
    inf = np.float32(np.inf)
    invalid = np.uint32(0xFFFFFFFF)
    for ty in range(0, height, tile_h):
        for tx in range(0, width, tile_w):
            for k in range(n):
                v = ty + k // tile_w
                c = tx + k % tile_w
                x = np.float32(0.0)
                y = np.float32(0.0)
                if v < height and c < width:
                    valid[k] = -1
                    i = v * width + c
                    x = rx[i]
                    y = ry[i]
                else:
                    valid[k] = 0  # a harmless ray along the optical axis that Embree ignores
                f[ROW_ORG_X * n + k] = ox
                f[ROW_ORG_Y * n + k] = oy
                f[ROW_ORG_Z * n + k] = oz
                f[ROW_TNEAR * n + k] = 0.0
                # world direction = R @ (x, y, 1), float32 like raycast.py's rays_cam @ R.T
                f[ROW_DIR_X * n + k] = r00 * x + r01 * y + r02
                f[ROW_DIR_Y * n + k] = r10 * x + r11 * y + r12
                f[ROW_DIR_Z * n + k] = r20 * x + r21 * y + r22
                f[ROW_TIME * n + k] = 0.0
                f[ROW_TFAR * n + k] = inf
                u[ROW_MASK * n + k] = invalid  # 0xFFFFFFFF: every geometry
                u[ROW_ID * n + k] = k
                u[ROW_FLAGS * n + k] = 0
                u[ROW_PRIM_ID * n + k] = invalid
                u[ROW_GEOM_ID * n + k] = invalid  # stays so on a miss
                u[ROW_INST_ID * n + k] = invalid
            intersect(valid_addr, scene, packet_addr, args_addr)
            for k in range(n):
                v = ty + k // tile_w
                c = tx + k % tile_w
                if v < height and c < width:
                    i = v * width + c
                    if u[ROW_GEOM_ID * n + k] != invalid:
                        prim[i] = np.int32(u[ROW_PRIM_ID * n + k])
                        tfar[i] = f[ROW_TFAR * n + k]
                    else:
                        prim[i] = -1
                        tfar[i] = inf


@njit(nogil=True, cache=True)
def _trace_rays_kernel(intersect, n, scene, query_flags, org, dirs, prim, tfar):
    """Trace arbitrary rays (float32 (N, 3) origins and directions, tnear 0, tfar inf) in packets
    of ``n`` consecutive rays; fill ``prim`` (-1 = miss) and ``tfar`` (inf = miss)."""
    f, u, valid = _packet_buffer(query_flags)
    packet_addr = f.ctypes.data
    valid_addr = valid.ctypes.data
    args_addr = f[ARGS_OFFSET:].ctypes.data
    inf = np.float32(np.inf)
    invalid = np.uint32(0xFFFFFFFF)
    N = org.shape[0]
    for base in range(0, N, n):
        for k in range(n):
            i = base + k
            if i < N:
                valid[k] = -1
                f[ROW_ORG_X * n + k] = org[i, 0]
                f[ROW_ORG_Y * n + k] = org[i, 1]
                f[ROW_ORG_Z * n + k] = org[i, 2]
                f[ROW_DIR_X * n + k] = dirs[i, 0]
                f[ROW_DIR_Y * n + k] = dirs[i, 1]
                f[ROW_DIR_Z * n + k] = dirs[i, 2]
            else:
                valid[k] = 0
                f[ROW_ORG_X * n + k] = 0.0
                f[ROW_ORG_Y * n + k] = 0.0
                f[ROW_ORG_Z * n + k] = 0.0
                f[ROW_DIR_X * n + k] = 0.0
                f[ROW_DIR_Y * n + k] = 0.0
                f[ROW_DIR_Z * n + k] = 1.0
            f[ROW_TNEAR * n + k] = 0.0
            f[ROW_TIME * n + k] = 0.0
            f[ROW_TFAR * n + k] = inf
            u[ROW_MASK * n + k] = invalid
            u[ROW_ID * n + k] = k
            u[ROW_FLAGS * n + k] = 0
            u[ROW_PRIM_ID * n + k] = invalid
            u[ROW_GEOM_ID * n + k] = invalid
            u[ROW_INST_ID * n + k] = invalid
        intersect(valid_addr, scene, packet_addr, args_addr)
        for k in range(n):
            i = base + k
            if i < N:
                if u[ROW_GEOM_ID * n + k] != invalid:
                    prim[i] = np.int32(u[ROW_PRIM_ID * n + k])
                    tfar[i] = f[ROW_TFAR * n + k]
                else:
                    prim[i] = -1
                    tfar[i] = inf


class PacketScene:
    """An Embree 4 scene of triangles traced with ray packets.

    Parameters
    ----------
    triangles : (F, 3, 3) array
        Triangle corners in the world frame (cast to float32). Triangle f gets primID f.
    flags : int
        ``RTC_SCENE_FLAG_*`` bits for ``rtcSetSceneFlags`` (default none, as embreex).
    quality : int
        ``RTC_BUILD_QUALITY_*`` for ``rtcSetSceneBuildQuality`` (default MEDIUM, Embree's default).
    config : str or None
        ``rtcNewDevice`` configuration string, e.g. ``"threads=1"`` or ``"threads=1,isa=sse4.2"``
        (Embree then uses no kernels above that ISA; None: Embree's defaults).
    packet : int, (int, int) or None
        The packet :meth:`trace` uses by default: a width (4, 8 or 16, traced as
        ``WIDTH_PACKET[width]``) or a shape from ``PACKETS``. None: the ``SYNTHRGBD_EMBREE_PACKET``
        environment variable if set (``"8"`` or ``"8x1"``), else the widest packet this device
        runs natively (:meth:`native_width`: 16 on AVX-512, 8 on AVX/AVX2, 4 on SSE and NEON).
        Every width gives the same frames (``tests/test_embree_packets.py``); only speed differs.

    The scene and its device are released when the object is garbage-collected or :meth:`close`
    is called. Tracing is thread-safe: a committed Embree scene may be traced concurrently and
    each :meth:`trace` call uses its own packet buffer.
    """

    def __init__(
        self,
        triangles: np.ndarray,
        *,
        flags: int = RTC_SCENE_FLAG_NONE,
        quality: int = RTC_BUILD_QUALITY_MEDIUM,
        config: str | None = None,
        packet: int | tuple[int, int] | None = None,
    ) -> None:
        lib = _load()
        chosen = _parse_packet(packet if packet is not None else os.environ.get(PACKET_ENV) or None)
        tris = np.asarray(triangles, dtype=np.float64)
        if tris.ndim != 3 or tris.shape[1:] != (3, 3):
            raise ValueError(f"triangles must have shape (F, 3, 3), got {tris.shape}")
        F = len(tris)
        if F >= 2**31 // 3:
            raise ValueError(f"too many triangles for 32-bit indices: {F}")
        self.n_faces = F
        # Vertices: the corners as they come (3F of them, no welding needed for ray casting), plus
        # 4 floats of padding so Embree's 16-byte load of the last float3 stays inside the array.
        vertices = np.zeros(3 * F * 3 + 4, dtype=np.float32)
        vertices[: 9 * F] = tris.reshape(-1)
        indices = np.arange(3 * F, dtype=np.uint32)
        self._vertices, self._indices = vertices, indices

        device = lib.rtcNewDevice(config.encode() if config is not None else None)
        if not device:
            raise RuntimeError(f"rtcNewDevice failed: {_error_name(lib.rtcGetDeviceError(None))}")
        scene = lib.rtcNewScene(device)
        self._lib, self._device, self._scene = lib, device, scene or 0
        # registered before any further call, so that a failure below still frees what exists
        self._finalizer = weakref.finalize(self, _release, lib, scene or 0, device, (vertices, indices))
        if not scene:
            self._raise("rtcNewScene")
        lib.rtcSetSceneFlags(scene, int(flags))
        lib.rtcSetSceneBuildQuality(scene, int(quality))
        if F:
            geom = lib.rtcNewGeometry(device, RTC_GEOMETRY_TYPE_TRIANGLE)
            if not geom:
                self._raise("rtcNewGeometry")
            try:
                lib.rtcSetSharedGeometryBuffer(
                    geom, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, vertices.ctypes.data, 0, 12, 3 * F
                )
                lib.rtcSetSharedGeometryBuffer(
                    geom, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, indices.ctypes.data, 0, 12, F
                )
                lib.rtcCommitGeometry(geom)
                self.geom_id = int(lib.rtcAttachGeometry(scene, geom))
            finally:
                lib.rtcReleaseGeometry(geom)  # the scene holds its own reference now
        lib.rtcCommitScene(scene)
        code = lib.rtcGetDeviceError(device)
        if code:
            self._raise("building the scene", code)
        self.config = config
        #: the (tile width, tile height) that :meth:`trace` uses when given no ``packet``
        self.packet: tuple[int, int] = chosen if chosen is not None else WIDTH_PACKET[self.native_width()]

    def _raise(self, what: str, code: int | None = None) -> None:
        if code is None:
            code = self._lib.rtcGetDeviceError(self._device)
        self.close()
        raise RuntimeError(f"Embree: {what} failed with {_error_name(code)}")

    @property
    def closed(self) -> bool:
        return not self._finalizer.alive

    def close(self) -> None:
        """Release the Embree scene and device now (idempotent)."""
        self._finalizer()

    def native_packet_support(self) -> dict[int, bool]:
        """Whether the library has native (not emulated) rtcIntersect4/8/16 on this CPU."""
        get = self._lib.rtcGetDeviceProperty
        props = {
            4: RTC_DEVICE_PROPERTY_NATIVE_RAY4_SUPPORTED,
            8: RTC_DEVICE_PROPERTY_NATIVE_RAY8_SUPPORTED,
            16: RTC_DEVICE_PROPERTY_NATIVE_RAY16_SUPPORTED,
        }
        return {n: bool(get(self._device, p)) for n, p in props.items()}

    def native_width(self) -> int:
        """The widest packet (16, 8 or 4) this device traces natively; 4 if none is native."""
        native = self.native_packet_support()
        return next((n for n in (16, 8, 4) if native[n]), 4)

    def isa(self) -> str:
        """The widest SIMD kernels this device uses, as far as Embree tells: "avx512" (native
        16-wide), "avx2" (8-wide; AVX without AVX2 also reads so), "sse" (4-wide) or
        "sse/neon" elsewhere than x86-64."""
        w = self.native_width()
        return {16: "avx512", 8: "avx2", 4: "sse"}[w]

    def trace(
        self,
        R: np.ndarray,
        t: np.ndarray,
        rx: np.ndarray,
        ry: np.ndarray,
        width: int,
        height: int,
        *,
        packet: tuple[int, int] | None = None,
        coherent: bool = True,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Trace the pinhole primary rays of a ``width x height`` image.

        Pixel (v, u) has the camera-frame direction (rx[v*W+u], ry[v*W+u], 1) (raycast.py's
        ``_camera_rays``), the world direction ``R @ that`` (R the camera-to-world rotation,
        applied in float32) and the origin ``t``; tnear 0, tfar inf, mask 0xFFFFFFFF.
        ``packet`` is the (width, height) of the pixel block per packet: (4, 4) or (16, 1) use
        rtcIntersect16, (4, 2) / (8, 1) rtcIntersect8, (2, 2) / (4, 1) rtcIntersect4; None:
        :attr:`packet` (chosen from the CPU when the scene was built).

        Returns ``(prim, tfar)``: int32 (H*W,) primIDs, -1 for a miss; float32 (H*W,) hit
        distances along the (unnormalised, z = 1) ray, i.e. the z-depth; ``inf`` for a miss.
        """
        if self.closed:
            raise RuntimeError("PacketScene is closed")
        if packet is None:
            packet = self.packet
        if packet not in PACKETS:
            raise ValueError(f"packet must be one of {sorted(PACKETS)}, got {packet!r}")
        width, height = int(width), int(height)
        npx = width * height
        rx = np.ascontiguousarray(rx, dtype=np.float32).reshape(-1)
        ry = np.ascontiguousarray(ry, dtype=np.float32).reshape(-1)
        if width < 1 or height < 1 or rx.size != npx or ry.size != npx:
            raise ValueError(f"rx/ry must hold width*height = {npx} values, got {rx.size} and {ry.size}")
        R = np.ascontiguousarray(R, dtype=np.float32)
        t = np.ascontiguousarray(t, dtype=np.float32).reshape(-1)
        if R.shape != (3, 3) or t.shape != (3,):
            raise ValueError(f"R must be 3x3 and t of length 3, got {R.shape} and {t.shape}")
        prim = np.empty(npx, np.int32)
        tfar = np.empty(npx, np.float32)
        n = PACKETS[packet]
        flags = RTC_RAY_QUERY_FLAG_COHERENT if coherent else RTC_RAY_QUERY_FLAG_INCOHERENT
        _trace_kernel(
            _INTERSECT[n], n, self._scene, flags, R, t, rx, ry, width, height, *packet, prim, tfar
        )
        return prim, tfar


def trace_rays(scene: PacketScene, origins: np.ndarray, directions: np.ndarray, *,
               coherent: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Trace arbitrary rays in packets of ``scene.packet``'s width (consecutive rays share one).

    Parameters
    ----------
    origins, directions : (N, 3) arrays
        Cast to float32 (as embreex's ``EmbreeScene.run`` does); tnear 0, tfar inf.
    coherent : bool
        ``RTC_RAY_QUERY_FLAG_COHERENT`` (for rays that are neighbours in an image).

    Returns
    -------
    (prim, tfar) : int32 (N,) primIDs (-1 = miss), float32 (N,) hit distances (inf = miss), as
        embreex's ``run(..., output=1)`` gives ``primID`` and ``tfar``.
    """
    if scene.closed:
        raise RuntimeError("PacketScene is closed")
    org = np.ascontiguousarray(origins, dtype=np.float32).reshape(-1, 3)
    dirs = np.ascontiguousarray(directions, dtype=np.float32).reshape(-1, 3)
    if org.shape != dirs.shape:
        raise ValueError(f"origins and directions differ in shape: {org.shape} and {dirs.shape}")
    prim = np.empty(len(org), np.int32)
    tfar = np.empty(len(org), np.float32)
    n = PACKETS[scene.packet]
    flags = RTC_RAY_QUERY_FLAG_COHERENT if coherent else RTC_RAY_QUERY_FLAG_INCOHERENT
    _trace_rays_kernel(_INTERSECT[n], n, scene._scene, flags, org, dirs, prim, tfar)
    return prim, tfar


def _parse_packet(value) -> tuple[int, int] | None:
    """A packet given as a width, a shape or a string ("8", "4x2") -> a shape of PACKETS."""
    if value is None:
        return None
    orig = value
    if isinstance(value, str):
        text = value.strip().lower()
        try:
            value = tuple(int(v) for v in text.split("x")) if "x" in text else int(text)
        except ValueError:
            value = None
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool) and int(value) in WIDTH_PACKET:
        return WIDTH_PACKET[int(value)]
    if isinstance(value, (tuple, list)) and tuple(value) in PACKETS:
        return tuple(int(v) for v in value)
    raise ValueError(
        f"packet: expected a width {sorted(WIDTH_PACKET)} or a shape {sorted(PACKETS)} "
        f"(from the argument or ${PACKET_ENV}), got {orig!r}"
    )


def trace_packet_raw(scene: PacketScene, n: int, fill: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Trace one packet from a raw float32 buffer and return the buffer afterwards (for tests).

    ``fill`` (at most PACKET_FLOATS float32 values, viewed as the RTCRayHitN lanes) is copied
    into a 64-byte aligned buffer whose remaining floats are NaN sentinels, so a caller can see
    exactly which lanes Embree wrote. Goes through ctypes directly, not the numba kernel.
    """
    if scene.closed:
        raise RuntimeError("PacketScene is closed")
    raw = np.empty(BUFFER_FLOATS + 16, np.float32)
    skip = ((64 - raw.ctypes.data % 64) % 64) // 4
    buf = raw[skip : skip + BUFFER_FLOATS]
    buf.view(np.uint32)[:] = 0x7FC0DEAD  # a NaN payload Embree would never produce
    fill = np.asarray(fill, dtype=np.float32).reshape(-1)
    buf[: fill.size] = fill
    mask = buf[VALID_OFFSET : VALID_OFFSET + 16].view(np.int32)
    mask[:n] = np.asarray(valid, dtype=np.int32)
    _INTERSECT[n](mask.ctypes.data, scene._scene, buf.ctypes.data, 0)
    return buf[:PACKET_FLOATS].copy()
