"""synthrgbd.sensor.missing: known answers of each missing-data component, seeding, composition."""

from __future__ import annotations

import numpy as np
import pytest

from synthrgbd.camera import Intrinsics
from synthrgbd.errors import InputError
from synthrgbd.sensor import get_model, list_presets
from synthrgbd.sensor import missing as M
from synthrgbd.sensor.components import Context
from synthrgbd.sensor.kinect import FOCAL_BASELINE

CAM = Intrinsics()
H, W = CAM.shape


def _step(z_left: float, z_right: float, col: int = 320) -> np.ndarray:
    z = np.full((H, W), z_right, np.float32)
    z[:, :col] = z_left
    return z


def _ctx(z, seed=0, normals=None):
    return Context(np.random.default_rng(seed), CAM, normals, z)


def _fraction_by_column(z_in, z_out):
    return ((z_in > 0) & ~(z_out > 0)).mean(axis=0)


@pytest.mark.parametrize("z_far", [2.0, 3.0, 6.0])
def test_edge_band_width_follows_the_disparity_jump(z_far):
    """A vertical step from 1.5 m to ``z_far``: the drop fraction at ``r`` px from the edge is
    ``peak exp(-r / w)`` with ``w = width_px + width_per_px * f b (1/1.5 - 1/z_far)``, on both sides."""
    comp = M.EdgeBand(peak=0.8, width_px=2.0, width_per_px=0.5, power=1.0, blob_px=0.0)
    z = _step(1.5, z_far)
    jump = FOCAL_BASELINE * (1 / 1.5 - 1 / z_far)
    w = 2.0 + 0.5 * jump
    p = comp.probability(z, _ctx(z))
    # the analytic curve on the rows (the edge pixels are columns 319 and 320)
    r = np.concatenate([np.arange(319, -1, -1), np.arange(0, W - 320)]).astype(np.float64)
    expected = 0.8 * np.exp(-r / w)
    expected[(r > comp.max_px) | (expected < 1e-3)] = 0
    np.testing.assert_allclose(p[240], expected, rtol=1e-4, atol=1e-6)
    # and the drawn pixels follow it: the band's e-folding width, measured, is w
    frac = np.zeros(W)
    for seed in range(4):
        frac += _fraction_by_column(z, comp(z, _ctx(z, seed))) / 4
    right = frac[320:]
    rr = np.arange(right.size)
    fit = (rr < 2 * w) & (right > 0.05)
    slope = np.polyfit(rr[fit], np.log(right[fit]), 1)[0]
    assert -1 / slope == pytest.approx(w, rel=0.06), (w, -1 / slope)
    assert right[0] == pytest.approx(0.8, abs=0.04) and frac[319] == pytest.approx(0.8, abs=0.04)
    # nothing far from the edge
    assert frac[320 + int(comp.max_px) + 2:].max() == 0


def test_edge_band_needs_a_jump_above_the_threshold():
    comp = M.EdgeBand(peak=1.0, blob_px=0.0, min_jump_px=1.0)
    smooth = _step(2.0, 2.09)  # 0.94 px of disparity: a crease, not an edge
    assert comp.probability(_step(2.0, 2.11), _ctx(smooth)).max() == 1  # 1.1 px: an edge
    assert comp.probability(smooth, _ctx(smooth)).max() == 0
    assert (comp(smooth, _ctx(smooth)) == smooth).all()
    flat = np.full((H, W), 2.0, np.float32)
    assert comp.probability(flat, _ctx(flat)).max() == 0
    # a missing neighbour is no edge
    holed = flat.copy()
    holed[100:120, 100:120] = 0
    assert comp.probability(holed, _ctx(holed)).max() == 0


def test_edge_band_gaussian_power():
    comp = M.EdgeBand(peak=1.0, width_px=4.0, width_per_px=0.0, power=2.0, blob_px=0.0)
    z = _step(1.0, 2.0)
    p = comp.probability(z, _ctx(z))
    r = np.arange(0, 20)
    expected = np.exp(-(r / 4.0) ** 2)
    expected[expected < 1e-3] = 0  # where the band ends
    np.testing.assert_allclose(p[10, 320:340], expected, rtol=1e-4, atol=1e-7)
    assert p[10, 324] == pytest.approx(np.exp(-1), rel=1e-4)  # p(w) = peak / e


