"""EXIF of JPEG and TIFF photos, read with the standard library only (no Pillow in Blender).

EXIF is a TIFF structure (TIFF 6.0, section 2: header, then IFDs of 12-byte entries): in a
JPEG it sits in the APP1 segment after ``Exif\\0\\0``; a TIFF file *is* that structure. We read
IFD0 (make, model, orientation) and the Exif sub-IFD (focal length, 35 mm equivalent focal
length, focal-plane resolution, which gives the sensor size). PNG and anything else: None.

Nothing here raises on a damaged file: a bad offset or a truncated entry ends the parse and
what was read so far is returned (an artist's photo must never fail to import over EXIF).
"""

import struct
from dataclasses import dataclass

# Tags (EXIF 2.32, tables 4 and 7).
_MAKE, _MODEL, _ORIENTATION, _EXIF_IFD = 0x010F, 0x0110, 0x0112, 0x8769
_FOCAL, _FOCAL_35MM = 0x920A, 0xA405
_PIXEL_X, _PIXEL_Y = 0xA002, 0xA003
_FP_XRES, _FP_YRES, _FP_UNIT = 0xA20E, 0xA20F, 0xA210
_FP_UNIT_MM = {2: 25.4, 3: 10.0, 4: 1.0}  # inch (the default), centimetre, millimetre

# Bytes per value of each TIFF field type (1 BYTE, 2 ASCII, 3 SHORT, 4 LONG, 5 RATIONAL, ...).
_TYPE_SIZE = {1: 1, 2: 1, 3: 2, 4: 4, 5: 8, 6: 1, 7: 1, 8: 2, 9: 4, 10: 8, 11: 4, 12: 8}


@dataclass
class Exif:
    """What the import needs from EXIF; ``None`` where the file does not say.

    ``focal_mm``: the real focal length; ``focal_35mm``: the 35 mm equivalent;
    ``sensor_width_mm``/``sensor_height_mm``: the sensor size from the focal-plane resolution
    (width along the image's x axis); ``orientation``: the EXIF orientation code 1..8 (1 = as
    stored).
    """

    make: str | None = None
    model: str | None = None
    orientation: int | None = None
    focal_mm: float | None = None
    focal_35mm: float | None = None
    sensor_width_mm: float | None = None
    sensor_height_mm: float | None = None


def _value(data, endian, base, entry_offset):
    """Value of the IFD entry at ``entry_offset`` (relative to the TIFF header at ``base``):
    a str, an int, a float, or a tuple of them; None for a type we do not read."""
    tag, kind, count = struct.unpack_from(endian + "HHI", data, base + entry_offset)
    size = _TYPE_SIZE.get(kind)
    if size is None:
        return tag, None
    nbytes = size * count
    if nbytes <= 4:
        start = base + entry_offset + 8
    else:
        start = base + struct.unpack_from(endian + "I", data, base + entry_offset + 8)[0]
    if start + nbytes > len(data):
        return tag, None
    raw = data[start : start + nbytes]
    if kind == 2:
        return tag, raw.split(b"\0", 1)[0].decode("utf-8", "replace").strip() or None
    if kind in (3, 8):
        values = struct.unpack(endian + ("H" if kind == 3 else "h") * count, raw)
    elif kind in (4, 9):
        values = struct.unpack(endian + ("I" if kind == 4 else "i") * count, raw)
    elif kind in (5, 10):
        ints = struct.unpack(endian + ("I" if kind == 5 else "i") * (2 * count), raw)
        values = tuple(n / d if d else None for n, d in zip(ints[::2], ints[1::2], strict=True))
    elif kind in (11, 12):
        values = struct.unpack(endian + ("f" if kind == 11 else "d") * count, raw)
    else:
        values = tuple(raw)
    return tag, values[0] if count == 1 else values


def _ifd(data, endian, base, offset):
    """``{tag: value}`` of the IFD at ``offset`` (relative to ``base``)."""
    entries = {}
    if base + offset + 2 > len(data):
        return entries
    (n,) = struct.unpack_from(endian + "H", data, base + offset)
    for i in range(n):
        entry = offset + 2 + 12 * i
        if base + entry + 12 > len(data):
            break
        tag, value = _value(data, endian, base, entry)
        entries[tag] = value
    return entries


def parse_tiff_structure(data, base=0):
    """:class:`Exif` from a TIFF structure starting at byte ``base`` of ``data``; None if the
    header is not TIFF."""
    header = data[base : base + 8]
    if len(header) < 8 or header[:2] not in (b"II", b"MM"):
        return None
    endian = "<" if header[:2] == b"II" else ">"
    magic, ifd0 = struct.unpack_from(endian + "HI", data, base + 2)
    if magic != 42:
        return None
    try:
        tags = _ifd(data, endian, base, ifd0)
        exif_offset = tags.get(_EXIF_IFD)
        if isinstance(exif_offset, int):
            tags.update(_ifd(data, endian, base, exif_offset))
    except struct.error:
        return None
    info = Exif(make=_text(tags.get(_MAKE)), model=_text(tags.get(_MODEL)))
    orientation = tags.get(_ORIENTATION)
    info.orientation = orientation if isinstance(orientation, int) and 1 <= orientation <= 8 else None
    info.focal_mm = _positive(tags.get(_FOCAL))
    info.focal_35mm = _positive(tags.get(_FOCAL_35MM))
    unit = _FP_UNIT_MM.get(tags.get(_FP_UNIT, 2))
    for axis, pixels_tag, res_tag in (("width", _PIXEL_X, _FP_XRES), ("height", _PIXEL_Y, _FP_YRES)):
        pixels, res = _positive(tags.get(pixels_tag)), _positive(tags.get(res_tag))
        if unit and pixels and res:
            setattr(info, f"sensor_{axis}_mm", pixels / res * unit)
    return info


def _text(value):
    return value if isinstance(value, str) and value else None


def _positive(value):
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0 else None


def _jpeg_exif(data):
    """:class:`Exif` of JPEG bytes: walk the markers up to the start of scan."""
    pos = 2
    while pos + 4 <= len(data):
        if data[pos] != 0xFF:
            return None
        marker = data[pos + 1]
        if marker in (0xD9, 0xDA):  # end of image, start of scan: no EXIF before it
            return None
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:  # markers without a length
            pos += 2
            continue
        (length,) = struct.unpack_from(">H", data, pos + 2)
        segment = pos + 4
        if marker == 0xE1 and data[segment : segment + 6] == b"Exif\0\0":
            return parse_tiff_structure(data, segment + 6)
        pos += 2 + length
    return None


def read_exif(path, max_bytes=1 << 20):
    """:class:`Exif` of the photo at ``path``, or None (PNG, other formats, no EXIF, unreadable).

    Reads at most ``max_bytes`` (EXIF lives in the first 64 KiB of a JPEG; a TIFF's IFDs
    are normally near the start as well).
    """
    try:
        with open(path, "rb") as fh:
            data = fh.read(max_bytes)
    except OSError:
        return None
    if data[:2] == b"\xff\xd8":
        return _jpeg_exif(data)
    if data[:4] in (b"II*\0", b"MM\0*"):
        return parse_tiff_structure(data)
    return None
