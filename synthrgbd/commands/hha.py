"""``synthrgbd hha``: encode depth PNGs as HHA (or disparity) images, one file or a batch."""

from __future__ import annotations

import argparse
import glob
import os
import sys
from pathlib import Path

from ._options import (
    add_camera,
    add_depth_scale,
    add_progress,
    add_workers,
    camera_intrinsics,
    camera_spec,
    floats,
    progress_enabled,
)

NAME = "hha"
HELP = "encode depth images as HHA (disparity, height, angle) PNGs, one file or a batch"
DESCRIPTION = (
    "Encode depth maps with the authors' HHA (Gupta et al. 2014). One file: DEPTH.png --out HHA.png. "
    "Batch: folders and/or globs (quote them) --out OUTDIR, one output per input at the same path below "
    "the inputs' common folder. "
    "Depth PNGs hold integer units (--depth-scale per metre, 0 = missing); .npy files hold float metres. "
    "With --raw the input is the filled depth and the raw file's zeros mark the missing measurements "
    "(the NYUD2 recipe). Use --camera nyu-matlab for real NYUD2 frames: it is the NYU toolbox calibration "
    "with MATLAB's 1-based pixels, which reproduces the authors' images exactly."
)

_DEPTH_EXTS = (".png", ".npy")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("inputs", nargs="+", metavar="DEPTH",
                   help="depth file(s) (.png integer units or .npy metres), folders or quoted globs")
    p.add_argument("--out", required=True,
                   help="output PNG for one input file; output folder (created) for a batch, where outputs "
                        "keep the inputs' paths below their common folder")
    p.add_argument("--raw", default=None,
                   help="raw depth whose zeros mark missing pixels: a file (one input) or a folder holding "
                        "files at the inputs' relative paths (batch)")
    add_depth_scale(p)
    add_camera(p)
    p.add_argument("--matlab-pixels", action="store_true",
                   help="the cx,cy given with --camera fx,fy,cx,cy are 1-based (MATLAB); subtract 1")
    p.add_argument("--gravity", default=None, metavar="GX,GY,GZ",
                   help="known world-up direction in the OpenCV camera frame (default: estimated)")
    p.add_argument("--camera-height", type=float, default=None,
                   help="known camera height above the floor in metres (default: estimated)")
    p.add_argument("--estimator", choices=("gupta2014", "floor"), default="gupta2014",
                   help="how gravity and camera height are estimated when not given: the authors' "
                        "getYDir and lowest-point rule (gupta2014, reproduces their HHA), or those refined "
                        "by a least-squares floor-plane fit where a floor is visible (floor)")
    p.add_argument("--holes", choices=("zero", "matlab"), default="zero",
                   help="pixels without depth: 0 in all channels, or what the MATLAB code gives a zero depth")
    p.add_argument("--disparity", action="store_true",
                   help="write the disparity-only encoding (31000/Z in all three channels) instead of HHA")
    add_workers(p, what="worker processes for a batch")
    add_progress(p)
    p.add_argument("--overwrite", action="store_true", help="replace outputs that exist (default: skip them)")


def read_depth(path: str | os.PathLike, depth_scale: float):
    """Depth in float64 metres from a 16-bit PNG in ``depth_scale`` units per metre or a .npy of
    metres; the checks every depth-reading verb makes (:mod:`synthrgbd.depth_input`)."""
    from ..depth_input import load_depth

    return load_depth(path, depth_scale)


def _load(src: str, raw: str | None, options: dict):
    """Read one input (and its raw file): ``(depth, missing, K)``."""
    import numpy as np

    from ..errors import InputError

    depth = read_depth(src, options["depth_scale"])
    missing = None
    if raw is not None:
        raw_depth = read_depth(raw, options["depth_scale"])
        if raw_depth.shape != depth.shape:
            raise InputError(f"{raw}: raw depth shape {raw_depth.shape} differs from {src}'s {depth.shape}")
        missing = ~(np.nan_to_num(raw_depth) > 0)
    return depth, missing, camera_intrinsics(options["camera"], depth.shape[1], depth.shape[0], src)


def _save(dst: str, img) -> str:
    from ..imageio import atomic_write_bytes, encode_png

    atomic_write_bytes(dst, encode_png(img))
    return dst