def test_plane_closer_than_the_minimum_range_is_all_missing():
    near = np.full((H, W), 0.45, np.float32)
    comp = M.RangeDropout(z_min=0.5, near_m=1.0, near_probability=0.4)
    assert (comp(near, _ctx(near)) == 0).all()
    for name in ("kinect_v1", "range_dropout"):
        out = get_model(name).apply(near, rng=np.random.default_rng(0), camera=CAM)
        assert (out == 0).all(), name


def test_range_dropout_curve_near_and_far():
    comp = M.RangeDropout(z_min=0.5, near_m=1.0, near_probability=0.4, far_m=4.0, far_probability=0.2,
                          far_end_m=8.0, blob_px=0.0)
    z = np.array([0.0, 0.3, 0.5, 0.75, 1.0, 2.0, 4.0, 6.0, 8.0, 9.0], np.float32)
    np.testing.assert_allclose(comp.curve(z), [0, 1, 0.4, 0.2, 0, 0, 0, 0.1, 0.2, 0.2], atol=1e-6)
    plane = np.full((H, W), 0.75, np.float32)
    frac = (comp(plane, _ctx(plane)) == 0).mean()
    assert frac == pytest.approx(0.2, abs=0.01)


@pytest.mark.parametrize("theta", [50.0, 75.0, 85.0])
def test_incidence_dropout_follows_its_curve(theta):
    comp = M.IncidenceDropout(start_deg=60.0, p90=0.4, power=2.0, blob_px=0.0)
    # normals that make the given angle with the optical axis, on a frame seen through a narrow
    # central crop: the ray is (nearly) the optical axis, so the incidence is theta
    small = Intrinsics(2000.0, 2000.0, 63.5, 63.5, 128, 128)
    z = np.full(small.shape, 2.0, np.float32)
    t = np.radians(theta)
    n = np.zeros(small.shape + (3,))
    n[..., 0], n[..., 2] = np.sin(t), -np.cos(t)
    ctx = Context(np.random.default_rng(1), small, n, z)
    expected = 0.4 * max(0.0, (theta - 60) / 30) ** 2
    p = comp.probability(z, ctx)
    assert np.median(p) == pytest.approx(expected, abs=2e-3)
    frac = (comp(z, ctx) == 0).mean()
    assert frac == pytest.approx(expected, abs=0.02)


