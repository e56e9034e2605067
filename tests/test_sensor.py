"""synthrgbd.sensor: Kinect constants, the model API contract, purity, determinism, missing data, CLI."""

from __future__ import annotations

import json
import warnings

import cv2
import numpy as np
import pytest

from synthrgbd.camera import Intrinsics
from synthrgbd.cli import main
from synthrgbd.errors import InputError
from synthrgbd.sensor import (
    NYU_DEPTH_PARAM1,
    depth_to_disparity,
    depth_to_raw,
    disparity_to_depth,
    get_model,
    lattice_levels,
    list_components,
    list_presets,
    model_from_dict,
    quantize_depth,
    raw_to_depth,
)
from synthrgbd.sensor import components as C
from tests._reference_sensor import simkinect_filter_disp

CAM = Intrinsics()
ALL_MODELS = list(list_presets()) + list(list_components())


def _scene_depth(h: int = 480, w: int = 640) -> np.ndarray:
    """A slanted floor-like plane with a box in front and a hole: smooth, edges and missing data."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    inv = 0.25 + 0.3 * (v / h) + 0.05 * (u / w)  # 1/z affine in the pixel: a plane
    z = 1.0 / inv
    z[150:300, 250:420] = 1.2
    z[20:60, 20:80] = 0.0
    z[400:410, 600:620] = np.nan
    return z.astype(np.float32)


# ------------------------------------------------------------------------------------ kinect.py
def test_nyu_conversion_matches_the_toolbox_formula():
    raw = np.array([400, 800, 1000, 1040, 2047])
    z = raw_to_depth(raw)
    np.testing.assert_allclose(z[:4], 351.3 / (1092.5 - raw[:4]))
    assert z[4] == 0.0  # 2047 = missing
    np.testing.assert_allclose(depth_to_raw(z[:4]), raw[:4])
    assert NYU_DEPTH_PARAM1 == pytest.approx(8 * 43.9125)


def test_disparity_round_trip_and_missing():
    z = np.array([0.5, 1.0, 3.0, 0.0, np.nan, -1.0])
    d = depth_to_disparity(z)
    np.testing.assert_allclose(d[:3], 43.9125 / z[:3])
    assert np.all(d[3:] == 0)
    np.testing.assert_allclose(disparity_to_depth(d)[:3], z[:3])


def test_quantize_depth_lands_on_levels_and_spacing_is_one_over_8fb():
    lv = lattice_levels(1.0, 6.0)
    spacing = np.diff(lv) / (lv[:-1] * lv[1:])
    np.testing.assert_allclose(spacing, 1.0 / 351.3, rtol=1e-12)  # 2.8466 mm per m^2
    z = np.linspace(1.0, 6.0, 1001)
    q = quantize_depth(z)
    k = 1092.5 - 351.3 / q
    np.testing.assert_allclose(k, np.rint(k), atol=1e-9)
    # nearest level in disparity: the error is at most half a step (1/16 px)
    assert np.max(np.abs(43.9125 / q - 43.9125 / z)) <= 1 / 16 + 1e-12


# ------------------------------------------------------------------------------------ API contract
def test_presets_include_the_required_names_and_are_json():
    presets = list_presets()
    for name in ("clean", "gupta2014", "handa2014"):
        assert name in presets
    json.dumps(presets)
    json.dumps(list_components())


@pytest.mark.parametrize("name", ALL_MODELS)
def test_params_rebuild_the_same_model(name):
    m = get_model(name)
    assert m.name == name
    p = m.params()
    json.dumps(p)
    m2 = get_model(name, **p)
    assert m2.params() == p
    rebuilt = model_from_dict(json.loads(json.dumps(m.to_dict())))
    assert rebuilt.params() == p
    z = _scene_depth(120, 160)
    cam = CAM.scaled(160, 120)
    a = m.apply(z, rng=np.random.default_rng(5), camera=cam)
    b = rebuilt.apply(z, rng=np.random.default_rng(5), camera=cam)
    np.testing.assert_array_equal(a, b)


def test_unknown_name_or_parameter_lists_the_valid_ones():
    with pytest.raises(InputError, match="gupta2014") as exc:
        get_model("kinect2")
    assert "handa2014" in str(exc.value) and "projector_shadow" in str(exc.value)
    with pytest.raises(InputError, match="noise_sigma_px") as exc:
        get_model("gupta2014", sigma=0.1)
    assert "sigma" in str(exc.value) and "noise_factor" in str(exc.value)
    assert isinstance(exc.value, ValueError)


def test_bad_parameter_values_raise_input_error():
    with pytest.raises(InputError, match="noise_factor"):
        get_model("gupta2014", noise_factor="big")
    with pytest.raises(InputError, match="factor"):
        get_model("gupta2014", noise_factor=2.0)
    with pytest.raises(InputError, match="baseline"):
        get_model("projector_shadow", baseline=[0.1, 0.0])
    with pytest.raises(InputError, match="z_min"):
        get_model("gupta2014", z_min=5.0, z_max=1.0)
    with pytest.raises(InputError, match="dot_seed"):
        get_model("handa2014", dot_seed=1.5)


def test_apply_rejects_bad_inputs():
    m = get_model("gupta2014")
    rng = np.random.default_rng(0)
    with pytest.raises(InputError, match="shape"):
        m.apply(np.ones((10, 10), np.float32), rng=rng, camera=CAM)
    with pytest.raises(InputError, match="Generator"):
        m.apply(np.ones((480, 640), np.float32), rng=0, camera=CAM)
    with pytest.raises(InputError, match="2-D"):
        m.apply(np.ones((480, 640, 1), np.float32), rng=rng, camera=CAM)
    with pytest.raises(InputError, match="normals"):
        m.apply(np.ones((480, 640), np.float32), rng=rng, camera=CAM, normals=np.zeros((480, 640)))


# ------------------------------------------------------------------------ purity, seeds, missing
@pytest.mark.parametrize("name", ALL_MODELS)
def test_pure_seeded_and_missing_stays_missing(name):
    m = get_model(name)
    z = _scene_depth()
    before = z.copy()
    a = m.apply(z, rng=np.random.default_rng(11), camera=CAM)
    np.testing.assert_array_equal(z, before)  # the input is unchanged (NaN included)
    b = m.apply(z, rng=np.random.default_rng(11), camera=CAM)
    np.testing.assert_array_equal(a, b)
    assert a.dtype == np.float32 and a.shape == z.shape
    assert np.all(np.isfinite(a)) and np.all(a >= 0)
    missing = ~(np.nan_to_num(z) > 0)
    assert np.all(a[missing] == 0)
    if name == "clean":
        np.testing.assert_array_equal(a, np.nan_to_num(z))
        return
    c = m.apply(z, rng=np.random.default_rng(12), camera=CAM)
    # no randomness, or (grazing) none of this scene's incidence angles falls inside the random ramp;
    # range_dropout: the scene lies within 1.2-4 m, where the component's default curve is 0;
    # albedo_dropout: no reflectance map, nothing to drop
    deterministic = {"quantize", "range_clip", "projector_shadow", "dot_window", "grazing_dropout",
                     "range_dropout", "albedo_dropout"}
    if name in deterministic:
        np.testing.assert_array_equal(a, c)
    else:
        assert not np.array_equal(a, c)


@pytest.mark.parametrize("name", ALL_MODELS)
def test_all_zero_frame_comes_back_all_zero_without_warnings(name):
    m = get_model(name)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for bad in (np.zeros((480, 640), np.float32), np.full((480, 640), np.nan, np.float32)):
            out = m.apply(bad, rng=np.random.default_rng(0), camera=CAM)
            assert out.dtype == np.float32 and not out.any()


def test_integer_and_float64_inputs_are_accepted():
    m = get_model("gupta2014")
    z = _scene_depth()
    a = m.apply(z.astype(np.float64), rng=np.random.default_rng(1), camera=CAM)
    b = m.apply(z, rng=np.random.default_rng(1), camera=CAM)
    np.testing.assert_array_equal(a, b)
    ones = m.apply(np.full((480, 640), 2, np.int32), rng=np.random.default_rng(1), camera=CAM)
    assert (ones > 1.8).all() and (ones < 2.2).all()


def test_range_clip_makes_out_of_range_missing():
    z = np.full((48, 64), 3.0, np.float32)
    z[:, :10] = 0.4
    z[:, -10:] = 9.0
    out = get_model("gupta2014").apply(z, rng=np.random.default_rng(0), camera=CAM.scaled(64, 48))
    assert not out[:, :10].any() and not out[:, -10:].any()
    assert (out[:, 10:-10] > 0).all()
    wide = get_model("gupta2014", z_min=0.35, z_max=10.0)
    assert (wide.apply(z, rng=np.random.default_rng(0), camera=CAM.scaled(64, 48)) > 0).all()
    # below 351.3 / 1092.5 = 0.32 m the disparity needs a negative 11-bit raw code: never measured
    z[:, :10] = 0.3
    wider = get_model("gupta2014", z_min=0.1)
    assert not wider.apply(z, rng=np.random.default_rng(0), camera=CAM.scaled(64, 48))[:, :10].any()


# ------------------------------------------------------------------------------------ components
def test_estimated_normals_of_a_plane_are_exact():
    cam = CAM
    n_true = np.array([0.0, -0.6, -0.8])  # plane n . X = -2 facing the camera
    rays = cam.rays()
    z = (-2.0 / (rays @ n_true)).astype(np.float32)
    n = C.estimate_normals(z, cam)
    inner = n[1:-1, 1:-1].reshape(-1, 3)
    np.testing.assert_allclose(inner, np.broadcast_to(n_true, inner.shape), atol=1e-4)


def test_axial_noise_sigma_follows_nguyen():
    ax = C.AxialNoise()
    z = np.array([0.5, 1.0, 2.0, 3.0])
    np.testing.assert_allclose(ax.sigma(z, None), 0.0012 + 0.0019 * (z - 0.4) ** 2)
    th = np.radians([30.0, 70.0])
    s = ax.sigma(np.array([2.0, 2.0]), th)
    assert s[0] == pytest.approx(0.0012 + 0.0019 * 1.6 ** 2)  # below 60 degrees: no angle term
    extra = 0.0001 / np.sqrt(2.0) * th[1] ** 2 / (np.pi / 2 - th[1]) ** 2
    assert s[1] == pytest.approx(s[0] + extra)
    # measured on a fronto-parallel plane at 3 m
    z3 = np.full((480, 640), 3.0, np.float32)
    out = get_model("axial_noise").apply(z3, rng=np.random.default_rng(0), camera=CAM)
    assert np.std(out - 3.0) == pytest.approx(0.0012 + 0.0019 * 2.6 ** 2, rel=0.02)


def test_lateral_noise_moves_edges_by_the_given_sigma():
    z = np.full((200, 400), 2.0, np.float32)
    z[:, 200:] = 3.0
    cam = CAM.scaled(400, 200)
    out = get_model("lateral_noise", sigma_px=0.5).apply(z, rng=np.random.default_rng(0), camera=cam)
    far = out[:, 195:205] > 2.5
    # P(pixel at column c shows the far side) = P(c + N(0, 0.5^2) > 199.5) for bilinear ~ nearest here
    col = np.arange(195, 205)
    p = far.mean(axis=0)
    from scipy.stats import norm

    expected = 1 - norm.cdf((199.5 - col) / 0.5)
    assert np.max(np.abs(p - expected)) < 0.12
    # the interior is untouched (a constant stays constant under resampling)
    assert np.all(out[:, :190] == 2.0) and np.all(out[:, 210:] == 3.0)


def test_grazing_dropout_uses_the_normals():
    z = np.full((100, 100), 2.0, np.float32)
    cam = CAM.scaled(100, 100)
    rays = cam.rays()
    n = np.zeros((100, 100, 3))
    n[..., 2] = -1.0  # facing the camera
    # left half: normal at 89 degrees to the viewing ray
    r = rays[:, :50] / np.linalg.norm(rays[:, :50], axis=-1, keepdims=True)
    perp = np.cross(r, [0.0, 1.0, 0.0])
    perp /= np.linalg.norm(perp, axis=-1, keepdims=True)
    a = np.radians(89.0)
    n[:, :50] = -np.cos(a) * r + np.sin(a) * perp
    out = get_model("grazing_dropout").apply(z, rng=np.random.default_rng(0), camera=cam, normals=n)
    assert not out[:, :50].any() and (out[:, 50:] == 2.0).all()


def test_edge_dropout_only_near_jumps():
    z = np.full((100, 100), 2.0, np.float32)
    z[:, 50:] = 3.0
    out = get_model("edge_dropout", probability=1.0).apply(z, rng=np.random.default_rng(0),
                                                           camera=CAM.scaled(100, 100))
    dropped = out == 0
    assert dropped[:, 49:51].all() and not dropped[:, :49].any() and not dropped[:, 51:].any()
    half = get_model("edge_dropout", probability=0.5).apply(z, rng=np.random.default_rng(0),
                                                           camera=CAM.scaled(100, 100))
    assert 0.4 < (half[:, 49:51] == 0).mean() < 0.6


@pytest.mark.parametrize("spacing,seed,noise", [(2, 7, 0.3), (3, 2014, 0.05), (3, 5, 0.6)])
def test_dot_window_matches_a_loop_transcription_of_simkinect(spacing, seed, noise):
    """The vectorised filter against a direct transcription of simkinect's filterDisp loops (binary dots)."""
    rng = np.random.default_rng(seed)
    H, W = 40, 52
    d = np.full((H, W), 20.0)
    d[:, 26:] = 12.0  # a depth edge
    d[25:, :] += np.arange(W) * 0.05  # a slanted part
    d = np.rint((d + rng.normal(0, noise, (H, W))) * 8) / 8
    d[5:9, 5:12] = 0.0  # a hole
    f = C.DotWindowFilter(dot_spacing=spacing, dot_seed=seed)
    got = f.filter_disparity(d.astype(np.float32))
    pat = C.dot_pattern((H, W), spacing, seed).astype(float)
    # 1e9 (exact in float32) stands for "invalid"; the input is float32 as the filter sees it
    expected = simkinect_filter_disp(d.astype(np.float32).astype(np.float64), pat, invalid=1e9)
    assert 0.2 < (expected > 0).mean() < 0.9  # the oracle accepts some windows and rejects others
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-5)


