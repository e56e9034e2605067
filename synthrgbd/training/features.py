"""Window features from finetuned networks: pool5 / fc6 / fc7 after ReLU, one stream per input
mode, concatenated (RGB + HHA) and scaled so that their mean L2 norm is 20 (R-CNN's
``feat_norm_mean``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .windows import ImageStore, warp_windows

TARGET_NORM = 20.0


@dataclass
class Stream:
    """One finetuned network and how its windows are made."""

    mode: str
    net: object
    mean: np.ndarray
    input_size: int
    context: int
    input_scale: float
    store: ImageStore | None = None
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.store is None:
            self.store = ImageStore(self.mode, 512)


def stream_features(
    stream: Stream, frame, boxes: np.ndarray, layer: str = "fc6", batch: int = 128, device: str | None = None
) -> np.ndarray:
    """(N, D) float32 features of ``boxes`` in ``frame`` from one stream (dropout off)."""
    import torch

    device = device or stream.device
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    img = stream.store.get(frame)
    out = []
    stream.net.eval()
    for s in range(0, len(boxes), batch):
        x = warp_windows(img, boxes[s : s + batch], stream.input_size, stream.context, stream.mean)
        x *= stream.input_scale
        out.append(stream.net.extract(torch.from_numpy(x).to(device), layer).cpu().numpy())
    if not out:
        dim = stream.net.extract(
            torch.zeros(1, 3, stream.input_size, stream.input_size, device=device), layer
        ).shape[1]
        return np.zeros((0, dim), np.float32)
    return np.concatenate(out).astype(np.float32)


def frame_features(
    streams: Sequence[Stream],
    frame,
    boxes: np.ndarray,
    layer: str = "fc6",
    scale: float = 1.0,
    device: str | None = None,
) -> np.ndarray:
    """Features of every stream concatenated (in stream order) and multiplied by ``scale``."""
    if not streams:
        raise InputError("frame_features: no network stream")
    feats = [stream_features(s, frame, boxes, layer, device=device) for s in streams]
    return np.concatenate(feats, axis=1) * np.float32(scale)


def norm_scale(features: np.ndarray, target: float = TARGET_NORM) -> float:
    """The factor that makes the mean L2 norm of ``features`` rows equal ``target``."""
    norms = np.linalg.norm(np.asarray(features, dtype=np.float64), axis=1)
    m = float(norms.mean()) if len(norms) else 0.0
    return target / m if m > 0 else 1.0
