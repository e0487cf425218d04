"""Choosing the two photos a multi-photo solve starts from, and telling what their geometry is.

A good initial pair shares many marks *and* has parallax: photos taken from nearly one place
(a pure rotation) or of a flat scene are related by a homography (notes 1.7, eq. 33; 3.3), and
then the epipolar geometry is not determined (rotation) or ambiguous (plane). Not in the
notes; the standard model-selection test (Torr's GRIC, "Geometric motion segmentation and
model selection", Phil. Trans. R. Soc. A 1998; also Pollefeys' and COLMAP's H/F tests):

* fit both models robustly on the pair's shared marks: a homography (``ransac_homography``)
  and a fundamental matrix (``ransac_fundamental``, projective: it does not depend on a
  guessed focal length);
* score each with ``GRIC = sum(min(e_i^2 / sigma^2, 2 (r - d))) + n d log(r) + k log(r n)``,
  ``r = 4`` (two image points), ``d = 2, k = 8`` for H and ``d = 3, k = 7`` for F, ``e_i`` the
  distance of a pair to the model in the joint 4-D image space (Sampson distance for F, half
  the symmetric transfer error for H), ``sigma`` the noise estimated from F's residuals but
  not below a quarter of the inlier threshold (F overfits data that H explains);
* the smaller GRIC wins. When H wins, ``K2^-1 H K1`` (with the known, guessed or
  homography-derived focal length, :func:`~.rotating_camera.focal_from_homography`) is
  tested for being a rotation: if it is, the photos were taken from one place ("rotation"),
  otherwise the scene is (nearly) planar ("planar"). A pair whose relative pose leaves the rays
  of its points meeting at less than ``min_angle_deg`` (median) gets the same rotation test
  and is "rotation" or "weak" (too little parallax to start from).

Among pairs of general geometry the pair with the largest ``inliers x min(1, angle / 8 deg)``
is chosen (``angle``: median triangulation angle of the relative pose's inliers), so a pair
with few marks but a wide baseline is not passed over for one with many marks and almost no
parallax.
"""

from dataclasses import dataclass

import numpy as np

from .errors import SolverError
from .fundamental import sampson_distance
from .homography import apply_homography
from .ransac import ransac_fundamental, ransac_homography, ransac_relative_pose
from .rotating_camera import focal_from_homography
from .triangulation import triangulate

GRIC_R = 4.0
GRIC_LAMBDA3 = 2.0
MEDIAN_CHI2_1 = 0.4549  # median of a chi-square variable with 1 degree of freedom
SIGMA_FLOOR_PX = 0.05
ROTATION_TOLERANCE = 0.02  # || A^T A - I ||_F for A = K2^-1 H K1 scaled to det 1
GOOD_ANGLE_DEG = 8.0
PAIR_RANSAC_ITERATIONS = 2000
H_RANSAC_ITERATIONS = 500  # a homography that explains the pair has many inliers: found fast


@dataclass
class PairAnalysis:
    """What :func:`analyse_pair` found for photos ``a`` and ``b`` (indices into the project).

    ``kind``: "general", "planar", "rotation", "weak" (little parallax) or "failed"; ``points``
    the shared point indices;
    ``R, t, inliers`` the robust relative pose (``None`` if it failed); ``score`` for ranking.
    """

    a: int
    b: int
    points: np.ndarray
    kind: str = "failed"
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    inliers: np.ndarray | None = None
    gric_h: float = np.inf
    gric_f: float = np.inf
    h_inlier_ratio: float = np.nan
    parallax_px: float = np.nan
    median_angle_deg: float = 0.0
    rotation_deviation: float = np.nan
    focal_from_h: float | None = None
    H: np.ndarray | None = None
    score: float = 0.0
    reason: str = ""

    @property
    def n_inliers(self):
        return 0 if self.inliers is None else int(self.inliers.sum())


def gric(sq_distance, sigma, d, k, r=GRIC_R):
    """Torr's geometric robust information criterion of a model (module docstring)."""
    n = len(sq_distance)
    rho = np.minimum(np.nan_to_num(sq_distance / sigma**2, nan=np.inf), GRIC_LAMBDA3 * (r - d))
    return float(rho.sum() + n * d * np.log(r) + k * np.log(r * n))


