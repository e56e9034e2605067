"""Make a 2x augmentation set from two shipped scenes, check it against the set format and read it.

    python examples/make_2x_set.py [OUT_DIR]
"""

import sys
from pathlib import Path

import synthrgbd as s

REPO = Path(__file__).resolve().parents[1]


def main(out: Path):
    scenes = [REPO / "scenes" / "bedroom.json", REPO / "scenes" / "office.json"]  # files, folders or globs
    summary = s.generate_set(scenes, out / "2x", views=2, seed=0, size=(160, 120), sensor="gupta2014")
    print("\n".join(summary.lines()))
    s.validate_set(out / "2x")  # raises InputError naming every file and field that breaks docs/set-format.md
    ds = s.open_set(out / "2x")
    for f in ds:
        print(f"{f.name}: {f.split}, {len(f.boxes)} boxes, sensor depth {f.sensor_depth().shape}")
    return ds


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "examples_out"))