@pytest.mark.parametrize("draw", ["dense", "sparse"])
def test_speckle_is_isolated_and_at_its_rate(draw):
    comp = M.SpeckleDropout(probability=0.05, draw=draw)
    z = np.full((H, W), 2.0, np.float32)
    gone = comp(z, _ctx(z, 3)) == 0
    assert gone.mean() == pytest.approx(0.05, abs=0.003)
    # independent pixels: the right neighbour of a dropped pixel is dropped at the base rate
    assert gone[:, 1:][gone[:, :-1]].mean() == pytest.approx(0.05, abs=0.01)
    # everywhere alike: each quarter of the frame at the rate
    for q in (gone[:H // 2, :W // 2], gone[H // 2:, W // 2:], gone[:H // 2, W // 2:]):
        assert q.mean() == pytest.approx(0.05, abs=0.006)


def test_sparse_speckle_counts_are_binomial_and_leave_the_rest_alone():
    """kinect_v1's rate (1e-4): over 400 frames the count's mean and variance are N p and N p (1 - p)
    (a dense draw's), the dropped pixels are spread over the frame, missing pixels stay missing and
    the other pixels are the input's."""
    comp = M.SpeckleDropout(probability=1e-4, draw="sparse")
    z = np.random.default_rng(0).uniform(0.5, 4.0, (H, W)).astype(np.float32)
    z[:10] = 0
    counts, hits = [], np.zeros((H, W))
    for seed in range(400):
        out = comp(z, _ctx(z, seed))
        gone = (out == 0) & (z > 0)
        assert np.array_equal(out[~gone], z[~gone])
        counts.append(int(gone.sum()))
        hits += gone
    n, p = int((z > 0).sum()), 1e-4
    assert np.mean(counts) == pytest.approx(n * p, rel=4 / np.sqrt(400 * n * p))
    assert np.var(counts) == pytest.approx(n * p, rel=0.3)
    assert hits[10:H // 2].sum() == pytest.approx(hits[H // 2:].sum(), rel=0.15)
    assert comp(z, _ctx(z, 7)).tobytes() == comp(z, _ctx(z, 7)).tobytes()


def test_table_drawn_field_keeps_the_rate():
    """The hole field from the quantile table: each pixel still falls below ndtri(p) with probability
    p (pooled over 60 frames of 10 px blobs, kinect_v1's size) and stays standard normal."""
    from scipy.special import ndtri

    g = np.stack([M.coherent_normal((H, W), np.random.default_rng(s), 10.0, "table") for s in range(60)])
    for p in (0.02, 0.17, 0.5):
        assert (g < ndtri(p)).mean() == pytest.approx(p, abs=0.012)
    assert g.std() == pytest.approx(1.0, abs=0.04)
    assert np.corrcoef(g[:, :, 1:].ravel(), g[:, :, :-1].ravel())[0, 1] > 0.9


def test_coherent_field_is_uniform_and_blobby():
    rng = np.random.default_rng(0)
    for blob in (0.0, 1.5, 4.0):
        u = M.coherent_uniform((H, W), rng, blob)
        assert u.dtype == np.float32 and u.min() >= 0 and u.max() < 1
        assert u.mean() == pytest.approx(0.5, abs=0.01 + 0.005 * blob)
        assert u.var() == pytest.approx(1 / 12, rel=0.03 + 0.01 * blob)
        # thresholding keeps the rate exactly in expectation
        assert (u < 0.2).mean() == pytest.approx(0.2, abs=0.01 + 0.005 * blob)
        c = np.corrcoef(u[:, 1:].ravel(), u[:, :-1].ravel())[0, 1]
        if blob == 0:
            assert abs(c) < 0.01
        else:
            assert c > 0.7


@pytest.mark.parametrize("blob", [1.5, 3.0, 6.0])
def test_coherent_normal_has_unit_variance_everywhere(blob):
    """Full-resolution (blob < 2) and half-resolution + bilinear (blob >= 2) draws: every pixel is
    standard normal, interpolation phases and borders included (pooled over draws per pixel class)."""
    rng = np.random.default_rng(1)
    g = np.stack([M.coherent_normal((120, 160), rng, blob) for _ in range(240)])
    # about 240 x 120 x 160 / (4 pi blob^2) independent values: the mean's standard error is 0.007-0.02
    assert abs(g.mean()) < 0.06
    assert g.std() == pytest.approx(1.0, abs=0.03)
    for rows, cols in ((slice(0, 1), slice(None)), (slice(None), slice(-1, None)),
                       (slice(0, None, 2), slice(1, None, 2)), (slice(1, None, 2), slice(0, None, 2))):
        assert g[:, rows, cols].std() == pytest.approx(1.0, abs=0.06), (blob, rows, cols)


def test_missing_data_combines_independent_parts():
    z = _step(1.0, 0.6)  # an edge, and near range on the right
    ctx = _ctx(z)
    edge = M.EdgeBand(peak=0.5, blob_px=0.0)
    rng_part = M.RangeDropout(near_m=1.0, near_probability=0.5, blob_px=0.0)
    both = M.MissingData((edge, rng_part), blob_px=0.0)
    pe, pr = edge.probability(z, ctx), rng_part.probability(z, ctx)
    np.testing.assert_allclose(both.probability(z, ctx), 1 - (1 - pe) * (1 - pr), atol=1e-6)
    with pytest.raises(InputError, match="parts"):
        M.MissingData((M.SpeckleDropout(),))


def test_albedo_dropout_needs_a_reflectance_map():
    comp = M.AlbedoDropout(dark=0.2, probability_dark=0.6, blob_px=0.0)
    z = np.full((H, W), 2.0, np.float32)
    ctx = _ctx(z)
    assert comp.probability(z, ctx).max() == 0  # no map: nothing to go on
    albedo = np.full((H, W), 0.5, np.float32)
    albedo[:, :100] = 0.0   # black: p = 0.6
    albedo[:, 100:200] = 0.1  # half-dark: p = 0.3
    ctx.albedo = albedo
    gone = comp(z, ctx) == 0
    assert gone[:, :100].mean() == pytest.approx(0.6, abs=0.02)
    assert gone[:, 100:200].mean() == pytest.approx(0.3, abs=0.02)
    assert gone[:, 200:].mean() == 0


def test_albedo_through_apply():
    z = np.full((H, W), 2.0, np.float32)
    albedo = np.ones((H, W), np.float32)
    albedo[:, :200] = 0.0
    m = get_model("albedo_dropout", dark=0.2, probability_dark=0.5, blob_px=0.0)
    out = m.apply(z, rng=np.random.default_rng(0), camera=CAM, albedo=albedo)
    assert (out[:, :200] == 0).mean() == pytest.approx(0.5, abs=0.02) and (out[:, 200:] > 0).all()
    assert (m.apply(z, rng=np.random.default_rng(0), camera=CAM) > 0).all()  # no map, no loss
    with pytest.raises(InputError, match="albedo"):
        m.apply(z, rng=np.random.default_rng(0), camera=CAM, albedo=albedo * 2)


@pytest.mark.parametrize("name", ["kinect_v1", "edge_band", "range_dropout", "incidence_dropout",
                                  "speckle_dropout"])
def test_seeded_and_pure(name):
    z = _step(1.5, 3.0)
    z[:, 500:] = 0.7
    m = get_model(name)
    a = m.apply(z, rng=np.random.default_rng(5), camera=CAM)
    b = m.apply(z, rng=np.random.default_rng(5), camera=CAM)
    c = m.apply(z, rng=np.random.default_rng(6), camera=CAM)
    assert a.tobytes() == b.tobytes()
    assert a.tobytes() != c.tobytes()
    assert (a[~(z > 0)] == 0).all()


def test_bad_parameters_name_the_field():
    for name, kw, field in (("edge_band", {"peak": 1.5}, "peak"), ("edge_band", {"width_px": 0}, "width_px"),
                            ("range_dropout", {"near_m": 0.2}, "near_m"),
                            ("incidence_dropout", {"start_deg": 90}, "start_deg"),
                            ("speckle_dropout", {"probability": -0.1}, "probability")):
        with pytest.raises(InputError, match=field):
            get_model(name, **kw)


def test_gupta2014_is_the_papers_model_unchanged():
    assert list_presets()["gupta2014"] == {
        "z_min": 0.5, "z_max": 8.0, "focal_baseline": 43.9125, "subpixel": 8, "raw_offset": 1092.5,
        "noise_sigma_px": 0.12, "noise_factor": 0.2}
    steps = get_model("gupta2014").steps
    assert not any(isinstance(s, (M.DropProbability, M.MissingData, M.SpeckleDropout)) for s in steps)


@pytest.mark.parametrize("sx, sy", [(1.5, 12.0), (16.0, 3.0), (3.0, 32.0)])
def test_oriented_normal_is_standard_normal_and_stretched(sx, sy):
    """Every pixel standard normal (every interpolation phase of the coarse grid: by 2 across, up
    to 8 along), correlated longer along the stretched axis."""
    rng = np.random.default_rng(3)
    g = np.stack([M.oriented_normal((120, 160), rng, sx, sy) for _ in range(160)])
    assert abs(g.mean()) < 0.06
    assert g.std() == pytest.approx(1.0, abs=0.03)
    for r in range(8):
        assert g[:, r::8].std() == pytest.approx(1.0, abs=0.04)
        assert g[:, :, r::8].std() == pytest.approx(1.0, abs=0.04)
    lag = 4
    cx = np.corrcoef(g[:, :, lag:].ravel(), g[:, :, :-lag].ravel())[0, 1]
    cy = np.corrcoef(g[:, lag:, :].ravel(), g[:, :-lag, :].ravel())[0, 1]
    assert (cy > cx + 0.2) if sy > sx else (cx > cy + 0.2)


def _holes_ratio(missing):
    from synthrgbd.validate.holes import region_shapes

    area, ratio, _ = region_shapes(missing, np.zeros(missing.shape))
    keep = area >= 4
    return area[keep], ratio[keep]


def test_edge_stretched_holes_keep_the_rate_and_run_along_the_edge():
    """The edge-stretched field changes the holes' shape, not how many pixels go: on a vertical
    step the band's holes are taller than wide, and on a horizontal one wider than tall."""
    band = M.EdgeBand(peak=0.5, width_px=4.0, width_per_px=0.0, power=1.0)
    iso = M.MissingData((band,), blob_px=3.0)
    stretched = M.MissingData((band,), blob_px=3.0, edge_along_px=24.0, edge_across_px=1.5)
    zv = _step(1.0, 2.0)
    zh = np.ascontiguousarray(_step(1.0, 2.0, col=240)[:, :H].T)  # a horizontal step, H x H
    lost = {}
    for name, z in (("v", zv), ("h", zh)):
        for label, comp in (("iso", iso), ("str", stretched)):
            outs = [comp(z, _ctx(z, seed)) for seed in range(24)]  # a stretched field has fewer, larger holes
            lost[name, label] = np.mean([~(o > 0) for o in outs])
            if label == "str":
                miss = ~(outs[0] > 0)
                area, ratio = _holes_ratio(miss)
                n, lab = __import__("cv2").connectedComponents(miss.view(np.uint8))
                ys, xs = np.nonzero(lab == np.argmax(np.bincount(lab.ravel())[1:]) + 1)
                tall = np.ptp(ys) > np.ptp(xs)
                assert tall == (name == "v"), name
                r_str = np.average(ratio, weights=area)
            else:
                area, ratio = _holes_ratio(~(outs[0] > 0))
                r_iso = np.average(ratio, weights=area)
        assert r_str > 2 * r_iso, (name, r_str, r_iso)
        # the same expected rate: 15% is about three standard errors of the stretched field's mean
        assert lost[name, "str"] == pytest.approx(lost[name, "iso"], rel=0.15)


@pytest.mark.parametrize("blob_px", [1.5, 3.0])
@pytest.mark.parametrize("kinect_parts", [False, True])
def test_edge_stretched_field_is_the_band_pick(blob_px, kinect_parts):
    """The stretched path draws the isotropic field, then the vertical and the horizontal one, and
    the band's near part takes the stretched field of its edge's orientation: against np.where on
    the same draws, for the fused kinect_v1 parts and for a band alone, also where the isotropic
    field comes back strided (blob_px < 2: a crop of the full-resolution blur)."""
    z = _step(1.0, 2.0)
    z[200:, 100:400] = 3.0  # a horizontal edge too
    band = M.EdgeBand(peak=0.5, width_px=4.0, width_per_px=0.2, power=0.75)
    parts = (band, M.RangeDropout(), M.IncidenceDropout(start_deg=20.0, p90=0.2)) if kinect_parts else (band,)
    comp = M.MissingData(parts, blob_px=blob_px, edge_along_px=12.0, edge_across_px=2.0)
    got = comp(z, _ctx(z, 4))
    ctx = _ctx(z, 4)
    p = M.MissingData(parts, blob_px=blob_px).probability(z, ctx)
    rng = ctx.rng
    g = M.coherent_normal(z.shape, rng, blob_px, "ziggurat")
    g_v = M.oriented_normal(z.shape, rng, 2.0, 12.0)
    g_h = M.oriented_normal(z.shape, rng, 12.0, 2.0)
    pe, vertical = band.band_and_orientation(z)
    near = pe >= np.float32(M.ORIENTED_FRACTION * band.peak)
    assert near.sum() > 1000 and 0 < vertical[near].mean() < 1
    want = M.drop_with_field(z, p, np.where(near, np.where(vertical, g_v, g_h), g))
    assert got.tobytes() == want.tobytes()
    assert got.tobytes() != M.drop_with_field(z, p, g).tobytes()


def test_edge_stretch_off_keeps_the_old_draw():
    z = _step(1.0, 2.0)
    band = M.EdgeBand(peak=0.5)
    a = M.MissingData((band,), blob_px=3.0)(z, _ctx(z, 5))
    b = M.drop(z, band.probability(z), np.random.default_rng(5), 3.0)
    assert a.tobytes() == b.tobytes()
    pe, vertical = band.band_and_orientation(z)
    np.testing.assert_array_equal(pe, band.probability(z))
    assert vertical[pe > 0].all()
