"""Packet tracing (rtcIntersect4/8/16 via ctypes + numba) against embreex's one-ray-at-a-time run."""

from __future__ import annotations

import threading
import weakref
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("embreex")
pytest.importorskip("numba")

from synthrgbd import embree_packets as ep  # noqa: E402
from synthrgbd.camera import Intrinsics  # noqa: E402
from synthrgbd.scene import load_scene  # noqa: E402
from synthrgbd.scene.geometry import scene_geometry  # noqa: E402

SCENES = Path(__file__).resolve().parents[1] / "scenes"
SENTINEL = 0x7FC0DEAD  # what trace_packet_raw pre-fills the packet buffer with
# one quad at z = 3, split along its diagonal x = y: prim 0 holds y < x, prim 1 holds y > x
QUAD = np.array(
    [
        [[-10.0, -10.0, 3.0], [10.0, -10.0, 3.0], [10.0, 10.0, 3.0]],
        [[-10.0, -10.0, 3.0], [10.0, 10.0, 3.0], [-10.0, 10.0, 3.0]],
    ]
)
SMALL = Intrinsics(fx=30.0, fy=30.0, cx=18.3, cy=11.7, width=37, height=23)


def camera_rays(K: Intrinsics):
    """raycast.py's _camera_rays: float32 (N, 3) rays and contiguous float32 rx, ry."""
    rays = K.rays().reshape(-1, 3)
    rx, ry = (np.ascontiguousarray(rays[:, k], dtype=np.float32) for k in (0, 1))
    return rays.astype(np.float32), rx, ry


def embreex_trace(tris, K, pose):
    """primID and tfar exactly as raycast.py obtains them from embreex."""
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    scene = rtcore_scene.EmbreeScene()
    TriangleMesh(scene, tris.astype(np.float32))
    rays, _, _ = camera_rays(K)
    R, t = pose[:3, :3], pose[:3, 3]
    dirs = rays @ R.T.astype(np.float32)
    origins = np.empty(rays.shape, dtype=np.float32)
    origins[:] = t
    res = scene.run(origins, dirs, output=1)
    return res["primID"], res["tfar"]


def packet_trace(ps, K, pose, **kw):
    _, rx, ry = camera_rays(K)
    H, W = K.shape
    return ps.trace(pose[:3, :3], pose[:3, 3], rx, ry, W, H, **kw)


@pytest.fixture(scope="module")
def shipped():
    """Two shipped scenes: their triangles and their PacketScenes."""
    out = {}
    for name in ("office_25", "bedroom"):
        scene = load_scene(SCENES / f"{name}.json")
        tris = scene_geometry(scene).triangles
        out[name] = (scene, tris, ep.PacketScene(tris))
    return out


# --- layout, verified against what the library actually writes -----------------------------------


