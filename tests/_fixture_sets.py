"""Test fixture: small RGB-D sets in the synthrgbd layout, rendered from rooms built in code.

Each room holds a bed, a table and one or two chairs (cuboids) at random places; cameras stand
near the walls at Kinect heights looking into the room. Frames are rendered with the raycast
renderer at a reduced size and written exactly as the layout in docs/training.md says. HHA comes
from :func:`synthrgbd.hha.encode_hha` when that module imports, from a simple stand-in otherwise.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from synthrgbd.annotate import write_set_index
from synthrgbd.camera import Camera, Intrinsics, look_at
from synthrgbd.classes import coco_category_id
from synthrgbd.renderers import make_renderer
from synthrgbd.scene import Cuboid, Room, Scene, SceneObject, yaw_matrix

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


def _stand_in_hha(depth, K: Intrinsics, camera: Camera, normals) -> np.ndarray:
    valid = depth > 0
    z_cm = np.maximum(depth * 100.0, 100.0)
    disp = 31000.0 / z_cm
    height = camera.world_points(depth)[..., 2] * 100.0
    angle = np.degrees(np.arccos(np.clip(normals @ camera.gravity_in_camera(), -1, 1))) + 38.0
    out = np.stack([disp, height, angle], -1)
    out = np.clip(np.round(out), 0, 255).astype(np.uint8)
    out[~valid] = 0
    return out


def _encoders():
    try:
        from synthrgbd.hha import encode_disparity, encode_hha
    except Exception:  # the HHA module is someone else's work in progress
        return None, None
    return encode_hha, encode_disparity


def _write_png(path: Path, img: np.ndarray) -> None:
    if img.ndim == 3:
        img = img[..., ::-1]  # the layout stores RGB; cv2 writes BGR
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img))
    assert ok
    path.write_bytes(buf.tobytes())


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
    from pycocotools import mask as mask_utils

    root = Path(root)
    (root / "frames").mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    K = Intrinsics().scaled(*size)
    renderer = make_renderer("raycast")
    encode_hha, encode_disparity = _encoders()
    images, anns, manifest_frames = [], [], []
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
            fdir = root / "frames" / name
            fdir.mkdir()
            depth = fr.depth
            sensor = np.round(depth * 200) / 200  # a crude quantisation stand-in for a sensor model
            if encode_hha is not None:
                hha = encode_hha(depth, K, gravity=cam.gravity_in_camera(), camera_height=float(eye[2]))
                disp = encode_disparity(depth, K)
            else:
                hha = _stand_in_hha(depth, K, cam, fr.normals)
                disp = np.repeat(hha[..., :1], 3, axis=2)
            _write_png(fdir / "depth.png", np.round(depth * 1000).astype(np.uint16))
            _write_png(fdir / "sensor_depth.png", np.round(sensor * 1000).astype(np.uint16))
            _write_png(fdir / "hha.png", hha)
            _write_png(fdir / "disparity.png", disp)
            _write_png(fdir / "instance.png", fr.instance.astype(np.uint16))
            _write_png(fdir / "class.png", fr.class_id.astype(np.uint16))
            if rgb:
                palette = np.random.default_rng(99).integers(40, 255, (41, 3))
                shade = 0.4 + 0.6 * np.abs(fr.normals[..., 2:3])
                _write_png(fdir / "rgb.png", np.clip(palette[fr.class_id] * shade, 0, 255).astype(np.uint8))
            iid = len(images) + 1
            images.append(
                {
                    "id": iid,
                    "file_name": f"frames/{name}/hha.png",
                    "width": size[0],
                    "height": size[1],
                    "frame_dir": f"frames/{name}",
                    "scene_id": scene.id,
                    "view_index": v,
                    "split": split,
                }
            )
            for info in fr.instances:
                cid = coco_category_id(info.class_name) if info.kind == "object" else None
                if cid is None:
                    continue
                m = fr.instance == info.instance_id
                area = int(m.sum())
                if area < min_area:
                    continue
                ys, xs = np.nonzero(m)
                rle = mask_utils.encode(np.asfortranarray(m.astype(np.uint8)))
                rle["counts"] = rle["counts"].decode("ascii")
                anns.append(
                    {
                        "id": len(anns) + 1,
                        "image_id": iid,
                        "category_id": cid,
                        "bbox": [
                            int(xs.min()),
                            int(ys.min()),
                            int(xs.max() - xs.min() + 1),
                            int(ys.max() - ys.min() + 1),
                        ],
                        "area": area,
                        "iscrowd": 0,
                        "segmentation": rle,
                        "instance_id": info.instance_id,
                        "truncated": bool(
                            xs.min() == 0
                            or ys.min() == 0
                            or xs.max() == size[0] - 1
                            or ys.max() == size[1] - 1
                        ),
                    }
                )
            meta = {
                "frame": name,
                "scene_id": scene.id,
                "view_index": v,
                "K": K.K.tolist(),
                "pose": cam.pose.tolist(),
                "sensor": {"name": "fixture-quantise-5mm"},
                "instances": [i.to_dict() for i in fr.instances],
                "split": split,
            }
            (fdir / "frame.json").write_text(json.dumps(meta))
            manifest_frames.append({"frame": name, "split": split})
    write_set_index(
        root,
        kind=kind,
        description="synthrgbd test fixture",
        images=images,
        annotations=anns,
        manifest={"config": {"seed": seed, "size": list(size)}, "frames": manifest_frames},
    )
    return root