def encode_file(src: str, dst: str, raw: str | None, options: dict) -> str:
    """Encode one depth file to ``dst`` (atomic write); returns ``dst``. Module level so it pickles."""
    return _save(dst, _encode(src, *_load(src, raw, options), options))


def _encode(src: str, depth, missing, K, options: dict):
    """The HHA (or disparity) image of one loaded input."""
    from ..errors import InputError
    from ..hha import encode_disparity, encode_hha

    try:
        if options["disparity"]:
            img = encode_disparity(depth, K, missing, holes=options["holes"])
        else:
            img = encode_hha(depth, K, missing, gravity=options["gravity"],
                             camera_height=options["camera_height"], estimator=options["estimator"],
                             holes=options["holes"])
    except InputError as exc:
        raise InputError(f"{src}: {exc}") from None
    return img


def _pipelined(jobs: list[tuple[str, str, str | None]], options: dict, record, bar, interrupt=None) -> None:
    """One worker, three stages overlapped: while this thread encodes frame i, one I/O thread
    reads frame i+1 and another PNG-encodes and writes frame i-1 (OpenCV's PNG codec and file
    I/O release the GIL, as do the HHA kernels). Same files, same order of writes per file, a
    failure still skips only its own input. At most two finished frames wait to be written, so
    memory stays bounded."""
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=1) as reader, ThreadPoolExecutor(max_workers=1) as writer:
        nxt = reader.submit(_load, jobs[0][0], jobs[0][2], options) if jobs else None
        pending: deque = deque()

        def drain(limit: int) -> None:
            while len(pending) > limit or (pending and pending[0][1].done()):
                src, fut = pending.popleft()
                try:
                    fut.result()
                except Exception as exc:
                    if interrupt is not None:
                        interrupt.check(exc)
                    record(src, exc)
                bar.update(1)

        for i, (src, dst, _raw) in enumerate(jobs):
            loading, nxt = nxt, None
            if i + 1 < len(jobs):
                nxt = reader.submit(_load, jobs[i + 1][0], jobs[i + 1][2], options)
            try:
                img = _encode(src, *loading.result(), options)
            except Exception as exc:  # one bad file must not stop the batch
                # Ctrl-C inside a compiled kernel surfaces as another exception: stop, do not record it
                if interrupt is not None:
                    interrupt.check(exc)
                record(src, exc)
                bar.update(1)
                continue
            pending.append((src, writer.submit(_save, dst, img)))
            drain(2)
        drain(0)


def _expand(inputs: list[str]) -> list[Path]:
    from ..errors import InputError

    files: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.is_file() and q.suffix.lower() in _DEPTH_EXTS)
        elif p.is_file():
            found = [p]
        elif glob.has_magic(item):
            found = sorted(Path(q) for q in glob.glob(item, recursive=True) if Path(q).is_file())
        else:
            raise InputError(f"{item}: no such file, folder or glob match")
        if not found:
            raise InputError(f"{item}: matched no depth files ({', '.join(_DEPTH_EXTS)})")
        files.extend(found)
    seen: dict[str, Path] = {}
    unique = []
    for f in files:
        key = str(f.resolve())
        if key not in seen:
            seen[key] = f
            unique.append(f)
    return unique


def _hha_worker_init() -> None:
    from ..hha.encode import tune_malloc
    from ..workers import die_with_parent, leave_signals_to_driver

    leave_signals_to_driver()  # the driver handles Ctrl-C and ends the workers itself
    die_with_parent()
    tune_malloc()


