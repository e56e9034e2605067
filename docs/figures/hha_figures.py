"""Make the HHA figures of docs/hha.md, beside this script (atomic writes):

* hha_channels.png: the depth and the three HHA channels of the oracle frame (reads ../shared/data,
  the NYUD2 frame the authors' MATLAB HHA was published for);
* hha_estimators.png: floor heights on a rendered bathroom view, with the authors' gravity and floor
  estimate and with estimator="floor", against the truth.

    .venv/bin/python docs/figures/hha_figures.py
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
DEPTH = REPO.parent / "shared" / "data" / "real_depth" / "nyu_labeled_depth2hha" / "0.png"
ORACLE = REPO.parent / "shared" / "data" / "reference_hha" / "matlab_hha.png"


def main() -> int:
    if not DEPTH.exists():
        print(f"needs {DEPTH}", file=sys.stderr)
        return 2
    sys.path.insert(0, str(REPO))
    from synthrgbd.hha import NYU_MATLAB, encode_hha, geocentric

    depth = cv2.imread(str(DEPTH), cv2.IMREAD_UNCHANGED).astype(np.float64) / 10000.0
    hha = encode_hha(depth, NYU_MATLAB)
    geo = geocentric(depth, NYU_MATLAB)
    same = ""
    if ORACLE.exists():
        ref = cv2.cvtColor(cv2.imread(str(ORACLE)), cv2.COLOR_BGR2RGB)
        n_same = int((hha == ref).all(axis=2).sum())
        same = f"; identical to the authors' MATLAB image in {n_same} / {ref.shape[0] * ref.shape[1]} pixels"

    fig, axes = plt.subplots(2, 3, figsize=(13, 6.6))
    panels = [
        (depth, "depth (m)", "viridis", None),
        (hha, "HHA as RGB", None, None),
        (geo.normals * 0.5 + 0.5, "7x7 normals (MATLAB orientation), as RGB", None, None),
        (hha[..., 0], "R: disparity 31000 / max(Z_cm, 100)", "gray", (0, 255)),
        (hha[..., 1], "G: height above the floor (cm)", "gray", (0, 255)),
        (hha[..., 2], "B: angle with gravity + 38 (deg)", "gray", (0, 255)),
    ]
    for ax, (img, title, cmap, lim) in zip(axes.ravel(), panels, strict=True):
        if img.ndim == 3 and img.dtype != np.uint8:
            img = np.clip(np.nan_to_num(img), 0, 1)
        shown = ax.imshow(img, cmap=cmap, vmin=None if lim is None else lim[0],
                          vmax=None if lim is None else lim[1])
        ax.set_title(title, fontsize=10)
        ax.set_axis_off()
        if img.ndim == 2:
            fig.colorbar(shown, ax=ax, fraction=0.035, pad=0.02)
    g = geo.gravity
    fig.suptitle(f"NYUD2 labeled frame (the oracle): up = ({g[0]:.3f}, {g[1]:.3f}, {g[2]:.3f}) in the camera "
                 f"frame, floor {geo.floor_offset:.2f} m below the camera{same}", fontsize=10)
    fig.tight_layout()
    _save(fig, HERE / "hha_channels.png")
    estimator_figure()
    return 0


def _save(fig, out: Path) -> None:
    tmp = out.with_name(f".{out.name}.tmp{os.getpid()}.png")
    fig.savefig(tmp, dpi=80)
    os.replace(tmp, out)
    print(f"wrote {out}")


def estimator_figure() -> None:
    """Bathroom camera 0 at pitch -15, roll 15: where the authors' estimator is 1.9 degrees off."""
    from synthrgbd.camera import Camera, pose_from_angles
    from synthrgbd.classes import FLOOR
    from synthrgbd.hha import encode_hha, geocentric
    from synthrgbd.renderers import make_renderer
    from synthrgbd.scene import load_scene

    scene = load_scene(REPO / "scenes" / "bathroom.json")
    cam0 = scene.cameras[0]
    fwd = cam0.pose[:3, 2]
    yaw = float(np.degrees(np.arctan2(fwd[1], fwd[0])))
    cam = Camera(cam0.intrinsics, pose_from_angles(cam0.position, yaw, -15.0, 15.0))
    frame = make_renderer("raycast").render(scene, cam)
    floor = frame.class_id == FLOOR
    up = cam.gravity_in_camera()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for ax, est in zip(axes[:2], ("gupta2014", "floor"), strict=True):
        g = geocentric(frame.depth, cam.intrinsics, estimator=est)
        err = np.degrees(np.arccos(np.clip(g.gravity @ up, -1, 1)))
        h = np.where(floor, g.height * 100.0, np.nan)
        cmap = plt.get_cmap("coolwarm").copy()
        cmap.set_bad("0.35")  # not floor
        shown = ax.imshow(np.ma.masked_invalid(h), cmap=cmap, vmin=-10, vmax=10)
        ax.set_title(f'estimator="{est}": gravity off by {err:.3f} deg\nfloor height (cm), max |h| '
                     f"{np.nanmax(np.abs(h)):.2f} cm", fontsize=10)
        ax.set_axis_off()
        fig.colorbar(shown, ax=ax, fraction=0.035, pad=0.02)
    g = encode_hha(frame.depth, cam.intrinsics, estimator="floor")[..., 1]
    shown = axes[2].imshow(g, cmap="gray", vmin=0, vmax=255)
    axes[2].set_title('G channel with estimator="floor" (cm above the floor)', fontsize=10)
    axes[2].set_axis_off()
    fig.colorbar(shown, ax=axes[2], fraction=0.035, pad=0.02)
    fig.suptitle("scenes/bathroom.json, camera 0's position and heading at pitch -15, roll 15 (raycast "
                 "render); first two panels: floor pixels, the rest dark grey", fontsize=10)
    fig.tight_layout()
    _save(fig, HERE / "hha_estimators.png")


if __name__ == "__main__":
    sys.exit(main())