def homography_sq_distance(H, x1, x2):
    """Squared distance of pairs to the homography in the joint 4-D space, to first order:
    a quarter of the sum of the squared transfer errors both ways (``(N,)``; inf where the
    transfer fails)."""
    fwd = np.sum((apply_homography(H, x1) - x2) ** 2, axis=1)
    try:
        bwd = np.sum((apply_homography(np.linalg.inv(H), x2) - x1) ** 2, axis=1)
    except np.linalg.LinAlgError:
        bwd = np.full(len(x1), np.inf)
    return np.nan_to_num(0.25 * (fwd + bwd), nan=np.inf)


def rotation_deviation(H, K1, K2):
    """``||A^T A - I||_F`` for ``A = K2^-1 H K1`` scaled to determinant 1: 0 for a pure rotation."""
    A = np.linalg.solve(K2, H @ K1)
    det = np.linalg.det(A)
    if not np.isfinite(det) or abs(det) < 1e-300:
        return np.inf
    A = A / np.cbrt(det)
    return float(np.linalg.norm(A.T @ A - np.eye(3)))


def decompose_homography(H, K1, K2, x1=None):
    """Relative poses ``[(R, t, n), ...]`` of two photos of a plane from their homography.

    ``H (3, 3)`` maps pixels of photo 1 to photo 2; with ``A = K2^-1 H K1 = R + t n^T`` (plane
    ``n . X = 1`` in camera-1 coordinates, ``x2_cam = R x1_cam + t``). The SVD method of Ma,
    Soatto, Kosecka & Sastry ("An Invitation to 3-D Vision", 5.3.3; Faugeras & Lustman 1988):
    four solutions, of which those putting the pixels ``x1 (n, 2)`` (if given) in front of the
    plane's side of camera 1 (``n . K1^-1 x1 > 0``) are kept -- usually two, the twofold
    ambiguity of a planar scene that only a third photo resolves. ``t`` is returned with unit
    norm (the scale of a reconstruction is free); an empty list when ``A`` is a rotation
    (no translation to find).
    """
    A = np.linalg.solve(K2, H @ K1)
    s = np.linalg.svd(A, compute_uv=False)
    A = A / s[1]
    if x1 is not None and len(x1):
        h1 = np.linalg.solve(K1, np.hstack([x1, np.ones((len(x1), 1))]).T)
        # positive depth ratio: x2 ~ A x1 with both depths positive means x2^T A x1 > 0 on average
        if np.median(h1[2] * (A @ h1)[2]) < 0:
            A = -A
    w, V = np.linalg.eigh(A.T @ A)  # ascending
    s3, s2, s1 = w
    v1, v2, v3 = V[:, 2], V[:, 1], V[:, 0]
    if s1 - s3 < 1e-12:
        return []
    a, b = np.sqrt(max(1.0 - s3, 0.0)), np.sqrt(max(s1 - 1.0, 0.0))
    out = []
    for u in ((a * v1 + b * v3) / np.sqrt(s1 - s3), (a * v1 - b * v3) / np.sqrt(s1 - s3)):
        U = np.stack([v2, u, np.cross(v2, u)], axis=1)
        W = np.stack([A @ v2, A @ u, np.cross(A @ v2, A @ u)], axis=1)
        R = W @ U.T
        n = np.cross(v2, u)
        t = (A - R) @ n
        for sign in (1.0, -1.0):
            out.append((R, sign * t, sign * n))
    keep = []
    for R, t, n in out:
        if np.linalg.det(R) < 0 or np.linalg.norm(t) < 1e-12:
            continue
        if x1 is not None and len(x1):
            if np.mean(n @ h1 > 0) < 0.5:
                continue
        keep.append((R, t / np.linalg.norm(t), n))
    return keep


def median_triangulation_angle(K1, K2, R, t, x1, x2):
    """Median angle in degrees between the two rays of each pair, for the pose ``(R, t)``."""
    P = np.stack([K1 @ np.eye(3, 4), K2 @ np.hstack([R, t[:, None]])])
    X = triangulate(P, np.stack([x1, x2]))
    ok = np.isfinite(X).all(axis=1)
    if not ok.any():
        return 0.0
    c2 = -R.T @ t
    r1 = X[ok] / np.linalg.norm(X[ok], axis=1, keepdims=True)
    r2 = X[ok] - c2
    r2 /= np.linalg.norm(r2, axis=1, keepdims=True)
    return float(np.degrees(np.median(np.arccos(np.clip(np.sum(r1 * r2, axis=1), -1.0, 1.0)))))


