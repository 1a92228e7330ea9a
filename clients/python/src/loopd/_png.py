"""A minimal lossless PNG encoder (zlib from the standard library) for numpy images, so that the
client needs no imaging library: 8-bit grey, RGB or RGBA, and 16-bit grey (depth)."""

import struct
import zlib

import numpy as np


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of an H×W (grey) or H×W×3 / H×W×4 array of uint8, or H×W uint16."""
    a = np.asarray(image)
    if a.ndim == 2:
        channels = 1
    elif a.ndim == 3 and a.shape[2] in (1, 3, 4):
        channels = a.shape[2]
    else:
        raise ValueError(f"image of shape {a.shape}: expected H×W, H×W×3 or H×W×4")
    if a.dtype == np.uint8:
        depth = 8
    elif a.dtype == np.uint16 and channels == 1:
        depth = 16
        a = a.astype(">u2")
    else:
        raise ValueError(f"image of dtype {a.dtype} with {channels} channels: expected uint8, "
                         "or uint16 grey")
    h, w = a.shape[:2]
    colour = {1: 0, 3: 2, 4: 6}[channels]
    rows = np.ascontiguousarray(a).reshape(h, -1).view(np.uint8)
    raw = np.zeros((h, rows.shape[1] + 1), np.uint8)  # filter byte 0 (None) per row
    raw[:, 1:] = rows
    ihdr = struct.pack(">IIBBBBB", w, h, depth, colour, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr)
            + _chunk(b"IDAT", zlib.compress(raw.tobytes(), 6)) + _chunk(b"IEND", b""))
