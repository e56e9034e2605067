"""The toolkit's own PNG writer: a compiled Paeth filter and libdeflate, for 8- and 16-bit images.

Why not OpenCV's (libpng + zlib)? On the AMD EPYC (AVX2) machine, 640x480, one thread, CPU time:
libpng's Paeth filter alone costs about as much as zlib's fastest deflate, and zlib is 2-3x slower
than libdeflate at the same level and size; a frame's six images take 21.5 ms here against 42.5
with OpenCV (bench/bench_png.py; HHA 3x, depth 2.2x, flat id maps 0.9x). This writer filters every row with
Paeth (PNG filter type 4, as the toolkit's files always used) in one numba pass and compresses the
filtered rows with libdeflate (the ``deflate`` package) into one zlib stream, one ``IDAT`` chunk.

The files are ordinary PNG (non-interlaced, greyscale or RGB, 8 or 16 bits, no ancillary chunks):
any PNG reader reads them, and they decode to exactly the pixels written (tests/test_imageio.py
reads them back with OpenCV and Pillow). The bytes are a pure function of the pixels, the
compression level and libdeflate's version: libdeflate's compressed output does not depend on the
CPU (its SIMD code computes checksums and clears hash tables, not match choices), so the same
pixels give the same file on every x86-64 and AArch64 machine with the same ``deflate`` release;
the manifest records that version.
"""

from __future__ import annotations

import struct
import zlib

import numpy as np
from numba import njit

__all__ = ["DEFAULT_LEVEL", "encode", "libdeflate_version", "supported"]

#: libdeflate's level 1: the fastest; level 2 gives 3% smaller HHA files for 1.3x the time.
DEFAULT_LEVEL = 1

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_COLOUR_TYPE = {1: 0, 3: 2}  # channels -> PNG colour type (greyscale, truecolour)


@njit(cache=True, nogil=True)
def _paeth(src, bpp, out):
    """PNG filter type 4 of every row of ``src`` (H, R) uint8 into ``out`` (H, R + 1), filter bytes
    included. Bytes left of the row and above the image count as 0 (PNG's rule), so the first row
    reduces to the Sub filter and the first pixel of each later row to Up. Flat unsigned indices:
    numba's negative-index handling on 2-D indexing made this loop twice as slow."""
    H, R = src.shape
    s = src.ravel()
    o = out.ravel()
    R1 = R + 1
    for i in range(H):
        o[i * R1] = 4
    for j in range(R):
        o[j + 1] = s[j] - (s[j - bpp] if j >= bpp else 0)
    ub = np.uint64(bpp)
    for i in range(1, H):
        for j in range(min(bpp, R)):
            o[i * R1 + j + 1] = s[i * R + j] - s[(i - 1) * R + j]
        cur = np.uint64(i * R)
        prev = np.uint64((i - 1) * R)
        dst = np.uint64(i * R1 + 1)
        for jj in range(bpp, R):
            j = np.uint64(jj)
            a = np.int16(s[cur + j - ub])
            b = np.int16(s[prev + j])
            c = np.int16(s[prev + j - ub])
            pa = abs(b - c)  # |p - a| with p = a + b - c
            pb = abs(a - c)
            pc = abs(a + b - c - c)
            y = b if pb <= pc else c
            y = a if (pa <= pb) & (pa <= pc) else y
            o[dst + j] = np.uint8(np.int16(s[cur + j]) - y)


def _chunk(tag: bytes, data) -> bytes:
    crc = zlib.crc32(data, zlib.crc32(tag))
    return struct.pack(">I", len(data)) + tag + bytes(data) + struct.pack(">I", crc)


def supported(image: np.ndarray) -> bool:
    """Whether :func:`encode` takes ``image``: uint8 / uint16, (H, W) or (H, W, 3), non-empty."""
    return (image.dtype in (np.uint8, np.uint16) and image.size > 0
            and (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)))


def encode(image: np.ndarray, level: int = DEFAULT_LEVEL) -> bytes:
    """PNG bytes of an (H, W) greyscale or (H, W, 3) RGB image, uint8 or uint16.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) uint8 / uint16 array
        Channels in RGB order (as stored in the file).
    level : int
        libdeflate's compression level, 1 (fastest) to 12.

    Returns
    -------
    bytes
        A complete PNG file.
    """
    import deflate

    img = np.asarray(image)
    if not supported(img):
        raise ValueError(f"PNG images must be uint8 or uint16, (H, W) or (H, W, 3), non-empty; got "
                         f"{img.dtype} {img.shape}")
    h, w = img.shape[:2]
    channels = 1 if img.ndim == 2 else 3
    bits = 8 * img.dtype.itemsize
    # PNG stores 16-bit samples big-endian
    raw = np.ascontiguousarray(img, dtype=">u2" if bits == 16 else np.uint8)
    rows = raw.view(np.uint8).reshape(h, w * channels * img.dtype.itemsize)
    filtered = np.empty((h, rows.shape[1] + 1), np.uint8)
    _paeth(rows, channels * img.dtype.itemsize, filtered)
    idat = deflate.zlib_compress(filtered, int(level))
    header = struct.pack(">IIBBBBB", w, h, bits, _COLOUR_TYPE[channels], 0, 0, 0)
    return b"".join((_SIGNATURE, _chunk(b"IHDR", header), _chunk(b"IDAT", idat), _chunk(b"IEND", b"")))


def libdeflate_version() -> str:
    """The ``deflate`` package's version (its bundled libdeflate decides the compressed bytes)."""
    import deflate

    return str(deflate.__version__)
