"""kinect_v1's compiled kernels (issue 28) give the bytes of the numpy code they replaced
(tests/_reference_sensor.py keeps it): every step but the lateral shifts' draw, whose fast table draw
is checked for its distribution here and for the validate-noise statistics in docs/log/issue-28.md."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import ndtr

from synthrgbd.camera import Intrinsics
from synthrgbd.errors import InputError
from synthrgbd.renderers import make_renderer
from synthrgbd.sensor import components as C
from synthrgbd.sensor import get_model, kernels
from synthrgbd.sensor import missing as M
from tests._reference_sensor import (
    cos_incidence_before,
    drop_before,
    kinect_v1_before_issue28,
    shadow_lit_before,
)
from tests.conftest import bed_table_render

K = Intrinsics().scaled(160, 120)
#: kinect_v1's hole model before its refit (issue 28, part 1): the bytes the reference code gives.
OLD_HOLES = {"blob_px": 3.0, "speckle_probability": 0.0005, "edge_along_px": 0.0}


@pytest.fixture(scope="module")
def frame():
    f = bed_table_render()
    depth = f.depth.copy()
    depth[5:9, 10:30] = np.nan
    depth[30, 30:50] = 9.5
    depth[31, 30:50] = 0.45  # below the range: p = 1 pixels for the drop
    normals = f.normals.copy()
    normals[50:52, :] = np.nan
    normals[60, 10:20] = np.inf
    return depth, normals


@pytest.mark.parametrize("normals_kind", ["float32", "float64", "none"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kinect_v1_bytes_unchanged_but_the_draw(frame, normals_kind, seed):
    depth, normals = frame
    n = {"float32": normals.astype(np.float32), "float64": normals.astype(np.float64),
         "none": None}[normals_kind]
    now = get_model("kinect_v1", lateral_method="opencv", draws="legacy", **OLD_HOLES)
    before = kinect_v1_before_issue28(**OLD_HOLES)
    a = now.apply(depth, rng=np.random.default_rng(seed), camera=K, normals=n)
    b = before.apply(depth, rng=np.random.default_rng(seed), camera=K, normals=n)
    assert a.tobytes() == b.tobytes()
    assert (a > 0).sum() > 1000  # a frame, not an empty one


def test_kinect_v1_bytes_unchanged_on_a_full_frame():
    from synthrgbd.scene import load_scene
    from tests.conftest import REPO

    scene = load_scene(REPO / "scenes" / "office_25.json")
    f = make_renderer("raycast").render(scene, scene.cameras[0])
    for kw in ({}, {"edge_power": 2.0, "edge_peak": 0.9}, {"edge_power": 1.0, "near_probability": 0.5}):
        a = get_model("kinect_v1", lateral_method="opencv", draws="legacy", **OLD_HOLES, **kw).apply(
            f.depth, rng=np.random.default_rng(7), camera=f.camera.intrinsics, normals=f.normals)
        b = kinect_v1_before_issue28(**OLD_HOLES, **kw).apply(f.depth, rng=np.random.default_rng(7),
                                                  camera=f.camera.intrinsics, normals=f.normals)
        assert a.tobytes() == b.tobytes(), kw


def test_shadow_kernel_matches_the_numpy_z_buffer(frame):
    depth, _ = frame
    z = np.where(np.isfinite(depth) & (depth > 0), depth, 0).astype(np.float32)
    for base in ((0.075, 0, 0), (-0.2, 0.05, 0.1), (3.0, 0, 0), (0.0, 0.0, 5.0)):
        s = C.ProjectorShadow(base, 0.02)
        got, want = s.lit(z, K), shadow_lit_before(s, z, K)
        assert np.array_equal(got, want), base
    assert not C.ProjectorShadow().lit(np.zeros((10, 12), np.float32), K.scaled(12, 10)).any()
    # a far baseline leaves points outside the projector's 3W x 3H grid lit, as before
    assert (~C.ProjectorShadow((3.0, 0, 0)).lit(z, K) & (z > 0)).sum() > 0


def test_cos_kernel_matches_numpy(frame):
    depth, normals = frame
    z = np.where(np.isfinite(depth) & (depth > 0), depth, 0).astype(np.float32)
    for n in (normals.astype(np.float32), normals.astype(np.float64), None):
        ctx = C.Context(np.random.default_rng(0), K, n, z)
        ref = C.Context(np.random.default_rng(0), K, n, z)
        assert ctx.cos_incidence().tobytes() == cos_incidence_before(ref).tobytes()


def test_float32_degrees_factor_is_numpys_degrees(frame):
    """x * DEG_F32 is np.degrees(x) for float32 x: every 61st float32 in [0, pi] (the arccos range;
    an exhaustive run over all 1.08e9 found none differing), and the context's incidence angle."""
    lo, hi = (int(np.float32(v).view(np.uint32)) for v in (0.0, np.pi))
    x = np.arange(lo, hi + 1, 61, dtype=np.uint32).view(np.float32)
    assert x.size > 1.7e7 and np.array_equal(np.degrees(x), x * C.DEG_F32)
    depth, normals = frame
    ctx = C.Context(np.random.default_rng(0), K, normals.astype(np.float32), depth)
    want = np.degrees(np.arccos(ctx.cos_incidence()))
    assert want.dtype == np.float32 and ctx.incidence_deg().tobytes() == want.tobytes()


