"""HHA, the geocentric depth encoding (Gupta et al., ECCV 2014), exact to the authors' MATLAB code.

Modules: :mod:`.encode` (the encoder: :func:`encode_hha`, :func:`encode_disparity`,
:func:`geocentric`, :func:`matlab_intrinsics`), :mod:`.floorfit` (the floor-plane refinement behind
``estimator="floor"``), :mod:`.kernels` (its compiled numba passes) and :mod:`.rounding` (MATLAB's
``uint8`` rounding, shared by both). See docs/hha.md.
"""

from . import encode as _encode
from .encode import *  # noqa: F403 - the encoder's public names are the package's
from .floorfit import FloorPlane, fit_floor

__all__ = [*_encode.__all__, "FloorPlane", "fit_floor"]
