"""Small-matrix arithmetic whose bits do not depend on the CPU.

numpy picks kernels at run time by CPU: ``np.sin``/``np.cos``/``np.exp`` of float64 go to SVML on
AVX-512 and to the C library elsewhere (results differ in the last bit), ``@``/``np.dot``/
``np.linalg.norm`` go to OpenBLAS, whose kernels (Haswell, SkylakeX, Zen, Nehalem, ...) differ in
summation order and in the use of fused multiply-add, and ``np.einsum`` fuses multiply-adds on
CPUs with FMA. Values that end up in files (the shipped scenes, camera poses) or steer a random
search (the placement tests of :func:`synthrgbd.scene.rooms.random_room`) are computed with the
functions here instead:

* trigonometry: Python's :mod:`math` (the C library's ``sin``/``cos``/``atan2``, one scalar at a
  time: no numpy dispatch);
* products and sums: numpy's elementwise ``*`` and ``+`` (each an IEEE-754 operation, correctly
  rounded on every CPU, never fused), accumulated in a fixed order, ``sqrt`` (correctly rounded).

They are meant for the few-element products of geometry (3x3 rotations, a few hundred points), not
for images. ``docs/reproducibility.md`` says what this buys and what it does not.
"""

from __future__ import annotations

import math

import numpy as np


def rot_z(yaw_deg: float) -> np.ndarray:
    """(3, 3) rotation by ``yaw_deg`` degrees about +z (libm trigonometry)."""
    a = math.radians(float(yaw_deg))
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def matmul(a, b) -> np.ndarray:
    """``a @ b`` for small float64 operands, summed over k in order 0, 1, ... (no BLAS, no FMA).

    Parameters
    ----------
    a : (..., n, k) or (k,) array
    b : (..., k, m) or (k,) array

    Returns
    -------
    ndarray
        What ``np.matmul(a, b)`` returns (shapes broadcast the same way), float64.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a2 = a[None, :] if a.ndim == 1 else a
    b2 = b[:, None] if b.ndim == 1 else b
    k = a2.shape[-1]
    if b2.shape[-2] != k:
        raise ValueError(f"matmul: shapes {a.shape} and {b.shape} do not align")
    out = a2[..., :, 0:1] * b2[..., 0:1, :]
    for i in range(1, k):
        out = out + a2[..., :, i : i + 1] * b2[..., i : i + 1, :]
    if a.ndim == 1:
        out = out[..., 0, :]
    if b.ndim == 1:
        out = out[..., 0]
    return out


def dot_last(a, b) -> np.ndarray:
    """Sum over the last axis of ``a * b``, in index order (broadcasting as ``a * b``)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    n = np.broadcast_shapes(a.shape, b.shape)[-1]
    a = np.broadcast_to(a, a.shape[:-1] + (n,)) if a.shape[-1] == 1 else a
    b = np.broadcast_to(b, b.shape[:-1] + (n,)) if b.shape[-1] == 1 else b
    out = a[..., 0] * b[..., 0]
    for i in range(1, n):
        out = out + a[..., i] * b[..., i]
    return out


def norm_last(a) -> np.ndarray:
    """Euclidean norm over the last axis (squares summed in index order, then ``sqrt``)."""
    return np.sqrt(dot_last(a, a))


def transform_points(points, T) -> np.ndarray:
    """(N, 3) points mapped by a 4x4 transform: ``points @ T[:3, :3].T + T[:3, 3]``."""
    T = np.asarray(T, dtype=np.float64)
    return matmul(points, T[:3, :3].T) + T[:3, 3]


__all__ = ["dot_last", "matmul", "norm_last", "rot_z", "transform_points"]
