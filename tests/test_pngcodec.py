"""The toolkit's PNG writer (synthrgbd.pngcodec): valid files, exact pixels, the Paeth filter of the spec."""

import struct
import zlib

import cv2
import numpy as np
import pytest

from synthrgbd import pngcodec
from synthrgbd.imageio import encode_png, read_png, write_png


def _chunks(data: bytes) -> list[tuple[bytes, bytes]]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    out, pos = [], 8
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos:pos + 4])
        tag, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
        (crc,) = struct.unpack(">I", data[pos + 8 + n:pos + 12 + n])
        assert crc == zlib.crc32(tag + body), tag
        out.append((tag, body))
        pos += 12 + n
    return out


def _paeth_reference(rows: np.ndarray, bpp: int) -> np.ndarray:
    """PNG spec 9.4, one byte at a time in Python: the filtered rows, filter bytes included."""
    h, r = rows.shape
    out = np.zeros((h, r + 1), np.uint8)
    for i in range(h):
        out[i, 0] = 4
        for j in range(r):
            a = int(rows[i, j - bpp]) if j >= bpp else 0
            b = int(rows[i - 1, j]) if i > 0 else 0
            c = int(rows[i - 1, j - bpp]) if i > 0 and j >= bpp else 0
            p = a + b - c
            pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
            pred = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
            out[i, j + 1] = (int(rows[i, j]) - pred) % 256
    return out


SHAPES = [(1, 1), (1, 9), (7, 1), (5, 2), (13, 17), (4, 6, 3), (1, 1, 3), (9, 11, 3)]


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_files_decode_to_the_pixels_and_follow_the_spec(shape, dtype):
    from PIL import Image

    rng = np.random.default_rng(sum(shape))
    top = 256 if dtype == np.uint8 else 65536
    img = rng.integers(0, top, shape).astype(dtype)
    img.flat[0] = top - 1  # the extremes
    img.flat[-1] = 0
    data = pngcodec.encode(img)
    chunks = _chunks(data)
    assert [t for t, _ in chunks] == [b"IHDR", b"IDAT", b"IEND"]
    w, h, bits, colour, comp, filt, interlace = struct.unpack(">IIBBBBB", chunks[0][1])
    assert (h, w) == shape[:2] and bits == 8 * img.dtype.itemsize
    assert colour == (2 if img.ndim == 3 else 0) and (comp, filt, interlace) == (0, 0, 0)
    # the stream is one zlib stream of Paeth-filtered rows, big-endian samples
    rows = np.ascontiguousarray(img, dtype=">u2" if dtype == np.uint16 else np.uint8).view(np.uint8)
    rows = rows.reshape(h, -1)
    bpp = (3 if img.ndim == 3 else 1) * img.dtype.itemsize
    filtered = np.frombuffer(zlib.decompress(chunks[1][1]), np.uint8).reshape(h, -1)
    np.testing.assert_array_equal(filtered, _paeth_reference(rows, bpp))
    # other readers give back the pixels (OpenCV stores BGR)
    back = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img.ndim == 3:
        back = back[..., ::-1]
    np.testing.assert_array_equal(back.reshape(img.shape), img)
    import io

    with Image.open(io.BytesIO(data)) as im:
        im.load()
        pil = np.asarray(im).reshape(img.shape)
    if img.ndim == 3 and dtype == np.uint16:
        np.testing.assert_array_equal(pil, img >> 8)  # Pillow has no 16-bit RGB mode: it keeps 8 bits
    else:
        np.testing.assert_array_equal(pil.astype(img.dtype), img)


def test_same_pixels_give_the_same_bytes_and_other_levels_the_same_pixels(tmp_path):
    rng = np.random.default_rng(3)
    hha = np.repeat(rng.integers(0, 255, (48, 1, 3), dtype=np.uint8), 64, axis=1)
    hha[::7] = rng.integers(0, 255, (7, 64, 3), dtype=np.uint8)
    a, b = pngcodec.encode(hha), pngcodec.encode(hha.copy())
    assert a == b
    for level in (1, 6, 12):
        back = cv2.imdecode(np.frombuffer(pngcodec.encode(hha, level), np.uint8), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(back[..., ::-1], hha)
    # encode_png takes the writer for (H, W) and (H, W, 3) and OpenCV for the rest, pixels kept alike
    assert encode_png(hha) == a
    write_png(tmp_path / "rgba.png", np.dstack([hha, hha[..., :1]]))
    assert read_png(tmp_path / "rgba.png").shape == (48, 64, 4)


def test_what_it_does_not_take_is_refused():
    for bad in (np.zeros((4, 4), np.float32), np.zeros((4, 4, 4), np.uint8), np.zeros((0, 4), np.uint8),
                np.zeros((2, 2, 2, 2), np.uint8)):
        assert not pngcodec.supported(bad)
        with pytest.raises(ValueError, match="uint8 or uint16"):
            pngcodec.encode(bad)
