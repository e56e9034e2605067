"""kinect_v1's fused kernels of issue 28's second speed round give the bytes of the passes they
replaced: the edge band (edge pixels, OpenCV's labelled chamfer transform, the gather), the
missing-data probability, the separable-ray cosine, the lateral resampling with the table gather
inside and the speckle's select."""

from __future__ import annotations

import numpy as np
import pytest

from synthrgbd.camera import Intrinsics
from synthrgbd.sensor import components as C
from synthrgbd.sensor import get_model, kernels
from synthrgbd.sensor import missing as M
from tests._reference_sensor import cos_incidence_before, missing_probability_before
from tests.conftest import bed_table_render

K = Intrinsics().scaled(160, 120)


@pytest.fixture(scope="module")
def frame():
    f = bed_table_render()
    z = np.where(np.isfinite(f.depth) & (f.depth > 0), f.depth, 0).astype(np.float32)
    z[5:9, 10:30] = 0           # a hole
    z[30, 30:50] = 7.99         # far, and isolated rows
    z[31, 30:50] = 0.45         # below the range
    z[0, :] = 0                 # a missing border row (the replicated border)
    z[40:42, 0] = 0.3
    normals = f.normals.astype(np.float32)
    normals[50:52, :] = np.nan
    normals[60, 10:20] = np.inf
    return z, normals


def _random_depth(seed: int) -> np.ndarray:
    """Blocks of random depths around the range curve's knots (0.5, 1.1, 5.657 m), with holes."""
    rng = np.random.default_rng(seed)
    z = np.repeat(np.repeat(rng.uniform(0.3, 8.5, (12, 16)), 10, 0), 10, 1).astype(np.float32)
    z += rng.normal(0, 0.002, z.shape).astype(np.float32)
    knots = np.array([0.5, 1.1, 5.657, 0.3, 1.3, 3.1, 8.0], np.float32)
    pick = rng.random(z.shape) < 0.05
    at = knots[rng.integers(0, knots.size, pick.sum())]
    side = rng.integers(0, 3, pick.sum())  # the knot itself, the float below, the float above
    z[pick] = np.where(side == 0, at, np.nextafter(at, np.where(side == 1, np.float32(0), np.float32(9))))
    z[rng.random(z.shape) < 0.03] = 0
    return z


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_edge_band_kernel_is_the_opencv_band(frame, seed):
    """kernels.edge_band_ratio (the edge pixels, OpenCV's labelled 5x5 chamfer transform reproduced,
    the width gather) against edge_jumps + cv2.distanceTransformWithLabels + the numpy gather."""
    rng = np.random.default_rng(seed)
    sparse = np.where(rng.random((37, 53)) < 0.02, np.float32(4), np.float32(1))  # isolated edges
    z = {0: frame[0], 1: _random_depth(1), 2: sparse}[seed]
    bands = (M.EdgeBand(), M.EdgeBand(0.5, 8.0, 0.3, 0.75), M.EdgeBand(min_jump_px=0.3, width_per_px=0.0))
    for band in bands:
        dist, width = band.distance_and_width(z)
        d2, r = band.distance_and_ratio(z)
        assert d2.tobytes() == dist.tobytes()
        assert r.tobytes() == (dist / width).tobytes()
    flat = np.full((20, 30), 2.0, np.float32)
    assert M.EdgeBand().distance_and_ratio(flat) is None
    assert not M.EdgeBand().probability(flat, None).any()


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_band_and_orientation_kernel_is_the_numpy_one(frame, seed):
    """EdgeBand.band_and_orientation in one compiled pass: the band and the edge orientation of
    edge_jumps (1x3 against 3x1) + cv2.distanceTransformWithLabels, bit for bit; also on the shipped
    office_25 render, where horizontal and vertical edges both occur."""
    from tests._reference_sensor import band_and_orientation_before

    rng = np.random.default_rng(seed)
    sparse = np.where(rng.random((37, 53)) < 0.02, np.float32(4), np.float32(1))
    if seed == 3:
        from synthrgbd.renderers import make_renderer
        from synthrgbd.scene import load_scene
        from tests.conftest import REPO

        scene = load_scene(REPO / "scenes" / "office_25.json")
        z = np.nan_to_num(make_renderer("raycast").render(scene, scene.cameras[0]).depth, nan=0.0)
        z = z.astype(np.float32)
    else:
        z = {0: frame[0], 1: _random_depth(1), 2: sparse}[seed]
    bands = (M.EdgeBand(), M.EdgeBand(0.25, 4.0, 0.4243, 0.75), M.EdgeBand(min_jump_px=0.3, width_per_px=0.0))
    for band in bands:
        pe, vertical = band.band_and_orientation(z)
        pe0, vertical0 = band_and_orientation_before(band, z)
        assert pe.tobytes() == pe0.tobytes() and vertical.dtype == np.bool_
        assert np.array_equal(vertical, vertical0)
        assert 0.05 < vertical.mean() < 0.95  # both orientations present
    flat = np.full((20, 30), 2.0, np.float32)
    assert M.EdgeBand().band_and_orientation(flat)[1] is None


