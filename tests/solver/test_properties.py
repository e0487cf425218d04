"""Property tests (hypothesis) of the two-view estimators, triangulation and fit_homography.

Invariances. Every estimator here normalises its input (Hartley, notes 5.3.1, or the
per-mark and world normalisation of triangulate), which makes the result covariant with a
similarity change of coordinates: the normalised data differ only by an orthogonal map, under
which the algebraic residuals and the unit-norm constraint are unchanged (for triangulation:
the same scale in every image, see there). So
``fit_homography(S1 src, S2 dst) ~ S2 H S1^-1``, ``fit_fundamental(S1 x1, S2 x2) ~ S2^-T F S1^-1``,
``fit_space_homography(S1 X, S2 Y) ~ S2 T S1^-1``, triangulation commutes with image and world
similarities, and the order of the points never matters. What is left is rounding: the
coordinates reach 1e5 (shift up to 1e4, scale up to 10), so about 1e-12 relative is lost on
input and the least-squares problems amplify it by their conditioning (well below 1e3 for
the scenes drawn); we allow 1e-7 relative after the contract's normalisation.

Degeneracy. Collinear, duplicated or coincident points, NaN or infinite values and too few
points must raise a SolverError, never another exception and never return NaN; random
garbage must raise a SolverError or give a finite result.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from helpers import homogeneous_error, similarity, transform_points
from solver.errors import SolverError
from solver.essential import decompose_essential, fit_essential, relative_pose
from solver.fundamental import fit_fundamental, fundamental_7point, projective_cameras
from solver.homography import fit_homography
from solver.space_homography import fit_space_homography
from solver.synthetic import project_all, random_scene
from solver.triangulation import triangulate

TOL = 1e-7
REFINES = ["none", "optimal", "iterative"]
SETTINGS = settings(max_examples=25, deadline=None)

seeds = st.integers(0, 2**31 - 1)


@st.composite
def similarities_2d(draw):
    """A similarity of the image plane: scale 0.1 .. 10, any rotation, maybe a reflection,
    shift up to 1e4 px."""
    scale = float(np.exp(draw(st.floats(np.log(0.1), np.log(10.0)))))
    angle = draw(st.floats(0.0, 2 * np.pi))
    Q = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    if draw(st.booleans()):
        Q = Q @ np.diag([1.0, -1.0])
    shift = [draw(st.floats(-1e4, 1e4)), draw(st.floats(-1e4, 1e4))]
    return similarity(scale, Q, shift)


@st.composite
def similarities_3d(draw):
    scale = float(np.exp(draw(st.floats(np.log(0.1), np.log(10.0)))))
    axis = np.array([draw(st.floats(-1, 1)) for _ in range(3)]) + [0.0, 0.0, 1e-3]
    angle = draw(st.floats(0.0, np.pi))
    from solver.so3 import rotation_from_vector

    Q = rotation_from_vector(axis / np.linalg.norm(axis) * angle)
    shift = [draw(st.floats(-1e4, 1e4)) for _ in range(3)]
    return similarity(scale, Q, shift)


def noisy_two_view(seed, n=30, planar=False, noise=0.5):
    cams, X = random_scene(n, 2, seed=seed % 100_000, planar=planar, arc_deg=40.0 + seed % 50)
    return cams, X, project_all(cams, X, noise=noise, seed=seed)


# --- invariances -------------------------------------------------------------------------


@SETTINGS
@given(seeds, similarities_2d(), similarities_2d())
def test_homography_order_and_similarity(seed, S1, S2):
    _, _, x = noisy_two_view(seed, planar=True)
    H = fit_homography(x[0], x[1])
    perm = np.random.default_rng(seed).permutation(len(x[0]))
    assert homogeneous_error(fit_homography(x[0][perm], x[1][perm]), H) < TOL
    H_s = fit_homography(transform_points(S1, x[0]), transform_points(S2, x[1]))
    assert homogeneous_error(H_s, S2 @ H @ np.linalg.inv(S1)) < TOL


@SETTINGS
@given(seeds, similarities_2d(), similarities_2d())
def test_fundamental_order_and_similarity(seed, S1, S2):
    _, _, x = noisy_two_view(seed)
    F = fit_fundamental(x[0], x[1])
    perm = np.random.default_rng(seed).permutation(len(x[0]))
    assert homogeneous_error(fit_fundamental(x[0][perm], x[1][perm]), F) < TOL
    F_s = fit_fundamental(transform_points(S1, x[0]), transform_points(S2, x[1]))
    assert homogeneous_error(F_s, np.linalg.inv(S2).T @ F @ np.linalg.inv(S1)) < TOL


@SETTINGS
@given(seeds, similarities_2d(), similarities_2d())
def test_seven_point_candidates_order_and_similarity(seed, S1, S2):
    """Same candidates, same documented order (by sigma_2 / sigma_1 in normalised coordinates,
    which the similarity does not change), whatever the order and frame of the 7 pairs."""
    _, _, x = noisy_two_view(seed, n=7)
    try:
        base = fundamental_7point(x[0], x[1])
    except SolverError:
        return  # a random 7-point set may be degenerate; that is tested below
    perm = np.random.default_rng(seed).permutation(7)
    moved = fundamental_7point(transform_points(S1, x[0])[perm], transform_points(S2, x[1])[perm])
    assert len(moved) == len(base)
    back = [S2.T @ F @ S1 for F in moved]  # into the original frame
    for F in base:  # the same set (roots can be close, so compare as sets first)
        assert min(homogeneous_error(G, F) for G in back) < 1e-6
    assert homogeneous_error(back[0], base[0]) < 1e-6 or len(base) > 1 and _tied(base)


def _tied(candidates):
    """True if the first two candidates' orders are within rounding of a tie."""
    s = [np.linalg.svd(F, compute_uv=False) for F in candidates[:2]]
    return abs(s[0][1] / s[0][0] - s[1][1] / s[1][0]) < 1e-3


