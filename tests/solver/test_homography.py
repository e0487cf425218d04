"""fit_homography (notes 1.8, normalised DLT) against synthetic planes and real annotated pairs.

Noise bound. With Gaussian noise of sigma per coordinate in ``dst`` only, the least-squares
homography (8 parameters) fitted to n pairs leaves a residual sum of squares (one-sided transfer
error) of ``sigma^2 * chi2(2n - 8)`` and moves the predicted points off the noise-free ones by
``sigma^2 * chi2(8)`` (Hartley & Zisserman Result 5.2: the noise projected on the model's
8-dimensional tangent space). The normalised DLT minimises an algebraic error, which for
moderate perspective is close to the geometric one; averaged over 30 scenes the two sums must
be within 10 % (residual) and 25 % (estimation error) of their expectations 2n - 8 and 8, i.e.
more than 3 standard errors of the mean (which are 2.5 % and 11.5 %), so the test only fails
if the estimate is really worse than least squares.
"""

import numpy as np
import pytest
from helpers import homogeneous_error

from solver.errors import DegenerateInput, InvalidInput, NotEnoughData
from solver.homography import apply_homography, fit_homography, transfer_error
from solver.synthetic import project_all, random_scene

PAIRS = [
    "BostonLib", "Boston", "BruggeSquare", "BruggeTower", "Brussels", "CapitalRegion", "Eiffel",
    "ExtremeZoom", "LePoint1", "LePoint2", "LePoint3", "WhiteBoard", "adam", "boat", "city", "graf",
]  # fmt: skip


def planar_pair(seed, n=60, noise=0.0):
    """Two views of points on the plane z = 0: ``(src, dst, dst_noisy, H_true)``.

    The true H is the one the plane induces: ``dst ~ G2 G1^-1`` with ``G = K [r1 r2 t]``.
    """
    cams, X = random_scene(n, 2, seed=seed, planar=True)
    x = project_all(cams, X)
    rng = np.random.default_rng(1000 + seed)
    G = [c.K @ np.column_stack([c.R[:, 0], c.R[:, 1], c.t]) for c in cams]
    return x[0], x[1], x[1] + rng.normal(scale=noise, size=x[1].shape), G[1] @ np.linalg.inv(G[0])


@pytest.mark.parametrize("seed", range(5))
def test_noise_free_plane_gives_true_homography(seed):
    src, dst, _, H_true = planar_pair(seed)
    H = fit_homography(src, dst)
    assert homogeneous_error(H, H_true) < 1e-8
    assert abs(np.linalg.norm(H) - 1.0) < 1e-12
    assert H.flat[np.argmax(np.abs(H))] > 0


def test_minimal_four_pairs_are_exact():
    src, dst, _, H_true = planar_pair(7, n=4)
    assert homogeneous_error(fit_homography(src, dst), H_true) < 1e-8


def test_noisy_fit_is_least_squares_level():
    sigma, n = 0.5, 60
    residual, estimation = [], []
    for seed in range(30):
        src, dst, noisy, _ = planar_pair(seed, n, sigma)
        H = fit_homography(src, noisy)
        residual.append((transfer_error(H, src, noisy) ** 2).sum() / sigma**2)
        estimation.append((transfer_error(H, src, dst) ** 2).sum() / sigma**2)
    assert abs(np.mean(residual) / (2 * n - 8) - 1.0) < 0.10
    assert abs(np.mean(estimation) / 8.0 - 1.0) < 0.25


def _load_pair(shared_data, name):
    folder = shared_data / "homography-pairs"
    pts = np.loadtxt(folder / f"{name}_pts.txt")
    H_true = np.loadtxt(folder / f"{name}_model.txt")
    return pts, H_true


@pytest.mark.parametrize("name", PAIRS)
def test_real_pairs_label1_points_reproduce_ground_truth(shared_data, name):
    """The model file says ``xA ~ H xB``, so B is the source. The files use OpenCV's pixel
    convention (centres on integers); fitting and comparing in the same convention is fine,
    as a shift of both images by 0.5 px conjugates H and the fit alike.

    Thresholds: the label-1 points are the annotated validation points the ground truth was
    fitted to (they agree with it to ~1e-12 px), so our H must map them where the ground truth
    does to 1e-8 px (measured: at most 4e-12 px over the 16 pairs), and the two mappings must
    agree to 1e-6 px over the whole bounding box of all the pair's points (measured: at most
    4e-10 px), far below the "well under a pixel" asked for.
    """
    pts, H_true = _load_pair(shared_data, name)
    valid = pts[pts[:, 6] == 1]
    a, b = valid[:, 0:2], valid[:, 3:5]
    assert len(a) >= 4
    H = fit_homography(b, a)
    assert np.max(np.linalg.norm(apply_homography(H, b) - apply_homography(H_true, b), axis=1)) < 1e-8
    assert np.max(transfer_error(H, b, a)) < 1e-8
    lo, hi = pts[:, 3:5].min(axis=0), pts[:, 3:5].max(axis=0)
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], 25), np.linspace(lo[1], hi[1], 25))
    grid = np.column_stack([gx.ravel(), gy.ravel()])
    assert np.nanmax(np.linalg.norm(apply_homography(H, grid) - apply_homography(H_true, grid), axis=1)) < 1e-6


def test_errors_name_the_cause():
    src, dst, _, _ = planar_pair(0, n=10)
    with pytest.raises(NotEnoughData, match="fit_homography needs 4 point pairs, got 3"):
        fit_homography(src[:3], dst[:3])
    bad = src.copy()
    bad[2, 1] = np.nan
    with pytest.raises(InvalidInput, match="row 2"):
        fit_homography(bad, dst)
    with pytest.raises(InvalidInput, match="give one row per correspondence"):
        fit_homography(src, dst[:-1])
    line = np.column_stack([np.linspace(0, 100, 10), 2 * np.linspace(0, 100, 10) + 5])
    with pytest.raises(DegenerateInput, match="collinear"):
        fit_homography(line, dst)
    three_on_a_line = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [0.0, 5.0]])
    with pytest.raises(DegenerateInput):
        fit_homography(three_on_a_line, dst[:4])


def test_large_coordinates_are_not_mistaken_for_degenerate():
    """Pixel coordinates far from the origin (a crop of a huge aerial mosaic): the singularity
    check must be made in the normalised frames (on the denormalised H its singular-value
    ratio is ~1e-11 here, and that check used to raise DegenerateInput)."""
    src, dst, _, H_true = planar_pair(3)
    shift = np.array([1.0e6, 0.8e6])
    T = np.array([[1.0, 0.0, shift[0]], [0.0, 1.0, shift[1]], [0.0, 0.0, 1.0]])
    H = fit_homography(src + shift, dst)
    assert homogeneous_error(H, H_true @ np.linalg.inv(T)) < 1e-8
