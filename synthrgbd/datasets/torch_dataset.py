"""A torch ``Dataset`` over frames of one or more sets (torch is imported only here)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..errors import InputError
from ..sets import IMAGE_FILES, FrameRecord


class RGBDTorchDataset:
    """Frames as torchvision-detection style ``(inputs, target)`` pairs.

    Parameters
    ----------
    frames : sequence of FrameRecord
        For example ``RGBDSet(d).split("train")`` or the output of :func:`mix_frames`.
    inputs : sequence of str
        Which images to load, keys of :data:`IMAGE_FILES` (default depth and HHA).
    masks : bool
        Decode the instance masks into ``target["masks"]``.

    Notes
    -----
    ``inputs["depth"]`` is float32 (1, H, W) metres (0 = missing); uint8 images come back as
    uint8 (3, H, W) tensors in RGB channel order (HHA: disparity, height, angle). ``target`` holds
    ``boxes`` (N, 4) float32 ``(x1, y1, x2, y2)`` (end exclusive), ``labels`` (N,) int64 COCO
    category ids, ``iscrowd`` (N,) bool, ``image_id`` and, with ``masks``, ``masks`` (N, H, W) uint8.
    """

    def __init__(
        self, frames: Sequence[FrameRecord], inputs: Sequence[str] = ("depth", "hha"), masks: bool = True
    ) -> None:
        import torch  # noqa: F401  (fail here, not in a worker, when torch is absent)

        bad = [k for k in inputs if k not in IMAGE_FILES]
        if bad:
            raise InputError(f"unknown input(s) {bad}: expected among {', '.join(IMAGE_FILES)}")
        self.frames = list(frames)
        self.inputs = tuple(inputs)
        self.masks = masks

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, index: int):
        import torch

        f = self.frames[index]
        inputs = {}
        for kind in self.inputs:
            img = f.image(kind)
            if img.ndim == 2:
                t = torch.from_numpy(np.ascontiguousarray(img))[None]
            else:
                t = torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))
            inputs[kind] = t
        target = {
            "boxes": torch.from_numpy(f.boxes.astype(np.float32)).reshape(-1, 4),
            "labels": torch.from_numpy(f.labels.astype(np.int64)),
            "iscrowd": torch.from_numpy(f.crowd.astype(bool)),
            "image_id": f.image_id,
            "frame": f.key,
        }
        if self.masks:
            target["masks"] = torch.from_numpy(f.masks().astype(np.uint8))
        return inputs, target


def collate(batch):
    """Keep images and targets as lists (frames of different sizes batch together)."""
    return tuple(zip(*batch, strict=True))