def run(args: argparse.Namespace) -> int:
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from tqdm import tqdm

    from ..depth_input import check_depth_scale
    from ..errors import InputError
    from ..hha.encode import _check_gravity, _check_height, tune_malloc
    from ..imageio import remove_partial_writes
    from ..outputs import refuse_overwrite
    from ..workers import InterruptFlag, run_terminable, stop_pool

    tune_malloc()  # this process only encodes: keep freed heap for the next frame (see its docstring)

    check_depth_scale(args.depth_scale)
    options = {
        "depth_scale": float(args.depth_scale),
        "camera": camera_spec(args.camera, args.crop_origin, args.matlab_pixels),
        "holes": args.holes,
        "disparity": bool(args.disparity),
        "gravity": None if args.gravity is None else _check_gravity(floats(args.gravity, 3, "--gravity")),
        "camera_height": _check_height(args.camera_height), "estimator": args.estimator,
    }
    single = (len(args.inputs) == 1 and Path(args.inputs[0]).is_file() and not Path(args.out).is_dir()
              and Path(args.out).suffix.lower() == ".png")
    if single:
        if args.raw is not None and not Path(args.raw).is_file():
            raise InputError(f"--raw {args.raw}: not a file")
        refuse_overwrite(args.out, [args.inputs[0]] + ([args.raw] if args.raw else []))
        if Path(args.out).exists() and not args.overwrite:
            raise InputError(f"--out {args.out}: exists; give --overwrite to replace it")
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        encode_file(args.inputs[0], args.out, args.raw, options)
        print(f"wrote {args.out}")
        return 0

    files = _expand(args.inputs)
    out_dir = Path(args.out)
    if out_dir.suffix.lower() == ".png" and not out_dir.is_dir():
        raise InputError(f"--out {args.out}: a batch of {len(files)} inputs needs an output folder, "
                         "not a .png")
    if args.raw is not None and not Path(args.raw).is_dir():
        raise InputError(f"--raw {args.raw}: a batch needs a folder of raw depth files at the inputs' "
                         "relative paths")
    # Outputs mirror the inputs' paths below their common folder, so that
    # 'frames/*/sensor_depth.png' gives OUT/<frame>/sensor_depth.png rather than clashing names.
    root = Path(os.path.commonpath([str(f.resolve().parent) for f in files]))
    rel = {f: f.resolve().relative_to(root) for f in files}
    outs: dict[Path, Path] = {}
    for f in files:
        dst = out_dir / rel[f].with_suffix(".png")
        if dst in outs:
            raise InputError(f"{f}: its output {dst} clashes with {outs[dst]}'s; encode them separately")
        outs[dst] = f
    # an output over an input (--out the inputs' own folder) or over a set's own files is refused
    for dst, f in outs.items():
        refuse_overwrite(dst, [f] if args.raw is None else [f, Path(args.raw) / rel[f]])
    jobs = []
    skipped = 0
    for dst, f in outs.items():
        if dst.exists() and not args.overwrite:
            skipped += 1
            continue
        dst.parent.mkdir(parents=True, exist_ok=True)
        # A raw file that does not exist fails that input alone (reported, skipped).
        raw = None if args.raw is None else str(Path(args.raw) / rel[f])
        jobs.append((str(f), str(dst), raw))

    failures: list[tuple[str, str]] = []
    bar = tqdm(total=len(jobs), desc="hha", unit="frame", file=sys.stderr,
               disable=not jobs or not progress_enabled(args))

    def record(src: str, exc: BaseException) -> None:
        msg = str(exc) if isinstance(exc, InputError) else f"{type(exc).__name__}: {exc}"
        failures.append((src, msg))
        tqdm.write(f"synthrgbd hha: skipped {src}: {msg}", file=sys.stderr)

    with InterruptFlag() as interrupt:
        if args.workers == 1 or len(jobs) <= 1:
            _pipelined(jobs, options, record, bar, interrupt)
        else:
            pool = ProcessPoolExecutor(max_workers=args.workers, initializer=_hha_worker_init)
            try:
                futures = {
                    pool.submit(run_terminable, encode_file, src, dst, raw, options): src
                    for src, dst, raw in jobs
                }
                for fut in as_completed(futures):
                    try:
                        fut.result()
                    except Exception as exc:
                        interrupt.check(exc)
                        record(futures[fut], exc)
                    bar.update(1)
            except BaseException:
                stop_pool(pool)  # cancel what is pending and end the workers now, not after the batch
                remove_partial_writes([dst for _, dst, _ in jobs])  # a worker killed mid-write
                raise
            pool.shutdown()
    bar.close()
    done = len(jobs) - len(failures)
    print(f"synthrgbd hha: {done} written, {skipped} skipped (exist), {len(failures)} failed, to {out_dir}",
          file=sys.stderr)
    return 1 if failures else 0
