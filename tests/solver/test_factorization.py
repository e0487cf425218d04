"""Tomasi-Kanade factorisation of parallel-projection photos (notes 4.2-4.4) against synthetic
scaled orthographic views with known cameras ``A = s [r1, tx; r2, ty] + [0 | c]``."""

import numpy as np
import pytest

from solver.alignment import apply_similarity, fit_similarity
from solver.blender_camera import blender_ortho_from_affine
from solver.errors import DegenerateInput, InvalidInput, NotEnoughData, SolverError
from solver.factorization import (
    affine_camera_from_orthographic,
    complete_block,
    factorize_affine,
    metric_upgrade_affine,
    necker_reversal,
    orthographic_parameters,
    project_affine,
    reprojection_residuals,
)

from helpers import random_rotation

NOISE = 0.5  # px


def orthographic_scene(M, N, seed, *, scale=(200.0, 400.0)):
    """``(A (M, 2, 4), X (N, 3), rotations, scales)``: points in the unit cube, photos from random
    directions, 200-400 px per unit, principal point at the centre of a 2000 x 1500 photo."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1.0, 1.0, (N, 3))
    R = np.array([random_rotation(rng) for _ in range(M)])
    s = rng.uniform(*scale, M)
    A = np.array(
        [affine_camera_from_orthographic(R[m], rng.uniform(-0.5, 0.5, 2), s[m], (1000.0, 750.0)) for m in range(M)]
    )
    return A, X, R, s


def with_missing(x, fraction, seed):
    """Marks with about ``fraction`` of them NaN, and the visibility."""
    visible = np.random.default_rng(seed).random(x.shape[:2]) >= fraction
    return np.where(visible[..., None], x, np.nan), visible


def affine_residual(X, X_true):
    """Largest residual of the least-squares 3D affine map ``X -> X_true`` (the ambiguity of 4.4)."""
    D = np.hstack([X, np.ones((len(X), 1))])
    T, *_ = np.linalg.lstsq(D, X_true, rcond=None)
    return np.abs(D @ T - X_true).max()


def similarity_residual(X, X_true):
    s, R, t = fit_similarity(X, X_true)
    return np.abs(apply_similarity(s, R, t, X) - X_true).max()


def rms(r):
    return float(np.sqrt(np.mean(np.square(r))))


def expected_rms(M, N, n_marks):
    """Per-coordinate RMS after the least-squares fit: ``sigma sqrt(1 - dof / (2K))`` for K marks,
    with ``dof = 8M + 3N - 12`` (8 per affine camera, 3 per point, minus the 12 of the 3D affine
    ambiguity, eq. 180)."""
    return NOISE * np.sqrt(1.0 - (8 * M + 3 * N - 12) / (2 * n_marks))


# --------------------------------------------------------------------------- complete marks


def test_noise_free_views_are_reproduced_exactly_and_the_shape_is_affine_to_the_truth():
    A_true, X_true, _, _ = orthographic_scene(6, 30, seed=0)
    x = project_affine(A_true, X_true)
    A, X = factorize_affine(x)
    assert A.shape == (6, 2, 4) and X.shape == (30, 3)
    assert np.abs(project_affine(A, X) - x).max() < 1e-10
    assert affine_residual(X, X_true) < 1e-9
    # only affine: the factorisation frame is not a similarity of the truth
    assert similarity_residual(X, X_true) > 1e-3
    assert np.allclose(X.mean(axis=0), 0.0, atol=1e-12)  # origin at the centroid (eq. 170)


def test_metric_upgrade_recovers_the_shape_up_to_similarity_and_mirror_image():
    A_true, X_true, R_true, s_true = orthographic_scene(6, 30, seed=1)
    x = project_affine(A_true, X_true)
    A, X = factorize_affine(x, metric=True)
    assert np.abs(project_affine(A, X) - x).max() < 1e-10
    # Parallel projection cannot tell the shape from its mirror image in depth (Necker
    # reversal): both fit every mark, so accept either, and check the other is really a mirror.
    A_m, X_m = necker_reversal(A, X)
    assert np.abs(project_affine(A_m, X_m) - x).max() < 1e-10
    direct, mirrored = similarity_residual(X, X_true), similarity_residual(X_m, X_true)
    assert min(direct, mirrored) < 1e-9
    assert max(direct, mirrored) > 0.1
    if mirrored < direct:
        A, X = A_m, X_m
    # cameras: exactly scaled orthographic, scales and rotations those of the truth after the
    # similarity X_true = k Q X + b, i.e. s_est = s_true k and R_est = R_true Q
    k, Q, _ = fit_similarity(X, X_true)
    ortho = orthographic_parameters(A)
    assert np.abs(ortho.aspect - 1.0).max() < 1e-9 and np.abs(ortho.skew).max() < 1e-9
    assert np.allclose(ortho.scale, s_true * k, rtol=1e-9)
    assert np.abs(ortho.R - R_true @ Q).max() < 1e-9
    # frame: photo 0 looks along +z, unit = the mean pixel scale
    assert np.abs(ortho.R[0] - np.eye(3)).max() < 1e-9
    assert np.mean(ortho.scale**2) == pytest.approx(1.0, rel=1e-9)


def test_noisy_complete_marks_fit_at_the_least_squares_noise_level():
    M, N = 10, 50
    A_true, X_true, _, _ = orthographic_scene(M, N, seed=2)
    rng = np.random.default_rng(3)
    fitted, truth = [], []
    for _ in range(4):
        x = project_affine(A_true, X_true) + rng.normal(0.0, NOISE, (M, N, 2))
        A, X = factorize_affine(x)
        fitted.append(rms(project_affine(A, X) - x))
        truth.append(rms(project_affine(A_true, X_true) - x))
        # the factorisation is the least-squares optimum: never worse than the true cameras
        assert fitted[-1] <= truth[-1]
        assert affine_residual(X, X_true) < 0.02  # ~ 0.5 px / 300 px per unit, a few sigma
    # sigma sqrt(1 - dof / (2MN)) = 0.442 px; 4 x 782 residual dof: the RMS scatters by ~1.3 %
    assert np.sqrt(np.mean(np.square(fitted))) == pytest.approx(expected_rms(M, N, M * N), rel=0.05)


def test_noisy_metric_shape_is_close_to_the_truth():
    A_true, X_true, _, _ = orthographic_scene(8, 40, seed=4)
    x = project_affine(A_true, X_true) + np.random.default_rng(5).normal(0.0, NOISE, (8, 40, 2))
    A, X = factorize_affine(x, metric=True)
    error = min(similarity_residual(X, X_true), similarity_residual(necker_reversal(A, X)[1], X_true))
    assert error < 0.02
    ortho = orthographic_parameters(A)
    assert np.abs(ortho.aspect - 1.0).max() < 0.02 and np.abs(ortho.skew).max() < 0.02


def test_turntable_views_give_a_metric_shape():
    """Photos all taken around one vertical axis (a turntable) still fix the metric shape."""

    def level_view(azimuth):
        view = np.array([-np.cos(azimuth), -np.sin(azimuth), 0.0])
        right = np.cross(view, [0.0, 0.0, 1.0])
        return np.stack([right, np.cross(view, right), view])

    X_true = np.random.default_rng(6).uniform(-1.0, 1.0, (20, 3))
    A_true = np.array([affine_camera_from_orthographic(level_view(a), (0, 0), 300.0) for a in (0, 0.4, 0.9, 1.5)])
    x = project_affine(A_true, X_true)
    A, X = factorize_affine(x, metric=True)
    assert min(similarity_residual(X, X_true), similarity_residual(necker_reversal(A, X)[1], X_true)) < 1e-9


# --------------------------------------------------------------------------- missing marks


@pytest.mark.parametrize("fraction", [0.1, 0.2])
def test_missing_marks_noise_free(fraction):
    A_true, X_true, _, _ = orthographic_scene(8, 40, seed=7)
    x, visible = with_missing(project_affine(A_true, X_true), fraction, seed=8)
    assert not visible.all(axis=0).all()
    for metric in (False, True):
        A, X = factorize_affine(x, metric=metric)
        assert np.abs(reprojection_residuals(A, X, x)).max() < 1e-10
        assert affine_residual(X, X_true) < 1e-9
    assert min(similarity_residual(X, X_true), similarity_residual(necker_reversal(A, X)[1], X_true)) < 1e-9


def test_missing_marks_noisy_reach_the_noise_level():
    M, N = 10, 50
    A_true, X_true, _, _ = orthographic_scene(M, N, seed=9)
    rng = np.random.default_rng(10)
    x_clean = project_affine(A_true, X_true)
    fitted, n_marks = [], 0
    for trial in range(4):
        x, visible = with_missing(x_clean + rng.normal(0.0, NOISE, (M, N, 2)), 0.15, seed=20 + trial)
        A, X = factorize_affine(x)
        r = reprojection_residuals(A, X, x)
        # alternation reaches (at least) the fit of the true cameras over the visible marks
        assert rms(r) <= rms(reprojection_residuals(A_true, X_true, x))
        fitted.append(np.sum(r**2))
        n_marks += visible.sum()
        assert affine_residual(X, X_true) < 0.02
    dof = 4 * (8 * M + 3 * N - 12)
    assert np.sqrt(np.sum(fitted) / (2 * n_marks)) == pytest.approx(NOISE * np.sqrt(1 - dof / (2 * n_marks)), rel=0.05)
    A, X = factorize_affine(x, metric=True)
    assert min(similarity_residual(X, X_true), similarity_residual(necker_reversal(A, X)[1], X_true)) < 0.02


def test_photo_missing_most_points_is_resected_and_points_triangulated():
    """No point is seen in all photos: the greedy block leaves photo 0 out, resects it after."""
    A_true, X_true, _, _ = orthographic_scene(6, 30, seed=11)
    x = project_affine(A_true, X_true)
    visible = np.ones((6, 30), dtype=bool)
    visible[0, 6:] = False  # photo 0 sees 6 points only
    visible[1, :3] = False  # and photo 1 misses three of those
    photos, points = complete_block(visible)
    assert photos.tolist() == [False, True, True, True, True, True] and points.sum() == 27
    A, X = factorize_affine(x, visible)
    assert np.abs(reprojection_residuals(A, X, x, visible)).max() < 1e-10
    assert np.abs(project_affine(A, X) - x).max() < 1e-9  # unseen marks predicted too
    assert affine_residual(X, X_true) < 1e-9


def test_point_seen_in_one_photo_comes_back_nan():
    A_true, X_true, _, _ = orthographic_scene(4, 12, seed=12)
    x = project_affine(A_true, X_true)
    x[1:, 11] = np.nan
    A, X = factorize_affine(x)
    assert np.isnan(X[11]).all() and np.isfinite(X[:11]).all() and np.isfinite(A).all()
    assert affine_residual(X[:11], X_true[:11]) < 1e-9


# --------------------------------------------------------------------------- failures


def assert_raises(kind, match, *args, **kwargs):
    with pytest.raises(kind, match=match) as info:
        factorize_affine(*args, **kwargs)
    assert isinstance(info.value, SolverError)
    assert "factorize_affine" in str(info.value) or "metric_upgrade_affine" in str(info.value)


def test_too_few_photos_or_points():
    A, X, _, _ = orthographic_scene(3, 10, seed=13)
    x = project_affine(A, X)
    assert_raises(NotEnoughData, "needs 2 photos, got 1", x[:1])
    assert_raises(NotEnoughData, "needs 4 points, got 3", x[:, :3])
    assert_raises(NotEnoughData, "needs 3 parallel photos", x[:2], metric=True)


def test_photo_with_three_marks_is_named():
    A, X, _, _ = orthographic_scene(4, 10, seed=14)
    x = project_affine(A, X)
    x[2, 3:] = np.nan
    assert_raises(NotEnoughData, "photo 2 has 3", x)


def test_no_block_of_four_shared_points():
    A, X, _, _ = orthographic_scene(3, 12, seed=15)
    x = project_affine(A, X)
    visible = np.zeros((3, 12), dtype=bool)
    visible[0, 0:5] = visible[1, 3:8] = visible[2, 6:11] = True  # neighbours share 2 points
    assert_raises(NotEnoughData, "shares 2", x, visible)


def test_photo_sharing_too_few_placed_points_is_named():
    A, X, _, _ = orthographic_scene(4, 12, seed=16)
    x = project_affine(A, X)
    visible = np.ones((4, 12), dtype=bool)
    visible[3] = False
    visible[3, [0, 1, 2, 11]] = True  # point 11 only here, so photo 3 has 3 usable points
    visible[:3, 11] = False
    assert_raises(NotEnoughData, r"photo 3 \(3 usable\)", x, visible)


def test_nan_mark_flagged_visible_and_bad_shapes():
    A, X, _, _ = orthographic_scene(3, 8, seed=17)
    x = project_affine(A, X)
    x[1, 5] = np.nan
    assert_raises(InvalidInput, "point 5 in photo 1", x, np.ones((3, 8), dtype=bool))
    assert_raises(InvalidInput, "shape", x[..., :1])
    assert_raises(InvalidInput, "visible must have shape", x, np.ones((3, 7), dtype=bool))
    with pytest.raises(InvalidInput):
        project_affine(np.zeros((3, 3, 4)), X)


@pytest.mark.parametrize("noise", [0.0, NOISE])
def test_coplanar_points_are_degenerate(noise):
    A, X, _, _ = orthographic_scene(5, 20, seed=18)
    X[:, 2] = 0.4 * X[:, 0] - 0.2  # one plane
    x = project_affine(A, X) + np.random.default_rng(19).normal(0.0, noise, (5, 20, 2))
    assert_raises(DegenerateInput, "coplanar", x)


def test_photos_from_one_direction_are_degenerate():
    rng = np.random.default_rng(20)
    R = random_rotation(rng)
    X = rng.uniform(-1.0, 1.0, (20, 3))
    # same viewing direction, different in-plane rotations, scales and offsets
    A = []
    for angle in (0.0, 0.5, 1.3, 2.0):
        c, s = np.cos(angle), np.sin(angle)
        Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        A.append(affine_camera_from_orthographic(Rz @ R, rng.uniform(-1, 1, 2), rng.uniform(100, 300)))
    x = project_affine(np.array(A), X) + rng.normal(0.0, NOISE, (4, 20, 2))
    assert_raises(DegenerateInput, "same direction", x)


def test_non_orthographic_cameras_give_no_metric_shape():
    """General affine cameras (random 2 x 3 parts) are not scaled orthographic in any frame: no
    positive definite metric exists, and the upgrade says so rather than return a wrong shape."""
    rng = np.random.default_rng(0)
    A, X = rng.normal(size=(6, 2, 4)), rng.uniform(-1.0, 1.0, (20, 3))
    x = project_affine(A, X)
    factorize_affine(x)  # a fine affine reconstruction
    assert_raises(DegenerateInput, "add a photo from a different direction", x, metric=True)


def test_metric_upgrade_of_two_photos_is_refused():
    A, X, _, _ = orthographic_scene(2, 10, seed=21)
    with pytest.raises(NotEnoughData, match="one-parameter family"):
        metric_upgrade_affine(A, X)


# --------------------------------------------------------------------------- camera helpers


def test_orthographic_parameters_invert_affine_camera_from_orthographic():
    rng = np.random.default_rng(22)
    cameras = []
    for _ in range(5):
        R, t2 = random_rotation(rng), rng.uniform(-2, 2, 2)
        scale, aspect, skew = rng.uniform(50, 500), rng.uniform(0.8, 1.2), rng.uniform(-0.1, 0.1)
        A = affine_camera_from_orthographic(R, t2, scale, (640.0, 480.0), aspect=aspect, skew=skew)
        p = orthographic_parameters(A, (640.0, 480.0))
        assert np.abs(p.R - R).max() < 1e-12 and np.allclose(p.t2, t2, rtol=1e-12, atol=1e-12)
        assert np.allclose([p.scale, p.aspect, p.skew], [scale, aspect, skew], rtol=1e-12, atol=1e-14)
        cameras.append(A)
    batched = orthographic_parameters(np.array(cameras), (640.0, 480.0))
    assert batched.R.shape == (5, 3, 3) and batched.t2.shape == (5, 2) and batched.scale.shape == (5,)
    assert np.allclose(np.linalg.det(batched.R), 1.0)


def test_orthographic_parameters_agree_with_blender_ortho_from_affine():
    """The add-on turns a parallel camera into a Blender orthographic one: both functions must
    read the same rotation, sideways position and scale from A."""
    W, H, depth = 2000, 1500, 10.0
    A_all, _, _, _ = orthographic_scene(3, 4, seed=23)
    for A in A_all:
        p = orthographic_parameters(A, (W / 2, H / 2))
        blender = blender_ortho_from_affine(A, W, H, depth=depth)
        assert np.abs(blender["rotation"] - p.R.T @ np.diag([1.0, -1.0, -1.0])).max() < 1e-12
        assert np.allclose(blender["location"], -p.R.T @ np.append(p.t2, depth), atol=1e-12)
        assert blender["ortho_scale"] == pytest.approx(W / p.scale, rel=1e-12)  # AUTO fit, landscape


def test_project_affine_shapes():
    A, X, _, _ = orthographic_scene(3, 5, seed=24)
    x = project_affine(A, X)
    assert x.shape == (3, 5, 2)
    assert np.allclose(project_affine(A[1], X), x[1])
    assert np.allclose(x[2, 4], A[2] @ np.append(X[4], 1.0))
