"""Outputs that must not depend on the CPU: the tests marked ``platform`` rerun in a subprocess with
numpy's AVX-512 kernels switched off (what an AVX2 machine runs), with its AVX2/FMA kernels off
too (an SSE4.2 machine), with OpenBLAS forced onto its SSE kernels and with Embree capped at SSE4.2;
and a small generated set is made under each switch and compared with the unswitched one, file by
file. ``make test`` runs this file, so the suite holds on the machine it runs on and on the ones
these switches stand for (docs/reproducibility.md)."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

try:  # numpy >= 2.0
    from numpy._core._multiarray_umath import __cpu_dispatch__ as _DISPATCH
except ImportError:  # pragma: no cover - numpy 1.x
    from numpy.core._multiarray_umath import __cpu_dispatch__ as _DISPATCH

# numpy >= 2.4 names feature groups (X86_V4 = AVX-512 F/CD/VL/BW/DQ, X86_V3 = AVX2 + FMA3 + ...);
# older releases name single features. Only names this numpy dispatches on may be passed (others
# draw an ImportWarning and are ignored: the list of AVX512* names does nothing on 2.4).
_AVX512 = {"X86_V4", "AVX512F", "AVX512CD", "AVX512_SKX", "AVX512_CLX", "AVX512_CNL", "AVX512_ICL",
           "AVX512_SPR", "AVX512_KNL", "AVX512_KNM"}
_AVX2 = {"X86_V3", "AVX2", "FMA3", "AVX", "F16C"}


# the files that hold tests marked ``platform`` (collecting the whole suite in each child would
# import torch and friends three times over)
PLATFORM_FILES = ["tests/test_shipped_scenes.py"]


def _disable(names: set[str]) -> str:
    return " ".join(sorted(f for f in _DISPATCH if f in names))


SWITCHES = {
    "numpy-no-avx512": {"NPY_DISABLE_CPU_FEATURES": _disable(_AVX512)},
    "numpy-no-avx2": {"NPY_DISABLE_CPU_FEATURES": _disable(_AVX512 | _AVX2)},
    "openblas-sse": {"OPENBLAS_CORETYPE": "Nehalem"},
    # Embree's SSE kernels (4-wide packets) for the raycast renderer and random_room's camera scoring
    "embree-sse4.2": {"SYNTHRGBD_EMBREE_ISA": "sse4.2"},
}


def _env(extra: dict[str, str]) -> dict[str, str]:
    env = dict(os.environ)
    env.pop("NPY_DISABLE_CPU_FEATURES", None)
    env.update({k: v for k, v in extra.items() if v})
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


_X86 = platform.machine().lower() in ("x86_64", "amd64")
# the numpy and OpenBLAS switches name x86-64 kernels; elsewhere only the Embree one applies
_X86_ONLY = {"numpy-no-avx512", "numpy-no-avx2", "openblas-sse"}


def _skip_off_x86(switch: str) -> None:
    if switch in _X86_ONLY and not _X86:
        pytest.skip(f"{switch} names x86-64 kernels; this machine is {platform.machine()}")


def test_switches_name_features_this_numpy_has():
    if not _X86:
        pytest.skip(f"the numpy switches name x86-64 features; this machine is {platform.machine()}")
    assert SWITCHES["numpy-no-avx512"]["NPY_DISABLE_CPU_FEATURES"], _DISPATCH
    assert set(SWITCHES["numpy-no-avx2"]["NPY_DISABLE_CPU_FEATURES"].split()) & _AVX2, _DISPATCH


@pytest.mark.slow
@pytest.mark.parametrize("switch", list(SWITCHES))
def test_platform_tests_pass_under_the_switch(switch):
    _skip_off_x86(switch)
    env = _env(SWITCHES[switch])
    disabled = env.get("NPY_DISABLE_CPU_FEATURES", "").split()
    # the switch took: numpy in the child reports the features off
    probe = subprocess.run(
        [sys.executable, "-c",
         "import json; from numpy._core._multiarray_umath import __cpu_features__ as f; "
         "print(json.dumps({k: bool(v) for k, v in f.items()}))"],
        env=env, capture_output=True, text=True, timeout=120, check=True,
    )
    features = json.loads(probe.stdout.strip().splitlines()[-1])
    assert not any(features.get(name, False) for name in disabled), (switch, features)
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "platform", "-W",
         "error::ImportWarning", *PLATFORM_FILES],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=900,
    )
    tail = (proc.stdout + proc.stderr)[-3000:]
    assert proc.returncode == 0, f"{switch}: {env.get('NPY_DISABLE_CPU_FEATURES', '')!r}\n{tail}"
    assert " passed" in proc.stdout and " failed" not in proc.stdout, tail




_GENERATE = """
import sys
from synthrgbd.generate import GenerateConfig, generate
generate([sys.argv[1]], sys.argv[2], GenerateConfig(ratio=2, seed=3), workers=1, progress=False)
"""


def _generate(out: Path, extra: dict[str, str]) -> Path:
    scene = REPO / "scenes" / "kitchen.json"
    subprocess.run([sys.executable, "-c", _GENERATE, str(scene), str(out)], env=_env(extra), check=True,
                   capture_output=True, text=True, timeout=900)
    return out


def _without_platform(doc: dict) -> dict:
    doc = {k: v for k, v in doc.items() if k != "platform"}
    if "frames" in doc:
        doc["frames"] = [{k: v for k, v in f.items() if k != "platform"} for f in doc["frames"]]
    return doc


@pytest.fixture(scope="module")
def reference_set(tmp_path_factory):
    return _generate(tmp_path_factory.mktemp("ref") / "set", {})


@pytest.mark.slow
@pytest.mark.parametrize("switch", ["numpy-no-avx2", "openblas-sse", "embree-sse4.2"])
def test_generated_set_is_the_same_under_the_switch(reference_set, tmp_path, switch):
    """docs/reproducibility.md: every image file is byte-identical, frame.json and the manifest
    differ in the platform fields only (which record the switch)."""
    _skip_off_x86(switch)
    got = _generate(tmp_path / "set", SWITCHES[switch])
    frames = sorted(p.name for p in (reference_set / "frames").iterdir() if p.is_dir())
    assert frames and frames == sorted(p.name for p in (got / "frames").iterdir() if p.is_dir())
    for name in frames:
        a, b = reference_set / "frames" / name, got / "frames" / name
        meta_a, meta_b = (json.loads((d / "frame.json").read_text()) for d in (a, b))
        assert _without_platform(meta_a) == _without_platform(meta_b), name
        for f in meta_a["hashes"]:
            assert (a / f).read_bytes() == (b / f).read_bytes(), (switch, name, f)
    ma, mb = (json.loads((d / "manifest.json").read_text()) for d in (reference_set, got))
    assert _without_platform(ma) == _without_platform(mb)
    assert (reference_set / "annotations.json").read_bytes() == (got / "annotations.json").read_bytes()
    if switch == "embree-sse4.2":
        assert mb["platform"]["embree_isa"] == "sse" and "embree-sse-2x2" in meta_b["platform"]
