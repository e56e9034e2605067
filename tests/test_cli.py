import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from synthrgbd.cli import build_parser, main
from synthrgbd.imageio import read_png
from synthrgbd.scene import load_scene

REPO = Path(__file__).resolve().parents[1]


def test_every_option_of_every_verb_has_help():
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert {"render", "generate", "preview", "demo"} <= set(sub.choices)
    for name, p in sub.choices.items():
        for action in p._actions:
            if action.dest != "help":
                assert action.help, f"{name} {action.option_strings or action.dest} has no help"


def test_render_writes_maps_meta_and_preview(tmp_path):
    scene_path = REPO / "scenes" / "bedroom.json"
    assert main(["render", str(scene_path), "--out", str(tmp_path)]) == 0
    depth = read_png(tmp_path / "depth.png")
    inst = read_png(tmp_path / "instance.png")
    cls = read_png(tmp_path / "class.png")
    assert depth.dtype == inst.dtype == cls.dtype == np.uint16 and depth.shape == (480, 640)
    normals = np.load(tmp_path / "normals.npy")
    assert normals.shape == (480, 640, 3) and normals.dtype == np.float32
    meta = json.loads((tmp_path / "meta.json").read_text())
    scene = load_scene(scene_path)
    np.testing.assert_allclose(meta["K"], scene.cameras[0].intrinsics.K)
    np.testing.assert_allclose(meta["pose"], scene.cameras[0].pose)
    assert meta["scene_id"] == scene.id and meta["renderer"] == "raycast" and meta["synthrgbd_version"]
    assert len(meta["annotations"]) >= 3
    preview = read_png(tmp_path / "preview.png")
    assert preview.ndim == 3 and preview.shape[1] >= 3 * 640
    # the depth PNG is the rendered depth in millimetres
    from synthrgbd.renderers import make_renderer

    frame = make_renderer("raycast").render(scene, scene.cameras[0])
    np.testing.assert_array_equal(depth, np.rint(frame.depth.astype(np.float64) * 1000).astype(np.uint16))


def test_bad_camera_index_and_renderer(tmp_path, capsys):
    scene_path = str(REPO / "scenes" / "bedroom.json")
    assert main(["render", scene_path, "--out", str(tmp_path), "--camera-index", "7"]) == 2
    assert "--camera-index" in capsys.readouterr().err
    assert main(["render", scene_path, "--out", str(tmp_path), "--renderer", "povray"]) == 2
    assert "povray" in capsys.readouterr().err


@pytest.mark.slow  # keeps make test-fast under 90 s; child interpreters: ~2 s CPU
def test_console_script_help_runs():
    out = subprocess.run([sys.executable, "-m", "synthrgbd.cli", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "render" in out.stdout
