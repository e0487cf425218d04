"""The perspective camera of the contract: ``x_cam = R @ X + t``, ``x ~ K @ distort(x_cam)``.

Pixel coordinates have their origin at the top-left corner of the image, x right, y down
(notes 1.7, eq. 28 for ``K``; 1.9, eq. 53-54 for the projection matrix).
"""

import numpy as np

from .distortion import distort, full_coefficients, undistort
from .errors import InvalidInput
from .validation import as_matrix, as_points


class Camera:
    """A perspective camera.

    ``K (3, 3)`` intrinsics ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``, ``R (3, 3)`` rotation
    world -> camera, ``t (3,)`` translation, ``dist`` a prefix of ``(k1, k2, p1, p2, k3)``,
    ``width`` and ``height`` of the image in pixels (0 when unknown).
    """

    __slots__ = ("K", "R", "t", "dist", "width", "height")

    def __init__(self, K, R, t, dist=(), width=0, height=0):
        self.K = as_matrix(K, (3, 3), "K", func="Camera")
        self.R = as_matrix(R, (3, 3), "R", func="Camera")
        self.t = as_matrix(np.ravel(t), (3,), "t", func="Camera")
        full_coefficients(dist)
        self.dist = tuple(float(d) for d in dist)
        if abs(self.K[2, 2] - 1.0) > 1e-9 or abs(self.K[1, 0]) + abs(self.K[2, 0]) + abs(self.K[2, 1]) > 1e-12:
            raise InvalidInput(f"Camera: K must be upper triangular with K[2, 2] = 1, got {self.K.tolist()}")
        if self.K[0, 0] <= 0 or self.K[1, 1] <= 0:
            raise InvalidInput(f"Camera: focal lengths must be positive, got fx={self.K[0, 0]}, fy={self.K[1, 1]}")
        self.width = int(width)
        self.height = int(height)

    @property
    def P(self):
        """The 3 x 4 projection matrix ``K [R | t]`` (without distortion)."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    @property
    def center(self):
        """Camera centre in world coordinates, ``C = -R.T @ t``."""
        return -self.R.T @ self.t

    def to_camera(self, X):
        """World points ``(N, 3)`` -> camera-frame points ``(N, 3)``."""
        X = as_points(X, 3, "X", func="Camera.project")
        return X @ self.R.T + self.t

    def project(self, X):
        """Pixel coordinates ``(N, 2)`` of world points ``(N, 3)``, lens distortion applied.

        Points on or behind the camera plane (depth <= 0) come back as NaN.
        """
        Xc = self.to_camera(X)
        depth = Xc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = Xc[:, :2] / depth[:, None]
        xn[depth <= 0] = np.nan
        return self.pixels_from_normalized(xn)

    def pixels_from_normalized(self, xn):
        """Distort normalised coordinates ``(N, 2)`` and map them through ``K``."""
        xd = distort(xn, self.dist)
        K = self.K
        return np.stack([K[0, 0] * xd[:, 0] + K[0, 1] * xd[:, 1] + K[0, 2], K[1, 1] * xd[:, 1] + K[1, 2]], axis=-1)

    def normalized_from_pixels(self, x):
        """Inverse of :meth:`pixels_from_normalized`: undistorted normalised coordinates."""
        x = as_points(x, 2, "x", func="Camera.normalized_from_pixels")
        K = self.K
        yd = (x[:, 1] - K[1, 2]) / K[1, 1]
        xd = (x[:, 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
        return undistort(np.stack([xd, yd], axis=-1), self.dist)

    def copy(self):
        return Camera(self.K.copy(), self.R.copy(), self.t.copy(), self.dist, self.width, self.height)

    def __repr__(self):
        return (
            f"Camera(fx={self.K[0, 0]:.6g}, fy={self.K[1, 1]:.6g}, cx={self.K[0, 2]:.6g}, "
            f"cy={self.K[1, 2]:.6g}, center={np.round(self.center, 6).tolist()}, dist={self.dist}, "
            f"size={self.width}x{self.height})"
        )


def intrinsic_matrix(fx, fy=None, cx=0.0, cy=0.0, skew=0.0):
    """Build ``K`` from its five parameters (``fy`` defaults to ``fx``)."""
    fy = fx if fy is None else fy
    return np.array([[fx, skew, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
