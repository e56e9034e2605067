"""The CLI vocabulary (synthrgbd/commands/_options.py): every verb's parser is walked, and one option
name must have one type, one action and one meaning (the shared definition) wherever it appears."""

from __future__ import annotations

import argparse
import warnings
from collections import defaultdict

import pytest

from synthrgbd.cli import build_parser, main
from synthrgbd.commands import _options

# the names _options defines; a verb taking one of them must take it from there
SHARED_OPTIONS = {"--depth-scale", "--camera", "--crop-origin", "--sensor", "--sensor-param", "--model",
                  "--workers", "--progress", "--seed", "--set", "--split-file"}


# names whose uses differ in shape only, with the one meaning they share
SAME_MEANING = {
    "--real": "the real data a verb works on: a set folder (train), depth frames (validate-noise)",
}


def _parsers(parser: argparse.ArgumentParser, prefix: str = ""):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                verb = f"{prefix} {name}".strip()
                yield verb, sub
                yield from _parsers(sub, verb)


def _options_by_name():
    seen = defaultdict(list)
    for verb, p in _parsers(build_parser()):
        for a in p._actions:
            if isinstance(a, argparse._HelpAction) or isinstance(a, argparse._SubParsersAction):
                continue
            for opt in a.option_strings:
                seen[opt].append((verb, a))
    return seen


def _signature(a: argparse.Action):
    if getattr(a, "deprecated_for", None):
        return ("deprecated",)
    return (type(a).__name__, getattr(a.type, "__name__", a.type), a.nargs, getattr(a, "vocabulary", None))


def test_every_verb_parser_is_walked():
    verbs = {v for v, _ in _parsers(build_parser())}
    assert {"generate", "hha", "noise", "validate-noise", "train", "detect", "masks train", "masks predict",
            "import", "demo"} <= verbs


def test_one_option_name_has_one_type_and_meaning():
    problems = []
    for opt, uses in sorted(_options_by_name().items()):
        live = [(v, a) for v, a in uses if not getattr(a, "deprecated_for", None)]
        sigs = {_signature(a) for _, a in live}
        if len(sigs) > 1 and opt not in SAME_MEANING:
            problems.append(f"{opt}: " + "; ".join(f"{v}: {_signature(a)}" for v, a in live))
        if opt in SHARED_OPTIONS or opt == "--no-progress":
            for v, a in live:
                if getattr(a, "vocabulary", None) is None:
                    problems.append(f"{opt} in {v} is defined by the verb, not by commands/_options.py")
    assert not problems, "\n".join(problems)


def test_depth_scale_is_units_per_metre_everywhere():
    uses = _options_by_name()["--depth-scale"]
    assert {v for v, _ in uses} >= {"hha", "noise", "validate-noise"}
    for _, a in uses:
        assert "units per metre" in a.help and a.metavar == "UNITS"


def test_model_is_only_a_model_file_and_sensor_is_the_preset():
    for verb, a in _options_by_name()["--model"]:
        if not getattr(a, "deprecated_for", None):
            assert a.metavar == "FILE", verb
        else:
            assert a.deprecated_for == "--sensor", verb
    assert {v for v, _ in _options_by_name()["--sensor"]} >= {"generate", "noise", "validate-noise"}


def test_progress_is_on_every_long_verb_and_off_without_a_terminal():
    verbs = {v for v, _ in _options_by_name()["--progress"]}
    assert verbs >= {"generate", "hha", "import", "train", "detect", "proposals", "masks train",
                     "masks predict", "demo"}
    ns = argparse.Namespace(progress=None)
    assert _options.progress_enabled(ns) is False  # pytest's stderr is not a terminal
    assert _options.progress_enabled(argparse.Namespace(progress=True)) is True


@pytest.mark.parametrize("argv, dest, value, new", [
    (["noise", "--model", "clean"], "sensor", "clean", "--sensor"),
    (["noise", "--param", "a=1", "--param", "b=2"], "sensor_param", ["a=1", "b=2"], "--sensor-param"),
    (["generate", "s.json", "--out", "o", "--ratio", "3"], "views", 3, "--views"),
    (["demo", "--ratio", "4"], "views", 4, "--views"),
    (["validate-noise", "--real", "x", "--out", "o", "--model", "clean"], "sensor", "clean", "--sensor"),
    (["validate-noise", "--real", "x", "--out", "o", "--intrinsics", "1,2,3,4"], "camera", "1,2,3,4",
     "--camera"),
    (["masks", "train", "--set", "s", "--out", "m", "--jobs", "2"], "workers", 2, "--workers"),
    (["import", "nyud2", "x.mat", "--out", "o", "--crop"], "gupta_crop", True, "--gupta-crop"),
])
def test_old_spellings_still_work_with_a_warning(argv, dest, value, new, capsys):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        args = build_parser().parse_args(argv)
    assert getattr(args, dest) == value
    assert any(new in str(w.message) and issubclass(w.category, DeprecationWarning) for w in caught)
    assert f"use {new}" in capsys.readouterr().err


def test_defaults_are_shown_by_the_formatter(capsys):
    assert main(["generate", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "(config field 'ratio') (default: 2)" in text and "(default: gupta2014)" in text
    assert "--ratio" not in text  # deprecated spellings are hidden


def test_bad_sensor_param_json_is_refused(tmp_path, capsys):
    assert main(["generate", "scenes/bedroom.json", "--out", str(tmp_path / "o"), "--sensor-param",
                 "noise_sigma_px=abc"]) == 2
    assert "--sensor-param noise_sigma_px: VALUE must be JSON" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_camera_nyu_has_one_meaning():
    from synthrgbd.camera import Intrinsics
    from synthrgbd.errors import InputError

    nyu = Intrinsics()
    assert _options.camera_intrinsics("nyu", 640, 480) == nyu
    assert _options.camera_intrinsics("nyu", 320, 240) == nyu.scaled(320, 240)  # a resized frame
    crop = _options.camera_intrinsics(_options.camera_spec("nyu", "40,45"), 560, 425)
    assert crop == nyu.crop(40, 45, 560, 425)  # a crop, said with --crop-origin
    with pytest.raises(InputError, match="does not fit"):
        _options.camera_intrinsics("nyu", 560, 425)  # neither: refused, not guessed
