import os

import numpy as np
import pytest

from synthrgbd.errors import InputError
from synthrgbd.imageio import atomic_write_bytes, read_depth_png, read_png, write_depth_png, write_png


def test_atomic_write_gives_usual_permissions_and_no_leftovers(tmp_path):
    old = os.umask(0o022)
    try:
        path = atomic_write_bytes(tmp_path / "sub" / "a.bin", b"abc")
    finally:
        os.umask(old)
    assert path.read_bytes() == b"abc"
    assert (path.stat().st_mode & 0o777) == 0o644  # not mkstemp's 0600
    assert [p.name for p in path.parent.iterdir()] == ["a.bin"]


def test_png_roundtrips_in_the_file_conventions(tmp_path):
    rgb = np.random.default_rng(0).integers(0, 255, (5, 7, 3), dtype=np.uint8)
    write_png(tmp_path / "rgb.png", rgb)
    np.testing.assert_array_equal(read_png(tmp_path / "rgb.png"), rgb)  # RGB order on disk and back
    depth = np.array([[0.0, 1.2344, np.nan], [65.6, 2.0, 0.0004]], np.float32)
    write_depth_png(tmp_path / "d.png", depth)
    assert read_png(tmp_path / "d.png").tolist() == [[0, 1234, 0], [65535, 2000, 0]]
    expected = [[0, 1.234, 0], [65.535, 2.0, 0]]
    np.testing.assert_allclose(read_depth_png(tmp_path / "d.png"), expected, atol=1e-6)
    with pytest.raises(InputError, match="16-bit"):
        read_depth_png(tmp_path / "rgb.png")


def test_files_are_plain_png_that_other_readers_read(tmp_path):
    """The encoder settings (level 1, Paeth, zlib RLE) change bytes, never pixels: Pillow and
    OpenCV's own decoder read back exactly what was written, 8-bit RGB and 16-bit alike."""
    from PIL import Image

    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    rgb[10:30] = rgb[10]  # runs, as HHA has
    mm = np.cumsum(rng.integers(0, 3, (48, 64)), axis=1).astype(np.uint16) * 40
    write_png(tmp_path / "rgb.png", rgb)
    write_png(tmp_path / "mm.png", mm)
    raw = (tmp_path / "rgb.png").read_bytes()
    assert raw[:8] == b"\x89PNG\r\n\x1a\n"
    with Image.open(tmp_path / "rgb.png") as im:
        assert im.mode == "RGB"
        np.testing.assert_array_equal(np.asarray(im), rgb)
    with Image.open(tmp_path / "mm.png") as im:
        assert im.mode.startswith("I")
        np.testing.assert_array_equal(np.asarray(im).astype(np.uint16), mm)
    np.testing.assert_array_equal(read_png(tmp_path / "mm.png"), mm)


def test_depth_units_kernel_equals_the_numpy_conversion():
    """imageio.depth_to_units' compiled pass against numpy's nan_to_num / rint / clip / astype, on
    ties (x.5 units round to even), the clip edges, NaN, +-inf, negatives, float32 and float64."""
    from synthrgbd.imageio import depth_to_units

    rng = np.random.default_rng(0)
    ties = (np.arange(-3, 70000) + 0.5) / 1000.0
    special = np.array([np.nan, np.inf, -np.inf, -0.0, 0.0, -1.0, 65.535, 65.5355, 65.536, 1e30, 5e-4,
                        4.9999999e-4, 1.5e-3, 2.5e-3])
    for scale in (1000.0, 5000.0, 10000.0):
        for d in (ties, special, rng.uniform(-1, 80, 100000), rng.uniform(0, 10, (48, 64))):
            for dtype in (np.float64, np.float32):
                x = np.asarray(d, dtype)
                ref = np.clip(np.rint(np.nan_to_num(x.astype(np.float64), nan=0.0, posinf=0.0,
                                                    neginf=0.0) * scale), 0, 65535).astype(np.uint16)
                got = depth_to_units(x, scale)
                assert got.dtype == np.uint16 and got.shape == x.shape
                np.testing.assert_array_equal(got, ref)
    assert depth_to_units(np.array([[1, 2]]), 1000.0).tolist() == [[1000, 2000]]  # integers: numpy path


