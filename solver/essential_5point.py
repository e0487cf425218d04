"""The 5-point minimal solver for the essential matrix, batched (Stewenius, Engels & Nister 2006).

Five pairs of normalised image points ``y = K^-1 [x; 1]`` give five epipolar constraints
``y2^T E y1 = 0`` (notes 2.4, eq. 94), so ``E`` lies in the 4-dimensional null space of the
5 x 9 design matrix: ``E = x X + y Y + z Z + W``. An essential matrix also satisfies
``det E = 0`` and the trace constraint ``2 E E^T E - tr(E E^T) E = 0`` (the cubic form of the
equal-singular-value condition, notes eq. 109; Hartley & Zisserman 9.6), ten cubic equations in
``(x, y, z)``. The notes stop at the linear 8-point method; this is the standard minimal
method beyond them:

1. expand the ten cubics into a 10 x 20 coefficient matrix over the monomials of degree <= 3,
   the ten cubic monomials first;
2. Gauss-Jordan elimination of the cubic block (one 10 x 10 solve) writes every cubic
   monomial as a combination of the ten monomials ``b = (x^2, xy, xz, y^2, yz, z^2, x, y, z, 1)``,
   which form a basis of the quotient ring (a Groebner basis in graded reverse-lexicographic
   order, generically): up to 10 solutions;
3. multiplication by ``x`` maps every basis monomial to a basis monomial or to one of the six
   cubic monomials ``x^3, x^2y, x^2z, xy^2, xyz, xz^2`` just reduced: that 10 x 10 action matrix
   has the vectors ``b(x, y, z)`` of the solutions as eigenvectors, from which ``x, y, z`` are
   read off (``b[6:9] / b[9]``), then (optionally) polished by two Gauss-Newton steps on the
   ten cubics.

Everything is vectorised over a stack of samples: the polynomial products are small batched
matrix products, the elimination one stacked solve and the eigen-decomposition one stacked
``numpy.linalg.eig``. Complex eigenvalues are dropped (they are not real solutions).
"""

import numpy as np

from .errors import InvalidInput
from .validation import as_point_pairs

# Monomials x^a y^b z^c as exponent triples, in the order of the coefficient matrix columns.
_CUBIC = [(3, 0, 0), (2, 1, 0), (2, 0, 1), (1, 2, 0), (1, 1, 1),
          (1, 0, 2), (0, 3, 0), (0, 2, 1), (0, 1, 2), (0, 0, 3)]
_BASIS = [(2, 0, 0), (1, 1, 0), (1, 0, 1), (0, 2, 0), (0, 1, 1),
          (0, 0, 2), (1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, 0)]
_ALL = _CUBIC + _BASIS
_LINEAR = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, 0)]  # coefficients of x, y, z, 1
_QUADRATIC = _BASIS  # every monomial of degree <= 2


def _product_tensor(left, right, out):
    """``T (len(left), len(right), len(out))`` with ``T[i, j, k] = 1`` when
    ``left[i] * right[j] == out[k]``: contracting two coefficient vectors with it multiplies
    the polynomials."""
    index = {m: k for k, m in enumerate(out)}
    T = np.zeros((len(left), len(right), len(out)))
    for i, a in enumerate(left):
        for j, b in enumerate(right):
            T[i, j, index[tuple(p + q for p, q in zip(a, b, strict=True))]] = 1.0
    return T


_LL = _product_tensor(_LINEAR, _LINEAR, _QUADRATIC).reshape(16, 10)
_QL = _product_tensor(_QUADRATIC, _LINEAR, _ALL).reshape(40, 20)

# Row i of the action matrix of x: x * BASIS[i] is either a cubic monomial (reduced by the
# elimination: the row is minus that row of the reduced matrix) or a basis monomial (a unit row).
_X_TIMES_BASIS = [_ALL.index((a + 1, b, c)) for a, b, c in _BASIS]


