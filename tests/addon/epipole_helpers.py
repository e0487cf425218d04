"""Helpers for the workflow tests: test photos, EXIF bytes, scene census, Blender projection."""

import importlib
import struct

import numpy as np
from addon_helpers import DEV_ADDON


def addon_module(name):
    """A module of the enabled dev add-on, e.g. ``addon_module("bridge")``."""
    return importlib.import_module(f"{DEV_ADDON}.addon.{name}")


def write_image(bpy, path, width, height, file_format="PNG"):
    """Write a ``width x height`` image file with Blender's image API (a colour gradient)."""
    img = bpy.data.images.new("epipole-test-image", width, height)
    x = np.linspace(0, 1, width, dtype=np.float32)
    y = np.linspace(0, 1, height, dtype=np.float32)
    rgba = np.ones((height, width, 4), dtype=np.float32)
    rgba[..., 0] = x[None, :]
    rgba[..., 1] = y[:, None]
    img.pixels.foreach_set(rgba.ravel())
    img.filepath_raw = str(path)
    img.file_format = file_format
    img.save()
    bpy.data.images.remove(img)
    return str(path)


# TIFF field types (TIFF 6.0): ASCII 2, SHORT 3, LONG 4, RATIONAL 5.
def tiff_structure(ifd0, exif_ifd=None, endian="<"):
    """Bytes of a TIFF structure: header, IFD0 and (if given) an Exif sub-IFD.

    ``ifd0`` / ``exif_ifd``: lists of ``(tag, type, value)``; ASCII values are str, RATIONAL
    values ``(numerator, denominator)``, SHORT/LONG ints. Offsets are relative to the header.
    """
    def pack_value(kind, value):
        if kind == 2:
            raw = value.encode() + b"\0"
            return raw, len(raw)
        if kind == 3:
            return struct.pack(endian + "H", value), 1
        if kind == 4:
            return struct.pack(endian + "I", value), 1
        if kind == 5:
            return struct.pack(endian + "II", *value), 1
        raise ValueError(kind)

    def build_ifd(entries, start, extra_entries=0):
        """(ifd bytes, data bytes) for an IFD at offset ``start``; data follows the IFD."""
        n = len(entries) + extra_entries
        data_start = start + 2 + 12 * n + 4
        head, data = [struct.pack(endian + "H", n)], b""
        for tag, kind, value in entries:
            raw, count = pack_value(kind, value)
            if len(raw) <= 4:
                field = raw.ljust(4, b"\0")
            else:
                field = struct.pack(endian + "I", data_start + len(data))
                data += raw + (b"\0" if len(raw) % 2 else b"")
            head.append(struct.pack(endian + "HHI", tag, kind, count) + field)
        return head, data

    header = (b"II" if endian == "<" else b"MM") + struct.pack(endian + "HI", 42, 8)
    if exif_ifd is None:
        head, data = build_ifd(ifd0, 8)
        return header + b"".join(head) + b"\0\0\0\0" + data
    # IFD0 ends with a pointer to the Exif IFD placed after IFD0's data.
    head, data = build_ifd(ifd0, 8, extra_entries=1)
    ifd0_len = sum(map(len, head)) + 12 + 4
    exif_start = 8 + ifd0_len + len(data)
    head.append(struct.pack(endian + "HHII", 0x8769, 4, 1, exif_start))
    exif_head, exif_data = build_ifd(exif_ifd, exif_start)
    return header + b"".join(head) + b"\0\0\0\0" + data + b"".join(exif_head) + b"\0\0\0\0" + exif_data


def jpeg_with_exif(jpeg_bytes, tiff_bytes):
    """A JPEG with an APP1 Exif segment holding ``tiff_bytes`` inserted after SOI."""
    assert jpeg_bytes[:2] == b"\xff\xd8"
    payload = b"Exif\0\0" + tiff_bytes
    return jpeg_bytes[:2] + b"\xff\xe1" + struct.pack(">H", len(payload) + 2) + payload + jpeg_bytes[2:]


def census(bpy):
    """Counts of everything an Epipole operator may create: compare before and after."""
    scene = bpy.context.scene
    ep = scene.epipole
    return {
        "photos": len(ep.photos),
        "groups": len(ep.groups),
        "points": len(ep.points),
        "constraints": len(ep.constraints),
        "clips": len(bpy.data.movieclips),
        "tracks": sum(len(c.tracking.tracks) for c in bpy.data.movieclips),
        "objects": len(bpy.data.objects),
        "cameras": len(bpy.data.cameras),
        "collections": len(bpy.data.collections),
        "camera": scene.camera.name if scene.camera else None,
        "resolution": (scene.render.resolution_x, scene.render.resolution_y),
    }


def blender_pixels(bpy, obj, X):
    """Pixels (contract: top-left origin, y down) of world points ``X (N, 3)`` seen through the
    Blender camera ``obj`` with the scene's current render settings (world_to_camera_view)."""
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    scene = bpy.context.scene
    r = scene.render
    W = r.resolution_x * r.resolution_percentage // 100
    H = r.resolution_y * r.resolution_percentage // 100
    uvz = np.array([tuple(world_to_camera_view(scene, obj, Vector(p))) for p in X])
    assert (uvz[:, 2] > 0).all(), "points behind the Blender camera"
    return np.stack([uvz[:, 0] * W, (1.0 - uvz[:, 1]) * H], axis=1)


def contract_pose_from_blender_matrix(M):
    """``(R, t)`` of the contract from a Blender camera ``matrix_world`` (4 x 4): the Blender
    world-from-camera rotation is ``R.T @ diag(1, -1, -1)`` and the location is the centre."""
    M = np.array(M, dtype=float)
    R = np.diag([1.0, -1.0, -1.0]) @ M[:3, :3].T
    return R, -R @ M[:3, 3]


class Reports:
    """Stands in for an operator's ``report`` when a test applies a job's result itself:
    ``reports`` is the list of ``(kind, message)``."""

    def __init__(self):
        self.reports = []

    def report(self, kind, message):
        self.reports.append((set(kind).pop(), message))
