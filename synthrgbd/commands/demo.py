"""``synthrgbd demo``: the main job on the shipped scenes, end to end (what `make demo` runs)."""

from __future__ import annotations

import argparse

from ._options import add_progress, add_seed, add_workers, deprecated, positive_int, progress_enabled

NAME = "demo"
HELP = "render every shipped scene from its own camera, generate a 2x set from them and write previews"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenes", default="scenes", help="folder of scene files")
    p.add_argument("--out", default="demo_out", help="output folder")
    p.add_argument("--views", type=positive_int, default=2, metavar="N", help="views per scene")
    deprecated(p, "--ratio", "--views", dest="views", type=positive_int)
    add_workers(p, default=2)
    add_seed(p, what="the set")
    add_progress(p)


def run(args: argparse.Namespace) -> int:
    import sys
    from pathlib import Path

    from ..annotate import annotate
    from ..errors import InputError
    from ..generate import GenerateConfig, expand_scene_args, generate
    from ..imageio import write_png
    from ..preview import set_preview
    from ..renderers import make_renderer
    from ..scene import load_scene
    from ..viz import frame_preview

    paths = expand_scene_args([args.scenes])
    if not paths:
        raise InputError(f"{args.scenes}: no scene files (*.json) found")
    out = Path(args.out)
    renderer = make_renderer("raycast")
    for path in paths:
        try:
            scene = load_scene(path)
        except InputError as exc:  # as generate does: a bad scene is reported and skipped
            print(f"bad scene {path}: {exc} (skipped)", file=sys.stderr)
            continue
        for k, cam in enumerate(scene.cameras[:1]):
            frame = renderer.render(scene, cam)
            anns = annotate(frame)
            target = out / "renders" / f"{scene.id}.png"
            target.parent.mkdir(parents=True, exist_ok=True)
            write_png(target, frame_preview(frame, anns))
            print(f"render {scene.id} camera {k}: {len(anns)} detection instances -> {target}")
    summary = generate(
        paths, out / "set", GenerateConfig(ratio=args.views, seed=args.seed), workers=args.workers,
        progress=progress_enabled(args),
    )
    for line in summary.lines():
        print(line)
    n = set_preview(out / "set", out / "set" / "preview.png", n_frames=6)
    print(f"preview of {n} frames -> {out / 'set' / 'preview.png'}")
    if not summary.ok:
        print("some scenes were bad (see above)", file=sys.stderr)
    return 0 if summary.ok else 1
