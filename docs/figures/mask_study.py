"""Instance masks on held-out shipped rooms: superpixel forest against grid forest and baselines.

    .venv/bin/python docs/figures/mask_study.py --set SET [--variants grid,sp,...] [--out JSON]

SET is a set generated from the shipped scenes, e.g.
``synthrgbd generate scenes/*.json --views 24 --size 320x240 --seed 3 --out SET`` (7 rooms x 24
views). Every variant is trained on the frames of the five rooms that are not ``bathroom`` or
``kitchen`` and compared (:func:`synthrgbd.training.mask_compare.compare_masks`, the same code as
``synthrgbd masks compare``) on the frames of those two rooms, with two kinds of detections: the
ground-truth boxes (score 1) and the boxes jittered once (IoU >= 0.5, scored by their IoU).
Results go to a JSON file (merged with what it already holds, so variants can be run apart) and
the tables to stdout. Superpixels are cached under ``<SET>/../spcache``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
TEST_ROOMS = ("bathroom", "kitchen")


def variants():
    from synthrgbd.training.masks import DEFAULT_FEATURES, MaskConfig
    from synthrgbd.training.superpixels import SuperpixelConfig

    sp = DEFAULT_FEATURES["superpixels"]
    return {
        "grid": MaskConfig(method="grid"),
        "grid_percat": MaskConfig(method="grid", per_category=True),
        "sp": MaskConfig(method="superpixels"),
        "sp_shared": MaskConfig(method="superpixels", per_category=False),
        "sp_nosmooth": MaskConfig(method="superpixels", smoothing=0.0),
        "sp_score": MaskConfig(method="superpixels", smoothing=0.0, features=(*sp, "score")),
        "sp_cells2": MaskConfig(method="superpixels", smoothing=0.0, sp_cells=2),
        "sp_slic": MaskConfig(
            method="superpixels", smoothing=0.0, superpixel=SuperpixelConfig(algorithm="slic")
        ),
    }


def main(argv=None) -> int:
    sys.path.insert(0, str(REPO))
    from synthrgbd.sets import RGBDSet
    from synthrgbd.training.mask_compare import compare_masks, detections_from_gt
    from synthrgbd.training.masks import fit_mask_forest

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--set", required=True)
    ap.add_argument("--variants", default="grid,sp")
    ap.add_argument("--out", default=str(HERE / "mask_study.json"))
    args = ap.parse_args(argv)
    s = RGBDSet(args.set)
    train = [f for f in s.frames if f.scene_id not in TEST_ROOMS]
    test = [f for f in s.frames if f.scene_id in TEST_ROOMS]
    cache = Path(args.set).resolve().parent / "spcache"
    out = Path(args.out)
    results = json.loads(out.read_text()) if out.is_file() else {}
    results["setup"] = {
        "set": str(args.set),
        "train_rooms": sorted({f.scene_id for f in train}),
        "test_rooms": list(TEST_ROOMS),
        "train_frames": len(train),
        "test_frames": len(test),
        "cpu": _cpu(),
    }
    all_variants = variants()
    dets = {kind: detections_from_gt(test, kind, seed=11) for kind in ("gt", "jitter")}
    for name in args.variants.split(","):
        cfg = all_variants[name]
        t0 = time.perf_counter()
        model = fit_mask_forest(train, cfg, cache_dir=cache)
        fit_s = time.perf_counter() - t0
        entry = {"config": cfg.to_dict(), "fit_seconds": fit_s, "stats": model.stats}
        model.save(Path(args.set).resolve().parent / f"mask_{name}.npz")
        for kind, d in dets.items():
            cmp = compare_masks(s.coco, test, d, {name: model})
            entry[kind] = cmp.to_dict()
            print(f"\n## {name}, detections: {kind} (fit {fit_s:.0f} s)\n")
            print(cmp.to_markdown())
        results[name] = entry
        tmp = out.with_name(f".{out.name}.tmp{os.getpid()}")
        tmp.write_text(json.dumps(results, indent=1) + "\n")
        os.replace(tmp, out)
    return 0


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip() + f", {os.cpu_count()} cores visible"
    except OSError:
        pass
    return "unknown"


if __name__ == "__main__":
    sys.exit(main())
