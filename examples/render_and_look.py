"""Render a shipped scene, put a Kinect v1 model on its depth, encode HHA and write one PNG to look at.

    python examples/render_and_look.py [OUT_DIR]
"""

import sys
from pathlib import Path

import numpy as np

import synthrgbd as s

REPO = Path(__file__).resolve().parents[1]


def main(out: Path) -> Path:
    scene = s.load_scene(REPO / "scenes" / "bedroom.json")
    camera = scene.cameras[0]
    frame = s.render(scene, camera)  # z-depth (m), instance and class maps, normals
    sensor = s.get_sensor("gupta2014")
    noisy = sensor.apply(frame.depth, rng=np.random.default_rng(0), camera=camera.intrinsics)
    hha = s.encode_hha(noisy, camera.intrinsics, gravity=camera.gravity_in_camera(),
                       camera_height=float(camera.pose[2, 3]))

    from synthrgbd.annotate import annotate
    from synthrgbd.imageio import write_png
    from synthrgbd.viz import colorize_depth, frame_preview, grid, titled

    anns = annotate(frame)
    bottom = grid([titled(colorize_depth(noisy), "gupta2014 sensor depth"), titled(hha, "HHA")], columns=2)
    preview = frame_preview(frame, anns)
    pad = np.full((bottom.shape[0], preview.shape[1] - bottom.shape[1], 3), 255, np.uint8)
    sheet = np.concatenate([preview, np.concatenate([bottom, pad], axis=1)], axis=0)
    out.mkdir(parents=True, exist_ok=True)
    write_png(out / "look.png", sheet)
    valid = float((noisy > 0).mean())
    print(f"{scene.id}: {len(anns)} detection instances, {valid:.0%} of pixels with sensor "
          f"depth -> {out / 'look.png'}")
    return out / "look.png"


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "examples_out"))
