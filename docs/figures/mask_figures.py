"""Make docs/figures/masks.png: random-forest instance masks on held-out shipped scenes.

    .venv/bin/python docs/figures/mask_figures.py

Generates a small set from the shipped scenes in a temporary folder (320x240, 12 views each),
trains the mask forest on the frames of five rooms and shows, for frames of the other two
(bathroom, kitchen), the ground-truth masks, the forest's masks for the ground-truth boxes and the
filled boxes, with the mean mask IoU of each. Writes the PNG beside this script, atomically.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
TEST_ROOMS = ("bathroom", "kitchen")


def _overlay(hha: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """The HHA image darkened, each mask in its own colour."""
    out = hha.astype(np.float64) * 0.35
    colours = plt.get_cmap("tab10")(np.arange(len(masks)) % 10)[:, :3] * 255
    for m, c in zip(masks, colours, strict=True):
        out[m] = 0.3 * out[m] + 0.7 * c
    return out.astype(np.uint8)


def _iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a & b).sum((1, 2)) / np.maximum((a | b).sum((1, 2)), 1)


def main() -> int:
    sys.path.insert(0, str(REPO))
    from synthrgbd.sets import RGBDSet
    from synthrgbd.generate import GenerateConfig, generate
    from synthrgbd.training.masks import MaskConfig, fit_mask_forest

    scenes = sorted((REPO / "scenes").glob("*.json"))
    with tempfile.TemporaryDirectory() as tmp:
        generate(scenes, Path(tmp) / "set", GenerateConfig(ratio=12, seed=3, size=(320, 240)), progress=False)
        frames = list(RGBDSet(Path(tmp) / "set"))
        train = [f for f in frames if f.scene_id not in TEST_ROOMS]
        test = [f for f in frames if f.scene_id in TEST_ROOMS and len(f.boxes) >= 3]
        model = fit_mask_forest(train, MaskConfig(n_estimators=20))
        shown = test[:: max(1, len(test) // 4)][:4]
        fig, axes = plt.subplots(len(shown), 3, figsize=(10.5, 2.75 * len(shown)))
        for row, f in zip(np.atleast_2d(axes), shown, strict=True):
            hha, gt = f.hha(), f.masks()
            pred = model.predict(f, f.boxes, f.labels)
            boxes = np.zeros_like(gt)
            for k, (x1, y1, x2, y2) in enumerate(np.round(f.boxes).astype(int)):
                boxes[k, y1:y2, x1:x2] = True
            panels = (("ground truth", gt), ("forest, from the true boxes", pred), ("filled boxes", boxes))
            for ax, (title, masks) in zip(row, panels, strict=True):
                ax.imshow(_overlay(hha, masks))
                iou = "" if masks is gt else f": mean IoU {_iou(masks, gt).mean():.2f}"
                ax.set_title(f"{f.name} {title}{iou}", fontsize=8)
                ax.set_axis_off()
    fig.suptitle(f"random-forest instance masks; trained on {len(train)} frames of 5 other shipped rooms "
                 "(grid 50, 20 trees)", fontsize=9)
    fig.tight_layout()
    out = HERE / "masks.png"
    tmp_png = out.with_name(f".{out.name}.tmp{os.getpid()}.png")
    fig.savefig(tmp_png, dpi=80)
    os.replace(tmp_png, out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