# ---------------------------------------------------------------------------------------- the CLI
def test_cli_noise_round_trip(tmp_path, capsys):
    z = _scene_depth()
    src = tmp_path / "depth.png"
    cv2.imwrite(str(src), np.rint(np.nan_to_num(z) * 1000).astype(np.uint16))
    dst = tmp_path / "noisy.png"
    assert main(["noise", str(src), "--out", str(dst), "--sensor", "gupta2014", "--seed", "4"]) == 0
    out = cv2.imread(str(dst), cv2.IMREAD_UNCHANGED)
    assert out.dtype == np.uint16 and out.shape == z.shape
    assert not out[20:60, 20:80].any()
    meta = json.loads((tmp_path / "noisy.png.json").read_text())
    assert meta["sensor"]["model"] == "gupta2014"
    assert meta["sensor"]["params"] == get_model("gupta2014").params()
    # same as the library at the PNG's millimetre resolution
    lib = get_model("gupta2014").apply(cv2.imread(str(src), cv2.IMREAD_UNCHANGED) / 1000.0,
                                       rng=np.random.default_rng(4), camera=CAM)
    np.testing.assert_array_equal(out, np.rint(lib.astype(np.float64) * 1000).astype(np.uint16))
    dst2 = tmp_path / "noisy2.png"
    assert main(["noise", str(src), "--out", str(dst2), "--sensor", "gupta2014", "--seed", "4"]) == 0
    assert dst.read_bytes() == dst2.read_bytes()
    # another scale: TUM's 5000 units per metre, explicit camera and a parameter override
    src5 = tmp_path / "tum.png"
    cv2.imwrite(str(src5), np.rint(np.nan_to_num(z) * 5000).astype(np.uint16))
    dst5 = tmp_path / "tum_noisy.png"
    assert main(["noise", str(src5), "--out", str(dst5), "--sensor", "clean", "--depth-scale", "5000",
                 "--camera", "525,525,319.5,239.5"]) == 0
    np.testing.assert_array_equal(cv2.imread(str(dst5), cv2.IMREAD_UNCHANGED),
                                  cv2.imread(str(src5), cv2.IMREAD_UNCHANGED))
    assert main(["noise", str(src), "--out", str(dst2), "--sensor-param", "noise_sigma_px=0.3"]) == 0
    capsys.readouterr()


