"""Make docs/figures/hha_channels.png: the depth and the three HHA channels of the oracle frame.

    .venv/bin/python docs/figures/hha_figures.py

Reads ../shared/data (the NYUD2 frame the authors' MATLAB HHA was published for); writes the PNG
beside this script, atomically.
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
    out = HERE / "hha_channels.png"
    tmp = out.with_name(f".{out.name}.tmp{os.getpid()}.png")
    fig.savefig(tmp, dpi=80)
    os.replace(tmp, out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