@SETTINGS
@given(seeds, similarities_2d())
def test_essential_order_and_pixel_similarity(seed, S):
    """A similarity of both images' pixels with K' = S K gives the same normalised points, so the
    same E and pose (the Sampson refinement's pixel weights only scale)."""
    cams, _, x = noisy_two_view(seed)
    K1, K2 = cams[0].K, cams[1].K
    E = fit_essential(x[0], x[1], K1, K2)
    perm = np.random.default_rng(seed).permutation(len(x[0]))
    assert homogeneous_error(fit_essential(x[0][perm], x[1][perm], K1, K2), E) < TOL
    E_s = fit_essential(transform_points(S, x[0]), transform_points(S, x[1]), S @ K1, S @ K2)
    assert homogeneous_error(E_s, E) < TOL
    R, t = relative_pose(x[0], x[1], K1, K2)
    R_s, t_s = relative_pose(transform_points(S, x[0]), transform_points(S, x[1]), S @ K1, S @ K2)
    assert np.max(np.abs(R_s - R)) < TOL and np.max(np.abs(t_s - t)) < TOL


@SETTINGS
@given(seeds, similarities_3d(), similarities_3d())
def test_space_homography_order_and_similarity(seed, S1, S2):
    rng = np.random.default_rng(seed)
    T = np.eye(4) + 0.3 * rng.normal(size=(4, 4))
    T[3] = [*(0.05 * rng.normal(size=3)), 1.0]
    X = rng.uniform(-2, 2, size=(12, 3))
    Y = transform_points(T, X) + rng.normal(scale=0.01, size=(12, 3))
    T_fit = fit_space_homography(X, Y)
    perm = rng.permutation(12)
    assert homogeneous_error(fit_space_homography(X[perm], Y[perm]), T_fit) < TOL
    T_s = fit_space_homography(transform_points(S1, X), transform_points(S2, Y))
    assert homogeneous_error(T_s, S2 @ T_fit @ np.linalg.inv(S1)) < TOL


@SETTINGS
@given(seeds, similarities_2d(), similarities_2d(), similarities_3d(), st.sampled_from(REFINES))
def test_triangulation_commutes_with_similarities(seed, S1, S2, Sw, refine):
    """Also for the refinements: from the same start, LM and niter2 follow the same path in
    transformed coordinates."""
    cams, X, x = noisy_two_view(seed, n=40)
    P = np.stack([c.P for c in cams])
    X_est = triangulate(P, x, refine=refine)
    perm = np.random.default_rng(seed).permutation(len(X))
    np.testing.assert_allclose(triangulate(P, x[:, perm], refine=refine), X_est[perm], rtol=0, atol=TOL * np.ptp(X))
    # images: x' = S x, P' = S P (the 3D points do not change). The reprojection error, and
    # the linear method's depth-weighted version of it, weigh the views by their pixel scale,
    # so the points are invariant if both images are scaled alike (rotations, reflections and
    # shifts may differ).
    S2 = S2.copy()
    S2[:2, :2] *= np.sqrt(abs(np.linalg.det(S1[:2, :2])) / abs(np.linalg.det(S2[:2, :2])))
    x_s = np.stack([transform_points(S1, x[0]), transform_points(S2, x[1])])
    P_s = np.stack([S1 @ P[0], S2 @ P[1]])
    np.testing.assert_allclose(triangulate(P_s, x_s, refine=refine), X_est, rtol=0, atol=TOL * np.ptp(X))
    # world: X' = Sw X, P' = P Sw^-1 (an optimal point stays optimal, a linear one too)
    X_w = triangulate(P @ np.linalg.inv(Sw), x, refine=refine)
    scale = np.linalg.norm(Sw[:3, 0])
    np.testing.assert_allclose(X_w, transform_points(Sw, X_est), rtol=0, atol=TOL * scale * np.ptp(X))


# --- degenerate input --------------------------------------------------------------------

KINDS = ["collinear", "duplicated", "coincident", "nan", "inf", "too_few"]


