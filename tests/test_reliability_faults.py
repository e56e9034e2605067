"""Ordinary faults and absurd values (issue 15, defects 14 and 18): one line naming the path or the
value and exit 1 or 2, never a traceback, nothing already written corrupted."""

from __future__ import annotations

import errno
import json
import os
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from synthrgbd.cli import main
from synthrgbd.errors import InputError
from synthrgbd.scene import load_scene, save_scene

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _fixture_sets import _random_scene  # noqa: E402


def _depth(path: Path) -> Path:
    yy, xx = np.mgrid[0:48, 0:64]
    cv2.imwrite(str(path), (1500 + 10 * yy + 3 * xx).astype(np.uint16))
    return path


def test_a_file_where_an_output_folder_should_be_is_one_line_rc1(tmp_path, capsys):
    src = _depth(tmp_path / "d.png")
    blocker = tmp_path / "file"
    blocker.write_text("x")
    rc = main(["hha", str(src), "--out", str(blocker / "out.png")])
    err = capsys.readouterr().err
    assert rc == 1 and str(blocker) in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert blocker.read_text() == "x"


def test_a_full_disk_leaves_the_old_output_whole(tmp_path, capsys, monkeypatch):
    src = _depth(tmp_path / "d.png")
    out = tmp_path / "h.png"
    assert main(["hha", str(src), "--out", str(out)]) == 0
    before = out.read_bytes()

    def full(a, b):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(b))

    monkeypatch.setattr(os, "replace", full)
    rc = main(["hha", str(src), "--out", str(out), "--overwrite", "--disparity"])
    monkeypatch.undo()
    err = capsys.readouterr().err
    assert rc == 1 and "No space left on device" in err and str(out) in err and "Traceback" not in err
    assert out.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.png", "h.png"]  # no temporary left


def test_json_nested_100000_deep_is_refused_by_name(tmp_path, capsys):
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100000 + "]" * 100000)
    with pytest.raises(InputError, match="nested too deeply"):
        load_scene(deep)
    rc = main(["evaluate", "--gt", str(deep), "--detections", str(deep)])
    err = capsys.readouterr().err
    assert rc == 2 and str(deep) in err and "Traceback" not in err


def test_cuda_without_a_gpu_is_refused(tmp_path, capsys):
    torch = pytest.importorskip("torch")
    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    rc = main(["train", "--real", str(tmp_path), "--out", str(tmp_path / "run"), "--device", "cuda"])
    err = capsys.readouterr().err
    assert rc == 2 and "no CUDA GPU" in err and "Traceback" not in err


@pytest.mark.parametrize(
    "edit, where",
    [
        (lambda d: d["objects"][0]["shape"].__setitem__("size", [1e30, 1.0, 1.0]), "size[0]"),
        (lambda d: d["objects"][0]["shape"].__setitem__("center", [2.0, 2.0, -5e6]), "center[2]"),
        (lambda d: d["room"].__setitem__("height", 1e300), "$.room.height"),
        (lambda d: d["room"]["floor"][1].__setitem__(0, 1e9), "$.room.floor[1][0]"),
    ],
)
def test_absurd_scene_values_are_refused_by_field(tmp_path, edit, where):
    p = save_scene(_random_scene(np.random.default_rng(0), "room"), tmp_path / "room.json")
    d = json.loads(p.read_text())
    edit(d)
    p.write_text(json.dumps(d))
    with pytest.raises(InputError, match="at most 1000 m") as exc:
        load_scene(p)
    assert where in str(exc.value)


def test_import_refuses_negative_box_sizes(tmp_path):
    from synthrgbd.scene.importers.sunrgbd import read_labels

    lab = tmp_path / "0001.txt"
    lab.write_text("chair 10 10 50 60 1.0 2.0 0.4 0.25 -0.25 0.45 1 0\n")
    with pytest.raises(InputError, match="half sizes"):
        read_labels(lab)
    lab.write_text("chair 10 10 50 60 1.0 2.0 0.4 0.25 0.25 0.45 1 0\n")
    assert read_labels(lab)[0].half_extents.tolist() == [0.25, 0.25, 0.45]


@pytest.mark.slow
def test_demo_skips_a_bad_scene_like_generate(tmp_path, capsys):
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    save_scene(_random_scene(np.random.default_rng(0), "good"), scenes / "good.json")
    (scenes / "bad.json").write_text('{"format": "synthrgbd.scene/1", "id": "bad", "objects": 3}')
    rc = main(
        ["demo", "--scenes", str(scenes), "--out", str(tmp_path / "out"), "--views", "1", "--no-progress"]
    )
    err = capsys.readouterr().err
    assert rc == 1 and "bad.json" in err
    assert (tmp_path / "out" / "renders").is_dir() or (
        tmp_path / "out" / "set" / "annotations.json"
    ).is_file()
    images = json.loads((tmp_path / "out" / "set" / "annotations.json").read_text())["images"]
    assert {im["scene_id"] for im in images} == {"good"}
