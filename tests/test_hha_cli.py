"""``synthrgbd hha``: the single-file and batch forms, through ``synthrgbd.cli.main``."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from synthrgbd.camera import Intrinsics
from synthrgbd.cli import main
from synthrgbd.hha import encode_disparity, encode_hha
from tests.conftest import SHARED_DATA, need

REPO = Path(__file__).resolve().parents[1]
SHARED = SHARED_DATA  # defined once, in tests/conftest.py
ORACLE_DEPTH = SHARED / "real_depth" / "nyu_labeled_depth2hha" / "0.png"
ORACLE_RAW = SHARED / "real_depth" / "nyu_labeled_depth2hha" / "0_raw.png"
ORACLE_HHA = SHARED / "reference_hha" / "matlab_hha.png"


def read_rgb(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert img is not None, path
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def small_depth(seed: int, shape=(48, 64)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:shape[0], 0:shape[1]].astype(float)
    d = 2.0 + 0.01 * u + 0.02 * v + rng.normal(0, 0.003, shape)
    d[rng.random(shape) < 0.1] = 0.0
    return d


def write_mm(path: Path, depth: np.ndarray) -> None:
    assert cv2.imwrite(str(path), np.round(depth * 1000).astype(np.uint16))


def test_single_file_reproduces_the_matlab_oracle(tmp_path):
    out = tmp_path / "hha.png"
    rc = main(["hha", str(need(ORACLE_DEPTH)), "--out", str(out), "--depth-scale", "10000",
               "--camera", "nyu-matlab"])
    assert rc == 0
    np.testing.assert_array_equal(read_rgb(out), read_rgb(need(ORACLE_HHA)))  # written RGB, stored BGR
    assert not list(tmp_path.glob(".*tmp*"))  # the atomic write left no temporary behind


def test_single_file_with_raw_matches_the_library(tmp_path):
    out = tmp_path / "pair.png"
    rc = main(["hha", str(need(ORACLE_DEPTH)), "--raw", str(need(ORACLE_RAW)), "--out", str(out),
               "--depth-scale", "10000", "--camera", "518.85790117450188,519.46961112127485,"
               "325.58244941119034,253.73616633400465", "--matlab-pixels"])
    assert rc == 0
    depth = cv2.imread(str(ORACLE_DEPTH), cv2.IMREAD_UNCHANGED) / 10000.0
    raw = cv2.imread(str(ORACLE_RAW), cv2.IMREAD_UNCHANGED)
    from synthrgbd.hha import NYU_MATLAB

    np.testing.assert_array_equal(read_rgb(out), encode_hha(depth, NYU_MATLAB, raw == 0))


def test_floor_estimator_option(tmp_path):
    src = need(ORACLE_DEPTH)
    out = tmp_path / "floor.png"
    assert main(["hha", str(src), "--out", str(out), "--depth-scale", "10000", "--camera", "nyu-matlab",
                 "--estimator", "floor"]) == 0
    depth = cv2.imread(str(src), cv2.IMREAD_UNCHANGED) / 10000.0
    from synthrgbd.hha import NYU_MATLAB

    got = read_rgb(out)
    np.testing.assert_array_equal(got, encode_hha(depth, NYU_MATLAB, estimator="floor"))
    assert (got != read_rgb(need(ORACLE_HHA))).any()  # the fit moved gravity (by 1.2 deg here)


def test_camera_crop_gravity_and_disparity_options(tmp_path):
    depth = small_depth(1)
    src = tmp_path / "d.png"
    write_mm(src, depth)
    d_mm = np.round(depth * 1000) / 1000
    K = Intrinsics(50.0, 55.0, 30.0, 20.0, 64, 48)
    out = tmp_path / "o.png"
    assert main(["hha", str(src), "--out", str(out), "--camera", "50,55,40,30", "--crop-origin", "10,10",
                 "--gravity", "0,-1,0", "--camera-height", "1.1"]) == 0
    np.testing.assert_array_equal(read_rgb(out), encode_hha(d_mm, K, gravity=[0, -1, 0], camera_height=1.1))
    assert main(["hha", str(src), "--out", str(out), "--camera", "50,55,30,20", "--disparity",
                 "--holes", "matlab", "--overwrite"]) == 0  # an existing output is kept without it
    np.testing.assert_array_equal(read_rgb(out), encode_disparity(d_mm, holes="matlab"))


def test_batch_over_glob_and_folder_with_a_bad_file(tmp_path, capsys):
    src = tmp_path / "in"
    src.mkdir()
    for i in range(3):
        write_mm(src / f"f{i}.png", small_depth(i))
    (src / "bad.png").write_bytes(b"not a png")
    cv2.imwrite(str(src / "colour.png"), np.zeros((48, 64, 3), np.uint8))
    out = tmp_path / "out"
    rc = main(["hha", str(src / "*.png"), "--out", str(out), "--workers", "2", "--camera", "50,50,31.5,23.5"])
    assert rc == 1  # failures make a non-zero exit after the whole batch ran
    err = capsys.readouterr().err
    assert "3 written" in err and "2 failed" in err
    assert "bad.png" in err and "colour.png" in err and "single-channel 16-bit" in err
    K = Intrinsics(50.0, 50.0, 31.5, 23.5, 64, 48)
    for i in range(3):
        d = cv2.imread(str(src / f"f{i}.png"), cv2.IMREAD_UNCHANGED) / 1000.0
        np.testing.assert_array_equal(read_rgb(out / f"f{i}.png"), encode_hha(d, K))
    # a folder works as well; existing outputs are skipped unless --overwrite
    (src / "bad.png").unlink()
    (src / "colour.png").unlink()
    assert main(["hha", str(src), "--out", str(out), "--camera", "50,50,31.5,23.5"]) == 0
    assert "0 written, 3 skipped" in capsys.readouterr().err
    assert main(["hha", str(src), "--out", str(out), "--camera", "50,50,31.5,23.5", "--overwrite"]) == 0
    assert "3 written" in capsys.readouterr().err


def test_batch_with_raw_folder(tmp_path):
    src, raw, out = tmp_path / "in", tmp_path / "raw", tmp_path / "out"
    src.mkdir()
    raw.mkdir()
    filled = small_depth(5)
    filled[filled == 0] = 2.5
    holes = small_depth(6) == 0
    write_mm(src / "a.png", filled)
    write_mm(raw / "a.png", np.where(holes, 0.0, filled))
    assert main(["hha", str(src), "--out", str(out), "--raw", str(raw), "--camera", "50,50,31.5,23.5"]) == 0
    K = Intrinsics(50.0, 50.0, 31.5, 23.5, 64, 48)
    expect = encode_hha(np.round(filled * 1000) / 1000, K, holes)
    np.testing.assert_array_equal(read_rgb(out / "a.png"), expect)


def test_batch_keeps_relative_paths_of_same_named_files(tmp_path):
    # the dataset layout: frames/<name>/sensor_depth.png, with a raw tree mirroring it
    frames, raws, out = tmp_path / "set" / "frames", tmp_path / "raw", tmp_path / "out"
    K = Intrinsics(50.0, 50.0, 31.5, 23.5, 64, 48)
    expect = {}
    for i, name in enumerate(("a", "b")):
        (frames / name).mkdir(parents=True)
        (raws / name).mkdir(parents=True)
        depth = small_depth(10 + i)
        depth[depth == 0] = 2.2
        write_mm(frames / name / "sensor_depth.png", depth)
        holes = small_depth(20 + i) == 0
        write_mm(raws / name / "sensor_depth.png", np.where(holes, 0.0, depth))
        expect[name] = encode_hha(np.round(depth * 1000) / 1000, K, holes)
    rc = main(["hha", str(frames / "*" / "sensor_depth.png"), "--out", str(out), "--raw", str(raws),
               "--camera", "50,50,31.5,23.5"])
    assert rc == 0
    for name, img in expect.items():
        np.testing.assert_array_equal(read_rgb(out / name / "sensor_depth.png"), img)


@pytest.mark.parametrize("argv,needle", [
    (["--camera", "1,2"], "--camera"),
    (["--camera", "0,1,2,3"], "focal lengths"),
    (["--depth-scale", "0"], "--depth-scale"),
    (["--gravity", "0,0"], "--gravity"),
    (["--gravity", "0,0,0"], "gravity"),
    (["--crop-origin", "1.5,2"], "--crop-origin"),
    (["--workers", "0"], "--workers"),
    (["--matlab-pixels"], "--matlab-pixels"),
])
def test_bad_options_exit_2_with_a_message(tmp_path, capsys, argv, needle):
    src = tmp_path / "d.png"
    write_mm(src, small_depth(0))
    assert main(["hha", str(src), "--out", str(tmp_path / "o.png"), *argv]) == 2
    assert needle in capsys.readouterr().err


def test_missing_input_and_too_big_image_for_nyu(tmp_path, capsys):
    assert main(["hha", str(tmp_path / "nothing.png"), "--out", str(tmp_path / "o.png")]) == 2
    assert "nothing.png" in capsys.readouterr().err
    big = tmp_path / "big.png"
    write_mm(big, np.full((500, 700), 2.0))
    assert main(["hha", str(big), "--out", str(tmp_path / "o.png")]) == 2
    assert "does not fit" in capsys.readouterr().err