def degenerate_pairs(kind, seed, n, dim=2):
    """Pairs of point sets of the given kind of degeneracy (both sets, or the first)."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(0, 1000, size=(n, dim))
    b = rng.uniform(0, 1000, size=(n, dim))
    if kind == "collinear":  # all of the first set on one line (for 3D: on one plane too)
        direction = rng.normal(size=dim)
        a = rng.uniform(0, 1000, size=dim) + rng.uniform(-500, 500, size=(n, 1)) * direction
        b = rng.uniform(0, 1000, size=dim) + rng.uniform(-500, 500, size=(n, 1)) * rng.normal(size=dim)
    elif kind == "duplicated":  # few distinct points, repeated
        idx = rng.integers(0, 3, size=n)
        a, b = a[idx], b[idx]
    elif kind == "coincident":
        a = np.repeat(a[:1], n, axis=0)
    elif kind in ("nan", "inf"):
        a[rng.integers(min(n, 5)), rng.integers(dim)] = np.nan if kind == "nan" else np.inf  # in every subset used
    elif kind == "too_few":
        a, b = a[: rng.integers(0, 4)], b[: rng.integers(0, 4)]
        m = min(len(a), len(b))
        a, b = a[:m], b[:m]
    return a, b


def _fit_all(func, a, b):
    K = np.array([[1000.0, 0, 500], [0, 1000.0, 500], [0, 0, 1]])
    if func == "fit_homography":
        return [fit_homography(a, b)]
    if func == "fit_fundamental":
        return [fit_fundamental(a, b)]
    if func == "7point":
        return fundamental_7point(a[:7], b[:7]) if len(a) >= 7 else fundamental_7point(a, b)
    if func == "fit_essential":
        return [fit_essential(a, b, K, K)]
    if func == "relative_pose":
        return list(relative_pose(a, b, K, K))
    raise AssertionError(func)


@settings(max_examples=60, deadline=None)
@given(
    st.sampled_from(["fit_homography", "fit_fundamental", "7point", "fit_essential", "relative_pose"]),
    st.sampled_from(KINDS),
    seeds,
    st.integers(8, 30),
)
def test_degenerate_image_pairs_raise_solver_error(func, kind, seed, n):
    a, b = degenerate_pairs(kind, seed, n)
    with pytest.raises(SolverError):
        _fit_all(func, a, b)


@settings(max_examples=30, deadline=None)
@given(st.sampled_from(["collinear", "duplicated", "coincident", "nan", "inf", "too_few"]), seeds, st.integers(5, 20))
def test_degenerate_space_pairs_raise_solver_error(kind, seed, n):
    a, b = degenerate_pairs(kind, seed, n, dim=3)
    with pytest.raises(SolverError):
        fit_space_homography(a, b)


@settings(max_examples=60, deadline=None)
@given(
    st.sampled_from(["fit_homography", "fit_fundamental", "7point", "fit_essential", "relative_pose"]),
    seeds,
    st.integers(0, 14),
)
def test_random_pairs_raise_solver_error_or_give_finite_results(func, seed, n):
    rng = np.random.default_rng(seed)
    a, b = rng.uniform(0, 1000, size=(n, 2)), rng.uniform(0, 1000, size=(n, 2))
    try:
        results = _fit_all(func, a, b)
    except SolverError:
        return
    assert results and all(np.isfinite(r).all() for r in results)


@settings(max_examples=40, deadline=None)
@given(seeds, st.integers(1, 4), st.integers(0, 12), st.sampled_from(["none", "optimal", "iterative"]))
def test_random_triangulation_input_never_crashes(seed, m, n, refine):
    """Random cameras and marks, some missing: NaN only for points with fewer than 2 visible
    marks (or undetermined ones), otherwise finite; bad input raises a SolverError."""
    rng = np.random.default_rng(seed)
    P = rng.normal(size=(m, 3, 4))
    x = rng.uniform(0, 1000, size=(m, n, 2))
    visible = rng.random((m, n)) < 0.7
    kind = rng.integers(0, 4)
    if kind == 1 and n:
        x[rng.integers(m), rng.integers(n), 0] = np.inf
    if kind == 2:
        P[rng.integers(m), 2] = 0.0  # not a camera
    try:
        X = triangulate(P, np.where(visible[..., None], x, np.nan), refine=refine)
    except SolverError:
        assert kind in (1, 2) or m < 2 or (refine == "optimal" and m != 2)
        return
    assert X.shape == (n, 3)
    assert np.isnan(X[visible.sum(axis=0) < 2]).all()


@SETTINGS
@given(seeds)
def test_decompose_and_projective_cameras_refuse_garbage(seed):
    rng = np.random.default_rng(seed)
    u, _, vt = np.linalg.svd(rng.normal(size=(3, 3)))
    M = u @ np.diag([1.0, rng.uniform(0.1, 1.0), rng.uniform(0.01, 0.1)]) @ vt
    for func in (decompose_essential, projective_cameras):
        with pytest.raises(SolverError):
            func(M)  # clearly of full rank: not an E or F
        with pytest.raises(SolverError):
            func(np.outer(rng.normal(size=3), rng.normal(size=3)))  # rank 1
    with pytest.raises(SolverError):
        decompose_essential(np.where(rng.random((3, 3)) < 0.5, np.nan, M))