def test_edge_band_kernel_far_from_the_edge():
    """Distances beyond 256 px: OpenCV converts the 1/65536-px integers to float32 with rounding."""
    z = np.ones((300, 700), np.float32)
    z[:2, :2] = 2.0
    band = M.EdgeBand(max_px=1e4)
    dist, width = band.distance_and_width(z)
    d2, r = band.distance_and_ratio(z)
    assert dist.max() > 700 and d2.tobytes() == dist.tobytes() and r.tobytes() == (dist / width).tobytes()
    assert kernels.chamfer_steps() == (65536, 91750, 143976)


PARAMS = [
    {},
    {"edge_power": 1.0},
    {"edge_power": 2.0, "edge_peak": 0.9},
    {"edge_power": 1.3, "near_m": 1.3, "z_min": 0.3, "near_probability": 0.5, "far_m": 3.1,
     "far_probability": 0.3},
    {"angle_p90": 0.0},
    {"edge_peak": 0.0, "angle_start_deg": 33.3},
]


@pytest.mark.parametrize("kw", PARAMS)
def test_missing_probability_kernel_is_the_numpy_product(frame, kw):
    z, normals = frame
    md = get_model("kinect_v1", **kw).steps[2]
    assert isinstance(md, M.MissingData)
    for depth, n in ((z, normals), (_random_depth(3), None)):
        cam = K if depth.shape == K.shape else K.scaled(depth.shape[1], depth.shape[0])
        got = md.probability(depth, C.Context(np.random.default_rng(0), cam, n, depth))
        want = missing_probability_before(md, depth, C.Context(np.random.default_rng(0), cam, n, depth))
        assert got.tobytes() == want.tobytes(), kw
        assert md._fused_inputs(depth, C.Context(np.random.default_rng(0), cam, n, depth)) is not None


def test_missing_data_other_parts_take_the_general_path(frame):
    z, normals = frame
    parts = (M.RangeDropout(), M.EdgeBand())  # another order: not the fused layout
    md = M.MissingData(parts, 3.0)
    ctx = C.Context(np.random.default_rng(0), K, normals, z)
    assert md._fused_inputs(z, ctx) is None
    want = missing_probability_before(md, z, C.Context(np.random.default_rng(0), K, normals, z))
    assert md.probability(z, ctx).tobytes() == want.tobytes()
    cubic = M.MissingData((M.EdgeBand(), M.RangeDropout(), M.IncidenceDropout(power=3.0)), 3.0)
    assert cubic._fused_inputs(z, ctx) is None


def test_separable_cosine_is_the_ray_array_cosine(frame):
    z, normals = frame
    rx, ry = C._rays_sep(K)
    r = C._rays_f32(K)
    for n, clean in ((normals, True), (np.where(np.isfinite(normals), normals, 0).astype(np.float32), False)):
        n = np.ascontiguousarray(n)
        assert kernels.cos_incidence_sep(n, rx, ry, clean).tobytes() == \
            kernels.cos_incidence(n, r, clean).tobytes()
    ctx = C.Context(np.random.default_rng(0), K, normals, z)
    assert ctx.cos_incidence().tobytes() == cos_incidence_before(C.Context(np.random.default_rng(0), K,
                                                                           normals, z)).tobytes()