def analyse_pair(a, b, points, x1, x2, K1, K2, *, threshold, focal_known, same_group, min_angle_deg=1.5, seed=0):
    """Robust two-view analysis of photos ``a``, ``b`` sharing ``points`` (module docstring).

    ``x1, x2 (n, 2)``: undistorted pixels of the shared points, ``K1, K2`` the intrinsics
    (known or guessed), ``threshold`` the inlier threshold in pixels, ``focal_known``: whether
    ``K1``, ``K2`` hold real focal lengths (else the rotation test estimates one from ``H``
    when both photos are of one camera). A pair whose relative pose triangulates its points at a
    median angle below ``min_angle_deg`` is "weak" (or "rotation"), never "general". Never raises
    on bad geometry: the outcome is in ``kind`` and ``reason``.
    """
    out = PairAnalysis(a, b, np.asarray(points))
    n = len(points)
    if n < 8:
        out.reason = f"{n} shared marks (8 needed)"
        return out
    try:
        F, f_inl = ransac_fundamental(x1, x2, threshold=threshold, seed=seed, max_iterations=PAIR_RANSAC_ITERATIONS)
    except SolverError as exc:
        F, f_inl = None, None
        out.reason = f"no epipolar geometry: {exc}"
    try:
        H, h_inl = ransac_homography(x1, x2, threshold=threshold, seed=seed, max_iterations=H_RANSAC_ITERATIONS)
    except SolverError:
        H, h_inl = None, None
    out.H = H

    e_h = homography_sq_distance(H, x1, x2) if H is not None else np.full(n, np.inf)
    if F is not None:
        e_f = sampson_distance(F, x1, x2) ** 2
        e_f = np.nan_to_num(e_f, nan=np.inf)
        # F has more freedom than the data need when H explains them (a 2-parameter family of F
        # then fits), so its residuals underestimate the noise: never go below the noise level
        # the inlier threshold is set for (an inlier band of about 4 sigma).
        sigma = max(np.sqrt(np.median(e_f[f_inl]) / MEDIAN_CHI2_1), threshold / 4.0, SIGMA_FLOOR_PX)
        out.gric_f = gric(e_f, sigma, d=3, k=7)
    else:
        sigma = max(threshold / 3.0, SIGMA_FLOOR_PX)
    out.gric_h = gric(e_h, sigma, d=2, k=8)
    if f_inl is not None and h_inl is not None:
        out.h_inlier_ratio = float(h_inl.sum() / max(f_inl.sum(), 1))
        if H is not None:
            warped = apply_homography(H, x1[f_inl]) - x2[f_inl]
            out.parallax_px = float(np.nanmedian(np.linalg.norm(warped, axis=1)))

    try:
        R, t, inliers = ransac_relative_pose(x1, x2, K1, K2, threshold=threshold, seed=seed,
                                             max_iterations=PAIR_RANSAC_ITERATIONS)
        out.R, out.t, out.inliers = R, t, inliers
        if inliers.sum() >= 5:
            out.median_angle_deg = median_triangulation_angle(K1, K2, R, t, x1[inliers], x2[inliers])
    except SolverError as exc:
        out.reason = out.reason or f"no relative pose: {exc}"

    homography_wins = out.gric_h <= out.gric_f
    no_parallax = out.R is not None and out.median_angle_deg < min_angle_deg
    if H is not None and (homography_wins or no_parallax or out.R is None):
        Ka, Kb = K1, K2
        if not focal_known and same_group:
            try:
                f = focal_from_homography(H, K1[:2, 2], principal_point2=K2[:2, 2])
                out.focal_from_h = f
                Ka = np.array([[f, 0, K1[0, 2]], [0, f, K1[1, 2]], [0, 0, 1.0]])
                Kb = np.array([[f, 0, K2[0, 2]], [0, f, K2[1, 2]], [0, 0, 1.0]])
            except SolverError:
                pass
        out.rotation_deviation = rotation_deviation(H, Ka, Kb)
        if out.rotation_deviation < ROTATION_TOLERANCE:
            out.kind = "rotation"
            out.reason = (f"a homography explains the marks and it is a rotation (deviation "
                          f"{out.rotation_deviation:.3g}): the photos were taken from one place")
        elif homography_wins:
            out.kind = "planar"
            out.reason = "a homography explains the marks: the marked points lie (nearly) on one plane"
        elif no_parallax:
            out.kind = "weak"
            out.reason = f"the rays of the shared points meet at {out.median_angle_deg:.2f} degrees (little parallax)"
        else:
            out.kind = "failed"
    elif out.R is not None:
        out.kind = "general"
    if out.R is not None and out.kind in ("general", "planar"):
        out.score = out.n_inliers * min(1.0, out.median_angle_deg / GOOD_ANGLE_DEG)
    return out
