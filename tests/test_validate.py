"""synthrgbd.validate: readers, statistics against oracles, clean surfaces, distances, fitting."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from synthrgbd.camera import Intrinsics, pose_from_angles
from synthrgbd.errors import InputError
from synthrgbd.validate import (
    StatsConfig,
    compute_statistics,
    crop_center,
    fit_clean_surface,
    fit_model,
    fit_tile_planes,
    fuse_depth,
    level_spacing,
    noise_vs_depth,
    plane_normals,
    prepare_frames,
    read_real_depth,
    statistic_distances,
    validate_models,
)
from synthrgbd.validate.distances import rank_models
from synthrgbd.validate.readers import detect_format
from tests.conftest import real_depth, room_5x4

real = real_depth  # a path under ../shared/data/real_depth, or skip naming it


def plane_depth(intr: Intrinsics, normal, d: float) -> np.ndarray:
    """z-depth of the plane n . X = d (camera frame) at every pixel centre."""
    n = np.asarray(normal, dtype=np.float64)
    n /= np.linalg.norm(n)
    return (d / (intr.rays() @ n)).astype(np.float64)


SMALL = Intrinsics(300.0, 300.0, 159.5, 119.5, 320, 240)


# --------------------------------------------------------------------------------------------- readers


def write_pgm(path: Path, raw: np.ndarray, maxval: int = 65535, byteorder: str = "<") -> None:
    h, w = raw.shape
    path.write_bytes(f"P5\n{w} {h}\n{maxval}\n".encode() + raw.astype(f"{byteorder}u2").tobytes())


def test_nyu_pgm_decodes_little_endian_disparity(tmp_path):
    rng = np.random.default_rng(0)
    raw = rng.integers(839, 1041, size=(48, 64)).astype(np.uint16)
    raw[5:9, 3:20] = 2047
    write_pgm(tmp_path / "d.pgm", raw)
    fr = read_real_depth(tmp_path / "d.pgm")
    assert fr.format == "nyu-pgm" and fr.quantum == 0.0
    want = np.where(raw == 2047, 0.0, 351.3 / (1092.5 - raw.astype(np.float64)))
    np.testing.assert_allclose(fr.depth, want, rtol=1e-6)
    assert (fr.depth[5:9, 3:20] == 0).all()
    # Defaults for a non-640x480 frame are rescaled from the NYU depth camera.
    assert fr.intrinsics.shape == (48, 64) and "rescaled" in fr.intrinsics_source


def test_png_encodings_decode_to_metres(tmp_path):
    mm = np.random.default_rng(1).integers(900, 9000, size=(30, 40)).astype(np.uint16)
    mm[0, :5] = 0
    # SUN RGB-D: stored value is mm rotated left by 3 bits.
    sun = ((mm.astype(np.uint32) << 3) | (mm.astype(np.uint32) >> 13)) & 0xFFFF
    cv2.imwrite(str(tmp_path / "sun.png"), sun.astype(np.uint16))
    cv2.imwrite(str(tmp_path / "tum.png"), (mm.astype(np.uint32) * 5).astype(np.uint16))
    cv2.imwrite(str(tmp_path / "mm.png"), mm)
    for name, fmt in (("sun", "sun"), ("tum", "tum"), ("mm", "mm")):
        fr = read_real_depth(tmp_path / f"{name}.png")
        assert fr.format == fmt, (name, fr.detected)
        np.testing.assert_allclose(fr.depth, mm / 1000.0, rtol=1e-6, atol=1e-7)
    fr = read_real_depth(tmp_path / "mm.png", "mm", depth_scale=1e-4)
    np.testing.assert_allclose(fr.depth, mm / 1e4, rtol=1e-6)
    # 65535 marks missing in the original 7-Scenes encoding.
    mm2 = mm.copy()
    mm2[3, 3] = 65535
    cv2.imwrite(str(tmp_path / "mm2.png"), mm2)
    assert read_real_depth(tmp_path / "mm2.png", "mm").depth[3, 3] == 0


def test_bad_inputs_raise_input_error(tmp_path):
    cv2.imwrite(str(tmp_path / "u8.png"), np.full((20, 20), 100, np.uint8))
    with pytest.raises(InputError, match=r"u8\.png.*uint8.*expected uint16"):
        read_real_depth(tmp_path / "u8.png")
    cv2.imwrite(str(tmp_path / "zero.png"), np.zeros((20, 20), np.uint16))
    with pytest.raises(InputError, match=r"zero\.png.*no non-zero pixel"):
        read_real_depth(tmp_path / "zero.png")
    with pytest.raises(InputError, match=r"zero\.png.*every pixel is missing"):
        read_real_depth(tmp_path / "zero.png", "mm")
    write_pgm(tmp_path / "allmissing.pgm", np.full((10, 10), 2047))
    with pytest.raises(InputError, match="every pixel is missing"):
        read_real_depth(tmp_path / "allmissing.pgm")
    with pytest.raises(InputError, match=r"--format 'kinect2'.*nyu-pgm, tum, mm, sun"):
        read_real_depth(tmp_path / "zero.png", "kinect2")
    with pytest.raises(InputError, match="no such file"):
        read_real_depth(tmp_path / "nope.png")
    write_pgm(tmp_path / "be.pgm", np.full((10, 10), 900), byteorder=">")
    with pytest.raises(InputError, match="11-bit.*big-endian"):
        read_real_depth(tmp_path / "be.pgm")
    write_pgm(tmp_path / "8bit.pgm", np.full((10, 10), 90), maxval=255)
    with pytest.raises(InputError, match="maxval is 255"):
        read_real_depth(tmp_path / "8bit.pgm")
    (tmp_path / "short.pgm").write_bytes(b"P5\n10 10\n65535\n" + b"\x00" * 20)
    with pytest.raises(InputError, match="payload has 20 bytes: expected 200"):
        read_real_depth(tmp_path / "short.pgm")
    cv2.imwrite(str(tmp_path / "amb.png"), np.full((10, 10), 30003, np.uint16))
    with pytest.raises(InputError, match="cannot tell the depth encoding.*--format.*--depth-scale"):
        read_real_depth(tmp_path / "amb.png")
    with pytest.raises(InputError, match="--depth-scale"):
        read_real_depth(tmp_path / "amb.png", "mm", depth_scale=-1.0)
    with pytest.raises(InputError, match=r"median depth 300.0 m.*expected indoor depth"):
        read_real_depth(tmp_path / "amb.png", "mm", depth_scale=0.01)
    cv2.imwrite(str(tmp_path / "rgb.png"), np.full((10, 10, 3), 1000, np.uint16))
    with pytest.raises(InputError, match="one channel"):
        read_real_depth(tmp_path / "rgb.png")


def test_real_frames_are_detected_and_decoded():
    cases = {
        "open3d_testdata/NYU_depth.pgm": ("nyu-pgm", 0.0723, 1.3858, 6.6914),
        "open3d_testdata/TUM_depth.png": ("tum", 0.1919, 1.464, 9.331),
        "open3d_testdata/SUN_depth.png": ("sun", 0.1823, 1.057, 9.87),
        "7scenes_redkitchen_tsdf_fusion/frame-000150.depth.png": ("mm", 0.12, 0.939, 2.857),
    }
    for rel, (fmt, miss, lo, hi) in cases.items():
        fr = read_real_depth(real(rel))
        v = fr.depth[fr.depth > 0]
        assert fr.format == fmt
        assert abs((fr.depth == 0).mean() - miss) < 1e-3
        assert abs(v.min() - lo) < 1e-3 and abs(v.max() - hi) < 1e-3
    fr = read_real_depth(real("7scenes_redkitchen_tsdf_fusion/frame-000150.depth.png"))
    assert fr.intrinsics.fx == 585.0 and fr.pose is not None and fr.pose.shape == (4, 4)
    with pytest.raises(InputError, match="--depth-scale"):
        read_real_depth(real("nyu_labeled_depth2hha/0_raw.png"))
    lab = read_real_depth(real("nyu_labeled_depth2hha/0_raw.png"), depth_scale=1e-4)
    v = lab.depth[lab.depth > 0]
    assert abs(v.min() - 1.7969) < 1e-3 and abs(v.max() - 3.6404) < 1e-3


# ----------------------------------------------------------------------------------- level spacing


def test_level_spacing_of_real_frames():
    nyu = read_real_depth(real("open3d_testdata/NYU_depth.pgm"))
    s = level_spacing(nyu.depth)["overall"]
    assert 2.85 <= s <= 2.90, s
    for rel in ("open3d_testdata/TUM_depth.png", "7scenes_redkitchen_tsdf_fusion/frame-000150.depth.png",
                "7scenes_redkitchen_tsdf_fusion/frame-000159.depth.png"):
        s = level_spacing(read_real_depth(real(rel)).depth)["overall"]
        assert 2.8 <= s <= 3.0, (rel, s)


def test_level_spacing_recovers_a_model_step():
    from synthrgbd.sensor import get_model

    # A tilted plane from 1.2 m to ~4 m, quantized by the sensor package's lattice with f*b = 40.
    z = plane_depth(SMALL, [0.0, -0.6, -1.0], -1.9)
    assert 1.0 < z.min() and z.max() < 6.0
    q = get_model("quantize", focal_baseline=40.0).apply(z.astype(np.float32), rng=np.random.default_rng(0),
                                                        camera=SMALL)
    step = 1e3 / (8 * 40.0)  # mm per m^2
    ls = level_spacing(q)
    # dz / z1^2 = step * z2 / z1 = step * (1 + 1/k) with k >= 8 f b / z_max ~ 80 disparity steps.
    assert step <= ls["overall"] <= step * 1.015, ls["overall"]
    per_bin = np.array([np.nan if v is None else v for v in ls["per_bin"]])
    assert np.nanmax(np.abs(per_bin / step - 1)) < 0.02
    # Continuous depth (a plane tilted in both axes) has no lattice: only float32 coincidences.
    assert level_spacing(plane_depth(SMALL, [0.31, -0.6, -1.0], -1.9))["overall"] < 0.05


# ------------------------------------------------------------------------------------- planes, noise


def test_tile_planes_are_exact_on_planes_and_give_normals():
    n = np.array([0.3, -0.5, -1.0])
    z = plane_depth(SMALL, n, -2.0)
    planes = fit_tile_planes(z)
    np.testing.assert_allclose(1.0 / planes.plane_inverse_depth(0), z, rtol=1e-9)
    normals = plane_normals(planes, SMALL)
    want = n / np.linalg.norm(n)  # faces the camera: n . ray < 0 for d < 0
    np.testing.assert_allclose(normals.reshape(-1, 3), np.broadcast_to(want, (normals[..., 0].size, 3)),
                               atol=1e-9)
    assert np.all(planes.sigma_z < 1e-9)


def test_two_planes_in_an_edge_tile():
    z = np.full((32, 96), 2.0)
    z[:, 21:] = 3.0  # the edge crosses the second column of tiles at column 5 of 16
    planes = fit_tile_planes(z)
    # The majority (11 of 16 columns at 3 m) is the dominant plane, the rest the second one.
    assert np.allclose(planes.coef[:, 1, 0, 0], 1 / 3.0) and np.allclose(planes.coef[:, 1, 1, 0], 1 / 2.0)
    assert (planes.assign[:, 21:] == 0).all() and (planes.assign[:, 16:21] == 1).all()
    surf = fit_clean_surface(z, Intrinsics(30.0, 30.0, 47.5, 15.5, 96, 32))
    np.testing.assert_allclose(surf.depth, z, rtol=1e-6)
    assert (surf.edge_distance[:, 20:22] < 1).all() and (surf.edge_distance[:, 40:] > 5).all()


@pytest.mark.parametrize("sigma", [0.002, 0.006])
def test_noise_statistic_recovers_a_model_sigma(sigma):
    from synthrgbd.sensor import get_model

    z = plane_depth(SMALL, [0.1, -0.3, -1.0], -2.4).astype(np.float32)
    # Axial noise with b = c = 0 is white Gaussian noise of standard deviation a at every depth.
    model = get_model("axial_noise", a=sigma, b=0.0, c=0.0)
    noisy = model.apply(z, rng=np.random.default_rng(3), camera=SMALL)
    nz = noise_vs_depth(fit_tile_planes(noisy))
    vals = np.array([np.nan if v is None else v for v in nz["sigma_mm"]])
    assert np.isfinite(vals).sum() >= 1
    assert np.all(np.abs(vals[np.isfinite(vals)] / (sigma * 1e3) - 1) < 0.10), vals
    assert abs(nz["overall_mm"] / (sigma * 1e3) - 1) < 0.10


def test_noise_statistic_recovers_disparity_noise_against_depth():
    from synthrgbd.sensor import get_model

    # sigma_z = z^2 sigma_d / (f b): the statistic must follow the quadratic growth bin by bin.
    z = plane_depth(SMALL, [0.0, -0.7, -1.0], -1.6).astype(np.float32)
    fb, sd = 43.9125, 0.05
    noisy = get_model("disparity_noise", sigma_px=sd, focal_baseline=fb).apply(
        z, rng=np.random.default_rng(4), camera=SMALL)
    planes = fit_tile_planes(noisy)
    ok = np.isfinite(planes.sigma_z)
    want = planes.depth_tile[ok] ** 2 * sd / fb
    assert abs(np.median(planes.sigma_z[ok] / want) - 1) < 0.10
    nz = noise_vs_depth(planes)
    vals = np.array([np.nan if v is None else v for v in nz["sigma_mm"]])
    assert np.isfinite(vals).sum() >= 3 and np.all(np.diff(vals[np.isfinite(vals)]) > 0)


# ------------------------------------------------------------------------- surface, missing, autocorr


def _room_frame():
    from synthrgbd.camera import Camera
    from synthrgbd.renderers import make_renderer
    from synthrgbd.scene import Cuboid, Scene, SceneObject, yaw_matrix

    scene = Scene("t", room_5x4(),
                  [SceneObject("b1", "bed", Cuboid(np.array([2.5, 2, 0.3]), np.array([2, 1.5, 0.6]),
                                                   yaw_matrix(20), 20.0))])
    cam = Camera(SMALL, pose_from_angles([0.5, 0.5, 1.4], 35, -20, 0))
    return make_renderer("raycast").render(scene, cam)


def test_clean_surface_recovers_a_rendered_room_from_kinect_depth():
    from synthrgbd.sensor import get_model

    frame = _room_frame()
    clean = frame.depth.astype(np.float64)
    # White disparity noise then the 1/8-px lattice: what a single frame's planar fit can undo.
    # (Low-frequency noise such as gupta2014's is indistinguishable from geometry in one frame.)
    rng = np.random.default_rng(0)
    noisy = get_model("disparity_noise", sigma_px=0.06).apply(frame.depth, rng=rng, camera=SMALL)
    sensed = get_model("quantize").apply(noisy, rng=rng, camera=SMALL)
    surf = fit_clean_surface(sensed, SMALL)
    ok = clean > 0
    err = np.abs(surf.depth[ok] - clean[ok])
    sens_err = np.abs(sensed[ok & (sensed > 0)] - clean[ok & (sensed > 0)])
    # The fit removes most of the quantization and noise: far below the sensed error, and it fills holes.
    assert np.median(err) < 0.25 * np.median(sens_err)
    assert np.mean(err < 0.02 * clean[ok]) > 0.97
    assert (surf.depth[ok] > 0).all()
    # Normals of the planar fit match the renderer's where the surface is smooth.
    cosang = np.sum(surf.normals * frame.normals, axis=-1)[ok & (surf.edge_distance > 16)]
    assert np.median(cosang) > 0.999


def test_missing_statistics_follow_the_dropout_pattern():
    z = plane_depth(SMALL, [0.0, -0.7, -1.0], -1.6)
    surf = fit_clean_surface(z, SMALL)
    rng = np.random.default_rng(5)
    holes = z.copy()
    holes[rng.random(z.shape) < 0.3] = 0.0
    holes[z > 2.5] = 0.0  # everything beyond 2.5 m is dropped
    st = compute_statistics(holes, SMALL, surf)
    vd = st.missing["vs_depth"]
    edges = np.array(vd["bins"])
    frac = np.array([np.nan if v is None else v for v in vd["fraction"]])
    near = (edges[1:] <= 2.5) & np.isfinite(frac)
    far = (edges[:-1] >= 2.5) & np.isfinite(frac)
    assert near.any() and far.any()
    assert np.all(np.abs(frac[near] - 0.3) < 0.03) and np.all(frac[far] == 1.0)
    want = np.mean(holes == 0)
    assert abs(st.missing["overall"] - want) < 1e-12


def test_autocorrelation_separates_white_and_smooth_noise():
    from synthrgbd.sensor import get_model

    z = plane_depth(SMALL, [0.1, -0.3, -1.0], -2.4).astype(np.float32)
    surf = fit_clean_surface(z, SMALL)
    white = get_model("axial_noise", a=0.004, b=0.0, c=0.0).apply(z, rng=np.random.default_rng(1),
                                                                  camera=SMALL)
    rng = np.random.default_rng(2)
    smooth = z + cv2.GaussianBlur(rng.standard_normal(z.shape), (0, 0), 2.0).astype(np.float32) * 0.02
    a_w = compute_statistics(white, SMALL, surf).autocorr
    a_s = compute_statistics(smooth, SMALL, surf).autocorr
    assert max(abs(a_w["horizontal"][0]), abs(a_w["vertical"][0])) < 0.05
    assert a_s["horizontal"][0] > 0.7 and a_s["vertical"][0] > 0.7
    assert a_s["horizontal"][0] > a_s["horizontal"][4]


def test_gradient_distribution_sits_on_the_lattice():
    from synthrgbd.sensor import get_model

    z = plane_depth(SMALL, [0.0, -0.6, -1.0], -1.9).astype(np.float32)
    q = get_model("quantize").apply(z, rng=np.random.default_rng(0), camera=SMALL)
    surf = fit_clean_surface(q, SMALL)
    g = compute_statistics(q, SMALL, surf).gradient_samples
    step = 1e3 / 351.3
    k = np.rint(g / step)
    # Every difference is 0 or one lattice step (times z2/z1 <= 1.02 at these depths).
    assert set(np.unique(k)) <= {-1.0, 0.0, 1.0}
    assert np.all(np.abs(g - k * step) <= 0.02 * step * np.abs(k) + 1e-9)


def test_fuse_depth_averages_consistent_views():
    z = plane_depth(SMALL, [0.0, 0.0, -1.0], -2.0)
    pose = np.eye(4)
    rng = np.random.default_rng(0)
    views = [(z + rng.normal(0, 0.01, z.shape), SMALL, pose) for _ in range(8)]
    ref = z + rng.normal(0, 0.01, z.shape)
    fused = fuse_depth(ref, SMALL, pose, views)
    assert np.std(fused - z) < 0.45 * np.std(ref - z)  # 9 views: 1/3 of the noise


# ---------------------------------------------------------------------------------- distances, fit


def test_distances_are_zero_to_itself_and_rank_clean_last():
    from synthrgbd.sensor import get_model

    frame = _room_frame()
    gt = get_model("gupta2014")
    real_like = gt.apply(frame.depth, rng=np.random.default_rng(11), camera=SMALL)
    surf = fit_clean_surface(real_like, SMALL)
    st = compute_statistics(real_like, SMALL, surf)
    d0 = statistic_distances(st, st)
    assert all(v == 0 or np.isnan(v) for v in d0.values())
    table = {}
    for name in ("clean", "gupta2014"):
        sim = get_model(name).apply(surf.depth, rng=np.random.default_rng(1), camera=SMALL,
                                    normals=surf.normals)
        table[name] = statistic_distances(st, compute_statistics(sim, SMALL, surf))
    assert table["gupta2014"]["level_spacing"] < 0.02 < 0.5 < table["clean"]["level_spacing"]
    assert table["gupta2014"]["noise"] < table["clean"]["noise"]
    assert table["gupta2014"]["gradient"] < table["clean"]["gradient"]
    ranks = rank_models(table)
    assert ranks["clean"]["level_spacing"] == 2 and ranks["gupta2014"]["level_spacing"] == 1
    assert rank_models({"a": {"noise": float("nan")}, "b": {"noise": 1.0}})["a"]["noise"] == 2


@pytest.mark.slow  # keeps make test-fast under 90 s; a parameter fit: ~3 s CPU, 5.8 s measured under load
def test_fit_moves_a_mis_set_parameter_towards_the_truth():
    from synthrgbd.sensor import get_model
    from synthrgbd.validate import RealDepth

    frame = _room_frame()
    truth = 0.006
    sensed = get_model("axial_noise", a=truth, b=0.0, c=0.0).apply(
        frame.depth, rng=np.random.default_rng(21), camera=SMALL)
    fr = RealDepth(sensed, SMALL, "mm", "synthetic-room", 0.0, "test")
    prepared = prepare_frames([fr])
    baseline = validate_models(prepared, [get_model("clean")], seed=3).summary["clean"]
    fit = fit_model("axial_noise", prepared, make_model=get_model, baseline=baseline, seed=3,
                    start={"a": 0.0015, "b": 0.0, "c": 0.0}, max_evals=14)
    assert "a" in fit["searched"] and "b" not in fit["searched"]  # zero-valued parameters stay put
    assert fit["objective"] < fit["objective_start"]
    assert abs(np.log(fit["params"]["a"] / truth)) < np.log(1.25), fit["params"]
    assert fit["evaluations"] <= 14
    rebuilt = get_model("axial_noise", **fit["params"])  # ready to use as a preset
    assert rebuilt.params() == fit["params"]
    with pytest.raises(InputError, match="not parameters of 'axial_noise'"):
        fit_model("axial_noise", prepared, make_model=get_model, baseline=baseline, params=["nope"])


@pytest.mark.slow  # measured > 5 s on the 2-core machine
def test_report_on_all_real_frames_ranks_clean_last(tmp_path):
    from synthrgbd.sensor import get_model, list_presets
    from synthrgbd.validate import write_report

    rels = ["open3d_testdata/NYU_depth.pgm", "open3d_testdata/TUM_depth.png", "open3d_testdata/SUN_depth.png",
            *[f"7scenes_redkitchen_tsdf_fusion/frame-{i:06d}.depth.png" for i in range(150, 160)]]
    # Central crops keep the test fast; the bench runs the full frames.
    frames = [crop_center(read_real_depth(real(r)), 192, 144) for r in rels]
    frames.append(crop_center(read_real_depth(real("nyu_labeled_depth2hha/0_raw.png"), depth_scale=1e-4),
                              192, 144))
    presets = list(list_presets())
    result = validate_models(prepare_frames(frames), [get_model(n) for n in presets], seed=0)
    rep = write_report(result, tmp_path, plots=False)  # plots: tests/test_validate_cli.py
    assert set(rep["models"]) == set(presets) and {"clean", "gupta2014", "handa2014"} <= set(presets)
    on_disk = json.loads((tmp_path / "report.json").read_text())
    assert on_disk["format"] == "synthrgbd.validate/1" and len(on_disk["frames"]) == len(frames)
    assert set(on_disk["frames"][0]["models"]) == set(presets)
    worst = len(presets)
    for stat in ("level_spacing", "noise"):
        assert result.ranks["clean"][stat] == worst, (stat, result.summary)
    # The registered (resampled) labeled frame shows no lattice: its level spacing is left out.
    assert np.isnan(result.frames[-1].models["gupta2014"].distances["level_spacing"])
    md = (tmp_path / "summary.md").read_text()
    for name in presets:
        assert f"`{name}`" in md


def test_stats_config_changes_the_binning_thresholds():
    z = plane_depth(SMALL, [0.0, -0.6, -1.0], -1.9)
    strict = level_spacing(np.round(z, 3), StatsConfig(min_level_count=10**6))
    assert strict["levels"] == 0 and np.isnan(strict["overall"])
    with pytest.raises(ValueError, match="shapes differ"):
        compute_statistics(z[:10], SMALL, fit_clean_surface(z, SMALL))


def test_detect_format_reasons():
    fmt, why = detect_format(np.array([[5000, 10005, 0]], np.uint16))
    assert fmt == "tum" and "multiples of 5" in why
