"""One assembler of a set's index: ``annotations.json`` (COCO) and ``manifest.json`` from its frames.

Generated and imported sets go through :func:`write_index`, so their COCO images, annotations and
manifest frame entries carry the same fields (docs/set-format.md).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable
from pathlib import Path

from ..imageio import write_json
from .format import ANNOTATIONS, FORMAT, FRAMES_DIR, MANIFEST
from .writer import check_kind


def coco_categories() -> list[dict]:
    """The 19 COCO categories, ids 1..19 in :data:`~synthrgbd.classes.DETECTION_CLASSES` order."""
    from ..classes import DETECTION_CLASSES

    return [{"id": i + 1, "name": c, "supercategory": "furniture"} for i, c in enumerate(DETECTION_CLASSES)]


def package_versions() -> dict:
    """The versions a set records: synthrgbd, Python and the packages that shape its bytes."""
    from importlib.metadata import PackageNotFoundError, version

    from .. import __version__

    python = ".".join(map(str, sys.version_info[:3]))
    out: dict[str, str | None] = {"synthrgbd": __version__, "python": python}
    for pkg in ("numpy", "trimesh", "embreex", "opencv-python-headless", "pycocotools", "deflate"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = None
    return out


def write_index(
    out: str | os.PathLike,
    *,
    kind: str,
    description: str,
    frames: Iterable[tuple[dict, str | None]],
    config: dict,
    seed: int | None = None,
    scenes: list[dict] | None = None,
    failed_views: list[str] | None = None,
    skipped: list[dict] | None = None,
    info: dict | None = None,
    platform: dict | None = None,
) -> tuple[dict, dict]:
    """Write ``annotations.json`` and ``manifest.json`` of the set ``out``, each atomically.

    Parameters
    ----------
    out : path-like
        The set folder.
    kind : {"synthetic", "real"}
    description : str
        The COCO ``info.description``; ``info`` adds further fields to it.
    frames : iterable of (frame.json dict, scene file or None)
        The frames in the order the set lists them; image ids and annotation ids count from 1 in it.
    config : dict
        How the set was made (a generate config, or the importer's options).
    seed : int, optional
        The global seed (None for a real set).
    scenes : list of dict, optional
        ``{"id", "file", "sha256"}`` of each scene the set was made from.
    failed_views : list of str, optional
        Views without a frame (no valid viewpoint).
    skipped : list of dict, optional
        ``{"source", "reason"}`` of each input that was skipped (a bad scene, an unreadable image).
    platform : dict, optional
        The CPU paths of the process that assembled the set (:func:`synthrgbd.hostinfo.platform_tag`);
        frames whose frame.json has a ``platform`` string carry it into their manifest entry.

    Returns
    -------
    (coco, manifest) : the two documents written.
    """
    from .. import __version__

    check_kind(kind)
    out = Path(out)
    images: list[dict] = []
    annotations: list[dict] = []
    entries: list[dict] = []
    for meta, scene_file in frames:
        name = meta["frame"]
        image_id = len(images) + 1
        images.append(
            {
                "id": image_id,
                "file_name": f"{FRAMES_DIR}/{name}/hha.png",
                "width": meta["width"],
                "height": meta["height"],
                "frame_dir": f"{FRAMES_DIR}/{name}",
                "scene_id": meta["scene_id"],
                "view_index": meta["view_index"],
                "split": meta["split"],
            }
        )
        for a in meta["annotations"]:
            annotations.append(
                {
                    "id": len(annotations) + 1,
                    "image_id": image_id,
                    "category_id": a["category_id"],
                    "bbox": a["bbox"],
                    "area": a["area"],
                    "iscrowd": 0,
                    "segmentation": a["segmentation"],
                    "instance_id": a["instance_id"],
                    "truncated": a["truncated"],
                }
            )
        entries.append(
            {
                "frame": name,
                "scene_id": meta["scene_id"],
                "scene_file": None if scene_file is None else str(scene_file),
                "view_index": meta["view_index"],
                "split": meta["split"],
                "pose": meta["pose"],
                "K": meta["K"],
                "sensor": meta["sensor"],
                "renderer": meta.get("renderer"),
                **({"platform": meta["platform"]} if "platform" in meta else {}),
                "files": meta["hashes"],
            }
        )
    coco = {
        "info": {"description": description, "version": __version__, **(info or {})},
        "images": images,
        "annotations": annotations,
        "categories": coco_categories(),
    }
    manifest = {
        "format": FORMAT,
        "kind": kind,
        "config": config,
        "seed": seed,
        "versions": package_versions(),
        **({"platform": platform} if platform is not None else {}),
        "scenes": list(scenes or []),
        "frames": entries,
        "failed_views": list(failed_views or []),
        "skipped": list(skipped or []),
    }
    write_json(out / ANNOTATIONS, coco)
    write_json(out / MANIFEST, manifest)
    return coco, manifest
