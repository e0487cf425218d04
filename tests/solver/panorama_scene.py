"""Synthetic rotating sets for the panorama tests and benchmark: a textured "room" as a function
of direction, photos sampled from it at each camera's pixel rays, and marks.

The pattern is defined on world directions in the contract's frame (y down): longitude
``lon = atan2(x, z)``, latitude ``lat = atan2(-y, hypot(x, z))`` (positive up). It is a smooth
colour gradient plus a soft checkerboard ``A tanh(3 sin(12 lon) sin(12 lat))`` faded out towards
the poles (``cos^2 lat``) so it stays smooth there. Its values stay within [0.1, 0.85] so known
exposure gains up to 1.15 do not clip.
"""

import numpy as np

from solver.rotating_camera import rotation_about_y

CHECKER_AMPLITUDE = 0.12
CHECKER_FREQUENCY = 12


def pattern(d):
    """Colour ``(..., 3)`` float32 of unit directions ``d (..., 3)``."""
    d = np.asarray(d, dtype=np.float64)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    lon = np.arctan2(x, z)
    horiz = np.hypot(x, z)
    lat = np.arctan2(-y, horiz)
    waves = np.sin(CHECKER_FREQUENCY * lon) * np.sin(CHECKER_FREQUENCY * lat)
    checker = CHECKER_AMPLITUDE * np.tanh(3.0 * waves) * horiz**2
    base = 0.47 + checker
    out = np.stack([base + 0.15 * x, base + 0.15 * y, base + 0.15 * z], axis=-1)
    return out.astype(np.float32)


def rotation_xyz(yaw, pitch, roll):
    """World -> camera rotation of a camera turned by ``yaw`` about world y (degrees), then
    tilted by ``pitch`` about its x axis and rolled by ``roll`` about its z axis."""
    a, b, c = np.radians([pitch, roll, yaw])
    Rx = np.array([[1, 0, 0], [0, np.cos(a), np.sin(a)], [0, -np.sin(a), np.cos(a)]])
    Rz = np.array([[np.cos(b), np.sin(b), 0], [-np.sin(b), np.cos(b), 0], [0, 0, 1]])
    return Rz @ Rx @ rotation_about_y(c)


def ring_rotations(n, rng, *, tilt_deg=4.0, roll_deg=3.0):
    """``n`` cameras spaced over 360 degrees of yaw with small random pitch and roll."""
    yaws = np.arange(n) * 360.0 / n + rng.uniform(-3, 3, n)
    return np.stack([rotation_xyz(y, rng.uniform(-tilt_deg, tilt_deg), rng.uniform(-roll_deg, roll_deg)) for y in yaws])


def render_photo(R, f, width, height, *, gain=1.0, rows=256, dtype=np.float32):
    """Photo ``(height, width, 3)`` of :func:`pattern` seen by a camera at the origin with
    rotation ``R``, focal ``f``, principal point at the centre; pixel centres sampled exactly.
    ``dtype=np.uint8`` quantises (rounding) to 8 bits."""
    out = np.empty((height, width, 3), dtype=dtype)
    u = (np.arange(width) + 0.5 - width / 2.0) / f
    for r0 in range(0, height, rows):
        v = (np.arange(r0, min(r0 + rows, height)) + 0.5 - height / 2.0) / f
        cam = np.stack(np.broadcast_arrays(u[None, :], v[:, None], 1.0), axis=-1)
        world = cam @ R  # rows: R^T x
        world /= np.linalg.norm(world, axis=-1, keepdims=True)
        value = pattern(world) * gain
        if dtype == np.uint8:
            out[r0 : r0 + len(v)] = np.clip(np.rint(value * 255.0), 0, 255).astype(np.uint8)
        else:
            out[r0 : r0 + len(v)] = value
    return out


def marks_for(rotations, f, width, height, directions, *, noise=0.5, seed=0, centers=None, depths=None, k1=0.0):
    """Marks of world points in each photo: ``(obs_photo, obs_point, obs_xy)``.

    Points are ``directions * depths`` (unit depth by default: only directions matter for a
    rotating camera); ``centers (M, 3)`` moves the cameras (parallax). Only points in front of a
    camera and inside its image are marked; only points marked on 2 or more photos are kept
    (re-indexed). Gaussian ``noise`` in pixels.
    """
    rng = np.random.default_rng(seed)
    X = directions * (1.0 if depths is None else depths[:, None])
    m = len(rotations)
    centers = np.zeros((m, 3)) if centers is None else centers
    xy = np.full((m, len(X), 2), np.nan)
    for j in range(m):
        xc = (X - centers[j]) @ rotations[j].T
        front = xc[:, 2] > 1e-6
        xn = xc[:, :2] / np.where(front, xc[:, 2], 1.0)[:, None]
        r2 = np.sum(xn**2, axis=1)
        if k1 < 0:  # beyond r^2 = 1 / (3 |k1|) the radial model folds back: such points are not seen
            front &= r2 < 1.0 / (3.0 * -k1)
        xn = xn * (1.0 + k1 * r2)[:, None]
        px = f * xn + [width / 2.0, height / 2.0]
        inside = front & (px[:, 0] > 1) & (px[:, 0] < width - 1) & (px[:, 1] > 1) & (px[:, 1] < height - 1)
        xy[j, inside] = px[inside]
    seen = np.isfinite(xy[..., 0])
    keep = seen.sum(axis=0) >= 2
    xy, seen = xy[:, keep], seen[:, keep]
    photo, point = np.nonzero(seen)
    obs = xy[photo, point] + rng.normal(scale=noise, size=(len(photo), 2))
    return photo, point, obs


def random_directions(n, rng, max_lat_deg=35.0):
    """``n`` unit directions with latitude within ``max_lat_deg`` (uniform on that band)."""
    lon = rng.uniform(-np.pi, np.pi, n)
    s = rng.uniform(-np.sin(np.radians(max_lat_deg)), np.sin(np.radians(max_lat_deg)), n)
    c = np.sqrt(1 - s**2)
    return np.stack([c * np.sin(lon), -s, c * np.cos(lon)], axis=1)


def ring_scene(n_cameras=10, *, seed=0, width=640, height=480, focal=460.0, n_directions=2000, noise=0.5, k1=0.0):
    """A 360 degree rotating set: ``dict`` with ``rotations`` (true, world -> camera), ``focal``,
    ``size``, and marks ``obs_photo, obs_point, obs_xy``."""
    rng = np.random.default_rng(seed)
    R = ring_rotations(n_cameras, rng)
    d = random_directions(n_directions, rng)
    photo, point, xy = marks_for(R, focal, width, height, d, noise=noise, seed=seed + 1, k1=k1)
    return {"rotations": R, "focal": focal, "size": (width, height), "obs_photo": photo, "obs_point": point,
            "obs_xy": xy, "marks": (photo, point, xy, [(width, height)] * n_cameras)}


def relative_to_first(R):
    """Rotations ``R_j R_0^T``: the gauge of the solver (world = photo 0's camera frame)."""
    return R @ R[0].T
