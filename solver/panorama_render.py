"""Panorama projections, rendering by inverse mapping, feather blending and exposure gains.

Frames: a :class:`~.panorama.PanoramaSolution` gives world -> camera rotations ``R_j``. The
panorama is drawn in a *panorama frame* ``d_pan = F d_world`` (``frame=F``, default the
identity: photo 0's camera frame; :func:`level_frame` straightens a panning set), with the
contract's axes: +z forward (the panorama's centre), x right, y down.

Projections (:class:`Projection`): an output pixel centre ``(u + 0.5, v + 0.5)`` maps linearly
to projection coordinates ``a = (u + 0.5 - cx) / scale``, ``b = (v + 0.5 - cy) / scale``, then to
a ray:

* ``planar`` - the extended image plane of 1.4.1: ``ray = (a, b, 1)`` (``scale`` the focal
  length in pixels; only for sets narrower than ~120 degrees).
* ``cylindrical`` - 1.4.3, eq. 15: ``a = theta`` with ``tan theta = x / f`` on the extended
  plane, ``b = h = Y / sqrt(X^2 + Z^2)`` the height on a unit cylinder (down positive):
  ``ray = (sin a, b, cos a)``.
* ``equirectangular`` - ``a`` longitude, ``b`` latitude measured downwards:
  ``ray = (cos b sin a, sin b, cos b cos a)``; a full panorama is 360 x 180 degrees,
  ``width = 2 height``.

Rendering (:func:`render_panorama`, notes 3.2, eq. 154-157): for every output pixel, its ray
is taken into each photo (``R_j F^T``), through the lens (``k1``) to pixels, and the photo is
sampled bilinearly (eq. 157). The output is processed in tiles (default 512 x 512) so memory
stays bounded, and a coarse footprint of each photo (its projection on a grid every 16 output
pixels, grown by one cell) decides which photos a tile needs and on which sub-rectangle, so
the cost is proportional to the covered area, not to (output pixels x photos). Photos with
2 or more pixels per output pixel are first box-reduced by that integer factor (a one-level
mipmap: without it bilinear sampling skips photo pixels and fine textures alias). Blending:
feathering (Szeliski & Shum 1997; Brown & Lowe 2007, 5): weight = product of the distances
to the photo border along x and y, normalised to 1 at the centre, so seams fade smoothly;
``blend="average"`` uses equal weights. Multi-band blending is not implemented.

Exposure (:func:`exposure_gains`, Brown & Lowe 2007, 6): one gain ``g_i`` per photo minimising
``sum_ij N_ij ((g_i I_ij - g_j I_ji)^2 / s_n^2 + (1 - g_i)^2 / s_g^2)``, with ``I_ij`` the
mean intensity of photo ``i`` over its overlap with ``j`` (``N_ij`` samples) on a low
resolution render; a linear M x M system.
"""

import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace

import numpy as np

from .errors import Cancelled, InvalidInput

KINDS = ("planar", "cylindrical", "equirectangular")
_FOOTPRINT_STEP = 16


