"""Small linear-algebra helpers used by every estimator.

Notes section numbers refer to the lecture notes "Geometric Computing in Image Analysis and
Visualization" (``shared/seed``).
"""

import numpy as np

from .errors import DegenerateInput


def null_vector(A):
    """Unit vector ``x`` minimising ``||A x||`` (notes 5.2.2, eq. 66-71).

    The right singular vector of the smallest singular value; ``A`` is ``(..., m, n)`` and the
    result ``(..., n)``. Also returns the singular values so callers can judge the rank.
    """
    # Thin SVD when A is tall: the full one would also build the (m, m) left factor, which costs
    # 100x more for a few hundred rows and is not needed; wide A needs the full V for its null space.
    _, s, vt = np.linalg.svd(A, full_matrices=A.shape[-2] < A.shape[-1])
    return vt[..., -1, :], s


def hartley_normalization(points):
    """Similarity ``T`` moving the centroid to 0 and the mean distance to ``sqrt(dim)``.

    Hartley's isotropic normalisation, the scaled form of the centring of notes 5.3.1
    (eq. 240-242). ``points`` is ``(N, d)``; returns ``(normalised (N, d), T (d+1, d+1))`` with
    ``normalised = (T @ [p; 1])[:d]``. Raises :class:`DegenerateInput` if all points coincide.
    """
    dim = points.shape[1]
    centroid = points.mean(axis=0)
    centred = points - centroid
    mean_dist = np.sqrt((centred**2).sum(axis=1)).mean()
    scale_ref = np.abs(points).max() if points.size else 0.0
    if not np.isfinite(mean_dist) or mean_dist <= 1e-12 * max(1.0, scale_ref):
        raise DegenerateInput(
            f"all {points.shape[0]} points are at the same place; mark points spread over the image"
        )
    scale = np.sqrt(dim) / mean_dist
    T = np.eye(dim + 1)
    T[:dim, :dim] *= scale
    T[:dim, dim] = -scale * centroid
    return centred * scale, T


def homogeneous(points):
    """``(..., d)`` -> ``(..., d+1)`` with a trailing 1."""
    return np.concatenate([points, np.ones(points.shape[:-1] + (1,))], axis=-1)


def skew(v):
    """Cross-product matrix ``[v]x`` (notes eq. 96) of ``(..., 3)`` vectors: ``[v]x @ p = v x p``."""
    v = np.asarray(v, dtype=np.float64)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def normalize_sign_frobenius(M):
    """``M / ||M||_F`` with the largest-magnitude entry made positive (the contract's rule)."""
    M = np.asarray(M, dtype=np.float64)
    norm = np.linalg.norm(M)
    if not np.isfinite(norm) or norm == 0.0:
        raise DegenerateInput("the estimated matrix is zero; the input points do not determine it")
    M = M / norm
    flat = M.ravel()
    if flat[np.argmax(np.abs(flat))] < 0:
        M = -M
    return M


def normalize_projection(P):
    """Scale a 3 x 4 camera so ``||P[2, :3]|| = 1`` and ``det(P[:, :3]) > 0`` where finite."""
    P = np.asarray(P, dtype=np.float64)
    n = np.linalg.norm(P[2, :3])
    if n < 1e-300:
        return normalize_sign_frobenius(P)
    P = P / n
    if np.linalg.det(P[:, :3]) < 0:
        P = -P
    return P


def rq(M):
    """RQ decomposition ``M = U @ Q`` of a 3 x 3 matrix: ``U`` upper triangular with a positive
    diagonal, ``Q`` orthogonal (notes 2.3, eq. 79-88, done with Householder QR for stability)."""
    flip = np.eye(3)[::-1]
    q, r = np.linalg.qr((flip @ M).T)
    U = flip @ r.T @ flip
    Q = flip @ q.T
    signs = np.sign(np.diag(U))
    signs[signs == 0] = 1.0
    U = U * signs  # scales the columns of U
    Q = signs[:, None] * Q
    return U, Q


def nearest_rotation(M):
    """The rotation closest to ``M`` in the Frobenius norm (SVD projection, det = +1)."""
    u, _, vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt
