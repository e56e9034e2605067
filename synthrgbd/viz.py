"""Pictures a person looks at: colour-mapped depth, label overlays with boxes and names, contact sheets."""

from __future__ import annotations

import cv2
import numpy as np

from .classes import DETECTION_CLASSES


def colorize_depth(depth: np.ndarray, vmin: float | None = None, vmax: float | None = None) -> np.ndarray:
    """(H, W) metres -> (H, W, 3) uint8 RGB with the turbo colour map; missing pixels black."""
    d = np.nan_to_num(np.asarray(depth, dtype=np.float32))
    valid = d > 0
    if vmin is None or vmax is None:
        vals = d[valid]
        lo, hi = (float(np.percentile(vals, 1)), float(np.percentile(vals, 99))) if vals.size else (0.0, 1.0)
        vmin = lo if vmin is None else vmin
        vmax = hi if vmax is None else vmax
    scaled = np.clip((d - vmin) / max(vmax - vmin, 1e-6), 0, 1)
    rgb = cv2.applyColorMap((scaled * 255).astype(np.uint8), cv2.COLORMAP_TURBO)[..., ::-1]
    rgb[~valid] = 0
    return np.ascontiguousarray(rgb)


def label_colors(n: int, seed: int = 7) -> np.ndarray:
    """(n, 3) uint8 distinct-ish colours, fixed for a seed."""
    rng = np.random.default_rng(seed)
    hsv = np.stack(
        [
            rng.permutation(np.linspace(0, 179, n, endpoint=False)).astype(np.uint8),
            np.full(n, 200, np.uint8),
            np.full(n, 230, np.uint8),
        ],
        axis=-1,
    )[None]
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0]


CATEGORY_COLORS = label_colors(len(DETECTION_CLASSES))


def normals_image(normals: np.ndarray) -> np.ndarray:
    """Camera-frame unit normals -> uint8 RGB ((n + 1) / 2), black where zero."""
    n = np.asarray(normals, dtype=np.float32)
    img = ((n + 1.0) * 127.5).clip(0, 255).astype(np.uint8)
    img[np.abs(n).sum(axis=-1) == 0] = 0
    return img


def draw_boxes(image: np.ndarray, boxes, names, colors=None) -> np.ndarray:
    """Draw ``[x, y, w, h]`` boxes with their names on a copy of an RGB image."""
    out = np.ascontiguousarray(image.copy())
    for k, (box, name) in enumerate(zip(boxes, names, strict=True)):
        x, y, w, h = (int(round(v)) for v in box)
        color = tuple(int(c) for c in (colors[k] if colors is not None else (255, 255, 0)))
        cv2.rectangle(out, (x, y), (x + w - 1, y + h - 1), color, 2)
        (tw, th), _ = cv2.getTextSize(name, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)
        ty = max(y, th + 4)
        cv2.rectangle(out, (x, ty - th - 4), (x + tw + 4, ty), color, -1)
        cv2.putText(out, name, (x + 2, ty - 3), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return out


def category_overlay(base_rgb: np.ndarray, instance: np.ndarray, annotations) -> np.ndarray:
    """Tint each annotated instance with its category colour and draw its box and name."""
    out = base_rgb.astype(np.float32)
    colors = []
    for ann in annotations:
        c = CATEGORY_COLORS[ann.category_id - 1].astype(np.float32)
        m = instance == ann.instance_id
        out[m] = 0.45 * out[m] + 0.55 * c
        colors.append(c)
    out = out.clip(0, 255).astype(np.uint8)
    return draw_boxes(out, [a.bbox for a in annotations], [a.category for a in annotations], colors)


def titled(image: np.ndarray, title: str) -> np.ndarray:
    """The image with a title bar above it."""
    bar = np.full((24, image.shape[1], 3), 255, np.uint8)
    cv2.putText(bar, title, (6, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    img = image if image.ndim == 3 else np.repeat(image[..., None], 3, axis=2)
    return np.concatenate([bar, img], axis=0)


def grid(tiles: list[np.ndarray], columns: int) -> np.ndarray:
    """Tile equally-sized RGB images into a sheet, row-major, white padding."""
    if not tiles:
        raise ValueError("grid needs at least one tile")
    h = max(t.shape[0] for t in tiles)
    w = max(t.shape[1] for t in tiles)
    rows = (len(tiles) + columns - 1) // columns
    sheet = np.full((rows * h, columns * w, 3), 255, np.uint8)
    for k, t in enumerate(tiles):
        r, c = divmod(k, columns)
        sheet[r * h : r * h + t.shape[0], c * w : c * w + t.shape[1]] = t
    return sheet


NYU40_COLORS = label_colors(41, seed=3)


def class_map_image(class_id: np.ndarray) -> np.ndarray:
    """NYU-40 class map -> RGB, one fixed colour per class, black for 0."""
    img = NYU40_COLORS[np.clip(class_id, 0, 40)]
    img[class_id == 0] = 0
    return img


def frame_preview(frame, annotations) -> np.ndarray:
    """The sheet ``synthrgbd render`` writes: depth, classes with boxes and names, normals [and RGB]."""
    tiles = [
        titled(colorize_depth(frame.depth), f"depth (m), {frame.renderer}"),
        titled(
            category_overlay(class_map_image(frame.class_id), frame.instance, annotations),
            f"classes, {len(annotations)} detection instances",
        ),
        titled(normals_image(frame.normals), "normals (camera frame)"),
    ]
    if frame.rgb is not None:
        tiles.insert(0, titled(frame.rgb, "rgb"))
    return grid(tiles, columns=2 if len(tiles) == 4 else 3)
