"""What every importer shares: the batch report, safe ids, MATLAB file access and error helpers."""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ...camera import Intrinsics
from ...classes import DETECTION_CLASSES, NYU40_CLASSES, canonical_name
from ...errors import InputError
from ...imageio import atomic_write_text, safe_name

REPORT_NAME = "import_report.json"


@dataclass
class ImportReport:
    """What a batch import converted and what it skipped (and why).

    Attributes
    ----------
    importer : str
        ``"sunrgbd"``, ``"nyud2"`` or ``"nyucad"``.
    source : str
        The file or folder that was read.
    out : str
        The output folder.
    converted : list of dict
        One entry per converted item: ``{"id", "source", "path", ...}``.
    skipped : list of dict
        One entry per item that could not be converted: ``{"source", "reason"}``.
    notes : dict
        Counters and remarks (for example class names that fell back to ``otherprop``).
    """

    importer: str
    source: str
    out: str
    converted: list[dict] = field(default_factory=list)
    skipped: list[dict] = field(default_factory=list)
    notes: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """True when nothing was skipped."""
        return not self.skipped

    def skip(self, source: str, reason: str) -> None:
        self.skipped.append({"source": str(source), "reason": str(reason)})

    def count(self, key: str, name: str) -> None:
        """Count one occurrence of ``name`` under ``notes[key]``."""
        bucket = self.notes.setdefault(key, {})
        bucket[name] = bucket.get(name, 0) + 1

    def to_dict(self) -> dict:
        return {
            "importer": self.importer,
            "source": self.source,
            "out": self.out,
            "converted": self.converted,
            "skipped": self.skipped,
            "notes": self.notes,
        }

    def summary(self) -> str:
        """A human-readable summary: counts, then every skipped item with its reason."""
        lines = [
            f"{self.importer}: converted {len(self.converted)}, skipped {len(self.skipped)} "
            f"(from {self.source} into {self.out})"
        ]
        for key, value in sorted(self.notes.items()):
            if isinstance(value, dict):
                items = ", ".join(f"{k} x{v}" for k, v in sorted(value.items()))
                lines.append(f"  {key}: {items}")
            else:
                lines.append(f"  {key}: {value}")
        for s in self.skipped:
            lines.append(f"  skipped {s['source']}: {s['reason']}")
        return "\n".join(lines)

    def write(self, out_dir: str | os.PathLike) -> Path:
        """Write ``import_report.json`` into ``out_dir`` (atomically)."""
        path = Path(out_dir) / REPORT_NAME
        atomic_write_text(path, json.dumps(self.to_dict(), indent=1, allow_nan=False) + "\n")
        return path


_CATEGORY_OF_NAME = {c.replace("-", " "): c for c in DETECTION_CLASSES}


def detection_category_894(name: str) -> str | None:
    """The paper's category of an NYUD2 894-list name (exact name match, as detectionTasks.m), or None."""
    return _CATEGORY_OF_NAME.get(str(name).strip().lower().replace("_", " "))


def class_from_894(name: str, nyu894: dict[str, int] | None) -> str | None:
    """synthrgbd class of a raw name through the NYUD2 894 -> 40 mapping (``read_class_mapping``):
    the detection category for the 19 names, else the NYU-40 class name; None if the name is not listed."""
    cat = detection_category_894(name)
    if cat is not None:
        return cat
    if nyu894:
        key = str(name).strip().lower().replace("_", " ")
        if key in nyu894:
            return NYU40_CLASSES[nyu894[key] - 1]
    return None


def exact_class(name: str) -> str | None:
    """``synthrgbd.classes.canonical_name`` of a raw name, except that a detection category is only
    accepted under its own name: the aliases there (``stool`` -> chair, ``coffee table`` -> table) would
    put objects into categories that the NYUD2 894 -> 40 mapping and the paper do not."""
    canon = canonical_name(name)
    if canon in DETECTION_CLASSES and canon.replace("-", " ") != str(name).strip().lower().replace("_", " "):
        return None
    return canon


def safe_id(text: str) -> str:
    """A file-name-safe id (:func:`synthrgbd.imageio.safe_name`); never empty."""
    return safe_name(text, "scene")


def progress(items: Iterable, total: int | None, desc: str, enabled: bool) -> Iterator:
    """``items`` wrapped in a tqdm bar on stderr when ``enabled``."""
    if not enabled:
        yield from items
        return
    from tqdm import tqdm

    yield from tqdm(items, total=total, desc=desc, unit="item", file=sys.stderr, leave=False)


