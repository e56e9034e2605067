"""``synthrgbd import``: the verb end to end (summary, skipped items, exit codes)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from synthrgbd.cli import main
from synthrgbd.scene import load_scene
from tests.conftest import SHARED_DATA, need

SHARED = SHARED_DATA  # defined once, in tests/conftest.py
FIXTURE = SHARED / "scene_annotations" / "sunrgbd_mmdet3d_fixture"
META = SHARED / "nyud2_meta"


def test_sunrgbd_verb_converts_and_summarises(tmp_path, capsys):
    src = need(FIXTURE)
    assert main(["import", "sunrgbd", str(src), "--out", str(tmp_path / "o"), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "sunrgbd: converted 4, skipped 0" in out and "import_report.json" in out
    assert len(load_scene(tmp_path / "o" / "sunrgbd_000003.json").objects) == 5


def test_batch_with_bad_items_reports_them_and_exits_1(tmp_path, capsys):
    root = tmp_path / "export"
    shutil.copytree(need(FIXTURE), root)
    (root / "label" / "000004.txt").write_text("lamp 1 2 3 4 0 1 2 0.1 0.1 0.1 x 0\n")
    code = main(["import", "sunrgbd", str(root), "--out", str(tmp_path / "o"), "--labels", "label"])
    cap = capsys.readouterr()
    assert code == 1
    assert "converted 3, skipped 1" in cap.out
    assert "skipped" in cap.out and "000004.txt: line 1: expected 12 numbers" in cap.out
    assert "1 item(s) skipped" in cap.err


def test_fatal_input_errors_exit_2_without_traceback(tmp_path, capsys):
    assert main(["import", "nyucad", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "synthrgbd import: error:" in err and "missing" in err and "Traceback" not in err
    assert main(["import", "nyud2", str(tmp_path / "x.mat"), "--out", str(tmp_path / "o")]) == 2
    assert "--splits: required" in capsys.readouterr().err
    assert main(["import", "sunrgbd", "x", "--out", "o", "--image-size", "big"]) == 2


def test_nyucad_and_nyud2_through_the_verb(tmp_path, capsys):
    from test_import_nyucad import write_model

    write_model(tmp_path / "m.mat")
    assert main(["import", "nyucad", str(tmp_path / "m.mat"), "--out", str(tmp_path / "cad")]) == 0
    assert "nyucad: converted 1, skipped 0" in capsys.readouterr().out

    from test_import_nyud2 import make_frames, write_labeled_mat, write_meta

    need(META / "classMapping40.mat")
    frames, _ = make_frames()
    write_labeled_mat(tmp_path / "l.mat", frames[:2])
    splits, mapping = write_meta(tmp_path, train=(1,), test=(2,))
    code = main(
        [
            "import",
            "nyud2",
            str(tmp_path / "l.mat"),
            "--out",
            str(tmp_path / "set"),
            "--splits",
            str(splits),
            "--mapping",
            str(mapping),
            "--split",
            "test",
        ]
    )
    assert code == 0
    assert "nyud2: converted 1, skipped 0" in capsys.readouterr().out
    assert (tmp_path / "set" / "frames" / "nyud2_0002" / "hha.png").is_file()


@pytest.mark.slow  # measured > 5 s on the 2-core machine
def test_installed_entry_point(tmp_path):
    exe = Path(sys.executable).parent / "synthrgbd"
    if not exe.is_file():
        pytest.skip(f"needs the installed console script {exe}")
    res = subprocess.run([str(exe), "import", "--help"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and "sunrgbd" in res.stdout and "--splits" in res.stdout
    res = subprocess.run(
        [str(exe), "import", "sunrgbd", str(tmp_path / "none"), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2 and "not found" in res.stderr
