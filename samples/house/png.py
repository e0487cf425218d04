"""Minimal 8-bit RGB PNG writer and reader (zlib only: no Pillow in the project's venvs).

Images are ``(H, W, 3) uint8`` arrays, row 0 at the top of the picture (as PNG stores it).
The writer picks, per row, the PNG filter (None, Sub or Up) with the smallest sum of absolute
residuals; the reader decodes those three filters (the only ones the writer emits) and refuses
the others (Average, Paeth) rather than returning a wrong picture.
"""

import struct
import zlib

import numpy as np

_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _chunk(kind, data):
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def write_png(path, rgb):
    """Write ``rgb (H, W, 3) uint8`` to ``path`` as a truecolour 8-bit PNG."""
    rgb = np.ascontiguousarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"write_png: need an (H, W, 3) uint8 array, got {rgb.dtype} {rgb.shape}")
    h, w, _ = rgb.shape
    rows = rgb.reshape(h, w * 3).astype(np.int16)
    none = rows
    sub = rows.copy()
    sub[:, 3:] -= rows[:, :-3]
    up = rows.copy()
    up[1:] -= rows[:-1]
    candidates = np.stack([none, sub, up]) % 256  # filtered bytes, (3, H, 3W)
    # The usual heuristic: bytes as signed residuals, smallest sum of magnitudes wins.
    cost = np.abs(np.where(candidates > 127, candidates - 256, candidates)).sum(axis=2)
    choice = cost.argmin(axis=0)
    filtered = candidates[choice, np.arange(h)].astype(np.uint8)
    raw = np.hstack([choice.astype(np.uint8)[:, None], filtered]).tobytes()
    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    with open(path, "wb") as fh:
        fh.write(_SIGNATURE + _chunk(b"IHDR", header) + _chunk(b"IDAT", zlib.compress(raw, 9)) + _chunk(b"IEND", b""))


def read_png(path):
    """Read a PNG written by :func:`write_png`; returns ``(H, W, 3) uint8``."""
    with open(path, "rb") as fh:
        data = fh.read()
    if data[:8] != _SIGNATURE:
        raise ValueError(f"read_png: {path} is not a PNG file")
    pos, idat, header = 8, [], None
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind, body = data[pos + 4 : pos + 8], data[pos + 8 : pos + 8 + length]
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        pos += 12 + length
    w, h, depth, colour, _, _, interlace = header
    if (depth, colour, interlace) != (8, 2, 0):
        raise ValueError(f"read_png: {path} is not an 8-bit non-interlaced RGB PNG")
    raw = np.frombuffer(zlib.decompress(b"".join(idat)), np.uint8).reshape(h, 1 + 3 * w)
    kinds, body = raw[:, 0], raw[:, 1:].astype(np.int64)
    if np.any(kinds > 2):
        raise ValueError(f"read_png: {path} uses PNG filters this reader does not decode (Average/Paeth)")
    out = np.empty((h, 3 * w), np.int64)
    previous = np.zeros(3 * w, np.int64)
    for row in range(h):
        line = body[row]
        if kinds[row] == 1:  # Sub: running sum per channel
            line = np.cumsum(line.reshape(w, 3), axis=0).reshape(-1)
        elif kinds[row] == 2:  # Up
            line = line + previous
        previous = line % 256
        out[row] = previous
    return out.reshape(h, w, 3).astype(np.uint8)