@pytest.mark.parametrize("n", [4, 8, 16])
def test_packet_layout_is_what_embree_writes(n):
    """Fill only the RTCRayN rows, trace, and look at every lane row Embree touched."""
    ps = ep.PacketScene(QUAD)
    f = np.zeros(12 * n, np.float32)
    u = f.view(np.uint32)
    x = (np.arange(n) - n / 2) / n
    f[ep.ROW_DIR_X * n : (ep.ROW_DIR_X + 1) * n] = x
    f[ep.ROW_DIR_Y * n : (ep.ROW_DIR_Y + 1) * n] = 0.1
    f[ep.ROW_DIR_Z * n : (ep.ROW_DIR_Z + 1) * n] = 1.0
    f[ep.ROW_TFAR * n : (ep.ROW_TFAR + 1) * n] = np.inf
    u[ep.ROW_MASK * n : (ep.ROW_MASK + 1) * n] = 0xFFFFFFFF
    u[ep.ROW_ID * n : (ep.ROW_ID + 1) * n] = np.arange(n)
    valid = np.full(n, -1)
    valid[1] = 0  # an inactive lane must stay untouched
    out = ep.trace_packet_raw(ps, n, f, valid)
    rows_f = out[: (out.size // n) * n].reshape(-1, n)
    rows_u = rows_f.view(np.uint32)
    active = valid != 0

    # Embree writes the hit rows 12..20 of active lanes and nothing after them: RTCHitN with
    # RTC_MAX_INSTANCE_LEVEL_COUNT = 1 and instPrimID present (Embree 4.4), 21 rows in all
    assert np.all(rows_u[ep.RAYHIT_ROWS :] == SENTINEL)
    assert np.all(rows_u[12 : ep.RAYHIT_ROWS, ~active] == SENTINEL)
    assert np.all(rows_u[12 : ep.RAYHIT_ROWS, active] != SENTINEL)
    np.testing.assert_allclose(rows_f[ep.ROW_TFAR, active], 3.0, rtol=1e-6)
    assert rows_f[ep.ROW_TFAR, 1] == np.inf  # the inactive lane's ray is not modified either
    # geometric normal (unnormalised, along z for this quad), barycentrics in the triangle
    np.testing.assert_array_equal(rows_f[ep.ROW_NG_X, active], 0.0)
    np.testing.assert_array_equal(rows_f[ep.ROW_NG_Y, active], 0.0)
    assert np.all(np.abs(rows_f[ep.ROW_NG_Z, active]) > 0)
    bu, bv = rows_f[ep.ROW_U, active], rows_f[ep.ROW_V, active]
    assert np.all((bu >= 0) & (bv >= 0) & (bu + bv <= 1))
    expect = np.where(0.1 < x, 0, 1)[active]
    np.testing.assert_array_equal(rows_u[ep.ROW_PRIM_ID, active], expect)
    np.testing.assert_array_equal(rows_u[ep.ROW_GEOM_ID, active], 0)
    np.testing.assert_array_equal(rows_u[ep.ROW_INST_ID, active], ep.RTC_INVALID_GEOMETRY_ID)
    np.testing.assert_array_equal(rows_u[ep.ROW_INST_ID + 1, active], ep.RTC_INVALID_GEOMETRY_ID)


def test_library_is_embree_4():
    assert ep.library_path().split("/")[-1].startswith("libembree4")
    assert 40000 <= ep.embree_version() < 50000


# --- analytic cases ------------------------------------------------------------------------------


@pytest.mark.parametrize("packet", sorted(ep.PACKETS))
def test_quad_in_front_of_identity_camera(packet):
    ps = ep.PacketScene(QUAD)
    prim, tfar = packet_trace(ps, SMALL, np.eye(4), packet=packet)
    H, W = SMALL.shape
    assert prim.shape == tfar.shape == (H * W,)
    assert prim.dtype == np.int32 and tfar.dtype == np.float32
    np.testing.assert_allclose(tfar, 3.0, rtol=1e-6)
    _, rx, ry = camera_rays(SMALL)
    off_diagonal = np.abs(rx - ry) > 1e-4
    assert off_diagonal.sum() > 0.9 * H * W
    np.testing.assert_array_equal(prim[off_diagonal], np.where(ry < rx, 0, 1)[off_diagonal])


def test_misses_are_minus_one_and_inf():
    # the quad behind the camera: R = diag(1, -1, -1) looks along -z
    ps = ep.PacketScene(QUAD)
    pose = np.diag([1.0, -1.0, -1.0, 1.0])
    prim, tfar = packet_trace(ps, SMALL, pose)
    assert np.all(prim == -1) and np.all(tfar == np.inf)
    # from beside the quad, half the rays pass it by
    pose = np.eye(4)
    pose[0, 3] = 10.0
    prim, tfar = packet_trace(ps, SMALL, pose)
    _, rx, _ = camera_rays(SMALL)
    miss = 10.0 + 3.0 * rx > 10.0 + 1e-4
    assert np.all(prim[miss] == -1) and np.all(tfar[miss] == np.inf)
    assert np.all(prim[3.0 * rx < -1e-4] >= 0)


def test_empty_scene():
    ps = ep.PacketScene(np.zeros((0, 3, 3)))
    prim, tfar = packet_trace(ps, SMALL, np.eye(4))
    assert np.all(prim == -1) and np.all(tfar == np.inf)


def test_bad_inputs():
    with pytest.raises(ValueError):
        ep.PacketScene(np.zeros((2, 3)))
    ps = ep.PacketScene(QUAD)
    _, rx, ry = camera_rays(SMALL)
    with pytest.raises(ValueError):
        ps.trace(np.eye(3), np.zeros(3), rx, ry, 36, 23)
    with pytest.raises(ValueError):
        ps.trace(np.eye(3), np.zeros(3), rx, ry, 37, 23, packet=(3, 3))


# --- against embreex on the shipped scenes -------------------------------------------------------


def assert_agrees(prim, tfar, ref_prim, ref_tfar):
    """prim as embreex's but for ties; tfar of the same prim within 1e-5 relative.

    Where two triangles are hit at the same distance (coplanar faces of touching objects), which
    one is "closest" depends on the traversal order, which packets change: office_25 camera 1 has
    43 of 307200 such pixels (99.986 % identical; all on coplanar triangle pairs, |dt| < 1e-6 t).
    So: >= 99.98 % identical, and the differing pixels that are not ties at most 1e-5 of all.
    """
    same = prim == ref_prim
    n_diff = int((~same).sum())
    assert same.mean() >= 0.9998, f"{n_diff} of {same.size} pixels differ"
    both = ~same & (prim >= 0) & (ref_prim >= 0)
    tie = both & (np.abs(tfar - ref_tfar) <= 1e-5 * ref_tfar)
    assert (~same & ~tie).sum() <= 1e-5 * same.size + 1, f"{n_diff} differ, {int(tie.sum())} are ties"
    hit = same & (prim >= 0)
    assert hit.mean() > 0.5
    np.testing.assert_allclose(tfar[hit], ref_tfar[hit], rtol=1e-5)
    assert np.all(tfar[prim < 0] == np.inf)


@pytest.mark.parametrize("name", ["office_25", "bedroom"])
@pytest.mark.parametrize("cam", [0, 1])
@pytest.mark.parametrize("size", ["full", "37x23"])
def test_matches_embreex(shipped, name, cam, size):
    scene, tris, ps = shipped[name]
    camera = scene.cameras[cam]
    K = camera.intrinsics if size == "full" else camera.intrinsics.scaled(37, 23)
    ref_prim, ref_tfar = embreex_trace(tris, K, camera.pose)
    for packet, coherent in [((4, 4), True), ((16, 1), True), ((4, 4), False), ((8, 1), True)]:
        prim, tfar = packet_trace(ps, K, camera.pose, packet=packet, coherent=coherent)
        assert_agrees(prim, tfar, ref_prim, ref_tfar)


def test_crop_with_odd_size_matches_embreex(shipped):
    scene, tris, ps = shipped["office_25"]
    camera = scene.cameras[0]
    K = camera.intrinsics.crop(101, 57, 333, 191)
    ref_prim, ref_tfar = embreex_trace(tris, K, camera.pose)
    assert_agrees(*packet_trace(ps, K, camera.pose), ref_prim, ref_tfar)


# --- determinism, independence, lifetime ---------------------------------------------------------


def test_deterministic(shipped):
    scene, _, ps = shipped["office_25"]
    cam = scene.cameras[0]
    a = packet_trace(ps, cam.intrinsics, cam.pose)
    b = packet_trace(ps, cam.intrinsics, cam.pose)
    assert a[0].tobytes() == b[0].tobytes() and a[1].tobytes() == b[1].tobytes()


def test_two_scenes_do_not_interfere(shipped):
    (s1, _, p1), (s2, _, p2) = shipped["office_25"], shipped["bedroom"]
    c1, c2 = s1.cameras[0], s2.cameras[1]
    alone1 = packet_trace(p1, c1.intrinsics, c1.pose)
    alone2 = packet_trace(p2, c2.intrinsics, c2.pose)
    # interleaved, and then concurrently from threads (the kernel releases the GIL)
    inter = [packet_trace(p, c.intrinsics, c.pose) for p, c in [(p1, c1), (p2, c2), (p1, c1)]]
    results: dict[int, tuple] = {}

    def run(k, p, c):
        results[k] = packet_trace(p, c.intrinsics, c.pose)

    threads = [threading.Thread(target=run, args=(k, *pc)) for k, pc in enumerate([(p1, c1), (p2, c2)] * 3)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for got, want in [(inter[0], alone1), (inter[1], alone2), (inter[2], alone1)] + [
        (results[k], alone1 if k % 2 == 0 else alone2) for k in range(6)
    ]:
        assert got[0].tobytes() == want[0].tobytes() and got[1].tobytes() == want[1].tobytes()


def test_release_on_close_and_gc():
    ps = ep.PacketScene(QUAD)
    fin = ps._finalizer
    ps.close()
    assert ps.closed and not fin.alive
    ps.close()  # idempotent
    with pytest.raises(RuntimeError):
        packet_trace(ps, SMALL, np.eye(4))
    ps = ep.PacketScene(QUAD)
    fin, ref = ps._finalizer, weakref.ref(ps)
    del ps
    assert ref() is None and not fin.alive


# --- packet width from the CPU; frames identical at every width and ISA -------------------------

# the ISAs a test forces through the device config: the machine's own, then AVX2 and SSE4.2 (Embree
# uses no kernels above the one named; on a CPU without AVX2, "isa=avx2" is the machine's own)
ISAS = [None, "avx2", "sse4.2"]


def test_width_follows_the_device_isa():
    for isa, widest in [("sse4.2", 4), ("sse2", 4)]:
        ps = ep.PacketScene(QUAD, config=f"threads=1,isa={isa}")
        assert ps.native_packet_support() == {4: True, 8: False, 16: False}
        assert ps.native_width() == widest and ps.packet == ep.WIDTH_PACKET[widest] == (2, 2)
    native = ep.PacketScene(QUAD)
    support = native.native_packet_support()
    assert native.native_width() == max(n for n in (4, 8, 16) if support[n])
    assert native.packet == ep.WIDTH_PACKET[native.native_width()]
    if support[8]:  # AVX or better: isa=avx2 caps at 8 lanes even on an AVX-512 CPU
        capped = ep.PacketScene(QUAD, config="threads=1,isa=avx2")
        assert capped.native_width() == 8 and capped.packet == (4, 2)


def test_packet_override(monkeypatch):
    assert ep.PacketScene(QUAD, packet=16).packet == (4, 4)
    assert ep.PacketScene(QUAD, packet=(8, 1)).packet == (8, 1)
    monkeypatch.setenv(ep.PACKET_ENV, "4x1")
    assert ep.PacketScene(QUAD).packet == (4, 1)
    monkeypatch.setenv(ep.PACKET_ENV, "8")
    assert ep.PacketScene(QUAD).packet == (4, 2)
    assert ep.PacketScene(QUAD, packet=4).packet == (2, 2)  # the argument wins over the variable
    for bad in ("12", "3x3", "wide"):
        monkeypatch.setenv(ep.PACKET_ENV, bad)
        with pytest.raises(ValueError, match="SYNTHRGBD_EMBREE_PACKET"):
            ep.PacketScene(QUAD)
    monkeypatch.delenv(ep.PACKET_ENV)
    with pytest.raises(ValueError, match="packet"):
        ep.PacketScene(QUAD, packet=(3, 3))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["office_25", "kitchen"])
def test_frames_are_identical_at_every_width_and_isa(name):
    """Every packet shape, under the machine's ISA and forced AVX2 and SSE4.2, renders the same
    bytes: packets of different widths (and ISAs) disagree only on rays through the shared edge of
    two coplanar triangles of one object, whose planes (hence depth, normal, ids) are identical."""
    from synthrgbd.renderers.raycast import RaycastRenderer

    scene = load_scene(SCENES / f"{name}.json")
    ref = {}
    for isa in ISAS:
        for packet in ep.PACKETS:
            r = RaycastRenderer(packet=packet, embree_config=f"isa={isa}" if isa else None)
            for k, cam in enumerate(scene.cameras):
                f = r.render(scene, cam)
                got = [a.tobytes() for a in (f.depth, f.instance, f.class_id, f.normals)]
                if k not in ref:
                    ref[k] = got
                assert got == ref[k], (name, isa, packet, k)


def test_trace_rays_matches_embreex(shipped):
    """trace_rays (arbitrary rays, packets of consecutive ones), as random_room's camera scoring
    uses it, against embreex's per-ray run on the same float32 rays."""
    scene, tris, _ = shipped["office_25"]
    cam = scene.cameras[1]
    K = cam.intrinsics.scaled(160, 120)
    ref_prim, ref_tfar = embreex_trace(tris, K, cam.pose)
    rays, _, _ = camera_rays(K)
    dirs = rays @ cam.pose[:3, :3].T.astype(np.float32)
    orig = np.broadcast_to(cam.pose[:3, 3], dirs.shape)
    for isa in ISAS:
        ps = ep.PacketScene(tris, config="threads=1" + (f",isa={isa}" if isa else ""))
        for coherent in (True, False):
            prim, tfar = ep.trace_rays(ps, orig, dirs, coherent=coherent)
            assert_agrees(prim, tfar, ref_prim, ref_tfar)
    with pytest.raises(ValueError, match="shape"):
        ep.trace_rays(ps, orig[:3], dirs[:4])


def test_device_config_reads_the_isa_cap(monkeypatch):
    monkeypatch.delenv(ep.ISA_ENV, raising=False)
    assert ep.device_config() == "threads=1"
    monkeypatch.setenv(ep.ISA_ENV, "sse4.2")
    assert ep.device_config() == "threads=1,isa=sse4.2"
    assert ep.device_config("isa=avx2") == "threads=1,isa=avx2"  # an explicit ISA wins
    assert ep.PacketScene(QUAD, config=ep.device_config()).native_width() == 4
