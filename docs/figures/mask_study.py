"""Instance masks on held-out procedural rooms with mesh furniture, cross-validated over rooms.

    .venv/bin/python docs/figures/mask_study.py [--work DIR] [--variants grid,sp,...] [--out JSON]

The set: ``synthrgbd rooms --n 54 --seed 100 --cuboid-fraction 0`` (54 procedural rooms, 616
objects, 562 of them meshes: ``random_room`` makes one object of a room a cuboid even then; the six
room kinds cycled, each room its own seed) rendered with ``synthrgbd generate WORK/rooms/scenes
--views 6 --size 320x240 --seed 3`` (324 frames), both made under ``--work`` when missing. The rooms
are split into 3 folds by blocks of six consecutive rooms (room ``i`` in fold ``(i // 6) % 3``:
every fold has 3 rooms of every kind). Every variant is trained 3 times, each time on the frames of
two folds' rooms, and every frame is segmented by the model that did not see its room; mean mask IoU
and region AP are computed once over the pooled detections of all folds
(:func:`synthrgbd.training.mask_compare.compare_masks`, the code of ``synthrgbd masks compare``,
with a per-image model), with two kinds of detections: the ground-truth boxes (score 1) and the
boxes jittered once (IoU >= 0.5, scored by their IoU). Per-fold mean IoUs give the spread. Fold 0's
models are kept as ``WORK/models/<variant>_fold0.npz``. Classes with at least ``--min-instances``
(40) instances are the ones the tables report. Results go to a JSON file (merged with what it holds,
so variants can be run apart) and the tables to stdout. Superpixels are cached under
``WORK/spcache``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
ROOMS = {"n": 54, "seed": 100, "cuboid_fraction": 0.0}
VIEWS, SIZE, GEN_SEED = 6, "320x240", 3
FOLDS = 3
KIND_BLOCK = 6  # rooms cycle the six kinds: a block of six consecutive rooms has one of each


def variants():
    from synthrgbd.training.masks import DEFAULT_FEATURES, MaskConfig
    from synthrgbd.training.superpixels import SuperpixelConfig

    sp = DEFAULT_FEATURES["superpixels"]
    no_edges = SuperpixelConfig(edge_weight=0.0)
    return {
        "grid": MaskConfig(method="grid"),
        "grid_percat": MaskConfig(method="grid", per_category=True),
        "sp": MaskConfig(method="superpixels"),
        # the default before round 3: category forests alone, an empty mask where no region reaches 0.5
        "sp_nomix": MaskConfig(method="superpixels", shared_weight=0.0, never_empty=False),
        # trained on boxes as loose as the jittered test boxes (IoU >= 0.5 instead of 0.7)
        "sp_jit5": MaskConfig(method="superpixels", jitter_iou=0.5),
        # the superpixels before the depth-edge channel (the default of the first round)
        "sp_noedge": MaskConfig(method="superpixels", superpixel=no_edges),
        "sp_edge1_2": MaskConfig(
            method="superpixels", superpixel=SuperpixelConfig(edge_weight=1.0, edge_step=0.02)
        ),
        "sp_shared": MaskConfig(method="superpixels", per_category=False),
        "sp_nosmooth": MaskConfig(method="superpixels", smoothing=0.0),
        "sp_score": MaskConfig(method="superpixels", smoothing=0.0, features=(*sp, "score")),
        "sp_cells2": MaskConfig(method="superpixels", sp_cells=2),
        "sp_slic": MaskConfig(method="superpixels", superpixel=SuperpixelConfig(algorithm="slic")),
    }


def make_set(work: Path) -> Path:
    """The study's rooms and set under ``work`` (made when missing; the commands resume)."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cli = [sys.executable, "-m", "synthrgbd.cli"]
    rooms, set_dir = work / "rooms", work / "set"
    if not (rooms / "rooms.json").is_file():
        subprocess.run(
            [*cli, "rooms", "--n", str(ROOMS["n"]), "--seed", str(ROOMS["seed"]),
             "--cuboid-fraction", str(ROOMS["cuboid_fraction"]), "--out", str(rooms)],
            check=True, env=env,
        )  # fmt: skip
    if not (set_dir / "annotations.json").is_file():
        subprocess.run(
            [*cli, "generate", str(rooms / "scenes"), "--views", str(VIEWS), "--size", SIZE,
             "--seed", str(GEN_SEED), "--out", str(set_dir), "--no-progress"],
            check=True, env=env,
        )  # fmt: skip
    return set_dir


