"""The three scripts in examples/ run, through the public API, and make what they say."""

from __future__ import annotations

import runpy
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _main(name: str):
    return runpy.run_path(str(EXAMPLES / name), run_name="example")["main"]


def test_public_api_lists_the_main_jobs():
    import synthrgbd as s

    api = ("load_scene", "render", "get_sensor", "encode_hha", "generate_set", "open_set", "InputError")
    for name in api:
        assert name in s.__all__ and getattr(s, name) is not None


def test_render_and_look(tmp_path):
    from synthrgbd.imageio import read_png

    png = _main("render_and_look.py")(tmp_path)
    img = read_png(png)
    assert img.ndim == 3 and img.shape[0] > 480 and img.std() > 10


@pytest.mark.slow
def test_make_2x_set(tmp_path):
    ds = _main("make_2x_set.py")(tmp_path)
    assert len(ds) == 4 and {f.scene_id for f in ds} == {"bedroom", "office"}
    assert all(f.sensor_depth().shape == (120, 160) for f in ds)


@pytest.mark.slow
def test_train_and_evaluate(tmp_path):
    pytest.importorskip("torch")
    ev = _main("train_and_evaluate.py")(tmp_path)
    trained = {n: c for n, c in ev["classes"].items() if n in ev["trained"] and c["n_gt"] > 0}
    assert trained and all(c["n_det"] > 0 for c in trained.values())
    aps = [c["ap"] for c in trained.values()]
    assert all(0.0 <= ap <= 1.0 and np.isfinite(ap) for ap in aps) and max(aps) > 0.0
