"""Make docs/figures/sensor_presets.png and sensor_tuning.png, and print the gupta2014 tuning table.

    .venv/bin/python docs/figures/make_sensor_figures.py [--no-tuning] [--out docs/figures]

* sensor_presets.png: every preset applied to one view of a shipped scene (scenes/living_room.json,
  or a scene built in code when the shipped scenes are absent), with the clean depth and the
  per-pixel difference.
* sensor_tuning.png + the printed table: the trimmed RMS of the disparity's second difference at lags
  1-8 px (synthrgbd.sensor.stats) on the real Kinect v1 frames of ../shared/data/real_depth (NYU raw,
  7-Scenes) against gupta2014 on rendered views, over a grid of (noise_factor, noise_sigma_px).
  This is how the gupta2014 defaults were chosen (docs/sensor.md).
"""

from __future__ import annotations

import argparse
import glob
import os
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from synthrgbd.camera import Camera, Intrinsics, pose_from_angles  # noqa: E402
from synthrgbd.renderers import make_renderer  # noqa: E402
from synthrgbd.scene import Cuboid, Room, Scene, SceneObject, load_scene, yaw_matrix  # noqa: E402
from synthrgbd.sensor import get_model, list_presets, raw_to_depth, stats  # noqa: E402

REAL = REPO.parent / "shared" / "data" / "real_depth"
LAGS = (1, 2, 3, 4, 6, 8)
FACTORS = (0.5, 0.3, 0.25, 0.2, 1 / 6, 0.125, 1 / 16)
SIGMAS = (0.06, 0.08, 0.1, 0.12, 0.14, 0.16, 0.2)


def boxes_scene(seed: int = 1) -> Scene:
    """A room with eight boxes (used where the shipped scenes are absent)."""
    rng = np.random.default_rng(seed)
    objs = []
    for i in range(8):
        size = rng.uniform(0.3, 1.2, 3)
        centre = np.array([rng.uniform(1, 5), rng.uniform(0.8, 3.6), size[2] / 2])
        objs.append(SceneObject(f"o{i}", "box", Cuboid(centre, size, yaw_matrix(rng.uniform(0, 90)), 0.0)))
    return Scene("boxes", Room(np.array([[0, 0], [6, 0], [6, 4.5], [0, 4.5]], float), 2.8), objs)


def rendered_views() -> list:
    """Frames for tuning: every camera of every shipped scene, else five views of the boxes room."""
    r = make_renderer("raycast")
    paths = sorted(glob.glob(str(REPO / "scenes" / "*.json")))
    frames = []
    for p in paths:
        scene = load_scene(p)
        frames += [r.render(scene, cam) for cam in scene.cameras]
    if frames:
        return frames
    scene = boxes_scene()
    poses = [([0.3, 0.4, 1.3], a) for a in (20, 35, 50)] + [([5.6, 4.0, 1.3], a) for a in (200, 225)]
    return [r.render(scene, Camera(Intrinsics(), pose_from_angles(p, a, -12, 0))) for p, a in poses]


def real_curves() -> dict[str, np.ndarray]:
    """The statistic on the raw (unregistered) real Kinect v1 frames, in 1/8-px steps."""
    out = {}
    raw = np.fromfile(REAL / "open3d_testdata" / "NYU_depth.pgm", dtype="<u2", offset=17).reshape(480, 640)
    out["NYU raw"] = stats.second_difference_rms(stats.disparity_steps(raw_to_depth(raw)), LAGS)
    curves = []
    for f in sorted(glob.glob(str(REAL / "7scenes_redkitchen_tsdf_fusion" / "*.depth.png"))):
        z = cv2.imread(f, cv2.IMREAD_UNCHANGED) / 1000.0
        # this sensor's own lattice constant 8fb, from its level spacing (2.89 mm/m^2 -> 346 px*m)
        p1 = 1000.0 / stats.level_spacing(z, (0.5, 2.5))["per_z1z2_mm_per_m2"]
        curves.append(stats.second_difference_rms(stats.disparity_steps(z, p1), LAGS))
    out["7-Scenes (10 frames)"] = np.mean(curves, axis=0)
    return out


def model_curve(model, frames) -> np.ndarray:
    curves = []
    for i, f in enumerate(frames):
        out = model.apply(f.depth, rng=np.random.default_rng(i), camera=f.camera.intrinsics,
                          normals=f.normals)
        curves.append(stats.second_difference_rms(stats.disparity_steps(out), LAGS))
    return np.mean(curves, axis=0)


