import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from synthrgbd.cli import main
from synthrgbd.errors import InputError
from synthrgbd.generate import GenerateConfig, generate
from synthrgbd.imageio import read_png

REPO = Path(__file__).resolve().parents[1]
SCENES = [REPO / "scenes" / "bedroom.json", REPO / "scenes" / "office.json"]
CONFIG = GenerateConfig(ratio=3, seed=5, size=(160, 120))


def tree_hashes(root: Path) -> dict:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "set"
    summary = generate(SCENES, out, CONFIG, workers=1, progress=False)
    assert summary.ok and summary.written == 6
    return out


def test_set_layout_and_coco(reference):
    from pycocotools import mask as mask_utils
    from pycocotools.coco import COCO

    coco = COCO(str(reference / "annotations.json"))
    assert len(coco.getImgIds()) == 6
    assert [c["name"] for c in coco.loadCats(coco.getCatIds())][:3] == ["bathtub", "bed", "bookshelf"]
    n_checked = 0
    for img in coco.loadImgs(coco.getImgIds()):
        inst = read_png(reference / img["frame_dir"] / "instance.png")
        assert inst.shape == (img["height"], img["width"]) == (120, 160)
        for ann in coco.loadAnns(coco.getAnnIds(imgIds=img["id"])):
            x, y, w, h = ann["bbox"]
            assert 0 <= x and 0 <= y and x + w <= img["width"] and y + h <= img["height"]
            m = mask_utils.decode(ann["segmentation"]).astype(bool)
            assert (m == (inst == ann["instance_id"])).all()
            assert m.sum() == ann["area"]
            n_checked += 1
    assert n_checked >= 6
    manifest = json.loads((reference / "manifest.json").read_text())
    assert manifest["format"] == "synthrgbd.set/1" and manifest["seed"] == 5
    frame = manifest["frames"][0]
    assert frame["sensor"]["name"] == "gupta2014" and frame["sensor"]["params"]
    h = hashlib.sha256((reference / "frames" / frame["frame"] / "hha.png").read_bytes()).hexdigest()
    assert frame["files"]["hha.png"] == h
    depth = read_png(reference / "frames" / frame["frame"] / "depth.png")
    sensor = read_png(reference / "frames" / frame["frame"] / "sensor_depth.png")
    assert depth.dtype == np.uint16 and (depth > 0).mean() > 0.9
    assert not np.array_equal(depth, sensor)  # the sensor model did something


@pytest.mark.slow  # measured > 5 s on the 2-core machine
def test_two_workers_give_identical_files(reference, tmp_path):
    out = tmp_path / "set"
    generate(SCENES, out, CONFIG, workers=2, chunk_size=1, progress=False)
    assert tree_hashes(out) == tree_hashes(reference)


