"""Brown-Conrady lens distortion on normalised image coordinates, OpenCV order.

``dist`` is a prefix of ``(k1, k2, p1, p2, k3)``: ``()``, ``(k1,)``, ``(k1, k2)``,
``(k1, k2, p1, p2)`` or all five. Not in the lecture notes; this is the model of OpenCV and
Hartley & Zisserman 7.4.
"""

import numpy as np

from .errors import InvalidInput

DIST_NAMES = ("k1", "k2", "p1", "p2", "k3")


def full_coefficients(dist):
    """Pad a prefix of ``(k1, k2, p1, p2, k3)`` to all five (missing ones are zero)."""
    dist = tuple(float(d) for d in dist)
    if len(dist) > 5:
        raise InvalidInput(f"lens distortion has at most 5 terms (k1, k2, p1, p2, k3), got {len(dist)}")
    if not all(np.isfinite(dist)):
        raise InvalidInput(f"lens distortion coefficients must be finite, got {dist}")
    return np.array(dist + (0.0,) * (5 - len(dist)))


def distort_xy(x, y, dist):
    """:func:`distort` on separate coordinate arrays ``x, y`` of any one shape; keeps their
    dtype (float32 stays float32: the coefficients enter as Python floats)."""
    if len(dist) == 0:
        return x, y
    k1, k2, p1, p2, k3 = (float(c) for c in full_coefficients(dist))
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return xd, yd


def distort(xn, dist):
    """Apply distortion to normalised points ``(..., 2)``; returns the distorted ``(..., 2)``."""
    xn = np.asarray(xn, dtype=np.float64)
    if len(dist) == 0:
        return xn.copy()
    return np.stack(distort_xy(xn[..., 0], xn[..., 1], dist), axis=-1)


def undistort(xd, dist, iterations=20):
    """Invert :func:`distort` by Gauss-Newton iterations, vectorised over points.

    Converges for distortion of practical size (a few tens of percent at the image corners).
    """
    xd = np.asarray(xd, dtype=np.float64)
    if len(dist) == 0:
        return xd.copy()
    k1, k2, p1, p2, k3 = full_coefficients(dist)
    x = xd.copy()
    for _ in range(iterations):
        u, v = x[..., 0], x[..., 1]
        r2 = u * u + v * v
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dradial = 2.0 * (k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2))  # d radial / d r2 times 2
        fx = u * radial + 2.0 * p1 * u * v + p2 * (r2 + 2.0 * u * u) - xd[..., 0]
        fy = v * radial + p1 * (r2 + 2.0 * v * v) + 2.0 * p2 * u * v - xd[..., 1]
        a = radial + u * u * dradial + 2.0 * p1 * v + 6.0 * p2 * u
        b = u * v * dradial + 2.0 * p1 * u + 2.0 * p2 * v
        d = radial + v * v * dradial + 6.0 * p1 * v + 2.0 * p2 * u
        det = a * d - b * b
        det = np.where(np.abs(det) < 1e-12, 1e-12, det)
        du = (d * fx - b * fy) / det
        dv = (a * fy - b * fx) / det
        x = np.stack([u - du, v - dv], axis=-1)
        if np.max(np.abs(du), initial=0.0) < 1e-15 and np.max(np.abs(dv), initial=0.0) < 1e-15:
            break
    return x
