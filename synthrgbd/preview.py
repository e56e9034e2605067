"""Contact sheets of sets on disk: what a person looks at to check a set."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import InputError
from .imageio import read_json, read_png, write_png
from .viz import CATEGORY_COLORS, colorize_depth, draw_boxes, grid, titled


def set_preview(set_dir, out, *, n_frames: int = 4, seed: int = 0) -> int:
    """Write a sheet with one row per frame: [rgb,] depth, sensor depth, HHA, boxes on HHA.

    Returns the number of frames shown."""
    set_dir = Path(set_dir)
    ann_path = set_dir / "annotations.json"
    if not ann_path.is_file():
        raise InputError(f"{ann_path}: not found; expected a set made by `synthrgbd generate`")
    coco = read_json(ann_path, "annotations.json")
    images = coco.get("images", [])
    if not images:
        raise InputError(f"{ann_path}: the set has no images")
    names = {c["id"]: c["name"] for c in coco["categories"]}
    rng = np.random.default_rng(seed)
    picked = sorted(rng.choice(len(images), size=min(n_frames, len(images)), replace=False))
    by_image: dict[int, list] = {}
    for a in coco["annotations"]:
        by_image.setdefault(a["image_id"], []).append(a)
    tiles = []
    has_rgb = any((set_dir / images[i]["frame_dir"] / "rgb.png").exists() for i in picked)
    for i in picked:
        img = images[i]
        fdir = set_dir / img["frame_dir"]
        depth = read_png(fdir / "depth.png").astype(np.float32) / 1000
        sensor = read_png(fdir / "sensor_depth.png").astype(np.float32) / 1000
        hha = read_png(fdir / "hha.png")
        valid = depth[depth > 0]
        lo, hi = np.percentile(valid, [1, 99]) if valid.size else (0, 1)
        anns = by_image.get(img["id"], [])
        boxed = draw_boxes(
            hha,
            [a["bbox"] for a in anns],
            [names[a["category_id"]] for a in anns],
            [CATEGORY_COLORS[a["category_id"] - 1] for a in anns],
        )
        row = []
        if has_rgb:
            rgb_path = fdir / "rgb.png"
            row.append(titled(read_png(rgb_path) if rgb_path.exists() else np.zeros_like(hha), "rgb"))
        row += [
            titled(colorize_depth(depth, lo, hi), f"{img['frame_dir'].split('/')[-1]}: clean depth"),
            titled(colorize_depth(sensor, lo, hi), "sensor depth"),
            titled(hha, "HHA"),
            titled(boxed, f"{len(anns)} boxes"),
        ]
        tiles += row
    write_png(out, grid(tiles, columns=5 if has_rgb else 4))
    return len(picked)