@dataclass(frozen=True)
class Projection:
    """An output image: ``kind`` (one of :data:`KINDS`), ``width``, ``height`` pixels, ``scale``
    pixels per projection unit (radian for the angles, unit for ``planar`` and the height
    ``h``), and the pixel ``(cx, cy)`` of projection coordinates ``(0, 0)``."""

    kind: str
    width: int
    height: int
    scale: float
    cx: float
    cy: float

    def __post_init__(self):
        if self.kind not in KINDS:
            raise InvalidInput(f"Projection: kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if int(self.width) < 1 or int(self.height) < 1 or not (np.isfinite(self.scale) and self.scale > 0):
            raise InvalidInput(
                f"Projection: need positive width, height and scale, got {self.width}, {self.height}, {self.scale}"
            )

    def resized(self, width):
        """The same view at another width (height and centre scaled alike)."""
        s = width / self.width
        return replace(self, width=int(width), height=max(1, int(round(self.height * s))), scale=self.scale * s,
                       cx=self.cx * s, cy=self.cy * s)


def equirectangular(width, height=None):
    """Full 360 x 180 degree equirectangular projection; ``height`` defaults to ``width / 2``."""
    height = width // 2 if height is None else height
    return Projection("equirectangular", int(width), int(height), width / (2.0 * np.pi), width / 2.0, height / 2.0)


def cylindrical(width, height, *, fov_deg=360.0, h_center=0.0):
    """Cylindrical projection spanning ``fov_deg`` of longitude over ``width`` pixels, heights
    around ``h_center`` (down positive) at the same scale (so pixels are square near the horizon)."""
    scale = width / np.radians(fov_deg)
    return Projection("cylindrical", int(width), int(height), scale, width / 2.0, height / 2.0 - h_center * scale)


def planar(width, height, focal, cx=None, cy=None):
    """The extended image plane (1.4.1) with focal ``focal`` pixels and principal point ``(cx, cy)``."""
    return Projection("planar", int(width), int(height), float(focal),
                      width / 2.0 if cx is None else float(cx), height / 2.0 if cy is None else float(cy))


def rays_from_coordinates(kind, a, b):
    """Rays ``(..., 3)`` (not unit for ``planar`` and ``cylindrical``) of projection coordinates."""
    if kind == "planar":
        return np.stack(np.broadcast_arrays(a, b, np.ones((), dtype=np.result_type(a, b))), axis=-1)
    if kind == "cylindrical":
        a, b = np.broadcast_arrays(a, b)
        return np.stack([np.sin(a), b, np.cos(a)], axis=-1)
    a, b = np.broadcast_arrays(a, b)
    cb = np.cos(b)
    return np.stack([cb * np.sin(a), np.sin(b), cb * np.cos(a)], axis=-1)


def coordinates_from_rays(kind, d):
    """Projection coordinates ``(a, b)`` of rays ``d (..., 3)`` (NaN where not representable)."""
    d = np.asarray(d, dtype=np.float64)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        if kind == "planar":
            ok = z > 1e-9
            return np.where(ok, x / z, np.nan), np.where(ok, y / z, np.nan)
        horiz = np.hypot(x, z)
        if kind == "cylindrical":
            return np.arctan2(x, z), np.where(horiz > 1e-12, y / horiz, np.nan)
        return np.arctan2(x, z), np.arctan2(y, horiz)


def projection_rays(projection, v0, v1, u0, u1, dtype=np.float32):
    """Rays ``(v1 - v0, u1 - u0, 3)`` of the output pixels in rows ``v0:v1``, columns ``u0:u1``."""
    p = projection
    a = (np.arange(u0, u1, dtype=np.float64) + 0.5 - p.cx) / p.scale
    b = (np.arange(v0, v1, dtype=np.float64) + 0.5 - p.cy) / p.scale
    out = np.empty((len(b), len(a), 3), dtype=dtype)
    # separable: the trigonometry is done per row and per column, not per pixel
    if p.kind == "planar":
        out[..., 0], out[..., 1], out[..., 2] = a[None, :], b[:, None], 1.0
    elif p.kind == "cylindrical":
        out[..., 0], out[..., 1], out[..., 2] = np.sin(a)[None, :], b[:, None], np.cos(a)[None, :]
    else:
        cb = np.cos(b)[:, None]
        out[..., 0] = cb * np.sin(a)[None, :]
        out[..., 1] = np.sin(b)[:, None]
        out[..., 2] = cb * np.cos(a)[None, :]
    return out


def level_frame(solution):
    """Panorama frame ``F`` (3 x 3) that straightens a panning set (Brown & Lowe 2007, 5.1).

    People rarely roll the camera, so the photos' x axes (``R_j[0]`` in world terms) are all
    nearly horizontal: the up direction is the vector most nearly orthogonal to all of them
    (the smallest eigenvector of ``sum x_j x_j^T``), signed to agree with the photos' -y. The
    panorama's forward axis is photo 0's viewing direction made horizontal.
    """
    R = np.asarray(solution.rotations)
    xs = R[:, 0, :]
    _, vecs = np.linalg.eigh(xs.T @ xs)
    down = vecs[:, 0]
    if down @ R[:, 1, :].sum(axis=0) < 0:
        down = -down
    forward = R[0, 2] - (R[0, 2] @ down) * down
    if np.linalg.norm(forward) < 1e-9:  # photo 0 looks straight up or down: take its x axis' normal
        forward = np.cross(R[0, 0], down)
    forward /= np.linalg.norm(forward)
    right = np.cross(down, forward)
    return np.stack([right, down, forward])


def fit_projection(solution, kind="equirectangular", width=2048, *, frame=None, margin=0.02):
    """A :class:`Projection` of ``width`` pixels just covering all photos (their borders).

    ``equirectangular`` or ``cylindrical`` sets that span (nearly) 360 degrees of longitude get
    the full circle; the vertical extent is fitted (an equirectangular view is always cut to
    the photos' latitudes only if they do not reach the poles). ``planar`` uses photo 0's focal
    length direction: the extent of the photos in its extended image plane (photos that turn
    by 90 degrees or more from the panorama's forward axis cannot be shown: use another kind).
    """
    F = np.eye(3) if frame is None else np.asarray(frame, dtype=np.float64)
    a_all, b_all = [], []
    for j in range(len(solution.rotations)):
        w, h = solution.sizes[j]
        t = np.linspace(0.0, 1.0, 33)
        border = np.concatenate([np.stack([t * w, 0 * t], 1), np.stack([t * w, 0 * t + h], 1),
                                 np.stack([0 * t, t * h], 1), np.stack([0 * t + w, t * h], 1),
                                 [[w / 2, h / 2]]])
        xn = (border - solution.principal_points[j]) / solution.focals[j]
        if solution.k1[j]:
            from .distortion import undistort

            xn = undistort(xn, (float(solution.k1[j]),))
        rays = np.concatenate([xn, np.ones((len(xn), 1))], axis=1) @ solution.rotations[j] @ F.T
        a, b = coordinates_from_rays(kind, rays)
        a_all.append(a)
        b_all.append(b)
    a, b = np.concatenate(a_all), np.concatenate(b_all)
    if not np.all(np.isfinite(a)):
        raise InvalidInput(f"fit_projection: a photo turns 90 degrees or more from the panorama's centre; "
                           f"use a cylindrical or equirectangular projection instead of {kind}")
    if kind == "planar":
        a_lo, a_hi, b_lo, b_hi = a.min(), a.max(), b.min(), b.max()
    else:
        # longitude span: the largest gap between sorted longitudes is the part not covered
        srt = np.sort(np.mod(a, 2 * np.pi))
        gaps = np.diff(np.concatenate([srt, srt[:1] + 2 * np.pi]))
        k = int(np.argmax(gaps))
        if gaps[k] < np.radians(30.0):  # covers the whole circle (up to photo-sized gaps)
            a_lo, a_hi = -np.pi, np.pi
        else:
            a_lo = srt[(k + 1) % len(srt)]
            a_hi = srt[k] + (2 * np.pi if k + 1 >= len(srt) else 0.0)
            a_lo = a_lo - 2 * np.pi if a_lo > np.pi else a_lo
            a_hi = a_hi if a_hi > a_lo else a_hi + 2 * np.pi
            a_hi = a_lo + (a_hi - a_lo) % (2 * np.pi)
        b_lo, b_hi = b.min(), b.max()
        if kind == "equirectangular":
            b_lo, b_hi = max(b_lo, -np.pi / 2), min(b_hi, np.pi / 2)
    full_circle = kind != "planar" and a_hi - a_lo >= 2 * np.pi - 1e-9
    span_a = 2 * np.pi if full_circle else (a_hi - a_lo) * (1 + 2 * margin)
    scale = width / span_a
    mid_a = 0.5 * (a_lo + a_hi)
    height = int(np.ceil((b_hi - b_lo) * (1 + 2 * margin) * scale))
    mid_b = 0.5 * (b_lo + b_hi)
    cx, cy = width / 2.0 - mid_a * scale, height / 2.0 - mid_b * scale
    return Projection(kind, int(width), max(height, 1), scale, cx, cy)


# --------------------------------------------------------------------------------------------
# Sampling


def _as_image(img, j):
    arr = np.asarray(img)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if arr.ndim != 3 or arr.dtype not in (np.uint8, np.float32, np.float64, np.uint16):
        raise InvalidInput(f"render_panorama: image {j} must be an (H, W, C) array of uint8, uint16 or float, "
                           f"got shape {arr.shape} dtype {arr.dtype}")
    return arr


def _photo_pixels(M, f, pp, k1, rays):
    """Pixels ``(n, 2)`` float32 and in-front mask of rays ``(n, 3)`` under ``x_cam = M ray``."""
    xc = rays @ M.T.astype(np.float32)
    z = xc[:, 2]
    front = z > 1e-6
    inv = np.where(front, 1.0 / np.where(front, z, 1.0), 0.0).astype(np.float32)
    x, y = xc[:, 0] * inv, xc[:, 1] * inv
    if k1:
        radial = 1.0 + np.float32(k1) * (x * x + y * y)
        x, y = x * radial, y * radial
    return np.float32(f) * x + np.float32(pp[0]), np.float32(f) * y + np.float32(pp[1]), front


def sample_bilinear(image, px, py):
    """Bilinear samples ``(n, C)`` float32 of ``image (H, W, C)`` at continuous pixel coordinates
    ``px, py (n,)`` (contract: pixel centres at ``i + 0.5``), eq. 154-157; edges clamped.
    ``uint8`` / ``uint16`` images are scaled to [0, 1]."""
    h, w = image.shape[:2]
    flat = image.reshape(h * w, -1)
    sx = np.clip(np.asarray(px, dtype=np.float32) - np.float32(0.5), 0.0, w - 1.0)
    sy = np.clip(np.asarray(py, dtype=np.float32) - np.float32(0.5), 0.0, h - 1.0)
    x0 = np.minimum(sx.astype(np.intp), max(w - 2, 0))
    y0 = np.minimum(sy.astype(np.intp), max(h - 2, 0))
    # dx is used twice, so it is repeated per channel once: broadcasting (n, 1) against (n, 3)
    # makes NumPy loop over 3 elements at a time, twice as slow as a flat multiply
    dx = np.repeat(sx - x0, flat.shape[1]).reshape(-1, flat.shape[1])
    dy = (sy - y0)[:, None]
    step_x = 1 if w > 1 else 0
    step_y = w if h > 1 else 0
    i00 = y0 * w + x0
    # np.take along axis 0 gathers whole pixels and is several times faster than flat[i00]; its
    # result is a new array, so a float32 photo needs no second copy to be worked on in place
    A = np.take(flat, i00, axis=0).astype(np.float32, copy=False)
    B = np.take(flat, i00 + step_x, axis=0).astype(np.float32, copy=False)
    B -= A
    B *= dx
    A += B  # top row: A + dx (B - A)
    C = np.take(flat, i00 + step_y, axis=0).astype(np.float32, copy=False)
    D = np.take(flat, i00 + step_y + step_x, axis=0).astype(np.float32, copy=False)
    D -= C
    D *= dx
    C += D  # bottom row
    C -= A
    C *= dy
    A += C
    if image.dtype == np.uint8:
        A *= np.float32(1.0 / 255.0)
    elif image.dtype == np.uint16:
        A *= np.float32(1.0 / 65535.0)
    return A


def _grid_pixels(projection, M, f, pp, k1, r0, r1, c0, c1):
    """Pixels ``px, py (r1 - r0, c1 - c0)`` float32 in a photo (``x_cam = M ray``) of the output
    pixels in rows ``r0:r1``, columns ``c0:c1``, and the in-front mask.

    Every projection's ray is separable, ``ray = (s_r X_c, Y_r, s_r Z_c)`` with row factors
    ``s_r, Y_r`` and column factors ``X_c, Z_c`` (equirectangular: ``cos b``, ``sin b``,
    ``sin a``, ``cos a``), so each component of ``P ray`` is ``s_r (P_0 X_c + P_2 Z_c) + P_1 Y_r``:
    one multiply-add per pixel instead of a 3 x 3 product and per-pixel trigonometry. Without
    distortion ``P = K M`` gives homogeneous pixels directly.
    """
    p = projection
    a = (np.arange(c0, c1, dtype=np.float64) + 0.5 - p.cx) / p.scale
    b = (np.arange(r0, r1, dtype=np.float64) + 0.5 - p.cy) / p.scale
    if p.kind == "planar":
        Xc, Zc, Sr, Yr = a, np.ones_like(a), np.ones_like(b), b
    elif p.kind == "cylindrical":
        Xc, Zc, Sr, Yr = np.sin(a), np.cos(a), np.ones_like(b), b
    else:
        Xc, Zc, Sr, Yr = np.sin(a), np.cos(a), np.cos(b), np.sin(b)
    K = np.array([[f, 0.0, pp[0]], [0.0, f, pp[1]], [0.0, 0.0, 1.0]])
    P = M if k1 else K @ M
    comps = []
    sr = Sr.astype(np.float32)[:, None]
    for i in range(3):
        col = (P[i, 0] * Xc + P[i, 2] * Zc).astype(np.float32)
        row = (P[i, 1] * Yr).astype(np.float32)[:, None]
        c = sr * col[None, :]
        c += row
        comps.append(c)
    x, y, z = comps
    front = z > np.float32(1e-6)
    inv = np.zeros_like(z)
    np.divide(np.float32(1.0), z, out=inv, where=front)
    x *= inv
    y *= inv
    if k1:
        radial = x * x
        radial += y * y
        radial *= np.float32(k1 * f)
        radial += np.float32(f)
        x *= radial
        y *= radial
        x += np.float32(pp[0])
        y += np.float32(pp[1])
    return x, y, front


def _check_inputs(images, solution):
    m = len(solution.rotations)
    if len(images) != m:
        raise InvalidInput(f"render_panorama: {len(images)} images for {m} solved photos; give one image per photo")
    out = []
    for j, img in enumerate(images):
        arr = _as_image(img, j)
        w, h = solution.sizes[j]
        if arr.shape[1] != int(w) or arr.shape[0] != int(h):
            raise InvalidInput(f"render_panorama: image {j} ({solution.photo_names[j]!r}) is {arr.shape[1]} x "
                               f"{arr.shape[0]} but the solution has {int(w)} x {int(h)}")
        out.append(arr)
    channels = {a.shape[2] for a in out}
    if len(channels) != 1:
        raise InvalidInput(f"render_panorama: the images have different channel counts {sorted(channels)}")
    return out, channels.pop()


def _footprints(solution, projection, F, step=_FOOTPRINT_STEP):
    """``(M, Hc, Wc)`` bool: coarse cells of the output each photo may reach (grown by one cell)."""
    p = projection
    hc, wc = -(-p.height // step), -(-p.width // step)
    coarse = replace(p, width=wc, height=hc, scale=p.scale / step, cx=p.cx / step, cy=p.cy / step)
    rays = projection_rays(coarse, 0, hc, 0, wc, dtype=np.float64).reshape(-1, 3)
    out = np.zeros((len(solution.rotations), hc, wc), dtype=bool)
    wraps = p.kind != "planar" and abs(p.width / p.scale - 2 * np.pi) < 1e-6
    for j in range(len(solution.rotations)):
        M = solution.rotations[j] @ F.T
        px, py, front = _photo_pixels(M, solution.focals[j], solution.principal_points[j], solution.k1[j],
                                      rays.astype(np.float32))
        w, h = solution.sizes[j]
        inside = front & (px >= 0) & (px <= w) & (py >= 0) & (py <= h)
        cell = inside.reshape(hc, wc)
        grown = cell.copy()
        grown[1:] |= cell[:-1]
        grown[:-1] |= cell[1:]
        if wraps:
            grown |= np.roll(grown, 1, axis=1) | np.roll(grown, -1, axis=1)
        else:
            g2 = grown.copy()
            g2[:, 1:] |= grown[:, :-1]
            g2[:, :-1] |= grown[:, 1:]
            grown = g2
        out[j] = grown
    return out


def _render_tile(images, solution, projection, F, gains, weights_kind, footprint, step, v0, v1, u0, u1, out, coverage):
    channels = out.shape[2]
    cells = footprint[:, v0 // step : -(-v1 // step), u0 // step : -(-u1 // step)]
    photos = np.flatnonzero(cells.any(axis=(1, 2)))
    if not len(photos):  # most of an equirectangular panorama of a ring is sky and floor
        out[v0:v1, u0:u1] = 0.0
        coverage[v0:v1, u0:u1] = False
        return
    acc = np.zeros((v1 - v0, u1 - u0, channels), dtype=np.float32)
    wsum = np.zeros((v1 - v0, u1 - u0), dtype=np.float32)
    for j in photos:
        rows = np.flatnonzero(cells[j].any(axis=1))
        cols = np.flatnonzero(cells[j].any(axis=0))
        # the sub-rectangle of the tile the photo may reach (whole footprint cells, clipped)
        r0, r1 = max(v0, (v0 // step + rows[0]) * step), min(v1, (v0 // step + rows[-1] + 1) * step)
        c0, c1 = max(u0, (u0 // step + cols[0]) * step), min(u1, (u0 // step + cols[-1] + 1) * step)
        w, h = (float(v) for v in solution.sizes[j])
        px, py, front = _grid_pixels(projection, solution.rotations[j] @ F.T, solution.focals[j],
                                     solution.principal_points[j], float(solution.k1[j]), r0, r1, c0, c1)
        # distances to the border along x and y (negative outside), normalised to 1 at the centre
        dxb = np.minimum(px, np.float32(w) - px)
        dyb = np.minimum(py, np.float32(h) - py)
        valid = front & (dxb >= 0) & (dyb >= 0)
        if not valid.any():
            continue
        if weights_kind == "feather":
            wt = dxb * dyb
            wt *= np.float32(4.0 / (w * h))
            np.maximum(wt, np.float32(1e-6), out=wt)  # pixels exactly on the border still count
        else:
            wt = np.ones_like(px)
        wt *= valid
        # Dense sampling of the sub-rectangle (coordinates are clamped, so pixels outside the
        # photo read its border and get weight 0): slices instead of scattered writes.
        values = sample_bilinear(images[j], px.ravel(), py.ravel()).reshape(r1 - r0, c1 - c0, channels)
        values *= (wt * np.float32(gains[j]))[:, :, None]
        acc[r0 - v0 : r1 - v0, c0 - u0 : c1 - u0] += values
        wsum[r0 - v0 : r1 - v0, c0 - u0 : c1 - u0] += wt
    covered = wsum > 0
    np.divide(acc, wsum[:, :, None], out=acc, where=covered[:, :, None])
    out[v0:v1, u0:u1] = acc
    coverage[v0:v1, u0:u1] = covered


@dataclass
class _SamplingView:
    """The per-photo fields the sampler reads (a solution, or one scaled to reduced photos)."""

    rotations: np.ndarray
    focals: np.ndarray
    principal_points: np.ndarray
    k1: np.ndarray
    sizes: np.ndarray


def box_reduce(image, q):
    """``image (H, W, C)`` averaged over ``q x q`` blocks: ``(H // q, W // q, C)``, same dtype.

    Pixel ``(i, j)`` of the result covers pixels ``[q i, q (i + 1))`` of the original, so a
    continuous coordinate ``x`` becomes ``x / q`` (contract convention: origin at the corner).
    Integer images are summed in a wider integer type and rounded.
    """
    h, w, c = image.shape
    hq, wq = h // q, w // q
    blocks = image[: hq * q, : wq * q].reshape(hq, q, wq, q, c)
    if image.dtype in (np.uint8, np.uint16):
        acc = np.zeros((hq, wq, c), dtype=np.uint16 if image.dtype == np.uint8 and q <= 16 else np.uint32)
        for a in range(q):
            for b in range(q):
                acc += blocks[:, a, :, b]
        acc += acc.dtype.type((q * q) // 2)
        acc //= acc.dtype.type(q * q)
        return acc.astype(image.dtype)
    acc = np.zeros((hq, wq, c), dtype=np.float32)
    for a in range(q):
        for b in range(q):
            acc += blocks[:, a, :, b]
    acc *= np.float32(1.0 / (q * q))
    return acc


def prefilter_factors(solution, projection):
    """``(M,)`` ints: by how much each photo is reduced before sampling (1 = not at all).

    The photo's pixels per output pixel at its centre is ``f_j / projection.scale`` (both are
    pixels per radian, or per unit of the extended plane); its integer part, when >= 2, is the
    box reduction that makes bilinear sampling read every photo pixel instead of skipping some
    (aliasing: moire on fine textures when the panorama is smaller than the photos).
    """
    ratio = np.asarray(solution.focals, dtype=np.float64) / projection.scale
    return np.maximum(1, np.floor(ratio + 1e-9)).astype(int)


def render_panorama(images, solution, projection, *, frame=None, blend="feather", gains=None, tile=512,
                    workers=1, out=None, prefilter=True, progress=None, cancel=None):
    """Render the panorama: ``(image (H, W, C) float32, coverage (H, W) bool)``.

    ``images`` one ``(H_j, W_j, C)`` array per solved photo (float in [0, 1], or uint8 /
    uint16 scaled to [0, 1]; never converted as a whole - only reduced copies are made, see
    ``prefilter``), ``solution`` a
    :class:`~.panorama.PanoramaSolution`, ``projection`` a :class:`Projection`; ``frame`` the
    panorama frame (``d_pan = frame @ d_world``; see :func:`level_frame`). ``blend``
    ``"feather"`` (default) or ``"average"``; ``gains (M,)`` exposure gains (see
    :func:`exposure_gains`); ``tile`` the tile side in pixels; ``workers`` threads (NumPy
    releases the GIL in the heavy loops; tiles write disjoint parts of ``out``). ``out`` an
    optional preallocated float32 ``(H, W, C)`` array. Pixels no photo covers are 0 with
    coverage False. ``prefilter`` (default True): photos with 2 or more pixels per output pixel
    are first box-reduced by that integer factor (:func:`prefilter_factors`, :func:`box_reduce`)
    - a one-level mipmap against aliasing; the reduced copies take ``1 / q^2`` of the memory.
    ``progress(fraction, message)`` after each tile and ``cancel() -> bool`` before each (raises
    :class:`Cancelled`), both on the calling thread.
    """
    if blend not in ("feather", "average"):
        raise InvalidInput(f"render_panorama: blend must be 'feather' or 'average', got {blend!r}")
    if not isinstance(projection, Projection):
        raise InvalidInput(
            "render_panorama: projection must be a Projection (see equirectangular, cylindrical, planar)"
        )
    imgs, channels = _check_inputs(images, solution)
    m = len(imgs)
    gains = np.ones(m) if gains is None else np.asarray(gains, dtype=np.float64).ravel()
    if gains.shape != (m,) or not np.all(np.isfinite(gains)) or np.any(gains <= 0):
        raise InvalidInput(f"render_panorama: gains must be {m} positive numbers, got {gains!r}")
    F = np.eye(3) if frame is None else np.asarray(frame, dtype=np.float64)
    if F.shape != (3, 3) or not np.allclose(F @ F.T, np.eye(3), atol=1e-6):
        raise InvalidInput("render_panorama: frame must be a 3 x 3 rotation matrix")
    H, W = projection.height, projection.width
    if out is None:
        out = np.empty((H, W, channels), dtype=np.float32)
    elif out.shape != (H, W, channels) or out.dtype != np.float32:
        raise InvalidInput(f"render_panorama: out must be float32 of shape {(H, W, channels)}")
    coverage = np.zeros((H, W), dtype=bool)
    tile = max(_FOOTPRINT_STEP, int(tile) // _FOOTPRINT_STEP * _FOOTPRINT_STEP)
    q = prefilter_factors(solution, projection) if prefilter else np.ones(m, dtype=int)
    view = _SamplingView(np.asarray(solution.rotations), np.asarray(solution.focals, dtype=np.float64) / q,
                         np.asarray(solution.principal_points, dtype=np.float64) / q[:, None],
                         np.asarray(solution.k1, dtype=np.float64),
                         np.array([(im.shape[1] // qj, im.shape[0] // qj) for im, qj in zip(imgs, q, strict=True)],
                                  dtype=np.float64))
    jobs = [(v0, min(v0 + tile, H), u0, min(u0 + tile, W)) for v0 in range(0, H, tile) for u0 in range(0, W, tile)]
    pool = ThreadPoolExecutor(max_workers=int(workers)) if workers and workers > 1 else None
    try:
        mapper = pool.map if pool is not None else map
        imgs = list(mapper(lambda jq: imgs[jq[0]] if jq[1] == 1 else box_reduce(imgs[jq[0]], jq[1]), enumerate(q)))
        footprint = _footprints(view, projection, F)

        stop = threading.Event()

        def run(job):
            if not stop.is_set():  # cancelled: the workers' remaining tiles do nothing
                _render_tile(imgs, view, projection, F, gains, blend, footprint, _FOOTPRINT_STEP, *job, out, coverage)

        done = mapper(run, jobs)
        try:
            for k in range(len(jobs)):
                if cancel is not None and cancel():
                    raise Cancelled(f"render_panorama: cancelled by the caller after {k} of {len(jobs)} tiles")
                next(done)
                if progress is not None:
                    progress((k + 1) / len(jobs), f"tile {k + 1}/{len(jobs)}")
        finally:
            stop.set()
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    return out, coverage


# --------------------------------------------------------------------------------------------
# Exposure compensation


def overlap_statistics(images, solution, projection, *, frame=None):
    """``(N (M, M), I (M, M))``: samples in the overlap of photos i and j, and the mean intensity
    (mean over channels) of photo i there, from point samples on the grid of ``projection``
    (use a small one: 512 x 256 is plenty)."""
    imgs, _ = _check_inputs(images, solution)
    F = np.eye(3) if frame is None else np.asarray(frame, dtype=np.float64)
    rays = projection_rays(projection, 0, projection.height, 0, projection.width).reshape(-1, 3)
    m = len(imgs)
    values = np.zeros((m, len(rays)), dtype=np.float32)
    valid = np.zeros((m, len(rays)), dtype=bool)
    for j in range(m):
        w, h = solution.sizes[j]
        px, py, front = _photo_pixels(solution.rotations[j] @ F.T, solution.focals[j], solution.principal_points[j],
                                      solution.k1[j], rays)
        inside = front & (px >= 0) & (px <= w) & (py >= 0) & (py <= h)
        sel = np.flatnonzero(inside)
        valid[j, sel] = True
        values[j, sel] = sample_bilinear(imgs[j], px[sel], py[sel]).mean(axis=1)
    vf = valid.astype(np.float64)
    counts = vf @ vf.T
    sums = (values.astype(np.float64) * vf) @ vf.T  # sums[i, j] = sum of I_i over overlap(i, j)
    with np.errstate(invalid="ignore", divide="ignore"):
        means = np.where(counts > 0, sums / np.maximum(counts, 1), 0.0)
    return counts, means


def exposure_gains(images, solution, projection=None, *, frame=None, sigma_noise=0.01, sigma_gain=0.1, size=512):
    """One gain per photo (Brown & Lowe 2007, 6) so that overlapping photos agree; ``(M,)``.

    Minimises ``sum_{i != j} N_ij ((g_i I_ij - g_j I_ji)^2 / sigma_noise^2 + (1 - g_i)^2 / sigma_gain^2)``
    (``I_ij`` the mean intensity of photo i in its overlap with j, on a render of width ``size``
    of ``projection`` - by default a fitted equirectangular one); the prior keeps the gains near
    1 (without it, all-zero gains would be optimal). Multiply photo i by ``g_i``
    (``render_panorama(..., gains=g)``).

    Brown & Lowe use ``sigma_noise = 10 / 255`` with ``sigma_gain = 0.1``; but ``I_ij`` are means
    over many pixels, far less noisy than one pixel, and with their values the prior (weight
    ``1 / sigma_gain^2 = 100`` against ``I^2 / sigma_noise^2 ~ 140`` per sample) pulls gains that
    differ by 10 % about a third of the way back to 1. The default ``sigma_noise = 0.01``
    leaves a bias of ~0.2 % there while still fixing the overall level.
    """
    F = np.eye(3) if frame is None else np.asarray(frame, dtype=np.float64)
    if projection is None:
        proj = fit_projection(solution, "equirectangular", size, frame=F)
    else:
        proj = projection.resized(size)
    N, I = overlap_statistics(images, solution, proj, frame=F)
    m = len(N)
    np.fill_diagonal(N, 0.0)
    sn2, sg2 = sigma_noise**2, sigma_gain**2
    A = np.zeros((m, m))
    b = np.zeros(m)
    # d/dg of the pair (i, j) term and of the prior, summed over ordered pairs (i != j)
    A[np.diag_indices(m)] += (N * I**2).sum(axis=1) / sn2 + N.sum(axis=1) / sg2
    A[np.diag_indices(m)] += (N * I.T**2).sum(axis=0) / sn2
    A -= (N * I * I.T) / sn2 + (N * I * I.T).T / sn2
    b += N.sum(axis=1) / sg2
    return np.linalg.solve(A, b)
