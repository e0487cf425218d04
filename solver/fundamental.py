"""The fundamental matrix of two uncalibrated views (notes 2.8-2.10, 5.3).

Convention (the contract's, as OpenCV): ``x2^T F x1 = 0`` for a point seen at ``x1`` in view 1
and ``x2`` in view 2, i.e. ``F`` maps points of view 1 to epipolar lines of view 2. The notes
write the same relation as ``p_b^T F p_a = 0`` in eq. 127 (a = view 1, b = view 2) but swap the
roles in 5.3.1 (eq. 235) and in the summary 2.12; here it is always ``x2^T F x1``.

Results are normalised to ``||F||_F = 1`` with the largest-magnitude entry positive.
"""

import numpy as np

from .errors import DegenerateInput, InvalidInput
from .linalg import hartley_normalization, homogeneous, normalize_sign_frobenius, null_vector, skew
from .validation import as_matrix, as_point_pairs

# Relative size below which a singular value counts as zero. The design matrices are built
# from Hartley-normalised coordinates (entries of order 1), so this is far above rounding
# (~1e-16) and far below anything a real scene or 0.5 px of noise produces (~1e-4).
RANK_TOL = 1e-9


def hartley_normalize_named(points, name, func):
    """:func:`~.linalg.hartley_normalization` whose error message names ``func`` and ``name``."""
    try:
        return hartley_normalization(points)
    except DegenerateInput as exc:
        raise DegenerateInput(f"{func}: {name}: {exc}") from None


def fundamental_design_matrix(x1, x2):
    """The ``(N, 9)`` matrix ``A`` of eq. 234: row ``i`` is ``kron(x2_i, x1_i)`` (homogeneous).

    With ``f = F.ravel()`` (row-major), ``A @ f`` is the vector of ``x2_i^T F x1_i``. The notes
    order the unknowns differently (5.3); the row-major order here matches ``F.reshape(3, 3)``.
    """
    h1, h2 = homogeneous(x1), homogeneous(x2)
    return (h2[:, :, None] * h1[:, None, :]).reshape(len(x1), 9)


def enforce_rank2(F):
    """The rank-2 matrix nearest to ``F`` in the Frobenius norm (notes 5.3.2).

    Sets the *smallest* singular value to zero (the notes' list says ``sigma_1``, meaning the
    least one in their ordering).
    """
    u, s, vt = np.linalg.svd(F)
    return (u * np.array([s[0], s[1], 0.0])) @ vt


def _check_rank(s, needed, count, func, what):
    """Raise :class:`DegenerateInput` if the design matrix has rank below ``needed``."""
    if s[0] == 0.0 or s[needed - 1] <= RANK_TOL * s[0]:
        raise DegenerateInput(
            f"{func}: the {count} point pairs do not determine a unique {what} (their design matrix "
            f"has rank below {needed}): all scene points on one plane, a camera that only rotated, "
            "duplicated or collinear points all leave a whole family of solutions; "
            "mark points at different depths and move the camera between the photos"
        )


def fit_fundamental(x1, x2, method="8point"):
    """Fundamental matrix ``F (3, 3)`` with ``x2^T F x1 = 0``, normalised ``||F||_F = 1``.

    ``x1, x2`` are ``(N, 2)`` matching pixel coordinates in view 1 and view 2.

    ``method="8point"`` (default): the normalised 8-point algorithm, ``N >= 8``: Hartley
    normalisation of both point sets (5.3.1), the unit null vector of the design matrix
    (eq. 234, solved by SVD as in 5.2.2) as the algebraic least-squares fit over all pairs,
    rank 2 imposed by zeroing the smallest singular value (5.3.2), then denormalised (eq. 239).

    ``method="7point"``: exactly 7 pairs, the minimal solver (Hartley & Zisserman 11.1.2;
    the notes stop at 8 points). Up to three matrices fit 7 pairs exactly; this returns the
    first of :func:`fundamental_7point`'s list (see there for the order). Code that can judge
    the candidates against more data (RANSAC) should call :func:`fundamental_7point`.

    Raises :class:`NotEnoughData` for too few pairs, :class:`InvalidInput` for NaN/inf or a
    wrong shape, :class:`DegenerateInput` when the pairs do not determine one ``F`` (a planar
    scene or a pure camera rotation gives a family of them; so do duplicated or collinear
    points).
    """
    func = "fit_fundamental"
    if method == "7point":
        return fundamental_7point(x1, x2, func=func)[0]
    if method != "8point":
        raise InvalidInput(f"{func}: method must be '8point' or '7point', got {method!r}")
    x1, x2 = as_point_pairs(x1, x2, 2, 2, ("x1", "x2"), func=func, min_count=8)
    n1, T1 = hartley_normalize_named(x1, "x1", func)
    n2, T2 = hartley_normalize_named(x2, "x2", func)
    f, s = null_vector(fundamental_design_matrix(n1, n2))
    _check_rank(s, 8, len(x1), func, "fundamental matrix")
    F_n = enforce_rank2(f.reshape(3, 3))
    if np.linalg.svd(F_n, compute_uv=False)[1] <= RANK_TOL:
        raise DegenerateInput(
            f"{func}: the fitted fundamental matrix has rank 1 (the points do not determine the "
            "epipolar geometry); mark points spread over the scene at different depths"
        )
    return normalize_sign_frobenius(T2.T @ F_n @ T1)


