"""MATLAB files as the importers read them: v5/v7 through scipy (structs, cell arrays, strings,
numeric arrays, each checked and named in errors), v7.3 (HDF5) through h5py, and NYUD2's
``classMapping40.mat``."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from ._common import fail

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


# --- NYUD2's class mapping (894 names -> NYU-40) ------------------------------------------------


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


def optional_class_mapping(path: str | os.PathLike | None) -> dict[str, int] | None:
    """:func:`read_class_mapping` of ``path``, or None without one."""
    return None if path is None else read_class_mapping(path)
