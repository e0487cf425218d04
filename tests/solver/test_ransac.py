"""Robust estimation: batched minimal solvers, ransac_homography / _fundamental / _relative_pose.

Synthetic problems have known truth: 0.5 px Gaussian noise on every mark and 30 % or 50 % of
the pairs replaced by uniformly random points ("gross outliers"). The real-data test uses the
putative matches of shared/data/homography-pairs and their manually annotated validation points.
"""

import numpy as np
import pytest
from helpers import random_rotation, relative_pose_of

from solver import synthetic
from solver.errors import Cancelled, DegenerateInput, InvalidInput, NotEnoughData, SolverError
from solver.fundamental import fundamental_from_pose
from solver.homography import apply_homography, fit_homography, transfer_error
from solver.linalg import normalize_sign_frobenius
from solver.minimal import fundamental_7point_batch, homography_4point_batch, sample_orientation_ok
from solver.ransac import (draw_samples, iterations_needed, ransac_fundamental, ransac_homography, ransac_relative_pose,
                           sigma_consensus_loss, sigma_consensus_weights)
from solver.so3 import rotation_angle_deg

# ----------------------------------------------------------------------------- minimal solvers


def test_homography_4point_batch_is_exact():
    rng = np.random.default_rng(0)
    B = 200
    H_true = np.eye(3) + 0.3 * rng.normal(size=(B, 3, 3))
    src = rng.uniform(-1, 1, size=(B, 4, 2))
    dst = np.stack([apply_homography(H_true[b], src[b]) for b in range(B)])
    H, owner = homography_4point_batch(src, dst)
    assert len(np.unique(owner)) >= B - 2  # only samples whose H sends a point near infinity may drop
    for k, b in enumerate(owner):
        assert np.linalg.norm(normalize_sign_frobenius(H[k]) - normalize_sign_frobenius(H_true[b])) < 1e-8


def test_orientation_test_refuses_collinear_and_flipped_samples():
    square = np.array([[0.0, 0], [1, 0], [1, 1], [0, 1]])
    collinear = np.array([[0.0, 0], [1, 1], [2, 2], [0, 1]])
    flipped = square[[1, 0, 2, 3]]  # a crossing: no homography of a visible plane does that
    ok = sample_orientation_ok(np.stack([square, square, collinear]), np.stack([square * 2 + 1, flipped, square]))
    assert ok.tolist() == [True, False, False]