def _cubic_det_coefficients(A, B):
    """Coefficients ``(c3, c2, c1, c0)`` of ``det(A + a B)`` as a polynomial in ``a``.

    By multilinearity of the determinant in the columns: ``c0 = det A``, ``c3 = det B``,
    ``c1`` the sum of determinants with one column of ``A`` replaced by ``B``'s, ``c2`` with two.
    """

    def det3(c0, c1, c2):
        return float(np.dot(c0, np.cross(c1, c2)))

    a, b = A.T, B.T  # columns
    c1 = det3(b[0], a[1], a[2]) + det3(a[0], b[1], a[2]) + det3(a[0], a[1], b[2])
    c2 = det3(a[0], b[1], b[2]) + det3(b[0], a[1], b[2]) + det3(b[0], b[1], a[2])
    return np.array([det3(*b), c2, c1, det3(*a)])


def fundamental_7point(x1, x2, *, func="fundamental_7point"):
    """All fundamental matrices fitting exactly 7 pairs: a list of 1 to 3 ``F (3, 3)``.

    The 7 x 9 design matrix (eq. 234) leaves a two-dimensional null space ``lam F1 + mu F2``;
    ``det = 0`` (eq. 245) is a homogeneous cubic in ``(lam, mu)`` whose real roots are the
    candidates (Hartley & Zisserman 11.1.2). It is solved in whichever chart (``mu/lam`` or
    ``lam/mu``) has the larger leading coefficient, so no root is lost at infinity. Work is done
    in Hartley-normalised coordinates.

    Order of the list (documented so that ``fit_fundamental(method="7point")`` is
    deterministic): by decreasing ``sigma_2 / sigma_1`` of the candidate in normalised
    coordinates, i.e. the matrix furthest from rank 1 first. All candidates fit the 7 pairs
    exactly, so the data cannot prefer one; a near-rank-1 ``F`` (all epipolar lines nearly the
    same) is the least plausible. The order does not depend on the order of the pairs or on a
    similarity change of either image's coordinates.
    """
    x1, x2 = as_point_pairs(x1, x2, 2, 2, ("x1", "x2"), func=func, min_count=7)
    if len(x1) != 7:
        raise InvalidInput(
            f"{func}: the 7-point method takes exactly 7 point pairs, got {len(x1)}; use method='8point' for 8 or more"
        )
    n1, T1 = hartley_normalize_named(x1, "x1", func)
    n2, T2 = hartley_normalize_named(x2, "x2", func)
    _, s, vt = np.linalg.svd(fundamental_design_matrix(n1, n2), full_matrices=True)
    _check_rank(s, 7, 7, func, "set of fundamental matrices")
    F1, F2 = vt[-2].reshape(3, 3), vt[-1].reshape(3, 3)
    candidates = []
    if abs(np.linalg.det(F2)) >= abs(np.linalg.det(F1)):
        # det(F1 + a F2): leading coefficient det(F2) is the larger one
        roots = np.roots(_cubic_det_coefficients(F1, F2))
        make = lambda a: F1 + a * F2  # noqa: E731
    else:
        roots = np.roots(_cubic_det_coefficients(F2, F1))
        make = lambda a: a * F1 + F2  # noqa: E731
    for r in roots:
        if abs(r.imag) <= 1e-8 * max(1.0, abs(r.real)):
            F_n = enforce_rank2(make(r.real))  # removes the rounding left in det = 0
            sv = np.linalg.svd(F_n, compute_uv=False)
            if sv[1] > RANK_TOL * sv[0]:
                candidates.append((sv[1] / sv[0], F_n))
    if not candidates:
        raise DegenerateInput(
            f"{func}: no rank-2 fundamental matrix fits the 7 point pairs; "
            "mark points spread over the scene at different depths"
        )
    candidates.sort(key=lambda c: -c[0])
    return [normalize_sign_frobenius(T2.T @ F_n @ T1) for _, F_n in candidates]


