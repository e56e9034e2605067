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


# --- MATLAB v5 files (scipy) -------------------------------------------------------------------


def load_mat_v5(path: str | os.PathLike, *, required: tuple[str, ...] = ()) -> dict:
    """Load a MATLAB v5/v7 file with ``scipy.io.loadmat(squeeze_me=True, struct_as_record=False)``.

    Raises
    ------
    InputError
        When the file is missing, not a MATLAB file, truncated, or lacks a ``required`` variable.
    """
    import scipy.io

    path = Path(path)
    if not path.is_file():
        raise fail(path, "$", "file not found")
    if is_hdf5(path):
        raise fail(path, "$", "this is a MATLAB v7.3 (HDF5) file; expected a MATLAB v5/v7 .mat file here")
    try:
        data = scipy.io.loadmat(str(path), squeeze_me=True, struct_as_record=False)
    except Exception as exc:  # scipy raises many types for corrupt files
        raise fail(path, "$", f"not a readable MATLAB .mat file ({type(exc).__name__}: {exc})") from None
    for name in required:
        if name not in data:
            have = sorted(k for k in data if not k.startswith("__"))
            raise fail(path, name, f"missing variable; the file holds {have}")
    return data


def is_hdf5(path: str | os.PathLike) -> bool:
    """True when the file starts like an HDF5 file (MATLAB v7.3 writes a 512-byte header first)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(1024)
    except OSError:
        return False
    sig = b"\x89HDF\r\n\x1a\n"
    return head[:8] == sig or head[512:520] == sig


def as_list(value: Any) -> list:
    """A squeezed MATLAB struct / cell array (or a single element) as a Python list."""
    if value is None:
        return []
    if isinstance(value, np.ndarray):
        if value.size == 0:
            return []
        if value.dtype == object:
            return list(value.ravel())
    return [value]


def mfield(struct: Any, name: str, file, where: str, *, required: bool = True, default: Any = None) -> Any:
    """Field ``name`` of a loadmat struct (a ``mat_struct``); raises :class:`InputError` when missing."""
    if hasattr(struct, "_fieldnames"):
        if name in struct._fieldnames:
            return getattr(struct, name)
    elif isinstance(struct, dict) and name in struct:
        return struct[name]
    elif not (hasattr(struct, "_fieldnames") or isinstance(struct, dict)):
        raise fail(file, where, f"expected a MATLAB struct, got {type(struct).__name__}")
    if required:
        have = list(
            getattr(struct, "_fieldnames", None) or (struct.keys() if isinstance(struct, dict) else [])
        )
        raise fail(file, f"{where}.{name}", f"missing field; the struct has {have}")
    return default


def mstring(value: Any, file, where: str) -> str:
    """A MATLAB char array as str."""
    if isinstance(value, str):
        return value
    if isinstance(value, np.ndarray) and value.dtype.kind in "US":
        return "".join(str(v) for v in value.ravel())
    if isinstance(value, np.ndarray) and value.size == 0:
        return ""
    raise fail(file, where, f"expected a string, got {type(value).__name__}")


def mnumeric(value: Any, file, where: str, shape: tuple | None = None) -> np.ndarray:
    """A finite float64 array (optionally of ``shape``; ``-1`` = any length along that axis)."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise fail(file, where, f"expected numbers, got {type(value).__name__}") from None
    if shape is not None:
        if arr.size == int(np.prod([s for s in shape if s != -1])) and -1 not in shape:
            arr = arr.reshape(shape)
        if arr.ndim != len(shape) or any(s != -1 and s != a for s, a in zip(shape, arr.shape, strict=True)):
            want = "x".join("N" if s == -1 else str(s) for s in shape)
            raise fail(file, where, f"expected an array of shape {want}, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise fail(file, where, "expected finite numbers, found NaN or infinity")
    return arr


# --- MATLAB v7.3 files (HDF5, h5py) -------------------------------------------------------------


def h5_string(f, obj, file, where: str) -> str:
    """Decode a MATLAB char array stored in HDF5 (uint16 code units) from a dataset or a reference."""
    import h5py

    ds = f[obj] if isinstance(obj, h5py.Reference) else obj
    if not isinstance(ds, h5py.Dataset):
        raise fail(file, where, f"expected a MATLAB char array, got {type(ds).__name__}")
    cls = ds.attrs.get("MATLAB_class", b"char")
    cls = cls.decode() if isinstance(cls, bytes) else str(cls)
    if cls != "char":
        raise fail(file, where, f"expected a MATLAB char array, got MATLAB class {cls!r}")
    if ds.attrs.get("MATLAB_empty", 0):
        return ""
    codes = np.asarray(ds[()]).T.ravel()  # MATLAB stores a 1xN char array as HDF5 (N, 1)
    return "".join(chr(int(c)) for c in codes)


def h5_cell_strings(f, name: str, file) -> list[str]:
    """A MATLAB cell array of strings (a dataset of object references) as a list."""
    import h5py

    if name not in f:
        raise fail(
            file, name, f"missing variable; the file holds {sorted(k for k in f if not k.startswith('#'))}"
        )
    ds = f[name]
    if not isinstance(ds, h5py.Dataset) or ds.dtype != h5py.ref_dtype:
        raise fail(file, name, "expected a cell array of strings (object references)")
    refs = np.asarray(ds[()]).T.ravel()  # column-major order, as MATLAB indexes it
    return [h5_string(f, r, file, f"{name}{{{i + 1}}}") for i, r in enumerate(refs)]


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


def read_class_mapping(path: str | os.PathLike) -> dict[str, int]:
    """894-name -> NYU-40 id from ``classMapping40.mat`` (``allClassName``, ``mapClass``)."""
    data = load_mat_v5(path, required=("allClassName", "mapClass"))
    names = [
        mstring(n, path, f"allClassName{{{i + 1}}}") for i, n in enumerate(np.ravel(data["allClassName"]))
    ]
    ids = mnumeric(data["mapClass"], path, "mapClass").ravel()
    if len(names) != ids.size:
        raise fail(
            path, "mapClass", f"expected one id per name in allClassName ({len(names)}), got {ids.size}"
        )
    if ((ids < 1) | (ids > 40) | (ids != np.round(ids))).any():
        raise fail(path, "mapClass", "expected NYU-40 ids 1..40")
    return {n.strip().lower(): int(i) for n, i in zip(names, ids, strict=True)}