@pytest.mark.parametrize("shape", [(1, 13990), (13990, 1), (1, 14500), (14500, 2)])
def test_edge_band_kernel_on_very_long_frames(shape):
    """The chamfer distances are int32 below kernels.INT32_CHAMFER_MAX rows plus columns and int64
    above: both against OpenCV's labelled transform, with distances of about half the frame."""
    z = np.ones(shape, np.float32).reshape(-1)
    z[:3] = 3.0
    z[z.size // 2] = 2.0
    z = z.reshape(shape)
    band = M.EdgeBand(max_px=1e6)
    dist, width_px = band.distance_and_width(z)
    d2, r = band.distance_and_ratio(z)
    assert (sum(shape) < kernels.INT32_CHAMFER_MAX) == (max(shape) < 14000)
    assert dist.max() > max(shape) / 4
    assert d2.tobytes() == dist.tobytes() and r.tobytes() == (dist / width_px).tobytes()


def test_drop_kernel_decides_as_the_cdf():
    rng = np.random.default_rng(3)
    g = rng.standard_normal((400, 500)).astype(np.float32)
    # p on and around the bins' edges, at 0 and 1, and thresholds that sit right on g's values
    p = rng.random((400, 500)).astype(np.float32)
    p[:50] = (np.round(p[:50] * 4096) / 4096).astype(np.float32)
    p[50:60] = 1.0
    p[60:70] = 0.0
    p[70:100] = ndtr(g[70:100])  # ndtr(g) < p is False exactly there
    p[100:130] = np.nextafter(ndtr(g[100:130]), np.float32(1))  # ... and True there
    p[130:140] = ndtr(g[130:140] * 0 + 9.0)  # 1.0: kept only where g > 8.3 (never)
    g[140, :10] = 9.0
    p[140, :10] = 1.0
    z = rng.uniform(0.5, 4, (400, 500)).astype(np.float32)
    lo, hi = kernels.drop_thresholds(4096)
    got = kernels.drop_coherent(z, p, g, lo, hi, 4096)
    want = np.where(ndtr(g) < p, np.float32(0), z)
    assert got.tobytes() == want.tobytes()
    assert (got[140, :10] > 0).all()  # ndtr(9) == 1.0 is not below p = 1


def test_drop_matches_before_for_both_branches():
    z = np.random.default_rng(1).uniform(0.5, 4, (90, 120)).astype(np.float32)
    for live in (0.2, 0.9):
        p = np.random.default_rng(2).random(z.shape).astype(np.float32) * 0.5
        p[np.random.default_rng(4).random(z.shape) > live] = 0
        for blob in (0.0, 1.5, 3.0):
            a = M.drop(z, p, np.random.default_rng(5), blob)
            b = drop_before(z, p, np.random.default_rng(5), blob)
            assert a.tobytes() == b.tobytes(), (live, blob)


def test_fast_standard_normal_is_standard_normal():
    x = C.fast_standard_normal(np.random.default_rng(0), (1000, 1000))
    assert x.dtype == np.float32 and x.shape == (1000, 1000)
    assert abs(x.mean()) < 3e-3 and abs(x.std() - 1) < 2e-3
    assert np.abs(x).max() < 4.33
    t = kernels.normal_table(16).astype(np.float64)  # the cells' quantiles: mean 0, variance 1 - 2e-5
    assert abs(t.mean()) < 1e-6 and 0.99997 < t.var() < 1.0
    assert np.abs(t).max() == pytest.approx(4.325, abs=1e-3)
    qs = np.quantile(x, [0.01, 0.1, 0.5, 0.9, 0.99])
    assert np.allclose(qs, [-2.3263, -1.2816, 0.0, 1.2816, 2.3263], atol=0.01)
    again = C.fast_standard_normal(np.random.default_rng(0), (1000, 1000))
    assert again.tobytes() == x.tobytes()


def test_packed_uniforms_are_uniform_16_bit_values():
    """LateralNoise's draw="uint64": four 16-bit quarters of each 64-bit draw, uniform over all 65536
    values, the quarters of one draw independent of each other, seeded like any draw."""
    u = C._uniform16(np.random.default_rng(0), (2, 301, 403), True)  # an odd count: the tail is cut
    assert u.shape == (2, 301, 403) and u.dtype == np.uint16
    counts = np.bincount(u.ravel() >> 8, minlength=256)  # 949 a bin expected
    assert counts.min() > 800 and counts.max() < 1100
    assert abs(float(u.mean()) - 32767.5) < 100
    flat = u.ravel()[: u.size // 4 * 4].reshape(-1, 4).astype(np.float64)
    c = np.corrcoef(flat.T)
    assert np.abs(c - np.eye(4)).max() < 0.01
    again = C._uniform16(np.random.default_rng(0), (2, 301, 403), True)
    assert again.tobytes() == u.tobytes()


def test_lateral_method_option():
    assert get_model("kinect_v1").params()["lateral_method"] == "compiled"
    assert get_model("lateral_noise").params()["method"] == "opencv"
    with pytest.raises(InputError, match="method"):
        get_model("lateral_noise", method="box-muller")
    with pytest.raises(InputError, match="'draw': expected 'uint16' with method 'opencv'"):
        C.LateralNoise(0.5, method="opencv", draw="uint64")
    # kinect_v1's fast draws pack the compiled method's uniforms; the OpenCV method keeps its own
    lat = [s for s in get_model("kinect_v1", lateral_method="opencv").steps if isinstance(s, C.LateralNoise)]
    assert lat[0].method == "opencv" and lat[0].draw == "uint16"


def test_draws_option(frame):
    """kinect_v1's ``draws``: "fast" by default; "legacy" gives other bytes from the same seed, at
    the same missing share over seeds (both draw the same distribution)."""
    assert get_model("kinect_v1").params()["draws"] == "fast"
    with pytest.raises(InputError, match="draws.*'fast', 'legacy'.*'ziggurat'"):
        get_model("kinect_v1", draws="ziggurat")
    depth, normals = frame
    share = {}
    for draws in ("fast", "legacy"):
        m = get_model("kinect_v1", draws=draws)
        outs = [m.apply(depth, rng=np.random.default_rng(s), camera=K, normals=normals) for s in range(100)]
        share[draws] = np.mean([(o > 0).mean() for o in outs])
        share[draws + " seed 0"] = outs[0].tobytes()
    assert share["fast seed 0"] != share["legacy seed 0"]
    # 10 px blobs on a 160 x 120 frame: about 15 independent blobs, a frame's share varies by 0.09,
    # so 100 seeds give each mean to 0.009; a wrongly scaled field (variance 0.5) would move it 0.08
    assert share["fast"] == pytest.approx(share["legacy"], abs=0.04)


@pytest.mark.parametrize("angle", [0.0, 0.03])
def test_compiled_lateral_resampling_agrees_with_opencv(frame, angle):
    """The same shifts through the compiled pass and through cv2.remap: equal up to OpenCV's 1/32-px
    weights (and its nearest-pixel choice on the rare footprints that differ)."""
    depth, normals = frame
    z = np.where(np.isfinite(depth) & (depth > 0), depth, 0).astype(np.float32)
    s = C.fast_standard_normal(np.random.default_rng(0), (2,) + z.shape)
    ctx = C.Context(np.random.default_rng(0), K, normals, z)
    sig = np.float32(0.5) if angle == 0 else (0.5 + angle * np.minimum(
        np.arccos(ctx.cos_incidence()), np.radians(85.0)) / 1.0).astype(np.float32)
    scalar = angle == 0
    got = kernels.lateral_resample(z, s, np.full((1, 1), sig, np.float32) if scalar else sig, scalar)
    import cv2

    H, W = z.shape
    mx = np.clip(np.arange(W, dtype=np.float32)[None] + s[0] * sig, 0, W - 1).astype(np.float32)
    my = np.clip(np.arange(H, dtype=np.float32)[:, None] + s[1] * sig, 0, H - 1).astype(np.float32)
    lin = cv2.remap(z, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    wgt = cv2.remap((z > 0).astype(np.float32), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    near = cv2.remap(z, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
    want = np.where(wgt > 0.9999, lin, near)
    both = (got > 0) & (want > 0)
    assert ((got > 0) != (want > 0)).mean() < 0.01
    close = np.abs(got[both] - want[both]) <= 0.02 * want[both]
    assert close.mean() > 0.99


def test_compiled_lateral_noise_moves_edges():
    z = np.full((40, 50), 2.0, np.float32)
    z[:, :25] = 1.0
    out = get_model("lateral_noise", sigma_px=0.5, method="compiled").apply(
        z, rng=np.random.default_rng(0), camera=K.scaled(50, 40))
    assert np.isin(out, [1.0, 2.0]).mean() < 0.99  # the edge moved (interpolated values)
    assert (np.abs(out[:, :20] - 1) < 1e-6).all() and (np.abs(out[:, 30:] - 2) < 1e-6).all()
    z[10:14, 5:9] = 0  # a hole: nothing bleeds into it, its border keeps real depths
    out = get_model("lateral_noise", sigma_px=0.5, method="compiled").apply(
        z, rng=np.random.default_rng(0), camera=K.scaled(50, 40))
    near = out[5:20, 0:15]
    assert ((near == 0) | (np.abs(near - 1) < 1e-6)).all()
    assert (near == 0).sum() >= 8