def test_cli_list_and_errors(tmp_path, capsys):
    assert main(["noise", "--list"]) == 0
    text = capsys.readouterr().out
    for name in ("clean", "gupta2014", "handa2014", "noise_sigma_px"):
        assert name in text
    src = tmp_path / "d.png"
    cv2.imwrite(str(src), np.full((48, 64), 2000, np.uint16))
    assert main(["noise", str(src), "--out", str(tmp_path / "o.png"), "--sensor", "nope"]) == 2
    assert "gupta2014" in capsys.readouterr().err
    assert main(["noise", str(tmp_path / "missing.png"), "--out", str(tmp_path / "o.png")]) == 2
    assert "missing.png" in capsys.readouterr().err
    rgb = tmp_path / "rgb.png"
    cv2.imwrite(str(rgb), np.zeros((8, 8, 3), np.uint8))
    assert main(["noise", str(rgb), "--out", str(tmp_path / "o.png")]) == 2
    assert "16-bit" in capsys.readouterr().err
    assert main(["noise", str(src), "--out", str(tmp_path / "o.png"), "--camera", "1,2"]) == 2
    assert "--camera" in capsys.readouterr().err
    bad = ["--sensor-param", "noise_sigma_px"]
    assert main(["noise", str(src), "--out", str(tmp_path / "o.png"), *bad]) == 2
    assert "KEY=VALUE" in capsys.readouterr().err


def test_normals_and_registry_are_not_mutated():
    z = _scene_depth()
    normals = C.estimate_normals(z, CAM)
    normals[0, 0] = np.nan  # bad normals are tolerated as unknown
    before = normals.copy()
    for name in ("kinect_v1", "nguyen2012", "grazing_dropout"):
        get_model(name).apply(z, rng=np.random.default_rng(0), camera=CAM, normals=normals)
    np.testing.assert_array_equal(normals, before)
    presets = list_presets()
    presets["gupta2014"]["noise_sigma_px"] = 99.0
    get_model("kinect_v1").params()["baseline"][0] = 5.0
    assert list_presets()["gupta2014"]["noise_sigma_px"] != 99.0
    assert get_model("kinect_v1").params()["baseline"][0] == pytest.approx(0.075)
