"""Test fixture: small RGB-D sets in the synthrgbd layout, rendered from rooms built in code.

Each room holds a bed, a table and one or two chairs (cuboids) at random places; cameras stand
near the walls at Kinect heights looking into the room. Frames are rendered with the raycast
renderer at a reduced size and written through :mod:`synthrgbd.sets` (docs/set-format.md), as
generated and imported sets are. HHA comes from :func:`synthrgbd.hha.encode_hha` with the known pose.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from synthrgbd.annotate import annotate_instances
from synthrgbd.camera import Camera, Intrinsics, look_at
from synthrgbd.hha import encode_disparity, encode_hha
from synthrgbd.imageio import depth_to_mm, encode_png
from synthrgbd.renderers import make_renderer
from synthrgbd.scene import Cuboid, Room, Scene, SceneObject, yaw_matrix
from synthrgbd.sets import annotation_records, frame_files, frame_record, write_frame, write_index

SIZES = {"bed": (2.0, 1.5, 0.6), "table": (1.2, 0.8, 0.75), "chair": (0.5, 0.5, 0.95)}


def _random_scene(rng: np.random.Generator, sid: str) -> Scene:
    w, d = rng.uniform(4.5, 6.0), rng.uniform(4.0, 5.0)
    room = Room(np.array([[0, 0], [w, 0], [w, d], [0, d]], float), 2.6)
    classes = ["bed", "table", "chair"] + (["chair"] if rng.random() < 0.5 else [])
    objects, placed = [], []
    for k, cls in enumerate(classes):
        sx, sy, sz = SIZES[cls]
        r = 0.5 * np.hypot(sx, sy)
        for _ in range(200):
            c = np.array(
                [rng.uniform(1.0 + r * 0.5, w - 1.0 - r * 0.5), rng.uniform(1.0 + r * 0.5, d - 1.0 - r * 0.5)]
            )
            if all(np.linalg.norm(c - pc) > r + pr + 0.1 for pc, pr in placed):
                break
        placed.append((c, r))
        yaw = float(rng.uniform(0, 180))
        objects.append(
            SceneObject(
                f"{cls}{k}",
                cls,
                Cuboid(np.array([c[0], c[1], sz / 2]), np.array([sx, sy, sz]), yaw_matrix(yaw), yaw),
            )
        )
    return Scene(sid, room, objects)


def write_fixture_set(
    root: Path,
    n_scenes: int = 4,
    views: int = 3,
    seed: int = 0,
    size=(160, 120),
    kind: str = "synthetic",
    splits: dict[str, str] | None = None,
    split_of_scene=None,
    min_area: int = 40,
    rgb: bool = False,
) -> Path:
    """Render and write a set; returns ``root``.

    ``split_of_scene(k) -> str`` chooses each scene's split (default: all train). With ``rgb`` an
    ``rgb.png`` is written too: a colour per NYU-40 class, shaded by the surface normal (the raycast
    renderer has no colour; this stands in for a colour renderer).
    """
    root = Path(root)
    rng = np.random.default_rng(seed)
    K = Intrinsics().scaled(*size)
    renderer = make_renderer("raycast")
    written = []
    for s in range(n_scenes):
        scene = _random_scene(rng, f"{kind}{seed}_{s}")
        w, d = scene.room.floor[2]
        split = split_of_scene(s) if split_of_scene else "train"
        for v in range(views):
            ang = rng.uniform(0, 2 * np.pi)
            eye = np.array(
                [w / 2 + 0.42 * w * np.cos(ang), d / 2 + 0.42 * d * np.sin(ang), rng.uniform(1.1, 1.6)]
            )
            target = np.array([w / 2 + rng.uniform(-0.5, 0.5), d / 2 + rng.uniform(-0.5, 0.5), 0.3])
            cam = Camera(K, look_at(eye, target))
            fr = renderer.render(scene, cam)
            name = f"{scene.id}_{v:03d}"
            depth = fr.depth
            sensor = np.round(depth * 200) / 200  # a crude quantisation stand-in for a sensor model
            images = {
                "depth.png": encode_png(depth_to_mm(depth)),
                "sensor_depth.png": encode_png(depth_to_mm(sensor)),
                "hha.png": encode_png(
                    encode_hha(depth, K, gravity=cam.gravity_in_camera(), camera_height=float(eye[2]))
                ),
                "disparity.png": encode_png(encode_disparity(depth, K)),
                "instance.png": encode_png(fr.instance.astype(np.uint16)),
                "class.png": encode_png(fr.class_id.astype(np.uint16)),
            }
            if rgb:
                palette = np.random.default_rng(99).integers(40, 255, (41, 3))
                shade = 0.4 + 0.6 * np.abs(fr.normals[..., 2:3])
                images["rgb.png"] = encode_png(
                    np.clip(palette[fr.class_id] * shade, 0, 255).astype(np.uint8)
                )
            meta = {
                "frame": name,
                "scene_id": scene.id,
                "view_index": v,
                "split": split,
                "width": size[0],
                "height": size[1],
                "K": K.K.tolist(),
                "pose": cam.pose.tolist(),
                "renderer": fr.renderer,
                "sensor": {"name": "fixture-quantise-5mm", "params": {"step_m": 0.005}},
                "instances": [i.to_dict() for i in fr.instances],
                "annotations": annotation_records(
                    annotate_instances(fr.instance, fr.instances, min_area=min_area)
                ),
            }
            write_frame(root / "frames", name, frame_files(images, meta))
            written.append((frame_record(images, meta), None))
    write_index(
        root,
        kind=kind,
        description="synthrgbd test fixture",
        frames=written,
        config={"seed": seed, "size": list(size)},
        seed=seed,
    )
    return root
