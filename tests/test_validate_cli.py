"""``synthrgbd validate-noise``: end to end on real frames, --fit, and bad input (exit code 2)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from synthrgbd.cli import main
from synthrgbd.errors import InputError
from tests.conftest import real_depth

real = real_depth  # a path under ../shared/data/real_depth, or skip naming it


@pytest.mark.slow  # measured > 5 s on the 2-core machine
def test_validate_noise_end_to_end(tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["validate-noise", "--real", str(real("open3d_testdata/NYU_depth.pgm")),
               str(real("open3d_testdata/TUM_depth.png")), "--sensor", "clean,gupta2014",
               "--crop", "192x144", "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "format tum" in text and "gupta2014" in text
    rep = json.loads((out / "report.json").read_text())
    assert rep["models"] == ["clean", "gupta2014"] and len(rep["frames"]) == 2
    assert rep["frames"][0]["format"] == "nyu-pgm" and rep["frames"][0]["shape"] == [144, 192]
    assert rep["ranks"]["clean"]["level_spacing"] == 2
    assert (out / "summary.md").read_text().startswith("# Sensor-model validation")
    assert len(rep["plots"]) == 9  # the hole-shape pair since issue 28
    assert {"plots/hole_size.png", "plots/hole_anisotropy.png"} <= set(rep["plots"])
    assert {"hole_size", "hole_anisotropy"} <= set(rep["summary"]["gupta2014"])
    for png in rep["plots"]:
        img = cv2.imread(str(out / png))
        assert img is not None and img.shape[0] > 100 and img.std() > 0


def test_validate_noise_fit_writes_a_usable_preset(tmp_path, capsys):
    from synthrgbd.sensor import get_model

    out = tmp_path / "fit"
    rc = main(["validate-noise", "--real", str(real("7scenes_redkitchen_tsdf_fusion/frame-000150.depth.png")),
               "--sensor", "gupta2014", "--fit", "--fit-params", "noise_sigma_px", "--fit-evals", "5",
               "--crop", "160x120", "--no-plots", "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "fitted gupta2014: objective" in text
    fitted = json.loads((out / "fitted_presets.json").read_text())
    model = get_model("gupta2014", **fitted["gupta2014"])
    assert model.params() == fitted["gupta2014"]
    rep = json.loads((out / "report.json").read_text())
    fit = rep["fits"][0]
    assert fit["searched"] == ["noise_sigma_px"] and fit["evaluations"] <= 5
    assert fit["objective"] <= fit["objective_start"]
    assert not (out / "plots").exists()


@pytest.mark.slow  # a parameter fit over three frames: ~9 s
def test_validate_noise_fit_on_some_frames_reports_held_out_ones(tmp_path, capsys):
    """--holdout: the fit sees the --real frames only; the summary, tables and plots are of the
    held-out frames with the fitted parameters; the missing-only objective is the fast path."""
    folder = real("7scenes_redkitchen_tsdf_fusion")
    out = tmp_path / "fit"
    rc = main(["validate-noise", "--real", str(folder / "frame-000150.depth.png"),
               "--holdout", str(folder / "frame-000155.depth.png"), str(folder / "frame-000156.depth.png"),
               "--sensor", "clean,kinect_v1", "--fit", "--fit-stats", "missing,missing_vs_edge",
               "--fit-params", "edge_peak", "--fit-evals", "4", "--crop", "160x120", "--per-frame-plots",
               "--out", str(out)])
    assert rc == 0
    assert "held-out frames, fitted parameters" in capsys.readouterr().out
    rep = json.loads((out / "report.json").read_text())
    split = rep["fit_split"]
    assert [Path(p).name for p in split["train"]] == ["frame-000150.depth.png"]
    assert [Path(f["path"]).name for f in rep["frames"]] == ["frame-000155.depth.png",
                                                            "frame-000156.depth.png"]
    fit = rep["fits"][0]
    assert fit["statistics"] == ["missing", "missing_vs_edge"] and fit["searched"] == ["edge_peak"]
    assert rep["frames"][0]["models"]["kinect_v1"]["params"] == fit["params"]
    assert set(split["holdout_summary_start"]) == {"clean", "kinect_v1"}
    # pooled plots (one per statistic) and the per-frame small multiples
    assert sum(not p.startswith("plots/frames/") for p in rep["plots"]) == 9
    assert sum(p.startswith("plots/frames/") for p in rep["plots"]) == 9
    assert "Held-out frames" in (out / "summary.md").read_text()


def test_margins_remove_the_registration_bands(tmp_path):
    """--margins L,T,R,B: the frame without its border bands, intrinsics shifted to match."""
    from synthrgbd.validate import crop_margins, read_real_depth

    tum = read_real_depth(real("open3d_testdata/TUM_depth.png"))
    cut = crop_margins(tum, 16, 20, 72, 48)
    assert cut.depth.shape == (480 - 68, 640 - 88)
    assert np.array_equal(cut.depth, tum.depth[20:-48, 16:-72])
    k, k0 = cut.intrinsics, tum.intrinsics
    assert (k.cx, k.cy, k.fx) == (k0.cx - 16, k0.cy - 20, k0.fx) and (k.width, k.height) == (552, 412)
    assert "margins 16,20,72,48 removed" in cut.intrinsics_source
    # the band the registration leaves is gone: TUM's missing share falls from 0.19 to about 0.1
    assert float(np.mean(tum.depth <= 0)) > 0.18 and float(np.mean(cut.depth <= 0)) < 0.12
    rc = main(["validate-noise", "--real", str(real("open3d_testdata/TUM_depth.png")), "--sensor", "clean",
               "--margins", "16,20,72,48", "--crop", "320x240", "--no-plots", "--out", str(tmp_path / "o")])
    assert rc == 0
    rep = json.loads((tmp_path / "o" / "report.json").read_text())
    assert rep["frames"][0]["shape"] == [240, 320]
    # bad margins name the side, the value and the file, from the library as from the CLI
    with pytest.raises(InputError, match=r"margins left=-1, top=0, right=0, bottom=0: expected whole "
                                         r"numbers of pixels, 0 or more, for .*TUM_depth.png"):
        crop_margins(tum, -1, 0, 0, 0)
    with pytest.raises(InputError, match=r"right=600, bottom=0 leave 24x480 of the 640x480 frame"):
        crop_margins(tum, 16, 0, 600, 0)
    assert main(["validate-noise", "--real", str(real("open3d_testdata/TUM_depth.png")), "--sensor",
                 "clean", "--margins=1,2,3", "--no-plots", "--out", str(tmp_path / "p")]) == 2


def test_validate_noise_fuse_option(tmp_path):
    folder = real("7scenes_redkitchen_tsdf_fusion")
    frames = [str(folder / f"frame-{i:06d}.depth.png") for i in range(150, 153)]
    rc = main(["validate-noise", "--real", *frames, "--sensor", "gupta2014", "--fuse", "--no-plots",
               "--crop", "320x240", "--out", str(tmp_path)])
    assert rc == 0
    rep = json.loads((tmp_path / "report.json").read_text())
    assert all("re-projected neighbours" in f["clean_surface"] for f in rep["frames"])


@pytest.mark.parametrize("case, args, message", [
    ("format", ["--format", "kinect2"], "--format 'kinect2': expected one of nyu-pgm, tum, mm, sun"),
    ("sensor", ["--sensor", "nosuch"], "unknown sensor model 'nosuch'"),
    ("crop", ["--crop", "big"], "--crop 'big': expected WxH"),
    ("crop2", ["--crop", "9000x10"], "--crop 9000x10: expected 32x32 up to the frame size"),
    ("margins", ["--margins", "1,2,3"], "--margins '1,2,3': expected 4 whole numbers L,T,R,B"),
    ("margins2", ["--margins", "10,10,30,10"], "right=30, bottom=10 leave 24x44 of the 64x64 frame"),
    ("margins3", ["--margins", "1,-2,3,4"], "top=-2, right=3, bottom=4: expected whole numbers of pixels"),
    ("scale", ["--format", "tum", "--depth-scale", "0.001"], "--depth-scale applies to format 'mm' only"),
    ("intr", ["--camera", "1,2,3"], "--camera '1,2,3': expected 4 comma-separated numbers"),
    ("intr-old", ["--intrinsics", "1,2,3"], "--intrinsics is deprecated: use --camera"),
    ("fit", ["--sensor", "clean", "--fit"], "--fit: name a model other than 'clean'"),
    ("fitparam", ["--sensor", "gupta2014", "--fit", "--fit-params", "zz"], "not parameters of 'gupta2014'"),
    ("fitstats", ["--sensor", "gupta2014", "--fit", "--fit-stats", "holes"], "--fit-stats: ['holes']"),
    ("holdout", ["--sensor", "gupta2014", "--holdout", "x.png"], "--holdout: only with --fit"),
])
def test_validate_noise_bad_options(tmp_path, capsys, case, args, message):
    mm = np.random.default_rng(0).integers(1000, 3000, size=(64, 64)).astype(np.uint16)
    cv2.imwrite(str(tmp_path / "d.png"), mm)
    argv = ["validate-noise", "--real", str(tmp_path / "d.png"), "--sensor", "clean", "--out",
            str(tmp_path / "o"), "--no-plots", *args]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_validate_noise_bad_files(tmp_path, capsys):
    cv2.imwrite(str(tmp_path / "zero.png"), np.zeros((64, 64), np.uint16))
    cv2.imwrite(str(tmp_path / "u8.png"), np.full((64, 64), 7, np.uint8))
    (tmp_path / "empty").mkdir()
    cases = [
        (tmp_path / "zero.png", "zero.png: depth image has no non-zero pixel"),
        (tmp_path / "u8.png", "pixel type is uint8: expected uint16"),
        (tmp_path / "empty", "folder holds no depth frame"),
        (tmp_path / "missing.png", "no such file"),
    ]
    for path, message in cases:
        rc = main(["validate-noise", "--real", str(path), "--sensor", "clean", "--out", str(tmp_path / "o")])
        assert rc == 2
        assert message in capsys.readouterr().err


def test_validate_noise_asks_for_the_scale_of_an_ambiguous_frame(tmp_path, capsys):
    labeled = real("nyu_labeled_depth2hha/0_raw.png")
    argv = ["validate-noise", "--real", str(labeled), "--sensor", "clean", "--out", str(tmp_path / "o")]
    assert main(argv) == 2
    assert "--depth-scale (e.g. 0.0001 for the NYUD2 labeled set)" in capsys.readouterr().err


def test_depth_scale_is_units_per_metre_as_in_hha_and_noise(tmp_path, capsys):
    """The issue's check: TUM depth read as 'mm' at --depth-scale 5000 (units per metre, as hha and
    noise read it) is the TUM reader's frame: same storage quantum and level spacing."""
    tum = real("open3d_testdata/TUM_depth.png")

    def frame(out, *opts):
        argv = ["validate-noise", "--real", str(tum), *opts, "--sensor", "clean", "--crop", "160x120",
                "--no-plots", "--out", str(tmp_path / out)]
        assert main(argv) == 0
        return json.loads((tmp_path / out / "report.json").read_text())["frames"][0]

    mm = frame("a", "--format", "mm", "--depth-scale", "5000")
    ref = frame("b", "--format", "tum")
    assert mm["storage_quantum_m"] == ref["storage_quantum_m"] == 1 / 5000
    spacing = mm["real"]["level_spacing"]["overall"]
    assert spacing == ref["real"]["level_spacing"]["overall"] and 1.0 < spacing < 10.0  # mm/m^2
    assert f"{spacing:.3g}" in (tmp_path / "a" / "summary.md").read_text()
    capsys.readouterr()
    # the old meaning (metres per unit) still reads, with a warning naming the new spelling
    old = frame("c", "--format", "mm", "--depth-scale", "0.0002")
    assert old["storage_quantum_m"] == 1 / 5000
    assert "--depth-scale 5000" in capsys.readouterr().err