def fundamental_from_cameras(P1, P2):
    """``F`` of two 3 x 4 cameras: ``F = [e2]x P2 P1^+`` (Hartley & Zisserman 9.2.2).

    ``e2 = P2 C1`` is the image of camera 1's centre ``C1`` (null vector of ``P1``) in view 2.
    Normalised like every ``F`` here. Used to get the true ``F`` of known cameras and by the
    two-view optimal triangulation.
    """
    func = "fundamental_from_cameras"
    P1 = as_matrix(P1, (3, 4), "P1", func=func)
    P2 = as_matrix(P2, (3, 4), "P2", func=func)
    C1, s = null_vector(P1)
    if s[2] <= RANK_TOL * s[0]:
        raise DegenerateInput(f"{func}: P1 has rank below 3; it is not a camera")
    F = skew(P2 @ C1) @ P2 @ np.linalg.pinv(P1)
    try:
        return normalize_sign_frobenius(F)
    except DegenerateInput:
        raise DegenerateInput(
            f"{func}: the two cameras have the same centre, so there is no epipolar geometry"
        ) from None


def fundamental_from_pose(K1, K2, R, t):
    """``F = K2^-T [t]x R K1^-1`` for the relative pose ``x2_cam = R @ x1_cam + t`` (eq. 126,
    written in the contract's convention), normalised."""
    E = skew(np.asarray(t, dtype=np.float64)) @ np.asarray(R, dtype=np.float64)
    return normalize_sign_frobenius(np.linalg.solve(np.asarray(K2).T, E) @ np.linalg.inv(K1))


def epipoles(F):
    """``(e1, e2)``: unit right and left null vectors, ``F e1 = 0`` and ``F^T e2 = 0``.

    ``e1`` is the image of camera 2's centre in view 1 and ``e2`` that of camera 1's centre in
    view 2 (homogeneous, 3-vectors; the third entry is 0 for an epipole at infinity).
    """
    u, _, vt = np.linalg.svd(np.asarray(F, dtype=np.float64))
    return vt[2], u[:, 2]


def sampson_distance(F, x1, x2):
    """First-order geometric distance of each pair to the epipolar geometry, ``(N,)`` pixels.

    ``|x2^T F x1| / sqrt((F x1)_1^2 + (F x1)_2^2 + (F^T x2)_1^2 + (F^T x2)_2^2)`` (Hartley &
    Zisserman eq. 11.9): the distance in the joint 4-D space of ``(x1, x2)`` to the nearest
    pair that satisfies the constraint, to first order. Under Gaussian pixel noise of
    standard deviation ``sigma`` in both images, ``(d / sigma)^2`` is chi-square with 1 degree
    of freedom for the true ``F``.
    """
    h1 = homogeneous(np.asarray(x1, dtype=np.float64))
    h2 = homogeneous(np.asarray(x2, dtype=np.float64))
    F = np.asarray(F, dtype=np.float64)
    Fx1 = h1 @ F.T
    Ftx2 = h2 @ F
    num = np.einsum("ij,ij->i", h2, Fx1)
    den = np.sqrt(Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.abs(num) / den


def projective_cameras(F):
    """Canonical camera pair of ``F``: ``P1 = [I | 0]``, ``P2 = [[e2]x F | e2]`` (notes 2.10).

    This is eq. 143 with the antisymmetric ``S = [e2]x`` (Hartley & Zisserman Result 9.14);
    ``e2`` is the left null vector, ``F^T e2 = 0`` (the notes' ``h``). The pair reproduces ``F``
    and is one member of the projective family of eq. 129; points triangulated with it differ
    from the true scene by a 4 x 4 transform (fit it with :func:`fit_space_homography`, 2.11).

    Scale and sign: ``F`` is first normalised (``||F||_F = 1``, largest entry positive) and
    ``e2`` taken as a unit vector whose largest-magnitude entry is positive, so the result does
    not depend on the scale or sign of the ``F`` given. ``P1`` is then normalised as the
    contract asks (it is finite). ``P2``'s left 3 x 3 block ``[e2]x F`` is singular (rank 2:
    its camera centre lies on the plane at infinity of this frame), so the contract's
    ``det > 0`` rule does not apply; it is left as the formula gives it, with
    ``||[e2]x F||_F = ||F||_F = 1`` (the columns of ``F`` are orthogonal to ``e2``) and
    ``||P2||_F = sqrt(2)``.

    Raises :class:`InvalidInput` if ``F`` is not of rank 2 (fit it with :func:`fit_fundamental`,
    which enforces that) and :class:`DegenerateInput` if its rank is below 2.
    """
    func = "projective_cameras"
    F = normalize_sign_frobenius(as_matrix(F, (3, 3), "F", func=func))
    u, s, _ = np.linalg.svd(F)
    if s[1] <= RANK_TOL * s[0]:
        raise DegenerateInput(f"{func}: F has rank 1; it is not a fundamental matrix")
    if s[2] > 1e-6 * s[0]:
        raise InvalidInput(
            f"{func}: F must have rank 2 (det F = 0), but its singular values are "
            f"{s.tolist()}; fit it with fit_fundamental, which enforces rank 2"
        )
    e2 = u[:, 2]
    if e2[np.argmax(np.abs(e2))] < 0:
        e2 = -e2
    P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = np.hstack([skew(e2) @ F, e2[:, None]])
    return P1, P2
