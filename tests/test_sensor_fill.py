"""synthrgbd.sensor.fill (the NYU toolbox's colorization fill) and generate's raw + filled pair."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from synthrgbd.errors import InputError
from synthrgbd.sensor.fill import fill_depth

REPO = Path(__file__).resolve().parents[1]


def _plane(h=60, w=80):
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    return 2.0 + 0.01 * u - 0.004 * v


def test_holes_fill_reproduces_a_plane_exactly():
    """Without RGB the affinities are uniform: a linear function is the discrete harmonic solution,
    so holes in a depth plane are filled with the plane."""
    z = _plane()
    holed = z.copy()
    holed[20:35, 30:50] = 0
    holed[5:8, 60:70] = np.nan
    got = fill_depth(holed, method="holes")
    assert got.dtype == np.float32 and (got > 0).all()
    np.testing.assert_allclose(got, z, atol=2e-5)
    # the known pixels are held exactly
    known = holed > 0
    np.testing.assert_array_equal(got[known], holed[known].astype(np.float32))


def test_colorization_is_the_toolbox_system():
    """The toolbox's system (alpha = 1): inside the frame the plane solves it, so the hole is
    filled with the plane; the known pixels move only where the window is cut by the border."""
    z = _plane()
    holed = z.copy()
    holed[20:35, 30:50] = 0
    got = fill_depth(holed, method="colorization")
    inner = (slice(15, 40), slice(25, 55))
    np.testing.assert_allclose(got[inner], z[inner], atol=2e-3)
    assert np.abs(got - z).max() < 0.05


def test_rgb_edges_steer_the_fill():
    """A hole across the boundary of two grey regions takes each side's depth on its side with
    the RGB, and blends across without it."""
    h, w = 40, 60
    z = np.where(np.arange(w)[None, :] < 30, 1.5, 3.0) * np.ones((h, 1))
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[:, 30:] = 255
    holed = z.copy()
    holed[10:30, 20:40] = 0
    for method in ("holes", "colorization"):
        with_rgb = fill_depth(holed, rgb, method=method)
        without = fill_depth(holed, method=method)
        hole = holed == 0
        err_rgb = np.abs(with_rgb - z)[hole].mean()
        err_flat = np.abs(without - z)[hole].mean()
        assert err_rgb < 0.05 and err_flat > 4 * err_rgb, (method, err_rgb, err_flat)


def test_fill_edge_cases_and_errors():
    assert (fill_depth(np.zeros((10, 12))) == 0).all()
    full = _plane(10, 12)
    np.testing.assert_array_equal(fill_depth(full), full.astype(np.float32))
    with pytest.raises(InputError, match="method"):
        fill_depth(full, method="telea")
    with pytest.raises(InputError, match="rgb"):
        fill_depth(full, np.zeros((5, 5, 3)))


@pytest.mark.slow
def test_generate_writes_the_raw_and_filled_pair(tmp_path):
    from synthrgbd.generate import GenerateConfig, generate
    from synthrgbd.hha import encode_hha
    from synthrgbd.imageio import read_png

    scene = REPO / "scenes" / "bedroom.json"
    if not scene.exists():
        pytest.skip(f"needs {scene}")
    out = tmp_path / "set"
    cfg = GenerateConfig(ratio=1, seed=2, size=(160, 120), sensor="kinect_v1", depth_fill="holes")
    assert generate([scene], out, cfg, progress=False).ok
    frame = next((out / "frames").iterdir())
    raw = read_png(frame / "sensor_depth.png").astype(np.float64) / 1000
    filled = read_png(frame / "sensor_depth_filled.png").astype(np.float64) / 1000
    hha = read_png(frame / "hha.png")
    holes = raw == 0
    assert holes.mean() > 0.01 and (filled > 0).all()
    np.testing.assert_allclose(filled[~holes], raw[~holes], atol=1e-3)
    # the HHA is the NYUD2 recipe: filled depth, raw holes as the mask; no (0, 0, 0) holes left
    meta = json.loads((frame / "frame.json").read_text())
    from synthrgbd.camera import Intrinsics

    K = np.array(meta["K"])
    intr = Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], meta["width"], meta["height"])
    ref = encode_hha(fill_depth(raw, method="holes"), intr, holes)
    assert not (hha[holes] == 0).all(axis=-1).any()
    assert hha.shape == ref.shape
    # without the option nothing changes: no filled file, holes stay (0, 0, 0) in HHA
    out2 = tmp_path / "set2"
    assert generate([scene], out2, GenerateConfig(ratio=1, seed=2, size=(160, 120), sensor="kinect_v1"),
                    progress=False).ok
    frame2 = next((out2 / "frames").iterdir())
    assert not (frame2 / "sensor_depth_filled.png").exists()
    assert (read_png(frame2 / "sensor_depth.png") == read_png(frame / "sensor_depth.png")).all()
    with pytest.raises(InputError, match="depth_fill"):
        GenerateConfig(depth_fill="telea")


@pytest.mark.slow
def test_hha_of_a_filled_raw_frame_matches_the_authors_recipe(shared_data):
    """NYUD2 labeled frame 0: the authors' HHA is made from the toolbox-filled ``depths`` with the
    ``rawDepths`` holes as the mask. Filling ``rawDepths`` with ``fill_depth`` (no RGB here) and
    encoding it the same way comes within a few grey levels of it, holes included; HHA of the raw
    frame alone (holes 0) is off by 100+ levels in the holes. Measured: hole pixels in the NYU crop
    3.0 / 3.8 / 4.0 against 110 / 119 / 165; the whole crop 0.2 / 3.2 / 1.6."""
    import cv2

    from synthrgbd.hha import NYU_MATLAB, encode_hha

    d = shared_data("real_depth", "nyu_labeled_depth2hha")
    raw = cv2.imread(str(d / "0_raw.png"), cv2.IMREAD_UNCHANGED).astype(np.float64) / 1e4
    toolbox = cv2.imread(str(d / "0.png"), cv2.IMREAD_UNCHANGED).astype(np.float64) / 1e4
    holes = raw == 0
    authors = encode_hha(toolbox, NYU_MATLAB, holes).astype(int)
    ours = encode_hha(fill_depth(raw, method="holes"), NYU_MATLAB, holes).astype(int)
    alone = encode_hha(raw, NYU_MATLAB, holes).astype(int)
    crop = (slice(44, 471), slice(40, 601))
    h = holes[crop]
    d_ours = np.abs(ours - authors)[crop]
    d_alone = np.abs(alone - authors)[crop]
    assert (d_ours[h].mean(axis=0) < 8).all(), d_ours[h].mean(axis=0)
    assert (d_alone[h].mean(axis=0) > 60).all(), d_alone[h].mean(axis=0)
    assert (d_ours.reshape(-1, 3).mean(axis=0) < 5).all()
