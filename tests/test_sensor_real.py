"""synthrgbd.sensor against the real Kinect v1 frames in ../shared/data/real_depth (skipped when absent):
the level spacing and the gupta2014 noise level the defaults were tuned to (docs/sensor.md)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from synthrgbd.camera import Camera, Intrinsics, pose_from_angles
from synthrgbd.renderers import make_renderer
from synthrgbd.scene import Cuboid, Room, Scene, SceneObject, yaw_matrix
from synthrgbd.sensor import get_model, raw_to_depth, stats
from tests.conftest import SHARED_DATA

SHARED = SHARED_DATA  # defined once, in tests/conftest.py
REAL = SHARED / "real_depth"
LAGS = (1, 2, 3, 4, 6, 8)


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"needs {path}")
    return path


def _nyu_raw_depth() -> np.ndarray:
    path = _need(REAL / "open3d_testdata" / "NYU_depth.pgm")
    # binary PGM "P5 640 480 65535" with a 17-byte header and a little-endian payload (see its README)
    raw = np.fromfile(path, dtype="<u2", offset=17).reshape(480, 640)
    return raw_to_depth(raw)


def _seven_scenes() -> list[np.ndarray]:
    folder = _need(REAL / "7scenes_redkitchen_tsdf_fusion")
    return [cv2.imread(str(f), cv2.IMREAD_UNCHANGED) / 1000.0 for f in sorted(folder.glob("*.depth.png"))]


def test_real_level_spacing_matches_the_lattice_and_stats_json():
    known = json.loads(_need(REAL / "stats.json").read_text())
    z = _nyu_raw_depth()
    sp = stats.level_spacing(z)
    assert sp["per_z1z2_mm_per_m2"] == pytest.approx(1000 / 351.3, rel=1e-9)  # exactly the NYU lattice
    assert sp["per_z2_mm_per_m2"] == pytest.approx(known["open3d_testdata/NYU_depth.pgm"]
                                                   ["quant_step_over_z2_mm_per_m2"], abs=0.01)
    for i, frame in enumerate(_seven_scenes()):
        key = f"7scenes_redkitchen_tsdf_fusion/frame-{150 + i:06d}.depth.png"
        got = stats.level_spacing(frame)["per_z2_mm_per_m2"]
        assert 2.87 <= got <= 2.96
        assert got == pytest.approx(known[key]["quant_step_over_z2_mm_per_m2"], abs=0.02)


def _boxes_views():
    rng = np.random.default_rng(1)
    objs = []
    for i in range(8):
        size = rng.uniform(0.3, 1.2, 3)
        centre = np.array([rng.uniform(1, 5), rng.uniform(0.8, 3.6), size[2] / 2])
        objs.append(SceneObject(f"o{i}", "box", Cuboid(centre, size, yaw_matrix(rng.uniform(0, 90)), 0.0)))
    scene = Scene("boxes", Room(np.array([[0, 0], [6, 0], [6, 4.5], [0, 4.5]], float), 2.8), objs)
    r = make_renderer("raycast")
    poses = [([0.3, 0.4, 1.3], a) for a in (20, 35, 50)] + [([5.6, 4.0, 1.3], a) for a in (200, 225)]
    return [r.render(scene, Camera(Intrinsics(), pose_from_angles(p, a, -12, 0))) for p, a in poses]


@pytest.fixture(scope="module")
def views():
    return _boxes_views()


def _curve(model, frames) -> np.ndarray:
    return np.mean([stats.second_difference_rms(stats.disparity_steps(
        model.apply(f.depth, rng=np.random.default_rng(i), camera=f.camera.intrinsics, normals=f.normals)),
        LAGS) for i, f in enumerate(frames)], axis=0)


def test_gupta2014_output_shows_the_real_level_spacing(views):
    model = get_model("gupta2014")
    out = model.apply(views[1].depth, rng=np.random.default_rng(0), camera=views[1].camera.intrinsics)
    sp = stats.level_spacing(out)
    assert sp["per_z1z2_mm_per_m2"] == pytest.approx(1000 / 351.3, rel=1e-6)
    # dz / z^2 at one level, over this room's 1-6 m: the range the real frames show
    assert 2.85 < sp["per_z2_mm_per_m2"] < 2.96


def test_gupta2014_noise_level_matches_the_real_frames(views):
    real = [stats.second_difference_rms(stats.disparity_steps(_nyu_raw_depth()), LAGS)]
    curves = []
    for z in _seven_scenes():
        p1 = 1000.0 / stats.level_spacing(z, (0.5, 2.5))["per_z1z2_mm_per_m2"]
        curves.append(stats.second_difference_rms(stats.disparity_steps(z, p1), LAGS))
    real.append(np.mean(curves, axis=0))
    target = np.mean(real, axis=0)
    # the two real sensors agree with each other to about 10%: the target is a sensor property
    assert np.all(np.abs(real[0] / real[1] - 1) < 0.2)

    def err(c):
        return float(np.sqrt(np.mean(np.log(c / target) ** 2)))

    tuned = _curve(get_model("gupta2014"), views)
    assert err(tuned) < 0.12, (tuned, target)
    assert np.all(np.abs(tuned / target - 1) < 0.2), (tuned, target)
    # the test discriminates: no noise, or far too much, or the wrong correlation length, is far off
    assert err(_curve(get_model("clean"), views)) > 0.5
    assert err(_curve(get_model("gupta2014", noise_sigma_px=0.4), views)) > 0.3
    assert err(_curve(get_model("gupta2014", noise_factor=1.0), views)) > 0.2