def room_folds(work: Path) -> dict[str, int]:
    """Scene id -> fold, by blocks of one room of each kind."""
    from synthrgbd.scene.room_sets import check_disjoint, read_index

    idx = read_index(work / "rooms")
    fold = {r["id"]: (i // KIND_BLOCK) % FOLDS for i, r in enumerate(idx["rooms"])}
    # the folds' rooms come from disjoint seeds (each room has its own; say so from the index)
    check_disjoint(
        [(f"fold {k}", {"rooms": [r for r in idx["rooms"] if fold[r["id"]] == k]}) for k in range(FOLDS)]
    )
    return fold


def main(argv=None) -> int:
    sys.path.insert(0, str(REPO))
    from synthrgbd.hostinfo import cpu_model
    from synthrgbd.sets import RGBDSet
    from synthrgbd.training.mask_compare import compare_masks, detections_from_gt
    from synthrgbd.training.masks import fit_mask_forest

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", default="/tmp/synthrgbd_mask_study", help="rooms, set, cache and models")
    ap.add_argument("--variants", default="grid,sp")
    ap.add_argument("--min-instances", type=int, default=40, help="classes reported in the tables")
    ap.add_argument("--out", default=str(HERE / "mask_study.json"))
    ap.add_argument(
        "--table",
        default=None,
        metavar="M1,M2,...",
        help="only print the per-class tables of these methods (box, prior and variants) from --out",
    )
    args = ap.parse_args(argv)
    if args.table:
        results = json.loads(Path(args.out).read_text())
        for kind in ("gt", "jitter"):
            print(f"\n{kind}:\n")
            print(table(results, args.table.split(","), kind, args.min_instances))
        return 0
    work = Path(args.work).resolve()
    work.mkdir(parents=True, exist_ok=True)
    t_set = time.perf_counter()
    s = RGBDSet(make_set(work))
    fold_of_room = room_folds(work)
    fold = {int(f.image_id): fold_of_room[f.scene_id] for f in s.frames}
    cache = work / "spcache"
    out = Path(args.out)
    results = json.loads(out.read_text()) if out.is_file() else {}
    if results.get("setup", {}).get("design") != "rooms-cv":
        results = {}  # a file of the earlier single-split study: start afresh
    results["setup"] = {
        "design": "rooms-cv",
        "rooms": ROOMS,
        "views": VIEWS,
        "size": SIZE,
        "generate_seed": GEN_SEED,
        "folds": FOLDS,
        "frames": len(s.frames),
        "frames_per_fold": [sum(v == k for v in fold.values()) for k in range(FOLDS)],
        "min_instances": args.min_instances,
        "cpu": f"{cpu_model()}, {os.cpu_count()} cores visible",
        "set_seconds": time.perf_counter() - t_set,
    }
    all_variants = variants()
    dets = {kind: detections_from_gt(s.frames, kind, seed=11) for kind in ("gt", "jitter")}
    for name in args.variants.split(","):
        cfg = all_variants[name]
        t0, c0 = time.perf_counter(), time.process_time()
        per_image, fit = {}, []
        for k in range(FOLDS):
            train = [f for f in s.frames if fold[int(f.image_id)] != k]
            t1 = time.perf_counter()
            model = fit_mask_forest(train, cfg, cache_dir=cache)
            fit.append({"seconds": time.perf_counter() - t1, "stats": model.stats})
            per_image.update({iid: model for iid, kk in fold.items() if kk == k})
            if k == 0:  # for docs/figures/mask_figures.py --set WORK/set --sp-model ... (fold 0's rooms)
                model.save(work / "models" / f"{name}_fold0.npz")
            print(f"{name}: fold {k} fitted on {len(train)} frames in {fit[-1]['seconds']:.0f} s", flush=True)
        entry = {
            "config": cfg.to_dict(),
            "fit": fit,
            "fit_wall_seconds": time.perf_counter() - t0,
            "fit_cpu_seconds": time.process_time() - c0,
        }
        for kind, d in dets.items():
            cmp = compare_masks(s.coco, s.frames, d, {name: per_image})
            entry[kind] = cmp.to_dict()
            entry[kind]["fold_mean_iou"] = {
                m: [_mean([v for iid, _, v in cmp.detection_ious[m] if fold[iid] == k]) for k in range(FOLDS)]
                for m in cmp.methods
            }
            print(f"\n## {name}, detections: {kind}\n")
            print(cmp.to_markdown(min_gt=args.min_instances))
        results[name] = entry
        tmp = out.with_name(f".{out.name}.tmp{os.getpid()}")
        tmp.write_text(json.dumps(results, indent=1) + "\n")
        os.replace(tmp, out)
    return 0


def table(results: dict, methods: list[str], kind: str, min_instances: int) -> str:
    """Markdown: one row per class with >= ``min_instances`` instances (then the mean over all
    instances), one column per method: ``IoU / AP@0.5 / AP@0.7``. ``box`` and ``prior`` come from
    the first variant's comparison."""
    variants = [m for m in methods if m not in ("box", "prior")]
    first = results[variants[0]][kind]

    def cell(res: dict, m: str, c: str | None) -> str:
        if c is None:
            iou, ap = res["mean_iou"][m], res["mean_ap"][m]
            a5, a7 = ap["0.5"], ap["0.7"]
        else:
            d = res["classes"][c][m]
            iou, a5, a7 = d["iou"], d["ap@0.5"], d["ap@0.7"]
        f = lambda v, p: "n/a" if v is None else (f"{100 * v:.1f}" if p else f"{v:.3f}")  # noqa: E731
        return f"{f(iou, False)} / {f(a5, True)} / {f(a7, True)}"

    head = "| class | n | " + " | ".join(methods) + " |"
    rows = [head, "|---|---:|" + "---|" * len(methods)]
    n_gt = first["n_gt"]
    for c in sorted(n_gt):
        if n_gt[c] >= min_instances:
            cells = [cell(results[m if m in variants else variants[0]][kind], m, c) for m in methods]
            rows.append(f"| {c} | {n_gt[c]} | " + " | ".join(cells) + " |")
    cells = [cell(results[m if m in variants else variants[0]][kind], m, None) for m in methods]
    rows.append(f"| all classes (mean) | {sum(n_gt.values())} | " + " | ".join(cells) + " |")
    few = ", ".join(f"{c} {n}" for c, n in sorted(n_gt.items()) if n < min_instances)
    return "\n".join(rows) + f"\n\nfewer than {min_instances} instances (not in the rows): {few or 'none'}\n"


def _mean(v: list[float]) -> float | None:
    return float(sum(v) / len(v)) if v else None


if __name__ == "__main__":
    sys.exit(main())