def fail(file: str | os.PathLike | None, field_: str, expected: str) -> InputError:
    """An :class:`InputError` whose message names the file, the field and what was expected."""
    where = "<input>" if file is None else str(file)
    return InputError(f"{where}: {field_}: {expected}")


def item_error(item: str, exc: Exception) -> InputError:
    """An error met while converting one item of a batch, as an :class:`InputError` for the report.
    Errors that are not :class:`InputError` (a degenerate polygon, an unreadable HDF5 chunk) name
    their type."""
    if isinstance(exc, InputError):
        return exc
    return InputError(f"{item}: {type(exc).__name__}: {exc}")


# --- helpers shared by the SUN RGB-D and NYUCAD importers -------------------------------------------

FALLBACK_CLASS = "otherprop"  # the class of a name no table maps


def intrinsics_from_K(K: np.ndarray, width: int, height: int, file=None, where: str = "K") -> Intrinsics:
    """synthrgbd intrinsics (0-based) from a SUN RGB-D ``K`` (MATLAB, 1-based pixel centres)."""
    K = np.asarray(K, dtype=np.float64)
    if (
        K.shape != (3, 3)
        or abs(K[0, 1]) > 1e-6
        or np.abs(K[1, 0]) + np.abs(K[2, :2]).sum() > 1e-9
        or abs(K[2, 2] - 1.0) > 1e-9
        or K[0, 0] <= 0
        or K[1, 1] <= 0
    ):
        raise fail(
            file,
            where,
            f"expected a pinhole matrix [[fx,0,cx],[0,fy,cy],[0,0,1]] with fx, fy > 0, "
            f"got {np.round(K, 4).tolist()}",
        )
    return Intrinsics(
        float(K[0, 0]), float(K[1, 1]), float(K[0, 2]) - 1.0, float(K[1, 2]) - 1.0, int(width), int(height)
    )


def ccw_polygon(poly: np.ndarray) -> np.ndarray:
    """The polygon (N, 2) in counter-clockwise order (reversed when its signed area is negative)."""
    poly = np.asarray(poly, dtype=np.float64)
    x, y = poly[:, 0], poly[:, 1]
    area = 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    return poly[::-1].copy() if area < 0 else poly.copy()


def convex_hull_2d(points: np.ndarray) -> np.ndarray:
    """The 2-D convex hull of ``points`` (N, 2), counter-clockwise (scipy)."""
    from scipy.spatial import ConvexHull

    pts = np.asarray(points, dtype=np.float64)
    return pts[ConvexHull(pts).vertices]  # counter-clockwise in 2D


def class_of(name: str, nyu894: dict[str, int] | None) -> tuple[str, bool]:
    """The synthrgbd class of an NYUD2 894-list name (through ``nyu894``) or of a synthrgbd class
    name, with True; ``(FALLBACK_CLASS, False)`` when neither applies."""
    via = class_from_894(name, nyu894)
    if via is not None:
        return via, True
    canon = exact_class(name)
    return (canon, True) if canon is not None else (FALLBACK_CLASS, False)


def convert_each(items: Iterable, key, convert) -> Iterator[tuple[str, Any]]:
    """``(key(item), convert(item))`` for each item, or ``(key, InputError)`` where converting it
    fails: one bad item never stops a batch."""
    for item in items:
        name = key(item)
        try:
            yield name, convert(item)
        except (ValueError, OSError) as exc:  # InputError is a ValueError
            yield name, item_error(name, exc)


def save_scenes(results: Iterable, total: int | None, out: Path, report: ImportReport,
                show_progress: bool) -> ImportReport:
    """Save each ``(source, Scene)`` of ``results`` as ``out/<scene_id>.json`` (an InputError in place
    of the scene is a skipped item), then write the batch report into ``out``."""
    from ..io import save_scene

    out.mkdir(parents=True, exist_ok=True)
    for item, result in progress(results, total, report.importer, show_progress):
        if isinstance(result, InputError):
            report.skip(item, str(result))
            continue
        path = save_scene(result, out / f"{result.id}.json")
        report.converted.append(
            {"id": result.id, "source": item, "path": str(path), "objects": len(result.objects)}
        )
    report.write(out)
    return report
