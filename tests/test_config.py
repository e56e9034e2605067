"""One config style (synthrgbd.config): declared constraints, from_dict / to_dict / load / replace, and
that a job checks everything, the renderer included, before it writes anything."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from synthrgbd.cli import main
from synthrgbd.errors import InputError
from synthrgbd.generate import GenerateConfig
from synthrgbd.scene.viewpoints import ViewpointConfig

SCENE = str(Path(__file__).resolve().parents[1] / "scenes" / "bedroom.json")


@pytest.mark.parametrize("fields, message", [
    ({"ratio": 0}, "ratio: expected an integer in [1, inf], got 0"),
    ({"ratio": 2.5}, "ratio: expected an integer"),
    ({"ratio": True}, "ratio: expected an integer"),
    ({"renderer": "bogus"}, "renderer: expected one of 'raycast'"),
    ({"sensor": "nope"}, "unknown sensor model 'nope'"),
    ({"sensor_params": {"noise_factor": "big"}}, "'noise_factor' must be a number"),
    ({"size": [10, 10]}, "size: expected None or WxH"),
    ({"hha_gravity": "up"}, "hha_gravity: expected one of 'pose', 'estimate', 'floor'"),
    ({"viewpoints": {"height": [2.0, 1.0]}}, "viewpoints.height: expected (low, high) with low <= high"),
    ({"viewpoints": {"bogus": 1}}, "viewpoints: unknown field(s) bogus"),
    ({"bogus": 1}, "unknown field(s) bogus"),
])
def test_constraints_name_the_field(fields, message):
    with pytest.raises(InputError) as exc:
        GenerateConfig.from_dict(fields)
    assert message in str(exc.value)


def test_round_trip_load_and_replace(tmp_path):
    c = GenerateConfig(ratio=3, seed=5, size=(160, 120))
    assert GenerateConfig.from_dict(c.to_dict()) == c
    path = tmp_path / "c.json"
    path.write_text(json.dumps(c.to_dict()))
    assert GenerateConfig.load(path) == c
    d = c.replace(ratio=4, viewpoints={"max_tries": 5})
    assert (d.ratio, d.viewpoints.max_tries, d.viewpoints.height) == (4, 5, (1.0, 1.7)) and c.ratio == 3
    with pytest.raises(InputError, match="ratio"):
        c.replace(ratio=-1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.ratio = 9  # type: ignore[misc]
    assert ViewpointConfig.from_dict({"height": [1.2, 1.4]}).height == (1.2, 1.4)


def test_bad_renderer_is_refused_before_the_folder_is_claimed(tmp_path, capsys):
    out = tmp_path / "set"
    assert main(["generate", SCENE, "--out", str(out), "--renderer", "bogus", "--views", "1"]) == 2
    err = capsys.readouterr().err
    assert "renderer: expected one of" in err and "Traceback" not in err
    assert not out.exists()  # nothing written, so the corrected run is not refused
    assert main(["generate", SCENE, "--out", str(out), "--views", "1", "--size", "64x48"]) == 0
    assert (out / "config.json").is_file()