def _constraint_matrix(L):
    """The ``(B, 10, 20)`` coefficients of the ten cubic constraints for ``E(x, y, z)``.

    ``L (B, 3, 3, 4)``: every entry of ``E`` as a linear polynomial in ``(x, y, z, 1)``.
    Rows 0-8: ``(E E^T - tr(E E^T) / 2 I) E = 0`` (equivalent to the trace constraint);
    row 9: ``det E = 0``.
    """
    B = L.shape[0]
    # the contractions as batched matmuls (several times faster than einsum for these shapes)
    # E E^T: entry (i, k) = sum_j E_ij E_kj, quadratic: [(i, p), j] @ [j, (k, q)]
    Lt = np.swapaxes(L, 2, 3).reshape(B, 12, 3)  # rows (i, p), columns j
    outer = (Lt @ np.swapaxes(Lt, 1, 2)).reshape(B, 3, 4, 3, 4).transpose(0, 1, 3, 2, 4)  # (b, i, k, p, q)
    EEt = outer.reshape(B, 3, 3, 16) @ _LL  # (B, 3, 3, 10)
    half_trace = 0.5 * (EEt[:, 0, 0] + EEt[:, 1, 1] + EEt[:, 2, 2])
    for i in range(3):
        EEt[:, i, i] -= half_trace
    # (E E^T - tr / 2) E: entry (i, l) = sum_k EEt_ik E_kl: [(i, r), k] @ [k, (l, p)]
    prod = (np.swapaxes(EEt, 2, 3).reshape(B, 30, 3) @ L.reshape(B, 3, 12)).reshape(B, 3, 10, 3, 4)
    cubic = prod.transpose(0, 1, 3, 2, 4).reshape(B, 3, 3, 40) @ _QL  # (B, 3, 3, 20)
    # det E = sum_j (E_0 x E_1)_j E_2j, the cross product as quadratics
    cross = (L[:, 0, :, None, :, None] * L[:, 1, None, :, None, :]).reshape(B, 3, 3, 16) @ _LL  # (B, 3, 3, 10)
    cof = np.stack([cross[:, 1, 2] - cross[:, 2, 1], cross[:, 2, 0] - cross[:, 0, 2],
                    cross[:, 0, 1] - cross[:, 1, 0]], axis=1)
    det = (np.swapaxes(cof, 1, 2) @ L[:, 2]).reshape(B, 40) @ _QL  # (B, 20): sum_j cof_jr L2_jp
    return np.concatenate([cubic.reshape(B, 9, 20), det[:, None, :]], axis=1)




def _monomials(xyz):
    """The 20 monomials ``(K, 20)`` of ``_ALL`` at points ``xyz (K, 3)``, by products (no ``pow``)."""
    x, y, z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    one = np.ones_like(x)
    xx, xy, xz, yy, yz, zz = x * x, x * y, x * z, y * y, y * z, z * z
    return np.stack([xx * x, xx * y, xx * z, x * yy, xy * z, x * zz, yy * y, yy * z, y * zz, zz * z,
                     xx, xy, xz, yy, yz, zz, x, y, z, one], axis=1)


def _monomial_gradients(xyz):
    """``(K, 20, 3)``: the derivatives of the monomials of ``_ALL`` by ``x, y, z``."""
    x, y, z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    o, n = np.ones_like(x), np.zeros_like(x)
    xx, xy, xz, yy, yz, zz = x * x, x * y, x * z, y * y, y * z, z * z
    dx = [3 * xx, 2 * xy, 2 * xz, yy, yz, zz, n, n, n, n, 2 * x, y, z, n, n, n, o, n, n, n]
    dy = [n, xx, n, 2 * xy, xz, n, 3 * yy, 2 * yz, zz, n, n, x, n, 2 * y, z, n, n, o, n, n]
    dz = [n, n, xx, n, xy, 2 * xz, n, yy, 2 * yz, 3 * zz, n, n, x, n, y, 2 * z, n, n, o, n]
    return np.stack([np.stack(dx, 1), np.stack(dy, 1), np.stack(dz, 1)], axis=2)


def _polish(xyz, M, steps=2):
    """Gauss-Newton steps on the ten cubic constraints ``M (K, 10, 20) @ monomials(x, y, z) = 0``.

    The eigenvectors of the action matrix carry the rounding of the elimination; two steps
    bring the solutions to machine precision (from ~1e-9 to ~1e-14 typically). A step that
    does not lower the residual is not taken.
    """
    res = (M @ _monomials(xyz)[:, :, None])[..., 0]
    for _ in range(steps):
        J = M @ _monomial_gradients(xyz)  # (K, 10, 3)
        A = np.swapaxes(J, 1, 2) @ J
        g = (np.swapaxes(J, 1, 2) @ res[:, :, None])[..., 0]
        ok = np.abs(np.linalg.det(A)) > 1e-300
        step = np.zeros_like(xyz)
        if ok.any():
            step[ok] = np.linalg.solve(A[ok], g[ok][..., None])[..., 0]
        new = xyz - step
        new_res = (M @ _monomials(new)[:, :, None])[..., 0]
        better = (new_res**2).sum(axis=1) < (res**2).sum(axis=1)
        xyz = np.where(better[:, None], new, xyz)
        res = np.where(better[:, None], new_res, res)
    return xyz


