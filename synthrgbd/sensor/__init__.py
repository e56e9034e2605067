"""Depth-sensor models (Kinect v1), composable and seeded.

``get_model(name, **overrides)`` returns a :class:`SensorModel`;
``model.apply(depth, rng=..., camera=..., normals=None)`` maps clean float32 depth (metres, 0 = missing)
to simulated sensor depth. ``list_presets()`` gives every preset with its full parameter set. See
docs/sensor.md for the formulas, constants and their sources.
"""

from .kinect import (
    BASELINE_M,
    FOCAL_BASELINE,
    NYU_DEPTH_PARAM1,
    NYU_DEPTH_PARAM2,
    SUBPIXEL_STEPS,
    depth_to_disparity,
    depth_to_raw,
    disparity_to_depth,
    lattice_levels,
    quantize_depth,
    raw_to_depth,
)
from .presets import SensorModel, describe, get_model, list_components, list_presets, model_from_dict

__all__ = [
    "BASELINE_M", "FOCAL_BASELINE", "NYU_DEPTH_PARAM1", "NYU_DEPTH_PARAM2", "SUBPIXEL_STEPS", "SensorModel",
    "depth_to_disparity", "depth_to_raw", "describe", "disparity_to_depth", "get_model", "lattice_levels",
    "list_components", "list_presets", "model_from_dict", "quantize_depth", "raw_to_depth",
]
