"""(Re)generate the shipped example scenes, deterministically.

Usage: ``python scenes/make_scenes.py [OUT_DIR]`` (default: the folder of this script).

Each scene is :func:`synthrgbd.scene.rooms.random_room` of a fixed kind, with the first seed (from a
fixed start) whose every camera sees at least 3 instances of the 19 detection classes with at least
200 pixels each at 640x480 (raycast renderer) and that mixes cuboids and meshes. Mesh objects are
written as OBJ files under ``meshes/`` (``<scene id>__<object id>.obj``) by ``save_scene``. It prints
one row per scene of the table in scenes/README.md.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from synthrgbd.scene import Cuboid, MeshShape, save_scene
from synthrgbd.scene.rooms import random_room

# (file stem = scene id, room kind, object count (None: drawn), first seed tried, floor plan (None: drawn))
SCENES = [
    ("bedroom", "bedroom", 12, 100, None),
    ("living_room", "living_room", 14, 200, "L"),
    ("office", "office", 14, 300, None),
    ("kitchen", "kitchen", 12, 400, None),
    ("bathroom", "bathroom", 7, 500, None),
    ("classroom", "classroom", 20, 600, "L"),
    ("office_25", "office", 25, 700, "rect"),  # the 25-object room of the renderer benchmark
]
N_CAMERAS = 2
MIN_PIXELS = 200
MIN_INSTANCES = 3


def visible_detection_instances(frame) -> list[str]:
    """Object ids of detection-class instances with at least MIN_PIXELS pixels in a frame."""
    counts = np.bincount(frame.instance.ravel(), minlength=len(frame.instances) + 1)
    return [
        info.object_id
        for info in frame.instances
        if info.category is not None and counts[info.instance_id] >= MIN_PIXELS
    ]


def build(name: str, kind: str, n: int | None, seed0: int, shape: str | None, renderer):
    for seed in range(seed0, seed0 + 100):
        scene = random_room(seed, n, kind=kind, n_cameras=N_CAMERAS, scene_id=name, shape=shape)
        kinds = {type(o.shape) for o in scene.objects}
        if kinds != {Cuboid, MeshShape}:
            continue
        if all(
            len(visible_detection_instances(renderer.render(scene, cam))) >= MIN_INSTANCES
            for cam in scene.cameras
        ):
            return scene
    raise RuntimeError(f"no seed in {seed0}..{seed0 + 99} gives a {kind} that passes the visibility rule")


def main(argv: list[str]) -> int:
    from synthrgbd.renderers import make_renderer

    out = Path(argv[0]) if argv else Path(__file__).resolve().parent
    renderer = make_renderer("raycast")
    for name, kind, n, seed0, shape in SCENES:
        scene = build(name, kind, n, seed0, shape, renderer)
        for old in (out / "meshes").glob(f"{name}__*.obj"):
            old.unlink()
        save_scene(scene, out / f"{name}.json")
        # one row of the table in scenes/README.md
        size = scene.room.floor.max(axis=0) - scene.room.floor.min(axis=0)
        n_obj = len(scene.objects)
        n_mesh = sum(isinstance(o.shape, MeshShape) for o in scene.objects)
        seen = " / ".join(
            str(len(visible_detection_instances(renderer.render(scene, c)))) for c in scene.cameras
        )
        print(
            f"| `{name}.json` | {kind} | {scene.metadata['seed']} | {scene.metadata['shape']} | "
            f"{size[0]:.2f} x {size[1]:.2f} x "
            f"{scene.room.height:.2f} | {n_obj} ({n_mesh} / {n_obj - n_mesh}) | {seen} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