def essential_5point_batch(y1, y2, imag_tol=1e-6, polish=True):
    """All essential matrices of ``B`` 5-pair samples of normalised image coordinates.

    ``y1, y2 (B, 5, 2)``: points ``K^-1 [x; 1]`` (dehomogenised) in view 1 and view 2, with
    ``y2^T E y1 = 0``. Returns ``(E (K, 3, 3), owner (K,))``: up to 10 candidates per sample,
    each of unit Frobenius norm; degenerate samples contribute none. ``polish=False`` skips
    the Gauss-Newton polish (solutions then fit to ~1e-9 instead of ~1e-14, plenty for RANSAC
    hypotheses, which are refined on their inliers anyway; it is most of the cost).
    """
    B = y1.shape[0]
    h1 = np.concatenate([y1, np.ones((B, 5, 1))], axis=2)
    h2 = np.concatenate([y2, np.ones((B, 5, 1))], axis=2)
    A = (h2[:, :, :, None] * h1[:, :, None, :]).reshape(B, 5, 9)
    # the null space from a complete QR of A^T (3x cheaper than the SVD for stacks of 5 x 9):
    # the last four columns of Q are orthogonal to the five rows of A; the diagonal of R tells the rank
    q, r = np.linalg.qr(np.swapaxes(A, 1, 2), mode="complete")  # q (B, 9, 9), r (B, 9, 5)
    diag = np.abs(np.diagonal(r[:, :5, :5], axis1=1, axis2=2))
    rank_ok = diag.min(axis=1) > 1e-10 * diag.max(axis=1)
    basis = np.swapaxes(q[:, :, 5:], 1, 2)  # (B, 4, 9): X, Y, Z, W
    L = np.transpose(basis.reshape(B, 4, 3, 3), (0, 2, 3, 1))  # (B, 3, 3, 4)
    M = _constraint_matrix(L)
    cubic_block, rest = M[:, :, :10], M[:, :, 10:]
    det = np.linalg.det(cubic_block)
    scale = np.prod(np.linalg.norm(cubic_block, axis=2), axis=1)
    ok = rank_ok & (np.abs(det) > 1e-13 * scale) & np.isfinite(det)
    samples = np.flatnonzero(ok)
    if samples.size == 0:
        return np.empty((0, 3, 3)), np.empty(0, dtype=np.intp)
    reduced = np.linalg.solve(cubic_block[ok], rest[ok])  # cubic monomial k = -reduced[k] @ b
    n = samples.size
    action = np.zeros((n, 10, 10))
    for i, k in enumerate(_X_TIMES_BASIS):
        if k < 10:
            action[:, i, :] = -reduced[:, k, :]
        else:
            action[:, i, k - 10] = 1.0
    values, vectors = np.linalg.eig(action)  # vectors[:, :, j]: b at solution j
    real = np.abs(values.imag) <= imag_tol * np.maximum(1.0, np.abs(values.real))
    which, j = np.nonzero(real)
    v = vectors[which, :, j]  # (K, 10) complex, real up to a complex factor
    w = v[:, 9]
    good = np.abs(w) > 1e-12 * np.abs(v).max(axis=1)
    which, v, w = which[good], v[good], w[good]
    xyz = (v[:, 6:9] / w[:, None]).real
    if polish:
        xyz = _polish(xyz, M[samples[which]])
    coef = np.concatenate([xyz, np.ones((len(xyz), 1))], axis=1)  # (K, 4)
    E = (coef[:, None, :] @ basis[samples[which]])[:, 0].reshape(-1, 3, 3)
    E /= np.linalg.norm(E, axis=(1, 2), keepdims=True)
    finite = np.isfinite(E).all(axis=(1, 2))
    return E[finite], samples[which][finite]


def essential_5point(y1, y2):
    """All essential matrices fitting exactly 5 pairs of normalised image points: a list.

    ``y1, y2 (5, 2)`` are normalised coordinates ``K^-1 [x; 1]`` (use
    :func:`~.essential.normalized_coordinates` on pixels). Returns 0 to 10 matrices ``E`` with
    ``y2^T E y1 = 0``, ``||E||_F = 1``; a RANSAC loop tells the right one by the other points
    (or use :func:`~.essential.decompose_essential` and cheirality on more points).
    """
    func = "essential_5point"
    y1, y2 = as_point_pairs(y1, y2, 2, 2, ("y1", "y2"), func=func, min_count=5)
    if len(y1) != 5:
        raise InvalidInput(f"{func} takes exactly 5 point pairs, got {len(y1)}; use fit_essential for 8 or more")
    E, _ = essential_5point_batch(y1[None], y2[None])
    return list(E)