@pytest.mark.parametrize("scalar", [True, False])
def test_lateral_table_kernel_is_gather_then_resample(frame, scalar):
    z, _ = frame
    u = np.random.default_rng(4).integers(0, 1 << 16, size=(2,) + z.shape, dtype=np.uint16)
    table = C._normal_table16()
    sig = (np.full((1, 1), 0.7, np.float32) if scalar
           else np.random.default_rng(5).uniform(0.1, 3.0, z.shape).astype(np.float32))
    got = kernels.lateral_resample_table(z, u, table, sig, scalar)
    want = kernels.lateral_resample(z, kernels.table_normal(u, table), sig, scalar)
    assert got.tobytes() == want.tobytes()
    # the component draws what fast_standard_normal draws
    lat = C.LateralNoise(0.25, method="compiled")
    a = lat(z, C.Context(np.random.default_rng(9), K, None, z))
    s = C.fast_standard_normal(np.random.default_rng(9), (2,) + z.shape)
    assert a.tobytes() == kernels.lateral_resample(z, s, np.full((1, 1), 0.25, np.float32), True).tobytes()


@pytest.mark.parametrize("shape", [(120, 160), (1, 1), (1, 9), (9, 1), (2, 3)])
def test_lateral_small_shift_path_is_the_gather(frame, shape):
    """The vectorised small-shift path (every shift <= kernels.SMALL_SHIFT_PX) against the gather
    kernel: kinect_v1's draw, per-pixel sigmas, and a table of exact halves and integers (rint's
    ties to even, taps on the replicated border) on frames with holes, down to 1 x 1."""
    z = np.ascontiguousarray(frame[0][:shape[0], :shape[1]])
    z[::3, ::4] = 0
    z[1:, -1] = np.inf  # non-finite border taps: their weight is 0, but 0 * inf is not 0
    z[-1, :-1] = np.nan
    rng = np.random.default_rng(11)
    u = rng.integers(0, 1 << 16, size=(2,) + z.shape, dtype=np.uint16)
    table = C._normal_table16()
    ties = np.array([-1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 1.25, -0.75], np.float32)
    cases = [(table, np.full((1, 1), 0.25, np.float32), True),
             (table, np.full((1, 1), 0.34, np.float32), True),
             (table, rng.uniform(0.0, 0.34, z.shape).astype(np.float32), False),
             (ties, np.ones((1, 1), np.float32), True)]
    for tab, sig, scalar in cases:
        uu = u if tab is table else (u % ties.size).astype(np.uint16)
        assert float(np.abs(tab).max() * np.abs(sig).max()) <= kernels.SMALL_SHIFT_PX
        got = kernels._lateral_small_shifts(z, uu, tab, sig, scalar)
        want = kernels.lateral_resample(z, kernels.table_normal(uu, tab), sig, scalar)
        assert got.tobytes() == want.tobytes()
        assert kernels.lateral_resample_table(z, uu, tab, sig, scalar).tobytes() == want.tobytes()


def test_speckle_select_is_numpy_where(frame):
    z, _ = frame
    for p in (0.0001, 0.3, 1.0):
        got = M.SpeckleDropout(p)(z, C.Context(np.random.default_rng(2), K, None, z))
        u = np.random.default_rng(2).random(z.shape, dtype=np.float32)
        assert got.tobytes() == np.where(u < p, np.float32(0), z).tobytes(), p


@pytest.mark.parametrize("kw", PARAMS[:4] + [{"blob_px": 3.0, "speckle_probability": 0.0005}])
def test_kinect_v1_bytes_as_before_the_fused_kernels(frame, kw):
    """Today's preset against the code before this round (tests/_reference_sensor.py), three seeds,
    with and without normals."""
    from tests._reference_sensor import kinect_v1_before_round2

    z, normals = frame
    now, before = get_model("kinect_v1", draws="legacy", **kw), kinect_v1_before_round2(**kw)
    for seed in range(3):
        for n in (normals, None):
            a = now.apply(z, rng=np.random.default_rng(seed), camera=K, normals=n)
            b = before.apply(z, rng=np.random.default_rng(seed), camera=K, normals=n)
            assert a.tobytes() == b.tobytes(), (kw, seed)
            assert (a > 0).sum() > 5000
