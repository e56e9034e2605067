"""The machine-checkable form of docs/set-format.md: a JSON Schema (``set.schema.json``, draft 2020-12)
and :func:`validate_set`, which checks a set folder's three kinds of JSON documents against it with
the ``jsonschema`` library, plus what a schema cannot say (files on disk, hashes, ids that match)."""

from __future__ import annotations

import hashlib
import json
import os
from functools import lru_cache
from pathlib import Path

from ..errors import InputError
from ..imageio import read_json
from .format import ANNOTATIONS, FRAME_JSON, FRAMES_DIR, MANIFEST

SCHEMA_FILE = Path(__file__).with_name("set.schema.json")
DOCUMENTS = ("manifest", "frame", "annotations")


@lru_cache(maxsize=1)
def schema() -> dict:
    """The set format's JSON Schema (its ``$defs`` hold one schema per document)."""
    return json.loads(SCHEMA_FILE.read_text(encoding="utf-8"))


@lru_cache(maxsize=len(DOCUMENTS))
def _validator(document: str):
    import jsonschema

    root = schema()
    sub = {"$schema": root["$schema"], "$defs": root["$defs"], "$ref": f"#/$defs/{document}"}
    cls = jsonschema.validators.validator_for(sub)
    cls.check_schema(sub)
    return cls(sub)


def schema_errors(document: str, obj) -> list[str]:
    """Every way ``obj`` breaks the schema of ``document`` (one of :data:`DOCUMENTS`), as
    ``"$.json.path: message"`` lines; empty when it conforms."""
    if document not in DOCUMENTS:
        raise ValueError(f"document {document!r}: expected one of {', '.join(DOCUMENTS)}")
    errors = sorted(_validator(document).iter_errors(obj), key=lambda e: list(map(str, e.absolute_path)))
    return [f"{e.json_path}: {e.message}" for e in errors]


def validate_set(root: str | os.PathLike, *, hashes: bool = True, max_errors: int = 20) -> None:
    """Check a set folder against the format: the schema of manifest.json, annotations.json and every
    frame.json; that each frame listed has its folder and files (with the listed SHA-256 when
    ``hashes``); that COCO images, manifest frames and frame folders agree.

    Raises
    ------
    InputError
        Naming each file, the JSON path and what was expected (at most ``max_errors`` of them).
    """
    root = Path(root)
    problems: list[str] = []

    def check(document: str, path: Path):
        obj = read_json(path, path.name)
        problems.extend(f"{path}: {m}" for m in schema_errors(document, obj))
        return obj

    manifest = check("manifest", root / MANIFEST)
    coco = check("annotations", root / ANNOTATIONS)
    frames = manifest.get("frames") if isinstance(manifest, dict) else None
    images = coco.get("images") if isinstance(coco, dict) else None
    if isinstance(frames, list) and isinstance(images, list):
        names = [f.get("frame") for f in frames if isinstance(f, dict)]
        dirs = [str(im.get("frame_dir", "")).removeprefix(f"{FRAMES_DIR}/") for im in images
                if isinstance(im, dict)]
        if names != dirs:
            problems.append(f"{root / ANNOTATIONS}: $.images: frame_dir order {dirs[:5]}... differs from "
                            f"{MANIFEST} $.frames {names[:5]}...")
        for k, entry in enumerate(frames):
            if not isinstance(entry, dict) or not isinstance(entry.get("frame"), str):
                continue
            fdir = root / FRAMES_DIR / entry["frame"]
            if not (fdir / FRAME_JSON).is_file():
                problems.append(f"{fdir}: $.frames[{k}]: frame folder or its {FRAME_JSON} is missing")
                continue
            meta = check("frame", fdir / FRAME_JSON)
            if isinstance(meta, dict) and meta.get("hashes") != entry.get("files"):
                problems.append(f"{fdir / FRAME_JSON}: $.hashes differ from {MANIFEST} $.frames[{k}].files")
            for fname, digest in (entry.get("files") or {}).items():
                f = fdir / fname
                if not f.is_file():
                    problems.append(f"{f}: listed in {MANIFEST} $.frames[{k}].files but missing")
                elif hashes and hashlib.sha256(f.read_bytes()).hexdigest() != digest:
                    problems.append(f"{f}: SHA-256 differs from {MANIFEST} $.frames[{k}].files")
    if problems:
        more = f"\n... and {len(problems) - max_errors} more" if len(problems) > max_errors else ""
        listed = "\n".join(problems[:max_errors])
        raise InputError(f"{root}: not a valid synthrgbd.set/1 set:\n{listed}{more}")
