"""Synthetic scenes with known cameras, for tests, benchmarks and samples.

Nothing here is used by the estimators themselves: it makes ground truth to check them against.
"""

import numpy as np

from .camera import Camera, intrinsic_matrix


def look_at(center, target, up=(0.0, 0.0, 1.0)):
    """Rotation ``R`` (world -> camera) of a camera at ``center`` looking at ``target``.

    Camera axes follow the contract: +z forward, +x right, +y down; ``up`` is world up.
    """
    center = np.asarray(center, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - center
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(right) < 1e-9:
        right = np.cross(forward, np.array([0.0, 1.0, 0.0]))
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return np.stack([right, down, forward])


def camera_looking_at(center, target, K, dist=(), width=0, height=0, up=(0.0, 0.0, 1.0)):
    """A :class:`Camera` at ``center`` looking at ``target``."""
    R = look_at(center, target, up)
    return Camera(K, R, -R @ np.asarray(center, dtype=np.float64), dist, width, height)


def random_scene(
    n_points=50,
    n_cameras=2,
    *,
    seed=0,
    width=1280,
    height=960,
    focal=1000.0,
    dist=(),
    radius=6.0,
    spread=1.5,
    planar=False,
    arc_deg=60.0,
):
    """Cameras on an arc around a cloud of points at the origin, all points in view.

    Returns ``(cameras, X (N, 3))``. ``planar`` puts all points on the plane z = 0.
    Cameras are spaced over ``arc_deg`` degrees of azimuth at distance ``radius``, with a
    little random jitter in position and focal length so no two are alike.
    """
    rng = np.random.default_rng(seed)
    X = rng.uniform(-spread, spread, size=(n_points, 3))
    if planar:
        X[:, 2] = 0.0
    cameras = []
    azimuths = np.radians(np.linspace(-arc_deg / 2, arc_deg / 2, n_cameras)) if n_cameras > 1 else [0.0]
    for az in azimuths:
        elevation = np.radians(25.0 + rng.uniform(-5, 5))
        center = radius * np.array([np.sin(az) * np.cos(elevation), -np.cos(az) * np.cos(elevation), np.sin(elevation)])
        center += rng.normal(scale=0.1, size=3)
        f = focal * rng.uniform(0.95, 1.05)
        K = intrinsic_matrix(f, f, width / 2 + rng.uniform(-10, 10), height / 2 + rng.uniform(-10, 10))
        cameras.append(camera_looking_at(center, rng.normal(scale=0.1, size=3), K, dist, width, height))
    return cameras, X


def project_all(cameras, X, noise=0.0, seed=0):
    """Marks ``(M, N, 2)`` of points ``X`` in every camera, with Gaussian pixel ``noise``."""
    rng = np.random.default_rng(seed)
    x = np.stack([cam.project(X) for cam in cameras])
    if noise:
        x = x + rng.normal(scale=noise, size=x.shape)
    return x
