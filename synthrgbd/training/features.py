"""Window features from finetuned networks: pool5 / fc6 / fc7 after ReLU, one stream per input
mode, concatenated (RGB + HHA) and scaled so that their mean L2 norm is 20 (R-CNN's
``feat_norm_mean``).

:class:`FeatureCache` keeps each stream's unscaled features on disk, keyed by the content of what
they are computed from (the input image's bytes, the boxes, the network's weights and the warp
settings), so the SVM passes and detection over the same frames compute them once per network,
whatever folder, run or study cell asks.
"""

from __future__ import annotations

import hashlib
import io
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ._io import atomic_write_bytes
from .windows import ImageStore, warp_windows

FEATURE_CACHE_FORMAT = "synthrgbd.features/1"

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
    cache: FeatureCache | None = None
    _digest: str | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.store is None:
            self.store = ImageStore(self.mode, 512)

    def digest(self) -> str:
        """SHA-256 of the network's weights and of how windows are made (mode, mean, warp)."""
        if self._digest is None:
            self._digest = weights_digest(
                self.net,
                {
                    "mode": self.mode,
                    "arch": getattr(self.net, "arch", None),
                    "mean": [float(v) for v in np.asarray(self.mean, dtype=np.float64).ravel()],
                    "input_size": int(self.input_size),
                    "context": int(self.context),
                    "input_scale": float(self.input_scale),
                },
            )
        return self._digest


def weights_digest(net, extra: dict | None = None) -> str:
    """SHA-256 (hex) of a torch module's state dict (names, dtypes, shapes, bytes) and ``extra``."""
    h = hashlib.sha256(json.dumps(extra or {}, sort_keys=True).encode())
    for name, t in sorted(net.state_dict().items()):
        a = t.detach().cpu().contiguous().numpy()
        h.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def file_digest(path: str | Path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass
class FeatureCache:
    """Per-stream window features on disk, ``<root>/<weights digest[:16]>/<key[:2]>/<key>.npy``.

    The key is the SHA-256 of the stream's :meth:`Stream.digest` (weights + warp settings), the
    layer, the batch size and device type the features were computed with (float results depend
    on them), the SHA-256 of the stream's input image file and the boxes' bytes. A hit therefore
    returns exactly the array that computing it would: the cache never changes a result, and two
    runs, folders or study cells with the same network share it. Files are written atomically, so
    a killed run leaves either a whole entry or none.

    Attributes
    ----------
    root : Path
    hits, misses : int
        Counters for the log and the study's timings.
    """

    root: Path
    hits: int = 0
    misses: int = 0
    _image_digests: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self.root = Path(self.root)

    def image_digest(self, frame, mode: str) -> str:
        p = Path(frame.path(mode))
        st = p.stat()
        k = (str(p.resolve()), st.st_size, st.st_mtime_ns)
        if k not in self._image_digests:
            self._image_digests[k] = file_digest(p)
        return self._image_digests[k]

    def key(self, stream: Stream, frame, boxes: np.ndarray, layer: str, batch: int, device: str) -> str:
        h = hashlib.sha256()
        h.update(
            json.dumps(
                [FEATURE_CACHE_FORMAT, stream.digest(), layer, int(batch), str(device).split(":")[0]]
            ).encode()
        )
        h.update(self.image_digest(frame, stream.mode).encode())
        b = np.ascontiguousarray(boxes, dtype=np.float64)
        h.update(f"{b.shape}".encode())
        h.update(b.tobytes())
        return h.hexdigest()

    def path(self, stream: Stream, key: str) -> Path:
        return self.root / stream.digest()[:16] / key[:2] / f"{key}.npy"

    def load(self, path: Path) -> np.ndarray | None:
        try:
            return np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError):
            return None  # absent, or torn by a crash outside the atomic rename: recompute

    def save(self, path: Path, feats: np.ndarray) -> None:
        buf = io.BytesIO()
        np.save(buf, np.ascontiguousarray(feats, dtype=np.float32), allow_pickle=False)
        atomic_write_bytes(path, buf.getvalue())


def stream_features(
    stream: Stream, frame, boxes: np.ndarray, layer: str = "fc6", batch: int = 128, device: str | None = None
) -> np.ndarray:
    """(N, D) float32 features of ``boxes`` in ``frame`` from one stream (dropout off); read
    from / written to ``stream.cache`` when the stream has one."""
    device = device or stream.device
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    cache, path = stream.cache, None
    if cache is not None and len(boxes):
        path = cache.path(stream, cache.key(stream, frame, boxes, layer, batch, device))
        got = cache.load(path)
        if got is not None and got.shape[0] == len(boxes):
            cache.hits += 1
            return got
        cache.misses += 1
    feats = _compute(stream, frame, boxes, layer, batch, device)
    if path is not None:
        cache.save(path, feats)
    return feats


def _compute(stream: Stream, frame, boxes: np.ndarray, layer: str, batch: int, device: str) -> np.ndarray:
    import torch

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
