"""One way to write a frame of a set: its files' bytes, its ``frame.json`` and an atomic folder rename.

Workers compute a frame's files as bytes (:func:`frame_files`); the one writer (:func:`write_frame`)
puts them in a temporary folder beside the final one and renames it into place, so a reader never
sees a partial frame and a killed run leaves none. :func:`frame_complete` is the resume check.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

from ..errors import InputError
from ..imageio import dumps_json, encode_rle, read_json, write_json
from .format import FAILED_SUFFIX, FRAME_JSON, KINDS, SPLITS

# frame.json fields every frame carries (docs/set-format.md); each kind may add its own
FRAME_FIELDS = ("frame", "scene_id", "view_index", "split", "width", "height", "K", "pose", "sensor",
                "instances", "annotations", "hashes")


def annotation_records(annotations) -> list[dict]:
    """frame.json annotation entries of :class:`synthrgbd.annotate.Annotation` objects: their fields
    and the COCO RLE mask."""
    return [{**a.to_dict(), "segmentation": encode_rle(a.mask)} for a in annotations]


def frame_record(images: dict[str, bytes], meta: dict) -> dict:
    """``meta`` with ``hashes`` (the SHA-256 of each of ``images``), checked to hold every field of
    :data:`FRAME_FIELDS` and a known split: the frame.json document of a frame."""
    record = {**meta, "hashes": {k: hashlib.sha256(v).hexdigest() for k, v in sorted(images.items())}}
    missing = [f for f in FRAME_FIELDS if f not in record]
    if missing:
        raise ValueError(f"frame.json of {record.get('frame')!r} lacks {', '.join(missing)}")
    if record["split"] not in SPLITS:
        raise InputError(
            f"frame {record['frame']}: split {record['split']!r}: expected one of {', '.join(SPLITS)}"
        )
    return record


def frame_files(images: dict[str, bytes], meta: dict) -> dict[str, bytes]:
    """The files of one frame: ``images`` and ``frame.json``.

    Parameters
    ----------
    images : dict of str -> bytes
        The frame's encoded images by file name (``depth.png``, ...).
    meta : dict
        The frame.json fields of :data:`FRAME_FIELDS` but ``hashes`` (added here, see
        :func:`frame_record`) and any kind-specific ones (docs/set-format.md).

    Returns
    -------
    dict of str -> bytes
        ``images`` and ``frame.json`` (the toolkit's JSON: sorted keys, no NaN).
    """
    record = frame_record(images, meta)
    try:
        text = dumps_json(record)
    except ValueError as exc:  # NaN or inf somewhere: the format has none
        raise InputError(
            f"frame {record['frame']}: frame.json would hold a non-finite number ({exc})"
        ) from None
    return {**images, FRAME_JSON: text.encode("utf-8")}


def write_frame(frames_dir: str | os.PathLike, name: str, files: dict[str, bytes]) -> Path:
    """Write one frame folder ``frames_dir/name`` atomically; an existing one is replaced.

    The files go into ``.tmp-<name>-<pid>`` first, which is then renamed into place (an older folder
    of the same name is moved aside first and removed after), so the folder is always either the old
    frame or the new one, whole.
    """
    frames_dir = Path(frames_dir)
    frames_dir.mkdir(parents=True, exist_ok=True)
    tmp = frames_dir / f".tmp-{name}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    for fname, data in files.items():
        (tmp / fname).write_bytes(data)
    final = frames_dir / name
    old = None
    if final.exists():
        old = frames_dir / f".tmp-old-{name}-{os.getpid()}"
        os.rename(final, old)
    os.rename(tmp, final)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return final


def write_failed_view(frames_dir: str | os.PathLike, name: str, reason: str) -> Path:
    """Record that view ``name`` could not be made (``frames/<name>.failed.json``)."""
    return write_json(Path(frames_dir) / f"{name}{FAILED_SUFFIX}", {"frame": name, "reason": reason})


def failed_views(frames_dir: str | os.PathLike) -> list[str]:
    """The names of the views recorded as failed, sorted."""
    return sorted(p.name[: -len(FAILED_SUFFIX)] for p in Path(frames_dir).glob(f"*{FAILED_SUFFIX}"))


def frame_complete(fdir: str | os.PathLike) -> bool:
    """A frame folder from an earlier run counts when its frame.json parses and every file it lists
    is there and non-empty; otherwise it is removed (to be made again) and this returns False (a
    rename survives a killed process, but a power loss may leave files unflushed)."""
    fdir = Path(fdir)
    if not fdir.is_dir():
        return False
    try:
        meta = read_json(fdir / FRAME_JSON, FRAME_JSON)
        if all((fdir / name).stat().st_size > 0 for name in meta["hashes"]):
            return True
    except (OSError, InputError, KeyError, TypeError):
        pass
    shutil.rmtree(fdir, ignore_errors=True)
    return False


def remove_stale(frames_dir: str | os.PathLike) -> None:
    """Remove the temporary folders an interrupted writer left behind."""
    for stale in Path(frames_dir).glob(".tmp-*"):
        shutil.rmtree(stale, ignore_errors=True)


def check_kind(kind: str) -> str:
    if kind not in KINDS:
        raise ValueError(f"set kind {kind!r}: expected one of {', '.join(KINDS)}")
    return kind
