"""Readers for RGB-D sets on disk (generated augmentation sets and real sets share one layout),
split selection, real:synthetic ratio mixing and a torch ``Dataset``.

Importing this package does not import torch; :class:`RGBDTorchDataset` does when it is built.
"""

from .reader import FORMAT, IMAGE_FILES, SPLITS, FrameRecord, RGBDSet, mix_frames, read_png


def __getattr__(name):
    if name in ("RGBDTorchDataset", "collate"):
        from . import torch_dataset

        return getattr(torch_dataset, name)
    raise AttributeError(name)


__all__ = [
    "FORMAT",
    "IMAGE_FILES",
    "SPLITS",
    "FrameRecord",
    "RGBDSet",
    "RGBDTorchDataset",
    "collate",
    "mix_frames",
    "read_png",
]
