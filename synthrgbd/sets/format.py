"""The names of the on-disk set format (docs/set-format.md): format tag, kinds, splits, frame files."""

from __future__ import annotations

FORMAT = "synthrgbd.set/1"  # manifest.json's "format"; bump the number on an incompatible change
KINDS = ("synthetic", "real")
SPLITS = ("train", "val", "test")

#: image kind -> file name inside a frame folder (``rgb`` and ``sensor_depth_filled`` are optional; the
#: others are always written)
IMAGE_FILES = {
    "depth": "depth.png",
    "sensor_depth": "sensor_depth.png",
    "hha": "hha.png",
    "disparity": "disparity.png",
    "instance": "instance.png",
    "class": "class.png",
    "rgb": "rgb.png",
    "sensor_depth_filled": "sensor_depth_filled.png",  # generate --depth-fill (issue 17)
}
REQUIRED_IMAGES = ("depth", "sensor_depth", "hha", "disparity", "instance", "class")
FRAME_JSON = "frame.json"
MANIFEST = "manifest.json"
ANNOTATIONS = "annotations.json"
FRAMES_DIR = "frames"
FAILED_SUFFIX = ".failed.json"  # frames/<name>.failed.json: a view that could not be made, and why