@pytest.mark.slow  # measured > 5 s on the 2-core machine
def test_ray_executor_gives_identical_files(reference, tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "set"
    generate(SCENES, out, CONFIG, workers=2, executor="ray", chunk_size=2, progress=False)
    assert tree_hashes(out) == tree_hashes(reference)


def test_ray_starts_its_own_instance_unless_given_a_cluster(monkeypatch):
    from synthrgbd.generate import _ray_init_address

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    assert _ray_init_address(None, 2) == {"address": "local", "num_cpus": 2}
    assert _ray_init_address("10.0.0.5:6379", 2) == {"address": "10.0.0.5:6379"}
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:7000")  # Ray's own variable still names a cluster
    assert _ray_init_address(None, 2) == {"address": "127.0.0.1:7000"}


@pytest.mark.slow  # measured > 5 s on the 2-core machine
def test_ray_executor_ignores_the_machines_last_ray_start(reference, tmp_path, monkeypatch):
    """What made test_ray_executor_gives_identical_files flaky: while anyone's ``ray start`` cluster
    was up on the machine, ``ray.init(num_cpus=...)`` found it through /tmp/ray/ray_current_cluster
    and raised ValueError ("When connecting to an existing cluster, num_cpus and num_gpus must not
    be provided"). Simulated here without a cluster: Ray's look-up is made to report one."""
    ray = pytest.importorskip("ray")
    import ray._private.services as services

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    monkeypatch.setattr(services, "find_bootstrap_address", lambda temp_dir=None: "127.0.0.1:9")
    assert not ray.is_initialized()
    out = tmp_path / "set"
    generate(SCENES[:1], out, CONFIG, workers=2, executor="ray", chunk_size=3, progress=False)
    ref = {k: v for k, v in tree_hashes(reference).items() if "bedroom" in k}
    assert ref and {k: v for k, v in tree_hashes(out).items() if k.startswith("frames/")} == ref


@pytest.mark.slow  # measured > 5 s on the 2-core machine
def test_killed_run_resumes_to_the_same_set(tmp_path):
    config = tmp_path / "config.json"
    config.write_text(json.dumps({"ratio": 8, "seed": 5, "size": [320, 240]}))
    out = tmp_path / "set"
    cmd = [
        sys.executable,
        "-m",
        "synthrgbd.cli",
        "generate",
        *map(str, SCENES),
        "--config",
        str(config),
        "--out",
        str(out),
        "--no-progress",
    ]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    frames = out / "frames"
    while time.time() < deadline and proc.poll() is None:
        if frames.is_dir() and len([p for p in frames.iterdir() if not p.name.startswith(".")]) >= 3:
            break
        time.sleep(0.005)
    assert proc.poll() is None, "the run finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done = [p for p in frames.iterdir() if not p.name.startswith(".")]
    assert 3 <= len(done) < 16
    for p in done:  # every visible frame is complete
        assert (p / "frame.json").is_file() and (p / "hha.png").is_file()
    assert not (out / "annotations.json").exists()
    assert subprocess.run(cmd, cwd=REPO).returncode == 0
    full = tmp_path / "full"
    assert (
        main(["generate", *map(str, SCENES), "--config", str(config), "--out", str(full), "--no-progress"])
        == 0
    )
    resumed = tree_hashes(out)
    complete = tree_hashes(full)
    assert resumed == complete and len(complete) == 16 * 7 + 3


def test_other_config_is_refused(reference):
    with pytest.raises(InputError, match="another configuration.*seed"):
        generate(SCENES, reference, GenerateConfig(ratio=3, seed=6, size=(160, 120)), progress=False)


def test_bad_scene_is_skipped_and_reported(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(
        json.dumps(
            {
                "format": "synthrgbd.scene/1",
                "id": "bad",
                "objects": [
                    {
                        "id": "x",
                        "class": "chair",
                        "shape": {"type": "cuboid", "center": [0, 0, 0], "size": [1, -1, 1]},
                    }
                ],
            }
        )
    )
    out = tmp_path / "set"
    code = main(
        [
            "generate",
            str(SCENES[0]),
            str(bad),
            "--views",
            "2",
            "--size",
            "160x120",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    captured = capsys.readouterr()
    assert code == 1
    assert str(bad) in captured.err and "$.objects[0].shape.size[1]" in captured.err
    coco = json.loads((out / "annotations.json").read_text())
    assert len(coco["images"]) == 2 and {i["scene_id"] for i in coco["images"]} == {"bedroom"}


def test_cuboids_option_keeps_classes(tmp_path):
    out = tmp_path / "set"
    generate(SCENES[:1], out, GenerateConfig(ratio=1, seed=1, size=(160, 120), cuboids=True), progress=False)
    meta = json.loads(next((out / "frames").glob("*/frame.json")).read_text())
    from synthrgbd.scene import load_scene

    names = [o.class_name for o in load_scene(SCENES[0]).objects]
    assert [i["class"] for i in meta["instances"] if i["kind"] == "object"] == [
        __import__("synthrgbd.classes", fromlist=["x"]).canonical_name(n) for n in names
    ]


def test_bad_options_are_clear(tmp_path):
    with pytest.raises(InputError, match="ratio"):
        GenerateConfig(ratio=0)
    with pytest.raises(InputError, match="unknown field"):
        GenerateConfig.from_dict({"ratoi": 2})
    assert main(["generate", str(SCENES[0]), "--out", str(tmp_path / "o"), "--size", "big"]) == 2
    assert main(["generate", str(SCENES[0]), "--out", str(tmp_path / "o"), "--sensor", "nope"]) == 2


def test_resume_redoes_a_damaged_frame(reference, tmp_path):
    import shutil

    out = tmp_path / "set"
    shutil.copytree(reference, out)
    victim = sorted((out / "frames").iterdir())[1]
    (victim / "hha.png").write_bytes(b"")  # as a power loss could leave it
    (out / "annotations.json").unlink()
    summary = generate(SCENES, out, CONFIG, progress=False)
    assert summary.written == 1 and summary.resumed == 5
    assert tree_hashes(out) == tree_hashes(reference)


def _stop_cluster(temp_dir: str) -> None:
    """Kill the processes of the cluster started with ``--temp-dir temp_dir``, and only those:
    ``ray stop`` would kill every Ray process on the machine, other sessions' included."""
    import psutil

    procs = []
    for proc in psutil.process_iter(["cmdline"]):
        try:
            if proc.pid != os.getpid() and any(temp_dir in arg for arg in proc.info["cmdline"] or ()):
                proc.kill()
                procs.append(proc)
        except psutil.Error:
            pass
    psutil.wait_procs(procs, timeout=30)


@pytest.mark.slow  # measured > 5 s on the 2-core machine
def test_ray_address_of_a_running_cluster(reference, tmp_path):
    pytest.importorskip("ray")
    import shutil
    import socket
    import tempfile

    ray_bin = Path(sys.executable).parent / "ray"
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    env["RAY_USAGE_STATS_ENABLED"] = "0"
    # a private temp dir names every process of this cluster (in their command lines), so the test
    # stops its own cluster only; short, because Ray's Unix socket paths live under it
    temp_dir = tempfile.mkdtemp(prefix="ray", dir="/tmp")
    try:
        # `ray start` can fail on a busy machine (a port taken between our probe and its bind, a
        # slow GCS start): try a fresh port a few times, stopping what a failed start left behind
        for _attempt in range(3):
            with socket.socket() as s:
                s.bind(("127.0.0.1", 0))
                port = s.getsockname()[1]
            start = subprocess.run(
                [str(ray_bin), "start", "--head", f"--port={port}", "--num-cpus=2",
                 "--node-ip-address=127.0.0.1", "--include-dashboard=false", "--disable-usage-stats",
                 f"--temp-dir={temp_dir}"],
                env=env, capture_output=True, text=True, timeout=180,
            )  # fmt: skip
            if start.returncode == 0:
                break
            _stop_cluster(temp_dir)
        assert start.returncode == 0, (start.stdout + start.stderr)[-3000:]
        out = tmp_path / "set"
        code = main(
            [
                "generate",
                *map(str, SCENES),
                "--config",
                str(_write_config(tmp_path)),
                "--out",
                str(out),
                "--executor",
                "ray",
                "--ray-address",
                f"127.0.0.1:{port}",
                "--no-progress",
            ]
        )
        assert code == 0
        assert tree_hashes(out) == tree_hashes(reference)
    finally:
        _stop_cluster(temp_dir)
        shutil.rmtree(temp_dir, ignore_errors=True)


def _write_config(tmp_path):
    path = tmp_path / "config.json"
    path.write_text(json.dumps({"ratio": CONFIG.ratio, "seed": CONFIG.seed, "size": list(CONFIG.size)}))
    return path


def test_generated_set_conforms_to_the_set_schema(reference):
    from synthrgbd.sets import validate_set

    validate_set(reference)  # raises InputError listing every violation
    manifest = json.loads((reference / "manifest.json").read_text())
    assert {e["split"] for e in manifest["frames"]} == {"train"}
    assert all(e["scene_file"] and e["renderer"] == "raycast" for e in manifest["frames"])