def test_oriented_4point_solver_agrees_with_the_orientation_test():
    """With oriented=True the solver refuses what sample_orientation_ok refuses (all flipped
    samples; the thin-triangle cut uses another scale, so a few samples near it may differ),
    and what it keeps is still exact."""
    rng = np.random.default_rng(3)
    B = 400
    H_true = np.eye(3) + 0.3 * rng.normal(size=(B, 3, 3))
    src = rng.uniform(-1, 1, size=(B, 4, 2))
    dst = np.stack([apply_homography(H_true[b], src[b]) for b in range(B)])
    dst[: B // 2] = rng.uniform(-1, 1, size=(B // 2, 4, 2))  # mismatches: many flip orientation
    H, owner = homography_4point_batch(src, dst, oriented=True)
    kept = np.zeros(B, dtype=bool)
    kept[owner] = True
    assert (kept == sample_orientation_ok(src, dst)).mean() > 0.97
    assert not kept[~sample_orientation_ok(src, dst, min_sine=0.0)].any()  # flipped: always refused
    assert 10 < kept[: B // 2].sum() < 0.5 * (B // 2) and kept[B // 2 :].sum() >= 0.9 * (B // 2)
    for k, b in enumerate(owner):
        if b >= B // 2:
            assert np.linalg.norm(normalize_sign_frobenius(H[k]) - normalize_sign_frobenius(H_true[b])) < 1e-8


def test_fundamental_7point_batch_contains_the_truth():
    rng = np.random.default_rng(1)
    B = 100
    x1s, x2s, F_true = [], [], []
    for _ in range(B):
        R = random_rotation(rng)
        t = rng.normal(size=3)
        X = rng.uniform(-1, 1, (7, 3)) + [0, 0, 5]
        X2 = X @ R.T + t
        x1s.append(X[:, :2] / X[:, 2:])
        x2s.append(X2[:, :2] / X2[:, 2:])
        F_true.append(fundamental_from_pose(np.eye(3), np.eye(3), R, t))
    F, owner = fundamental_7point_batch(np.array(x1s), np.array(x2s))
    for b in range(B):
        cand = np.array([normalize_sign_frobenius(f) for f in F[owner == b]])
        assert 1 <= len(cand) <= 3
        assert np.min(np.linalg.norm(cand - F_true[b], axis=(1, 2))) < 1e-8


def test_iteration_count_and_sampling():
    assert iterations_needed(0.5, 4, 0.999) == int(np.ceil(np.log(0.001) / np.log(1 - 0.5**4)))
    assert iterations_needed(1.0, 7, 0.99) == 1 and iterations_needed(0.0, 5, 0.99) == np.inf
    rng = np.random.default_rng(0)
    for n in (5, 12, 1000):
        s = draw_samples(rng, n, 4, 500)
        assert s.shape == (500, 4) and s.min() >= 0 and s.max() < n
        assert (np.sort(s, axis=1)[:, 1:] != np.sort(s, axis=1)[:, :-1]).all()  # no repeats in a sample


def test_sigma_consensus_weights_are_the_magsac_marginal():
    """MAGSAC++ weight of a residual r: the chi density (4 degrees of freedom, truncated at
    k sigma) of r marginalised over sigma uniform on (0, sigma_max], up to a constant; checked
    against a numerical integral over sigma."""
    from scipy.integrate import quad

    sigma_max, k = 2.0, 3.644
    r = np.array([0.0, 0.5, 1.0, 2.0, 4.0, 6.0, 7.0, 7.5, 8.0, np.inf])
    w = sigma_consensus_weights(r**2, sigma_max)
    assert w[0] == pytest.approx(1.0) and (np.diff(w) <= 0).all() and (w >= 0).all()
    assert w[r >= k * sigma_max].max() == 0.0

    def marginal(ri):  # int over sigma in (ri / k, sigma_max] of r^3 sigma^-4 exp(-r^2 / 2 sigma^2)
        if ri >= k * sigma_max:
            return 0.0
        return quad(lambda s: ri**3 / s**4 * np.exp(-ri * ri / (2 * s * s)), ri / k, sigma_max)[0]

    ref = np.array([marginal(ri) for ri in r[1:8]])
    assert np.allclose(w[1:8] / w[1], ref / ref[0], rtol=1e-6, atol=1e-12)


def test_sigma_consensus_loss_is_the_integral_of_the_weights():
    """rho'(r) = r w(r) (so IRLS with the weights descends on the loss), rho ~ r^2 / 2 near 0,
    constant from k sigma_max on (and for NaN / inf): checked by finite differences."""
    sigma_max, k = 3.0, 3.644
    r = np.array([0.01, 0.3, 1.0, 2.5, 3.0, 5.0, 8.0, 10.5])
    h = 1e-6
    d = (sigma_consensus_loss((r + h) ** 2, sigma_max) - sigma_consensus_loss((r - h) ** 2, sigma_max)) / (2 * h)
    assert np.allclose(d, r * sigma_consensus_weights(r**2, sigma_max), rtol=1e-5, atol=1e-7)
    assert sigma_consensus_loss(np.array([1e-4]), sigma_max)[0] == pytest.approx(0.5e-4, rel=1e-3)
    far = sigma_consensus_loss(np.array([(k * sigma_max) ** 2, 1e6, np.inf, np.nan]), sigma_max)
    assert np.allclose(far, far[0]) and far[0] > sigma_consensus_loss(np.array([100.0]), sigma_max)[0]


def test_magsac_quality_ranks_the_flat_pair_right(shared_data):
    """BruggeSquare at 3 px: a model 11.9 px off on the validation points has a lower MSAC cost
    than the one 3.0 px off (the flat landscape of FLAT below), the MAGSAC++ quality ranks them
    the right way round; ransac_homography, which selects by it, lands on the good one for
    most seeds (a seed that stops before sampling the 13 true inliers still may not)."""
    data = np.loadtxt(shared_data / "homography-pairs" / "BruggeSquare_pts.txt")
    put, val = data[data[:, 6] == 0], data[data[:, 6] == 1]
    src, dst = put[:, 3:5], put[:, 0:2]
    results = [ransac_homography(src, dst, 3.0, seed=s) for s in range(6)]
    rms = np.array([np.sqrt(np.mean(transfer_error(H, val[:, 3:5], val[:, 0:2]) ** 2)) for H, _ in results])
    assert (rms < 3.5).sum() >= 4, rms
    good = results[int(np.argmin(rms))][0]
    # the wrong basin: where runs without local optimisation often end (about half of the seeds)
    for seed in range(6, 30):
        bad, _ = ransac_homography(src, dst, 3.0, seed=seed, min_iterations=2000, local_optimization=False)
        if np.sqrt(np.mean(transfer_error(bad, val[:, 3:5], val[:, 0:2]) ** 2)) > 8.0:
            break
    assert np.sqrt(np.mean(transfer_error(bad, val[:, 3:5], val[:, 0:2]) ** 2)) > 8.0
    r_good, r_bad = transfer_error(good, src, dst) ** 2, transfer_error(bad, src, dst) ** 2
    assert np.minimum(r_bad, 9.0).sum() < np.minimum(r_good, 9.0).sum()  # MSAC prefers the bad one
    assert sigma_consensus_loss(r_good, 3.0).sum() < sigma_consensus_loss(r_bad, 3.0).sum()


# ----------------------------------------------------------------------------- synthetic problems


def contaminate(rng, x, fraction, width=1280, height=960):
    """Replace ``fraction`` of the rows of ``x`` by uniform random points; returns (x, good mask)."""
    x = x.copy()
    bad = rng.permutation(len(x))[: int(round(fraction * len(x)))]
    x[bad] = rng.uniform([0, 0], [width, height], size=(len(bad), 2))
    good = np.ones(len(x), dtype=bool)
    good[bad] = False
    return x, good


def homography_problem(fraction, seed=0, n=200, noise=0.5):
    rng = np.random.default_rng(seed)
    H = np.array([[0.9, 0.1, 40.0], [-0.05, 1.1, 20.0], [1e-4, 2e-4, 1.0]])
    src = rng.uniform([0, 0], [1280, 960], size=(n, 2))
    clean = apply_homography(H, src)
    dst, good = contaminate(rng, clean + rng.normal(scale=noise, size=clean.shape), fraction)
    return H, src + rng.normal(scale=noise, size=src.shape), dst, src, good


def mask_quality(inliers, good):
    tp = (inliers & good).sum()
    return tp / max(1, inliers.sum()), tp / good.sum()


@pytest.mark.parametrize("fraction", [0.3, 0.5])
def test_ransac_homography_with_outliers(fraction):
    H_true, src, dst, src_clean, good = homography_problem(fraction, seed=1)
    H, inliers = ransac_homography(src, dst, 3.0, seed=0)
    # bound: the true points map within 0.3 px RMS (0.5 px noise in both images, ~100-140 inliers)
    err = transfer_error(H, src_clean, apply_homography(H_true, src_clean))
    assert np.sqrt(np.mean(err**2)) < 0.3
    precision, recall = mask_quality(inliers, good)
    assert precision >= 0.99 and recall >= 0.98  # 3 px is > 4 sigma of the noise
    assert np.isclose(np.linalg.norm(H), 1.0) and H.ravel()[np.argmax(np.abs(H))] > 0


def test_ransac_homography_seeds():
    _, src, dst, src_clean, _ = homography_problem(0.5, seed=2)
    H1, in1 = ransac_homography(src, dst, seed=7)
    H2, in2 = ransac_homography(src, dst, seed=7)
    H3, in3 = ransac_homography(src, dst, seed=8)
    assert np.array_equal(H1, H2) and np.array_equal(in1, in2)
    d = transfer_error(H1, src_clean, apply_homography(H3, src_clean))
    assert np.sqrt(np.mean(d**2)) < 0.2 and (in1 != in3).sum() <= 3


def two_view(fraction, seed=0, n=300, noise=0.5):
    cams, X = synthetic.random_scene(n, 2, seed=seed)
    clean = synthetic.project_all(cams, X)
    rng = np.random.default_rng(seed + 10)
    x = clean + rng.normal(scale=noise, size=clean.shape)
    x2, good = contaminate(rng, x[1], fraction)
    return cams, clean, x[0], x2, good


def epipolar_rms(F, clean):
    """RMS distance in pixels of the true view-2 points to the epipolar lines of the true view-1 points."""
    lines = np.c_[clean[0], np.ones(len(clean[0]))] @ F.T
    d = np.abs((lines * np.c_[clean[1], np.ones(len(clean[1]))]).sum(axis=1)) / np.hypot(lines[:, 0], lines[:, 1])
    return float(np.sqrt(np.mean(d**2)))


@pytest.mark.parametrize("fraction", [0.3, 0.5])
def test_ransac_fundamental_with_outliers(fraction):
    cams, clean, x1, x2, good = two_view(fraction, seed=1)
    F, inliers = ransac_fundamental(x1, x2, 1.0, seed=0)
    # bound: true correspondences within 0.35 px RMS of the epipolar lines (measured ~0.1-0.25)
    assert epipolar_rms(F, clean) < 0.35
    precision, recall = mask_quality(inliers, good)
    # a 1 px Sampson threshold is 2 sigma of the 0.5 px noise (the Sampson distance of a true pair
    # has sigma 0.5): a few % of the true pairs fall outside it; random points rarely land inside
    assert precision >= 0.98 and recall >= 0.92
    F_true = fundamental_from_pose(cams[0].K, cams[1].K, *relative_pose_of(cams[0], cams[1]))
    assert epipolar_rms(F_true, clean) < 1e-6  # the measure itself is right


def test_ransac_fundamental_seeds():
    _, clean, x1, x2, _ = two_view(0.3, seed=2)
    a = ransac_fundamental(x1, x2, seed=1)
    b = ransac_fundamental(x1, x2, seed=1)
    c = ransac_fundamental(x1, x2, seed=2)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert abs(epipolar_rms(a[0], clean) - epipolar_rms(c[0], clean)) < 0.1 and (a[1] != c[1]).sum() <= 6


@pytest.mark.parametrize("fraction", [0.3, 0.5])
def test_ransac_relative_pose_with_outliers(fraction):
    cams, clean, x1, x2, good = two_view(fraction, seed=3)
    R, t, inliers = ransac_relative_pose(x1, x2, cams[0].K, cams[1].K, 1.0, seed=0)
    R0, t0 = relative_pose_of(cams[0], cams[1])
    # bounds: what a least-squares (Sampson) fit on the true inliers reaches is ~0.1-0.35 deg on
    # these scenes (a 3 m cloud seen from 6 m: rotation and translation trade off); allow 0.5
    assert rotation_angle_deg(R, R0) < 0.5
    assert np.degrees(np.arccos(np.clip(t @ t0, -1, 1))) < 0.5
    assert np.isclose(np.linalg.norm(t), 1.0) and np.isclose(np.linalg.det(R), 1.0)
    precision, recall = mask_quality(inliers, good)
    assert precision >= 0.98 and recall >= 0.92


def test_ransac_relative_pose_seeds():
    cams, _, x1, x2, _ = two_view(0.5, seed=4, n=200)
    K1, K2 = cams[0].K, cams[1].K
    a = ransac_relative_pose(x1, x2, K1, K2, seed=5)
    b = ransac_relative_pose(x1, x2, K1, K2, seed=5)
    c = ransac_relative_pose(x1, x2, K1, K2, seed=6)
    assert all(np.array_equal(u, v) for u, v in zip(a, b, strict=True))
    assert rotation_angle_deg(a[0], c[0]) < 0.1 and (a[2] != c[2]).sum() <= 6


# ----------------------------------------------------------------------------- real data

# Validation RMS (px, label-1 points) of cv2.findHomography(USAC_MAGSAC, 3 px, confidence 0.999)
# with OpenCV 5.1.0, from bench/robust.py: the peer this test holds us to.
OPENCV_MAGSAC_3PX = {
    "BostonLib": 0.680, "Boston": 0.753, "BruggeSquare": 3.972, "BruggeTower": 5.756, "Brussels": 3.166,
    "CapitalRegion": 1.782, "Eiffel": 1.790, "LePoint1": 3.946, "LePoint2": 2.043, "LePoint3": 4.919,
    "WhiteBoard": 1.274, "adam": 1.203, "boat": 3.088, "city": 1.260, "graf": 2.185,
}
# A pair whose 3 px MSAC landscape is flat: models within 4 % of the best cost differ by 3-12 px
# on the validation points (BruggeSquare: 47 matches, 13-21 inliers). Which one a run lands on
# depends on the seed, for us and for OpenCV alike (its classic RANSAC: 6.4 px); bound: 2.5 x
# the peer. (LePoint1, a 2.2x zoom, was flat too until the sigma-consensus++ final fit.)
FLAT = {"BruggeSquare"}


def test_ransac_homography_on_real_putative_matches(shared_data):
    """The homography pairs' putative matches (label 0, inliers and outliers mixed), 3 px.

    First what the ground truth itself achieves: ``H_gt`` (xA ~ H xB, so src = B, dst = A)
    puts >= 4 and mostly dozens of the label-0 pairs within 3 px, with an RMS of 0.6-2.2 px on
    those (the feature noise). The one exception, ExtremeZoom (a 6x zoom: 1 px in B is 6 px
    in A), has only 3 pairs within 3 px of ``H_gt`` in A, so no 3 px model exists there; it is
    checked separately below. On every other pair of images the robust H must reproduce the
    validation points within 1.3 x + 0.5 px of what OpenCV's USAC_MAGSAC gets (the noise of
    the label-0 matches makes both miss the ground truth by several pixels on some pairs;
    2.5 x on the pair of ``FLAT``) and
    within 2 px RMS wherever the ground truth accepts more than half of the matches and its
    own least-squares refit on them lands within 1.3 px.
    """
    folder = shared_data / "homography-pairs"
    paths = sorted(folder.glob("*_pts.txt"))
    assert len(paths) == 16
    checked_absolute = 0
    for path in paths:
        name = path.name[: -len("_pts.txt")]
        data = np.loadtxt(path)
        H_gt = np.loadtxt(folder / f"{name}_model.txt")
        put, val = data[data[:, 6] == 0], data[data[:, 6] == 1]
        src, dst = put[:, 3:5], put[:, 0:2]
        gt_err = transfer_error(H_gt, src, dst)
        gt_in = gt_err < 3.0
        assert np.sqrt(np.mean(transfer_error(H_gt, val[:, 3:5], val[:, 0:2]) ** 2)) < 1e-3  # GT exact on validation
        if name == "ExtremeZoom":
            assert gt_in.sum() == 3
            continue
        assert gt_in.sum() >= 13 and np.sqrt(np.mean(gt_err[gt_in] ** 2)) < 2.2
        H, inliers = ransac_homography(src, dst, 3.0, seed=0)
        assert inliers.sum() >= 0.8 * gt_in.sum()
        rms = np.sqrt(np.mean(transfer_error(H, val[:, 3:5], val[:, 0:2]) ** 2))
        peer = OPENCV_MAGSAC_3PX[name]
        assert rms <= (2.5 * peer if name in FLAT else 1.3 * peer + 0.5), (name, rms, peer)
        floor = np.sqrt(np.mean(transfer_error(fit_homography(src[gt_in], dst[gt_in]), val[:, 3:5], val[:, 0:2]) ** 2))
        if gt_in.mean() > 0.5 and floor < 1.3:
            checked_absolute += 1
            assert rms < 2.0, (name, rms)
    assert checked_absolute >= 4


def test_extreme_zoom_is_solved_with_a_threshold_that_fits_the_zoom(shared_data):
    """At 6x zoom the transfer error in A is 6x the match error: 12 px is what 2 px in B means."""
    data = np.loadtxt(shared_data / "homography-pairs" / "ExtremeZoom_pts.txt")
    put, val = data[data[:, 6] == 0], data[data[:, 6] == 1]
    H, inliers = ransac_homography(put[:, 3:5], put[:, 0:2], 12.0, seed=0)
    rms = np.sqrt(np.mean(transfer_error(H, val[:, 3:5], val[:, 0:2]) ** 2))
    assert inliers.sum() >= 12 and rms < 25.0  # 25 px in A is 4 px in B; cv2 MAGSAC at 10 px: 384 px


# ----------------------------------------------------------------------------- bad inputs


def test_errors_name_the_function_and_what_to_do():
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 100, size=(40, 2))
    with pytest.raises(NotEnoughData, match="ransac_homography needs 4 point pairs, got 3"):
        ransac_homography(pts[:3], pts[:3])
    with pytest.raises(NotEnoughData, match="ransac_fundamental needs 8 point pairs"):
        ransac_fundamental(pts[:7], pts[:7])
    K = np.array([[500.0, 0, 50], [0, 500, 50], [0, 0, 1]])
    with pytest.raises(NotEnoughData, match="ransac_relative_pose needs 6 point pairs"):
        ransac_relative_pose(pts[:5], pts[:5], K, K)
    bad = pts.copy()
    bad[3, 0] = np.nan
    with pytest.raises(InvalidInput, match="row 3"):
        ransac_homography(bad, pts)
    with pytest.raises(InvalidInput):
        ransac_homography(pts, pts[:20])
    with pytest.raises(InvalidInput, match="threshold"):
        ransac_homography(pts, pts, threshold=-1.0)
    with pytest.raises(InvalidInput, match="confidence"):
        ransac_fundamental(pts, pts, confidence=1.0)
    with pytest.raises(InvalidInput, match="K2"):
        ransac_relative_pose(pts, pts, K, np.zeros((3, 3)))
    # pure noise: no model gathers support; the message says what to do
    noise_dst = rng.uniform(0, 1000, size=(40, 2))
    with pytest.raises(NotEnoughData, match=r"only \d+ of 40 point pairs agree on a homography.*raise the threshold"):
        ransac_homography(pts * 10, noise_dst, 1.0, max_iterations=300)
    # all points on one line: every sample is degenerate
    line = np.c_[np.arange(10.0), 2 * np.arange(10.0)]
    with pytest.raises(DegenerateInput):
        ransac_homography(line, line + 1)
    with pytest.raises(SolverError):
        ransac_fundamental(line, line + 1)


def test_progress_and_cancel():
    _, src, dst, _, _ = homography_problem(0.5, seed=3)
    calls = []
    ransac_homography(src, dst, progress=lambda f, msg: calls.append((f, msg)))
    assert calls and all(0 <= f <= 1 for f, _ in calls) and "ransac_homography" in calls[-1][1]
    with pytest.raises(Cancelled, match="ransac_homography: cancelled"):
        ransac_homography(src, dst, cancel=lambda: True)