def tune(frames, out_dir: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    real = real_curves()
    target = np.mean(list(real.values()), axis=0)
    print("real frames, trimmed RMS of the second difference (1/8-px steps) at lags", LAGS)
    for k, v in real.items():
        print(f"  {k:22s} {np.round(v, 3)}")
    print(f"  {'target (mean)':22s} {np.round(target, 3)}")
    clean = model_curve(get_model("clean"), frames)
    print(f"  {'clean renders':22s} {np.round(clean, 3)}   ({len(frames)} views)")
    grid = []
    for factor in FACTORS:
        for sigma in SIGMAS:
            c = model_curve(get_model("gupta2014", noise_sigma_px=sigma, noise_factor=factor), frames)
            grid.append((float(np.sqrt(np.mean(np.log(c / target) ** 2))), factor, sigma, c))
    grid.sort(key=lambda g: g[0])
    print("gupta2014 grid, best first: rms log error, noise_factor, noise_sigma_px, curve")
    for err, factor, sigma, c in grid[:10]:
        print(f"  {err:.3f}  {factor:.4f}  {sigma:.2f}  {np.round(c, 3)}")
    defaults = get_model("gupta2014").params()
    cur = model_curve(get_model("gupta2014"), frames)
    kin = model_curve(get_model("kinect_v1"), frames)
    han = model_curve(get_model("handa2014"), frames)
    print(f"defaults gupta2014 ({defaults['noise_factor']}, {defaults['noise_sigma_px']}): "
          f"{np.round(cur, 3)} rms log error {np.sqrt(np.mean(np.log(cur / target) ** 2)):.3f}")
    print(f"kinect_v1: {np.round(kin, 3)} rms log error {np.sqrt(np.mean(np.log(kin / target) ** 2)):.3f}")
    print(f"handa2014: {np.round(han, 3)} rms log error {np.sqrt(np.mean(np.log(han / target) ** 2)):.3f}")
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=110)
    for k, v in real.items():
        ax.plot(LAGS, v, "o-", lw=2, label=f"real: {k}")
    ax.plot(LAGS, cur, "s--", label=f"gupta2014 (factor {defaults['noise_factor']:g}, "
                                    f"sigma {defaults['noise_sigma_px']:g} px)")
    ax.plot(LAGS, kin, "^--", label="kinect_v1")
    ax.plot(LAGS, han, "v--", label="handa2014")
    ax.plot(LAGS, clean, "k:", label="clean renders (scene curvature only)")
    ax.set_xlabel("lag h (px)")
    ax.set_ylabel("trimmed RMS of d(x+h) - 2d(x) + d(x-h)  (1/8-px steps)")
    ax.set_title("Disparity roughness: real Kinect v1 vs sensor models")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_png(fig, out_dir / "sensor_tuning.png")
    plt.close(fig)


def save_png(fig, path: Path) -> None:
    fd, tmp = tempfile.mkstemp(suffix=".png", dir=path.parent)
    os.close(fd)
    fig.savefig(tmp)
    os.chmod(tmp, 0o644)  # mkstemp makes it private; a repository file is world-readable
    os.replace(tmp, path)


def presets_figure(out_dir: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = REPO / "scenes" / "living_room.json"
    if path.exists():
        scene = load_scene(path)
        camera = scene.cameras[0]
        title = f"scenes/{path.name}, camera {scene.camera_names[0]}"
    else:
        scene = boxes_scene()
        camera = Camera(Intrinsics(), pose_from_angles([0.3, 0.4, 1.3], 35, -12, 0))
        title = "a room with boxes (built in code)"
    frame = make_renderer("raycast").render(scene, camera)
    names = list(list_presets())
    fig, axes = plt.subplots(len(names), 3, figsize=(11.5, 2.55 * len(names)), dpi=72,
                             gridspec_kw=dict(width_ratios=[4, 3, 4]))
    valid = frame.depth > 0
    vmin, vmax = np.percentile(frame.depth[valid], [1, 99])
    # a zoom on the region with the most depth edges, so that steps, holes and shadows show
    edges = np.abs(np.diff(frame.depth, axis=1)) > 0.1
    counts = cv2.boxFilter(edges.astype(np.float32), -1, (120, 90), normalize=False)
    cy, cx = np.unravel_index(np.argmax(counts[45:-45, 60:-60]), counts[45:-45, 60:-60].shape)
    y0, x0 = int(cy), int(cx)
    crop = (slice(y0, y0 + 90), slice(x0, x0 + 120))
    zmin, zmax = np.percentile(frame.depth[crop][frame.depth[crop] > 0], [2, 98])
    cmap = plt.get_cmap("turbo").copy()
    cmap.set_bad("black")
    dmap = plt.get_cmap("RdBu_r").copy()
    dmap.set_bad("black")
    for row, name in enumerate(names):
        out = get_model(name).apply(frame.depth, rng=np.random.default_rng(0), camera=frame.camera.intrinsics,
                                    normals=frame.normals)
        miss = (out == 0) & valid
        shown = np.where(out > 0, out, np.nan)
        diff = np.where(out > 0, out - frame.depth, np.nan) * 1000
        axes[row, 0].imshow(shown, cmap=cmap, vmin=vmin, vmax=vmax)
        axes[row, 0].add_patch(plt.Rectangle((x0, y0), 120, 90, fill=False, ec="white", lw=1))
        axes[row, 0].set_title(f"{name}: depth (missing {100 * miss.mean():.1f}%, black)", fontsize=9)
        axes[row, 1].imshow(shown[crop], cmap=cmap, vmin=zmin, vmax=zmax, interpolation="nearest")
        axes[row, 1].set_title(f"zoom, {zmin:.2f}-{zmax:.2f} m", fontsize=9)
        im = axes[row, 2].imshow(diff, cmap=dmap, vmin=-40, vmax=40)
        axes[row, 2].set_title(f"{name}: sensor - clean (mm)", fontsize=9)
        for a in axes[row]:
            a.set_xticks([])
            a.set_yticks([])
    fig.subplots_adjust(left=0.01, right=0.92, top=0.95, bottom=0.01, wspace=0.04, hspace=0.18)
    cax = fig.add_axes([0.93, 0.3, 0.012, 0.4])
    fig.colorbar(im, cax=cax, label="sensor - clean (mm)")
    fig.suptitle(f"Sensor presets on {title}; depth colour range {vmin:.1f}-{vmax:.1f} m", fontsize=10)
    save_png(fig, out_dir / "sensor_presets.png")
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(REPO / "docs" / "figures"), help="output folder")
    ap.add_argument("--no-tuning", action="store_true", help="skip the tuning table and figure")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    presets_figure(out)
    if not args.no_tuning:
        if not REAL.exists():
            print(f"skipping the tuning: needs {REAL}")
        else:
            tune(rendered_views(), out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
