"""HHA, the geocentric depth encoding (Gupta et al., ECCV 2014), exact to the authors' MATLAB code.

Modules: :mod:`.encode` (the encoder: :func:`encode_hha`, :func:`encode_disparity`,
:func:`geocentric`, :func:`matlab_intrinsics`), :mod:`.floorfit` (the floor-plane refinement behind
``estimator="floor"``), :mod:`.kernels` (its compiled numba passes) and :mod:`.rounding` (MATLAB's
``uint8`` rounding, shared by both). See docs/hha.md.
"""

from .encode import (
    ANGLE_OFFSET,
    DEFAULT_FLOOR_DROP_CM,
    DISPARITY_CONSTANT,
    ESTIMATORS,
    FLOOR_DROP_THRESHOLD_CM,
    MIN_DEPTH_CM,
    NYU_MATLAB,
    encode_disparity,
    encode_hha,
    geocentric,
    matlab_intrinsics,
    tune_malloc,
)
from .floorfit import FloorPlane, fit_floor

__all__ = [
    "ANGLE_OFFSET",
    "DEFAULT_FLOOR_DROP_CM",
    "DISPARITY_CONSTANT",
    "ESTIMATORS",
    "FLOOR_DROP_THRESHOLD_CM",
    "MIN_DEPTH_CM",
    "NYU_MATLAB",
    "FloorPlane",
    "encode_disparity",
    "encode_hha",
    "fit_floor",
    "geocentric",
    "matlab_intrinsics",
    "tune_malloc",
]
