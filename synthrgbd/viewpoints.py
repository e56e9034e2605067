"""The old home of the viewpoint sampler, kept so that ``synthrgbd.viewpoints`` imports still work.

The one sampler, its clearance rules and its scoring policies live in
:mod:`synthrgbd.scene.viewpoints`."""

from __future__ import annotations

from .scene.viewpoints import (
    PlacementPolicy,
    ViewpointConfig,
    ViewpointSampler,
    VisibilityPolicy,
    _distance_to_edges,
    _footprint_distance,
    _point_in_polygon,
    object_boxes,
)

__all__ = [
    "PlacementPolicy", "ViewpointConfig", "ViewpointSampler", "VisibilityPolicy", "_distance_to_edges",
    "_footprint_distance", "_point_in_polygon", "object_boxes",
]