def test_remove_partial_writes_removes_only_the_named_files_temporaries(tmp_path):
    from synthrgbd.imageio import remove_partial_writes

    for name in ("a.png", ".a.png.k3j.tmp", ".a.png.zz9.tmp", ".b.png.q1.tmp", "[x].png", ".[x].png.r.tmp"):
        (tmp_path / name).write_bytes(b"")
    removed = remove_partial_writes([tmp_path / "a.png", tmp_path / "[x].png"])
    assert sorted(p.name for p in removed) == [".[x].png.r.tmp", ".a.png.k3j.tmp", ".a.png.zz9.tmp"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".b.png.q1.tmp", "[x].png", "a.png"]


_WRITER = """
import sys
from synthrgbd.imageio import atomic_write_bytes
from synthrgbd.workers import leave_signals_to_driver, run_terminable
leave_signals_to_driver()
data = bytes(64 << 20)
print("ready", flush=True)
def forever():
    k = 0
    while True:
        atomic_write_bytes(sys.argv[1] + f"/f{k % 3}.bin", data)
        k += 1
run_terminable(forever)
"""


def test_a_worker_ended_with_sigterm_mid_write_leaves_no_temporary_file(tmp_path):
    """The pool's workers are ended with SIGTERM (``stop_pool``); a worker must unwind its write
    rather than vanish between creating the temporary file and renaming it (CI saw one left)."""
    import signal
    import subprocess
    import sys
    import time

    for attempt in range(5):
        out = tmp_path / f"run{attempt}"
        out.mkdir()
        p = subprocess.Popen([sys.executable, "-c", _WRITER, str(out)], stdout=subprocess.PIPE, text=True)
        assert p.stdout.readline().strip() == "ready"
        time.sleep(0.3 + 0.07 * attempt)  # mostly inside a 64 MB write
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=30) == 128 + signal.SIGTERM
        assert not list(out.glob(".*.tmp")), f"attempt {attempt}: a temporary file was left"


def _job(folder: str, k: int) -> int:
    import time
    from pathlib import Path

    Path(folder, f"started{k}").write_text("")
    data = bytes(32 << 20)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 3.0:
        atomic_write_bytes(Path(folder) / f"out{k}.bin", data)
    return k


def test_stop_pool_ends_workers_mid_job_and_they_take_no_further_job(tmp_path):
    """The hha batch's Ctrl-C path with a real pool: the pool's worker loop catches every exception
    of a job, so a SIGTERM must end the worker itself (run_terminable), not only the job. The
    workers exit with 143 after unwinding their write, and no queued job starts."""
    import multiprocessing as mp
    import time
    from concurrent.futures import ProcessPoolExecutor

    from synthrgbd.workers import leave_signals_to_driver, run_terminable, stop_pool

    pool = ProcessPoolExecutor(2, mp_context=mp.get_context("fork"), initializer=leave_signals_to_driver)
    futures = [pool.submit(run_terminable, _job, str(tmp_path), k) for k in range(8)]
    deadline = time.monotonic() + 60
    while len(list(tmp_path.glob("started*"))) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)  # both workers inside their writes
    procs = list(pool._processes.values())
    stop_pool(pool)
    time.sleep(1.0)
    assert [p.exitcode for p in procs] == [143, 143]
    assert len(list(tmp_path.glob("started*"))) == 2, "a queued job started after the SIGTERM"
    assert not list(tmp_path.glob(".*.tmp")), sorted(p.name for p in tmp_path.iterdir())
    assert not any(f.done() and not f.cancelled() and f.exception() is None for f in futures)
