"""Rotating sets: pairwise estimates and the global rotation-only solve (solver/panorama.py).

Ground truth: 360 degree rings of cameras at one centre (panorama_scene.py) with known
rotations and focal length; marks are projections of random directions plus 0.5 px Gaussian
noise. Criteria of issue 6: rotations within 0.1 degree, focal length within 1 %.
"""

import numpy as np
import pytest
from panorama_scene import marks_for, random_directions, relative_to_first, ring_rotations, ring_scene

from solver.errors import Cancelled, DegenerateInput, InvalidInput, NotEnoughData
from solver.panorama import (
    maximum_spanning_tree,
    pairwise_rotations,
    rotating_set_from_marks,
    solve_rotations,
)
from solver.rotating_camera import rotation_about_y
from solver.so3 import rotation_angle_deg

WIDTH, HEIGHT, FOCAL = 640, 480, 460.0


@pytest.fixture(scope="module")
def ring():
    scene = ring_scene(10, seed=0)
    return scene, solve_rotations(marks=scene["marks"])


def test_ring_recovers_rotations_and_focal(ring):
    scene, sol = ring
    errors = rotation_angle_deg(sol.rotations, relative_to_first(scene["rotations"]))
    assert errors.max() < 0.1
    assert abs(sol.focals[0] / FOCAL - 1.0) < 0.01
    assert np.all(sol.focals == sol.focals[0])  # shared
    np.testing.assert_allclose(sol.principal_points, [[WIDTH / 2, HEIGHT / 2]] * 10)
    # 0.5 px per coordinate, about half the degrees of freedom absorbed by the rays: ~0.5 px
    assert 0.4 < sol.rms < 0.6
    assert sol.warnings == [] and not sol.parallax
    assert np.all(np.abs(sol.residuals[np.isfinite(sol.residuals)]) < 5 * 0.5)


def test_ring_closes_without_a_seam(ring):
    """The pair across the loop (last photo, first photo) fits as well as the others: the
    global adjustment spreads the loop closure instead of piling it on one seam."""
    scene, sol = ring
    m = len(sol.rotations)
    closing = sol.pair_rms[(0, m - 1)]
    neighbours = [sol.pair_rms[(i, i + 1)] for i in range(m - 1)]
    assert closing < 1.5 * np.median(neighbours)
    assert closing < 1.5  # symmetric transfer of two 0.5 px marks: ~1 px
    truth = relative_to_first(scene["rotations"])
    rel_est = sol.rotations[m - 1] @ sol.rotations[0].T
    assert rotation_angle_deg(rel_est, truth[m - 1] @ truth[0].T) < 0.1


def test_cameras_have_one_centre(ring):
    _, sol = ring
    cams = sol.cameras()
    assert len(cams) == 10
    for cam, R in zip(cams, sol.rotations, strict=True):
        np.testing.assert_allclose(cam.center, 0.0)
        np.testing.assert_allclose(cam.R, R)
    # a solved direction projects onto its mark
    k = 0
    d = sol.directions[int(ring[0]["obs_point"][k])]
    x = cams[int(ring[0]["obs_photo"][k])].project(d[None] * 5.0)
    np.testing.assert_allclose(x[0], ring[0]["obs_xy"][k] + sol.residuals[k], atol=1e-6)


def test_pairwise_estimates_match_truth():
    scene = ring_scene(8, seed=3, n_directions=1500)
    rs = rotating_set_from_marks(*scene["marks"])
    truth = scene["rotations"]
    pairs = pairwise_rotations(rs, np.full(8, FOCAL))
    strong = [p for p in pairs if p.count >= 50]
    assert len(strong) >= 8
    for p in strong:
        rel = truth[p.j] @ truth[p.i].T  # x_j_cam = R x_i_cam
        assert rotation_angle_deg(p.R, rel) < 0.3
        assert abs(p.focal / FOCAL - 1.0) < 0.05  # one pair's focal: far weaker than the global solve


def test_project_input_gives_the_same_solution(ring):
    scene, sol = ring
    names = [f"img_{j}.jpg" for j in range(10)]
    n_points = int(scene["obs_point"].max()) + 1
    doc = {
        "format": "epipole-project", "version": 1,
        "cameras": {"cam": {"model": "pinhole", "focal_px": None}},
        "photos": [{"name": n, "width": WIDTH, "height": HEIGHT, "camera": "cam"} for n in names],
        "points": [{"name": f"p{i}"} for i in range(n_points)],
        "marks": [{"photo": names[c], "point": f"p{p}", "x": float(x), "y": float(y)}
                  for c, p, (x, y) in zip(scene["obs_photo"], scene["obs_point"], scene["obs_xy"], strict=True)],
    }
    sol2 = solve_rotations(doc)
    assert sol2.photo_names == names
    assert rotation_angle_deg(sol2.rotations, sol.rotations).max() < 1e-4
    assert abs(sol2.focals[0] - sol.focals[0]) < 1e-3


def test_two_focal_groups():
    """A zoomed half of the set: one focal per camera group, both recovered."""
    rng = np.random.default_rng(11)
    R = ring_rotations(10, rng)
    focals = np.where(np.arange(10) % 2 == 0, 460.0, 540.0)
    d = random_directions(2500, rng)
    # marks_for takes one focal length: project by hand
    xy = np.full((10, len(d), 2), np.nan)
    for j in range(10):
        xc = d @ R[j].T
        px = focals[j] * xc[:, :2] / xc[:, 2:3] + [WIDTH / 2, HEIGHT / 2]
        ok = (xc[:, 2] > 0) & (px[:, 0] > 1) & (px[:, 0] < WIDTH - 1) & (px[:, 1] > 1) & (px[:, 1] < HEIGHT - 1)
        xy[j, ok] = px[ok]
    seen = np.isfinite(xy[..., 0])
    keep = seen.sum(axis=0) >= 2
    photo, point = np.nonzero(seen[:, keep])
    marks_xy = xy[:, keep][photo, point] + rng.normal(scale=0.5, size=(len(photo), 2))
    sizes = [(WIDTH, HEIGHT)] * 10
    rs = rotating_set_from_marks(photo, point, marks_xy, sizes, focal_groups=np.arange(10) % 2)
    sol = solve_rotations(marks=rs)
    np.testing.assert_allclose(sol.focals, focals, rtol=0.01)
    assert rotation_angle_deg(sol.rotations, relative_to_first(R)).max() < 0.1
    # one focal per photo also works here (ten focal lengths, weaker but still within 1 %)
    sol_each = solve_rotations(marks=(photo, point, marks_xy, sizes), shared_focal=False)
    np.testing.assert_allclose(sol_each.focals, focals, rtol=0.01)


def test_radial_distortion_refined():
    scene = ring_scene(10, seed=2, k1=-0.08)
    plain = solve_rotations(marks=scene["marks"])
    with_k1 = solve_rotations(marks=scene["marks"], refine_k1=True)
    assert plain.rms > 2.0 and plain.warnings  # the pinhole model cannot fit 6 % barrel distortion
    assert with_k1.rms < 0.6 and not with_k1.warnings
    assert abs(with_k1.k1[0] + 0.08) < 0.004
    assert abs(with_k1.focals[0] / FOCAL - 1.0) < 0.01
    assert rotation_angle_deg(with_k1.rotations, relative_to_first(scene["rotations"])).max() < 0.1


def test_single_axis_pan_angles():
    rng = np.random.default_rng(7)
    yaws = np.radians(np.arange(8) * 45.0 + rng.uniform(-3, 3, 8))
    R = np.stack([rotation_about_y(y) for y in yaws])
    photo, point, xy = marks_for(R, FOCAL, WIDTH, HEIGHT, random_directions(1500, rng), noise=0.5, seed=3)
    marks = (photo, point, xy, [(WIDTH, HEIGHT)] * 8)
    sol = solve_rotations(marks=marks, single_axis=True, focal=450.0)  # a 2 % wrong starting focal
    assert rotation_angle_deg(sol.rotations, R @ R[0].T).max() < 0.05
    assert abs(sol.focals[0] / FOCAL - 1.0) < 0.01
    # every solved rotation is about photo 0's y axis
    np.testing.assert_allclose(sol.rotations[:, 1], [[0.0, 1.0, 0.0]] * 8, atol=1e-12)
    with pytest.raises(InvalidInput, match="focal"):
        solve_rotations(marks=marks, single_axis=True)


def _parallax_marks(seed=5):
    rng = np.random.default_rng(seed)
    R = ring_rotations(8, rng)
    d = random_directions(2000, rng)
    depth = rng.uniform(1.5, 4.0, len(d))  # a room a few metres across
    centres = rng.normal(scale=0.15, size=(8, 3))  # the camera moved ~15 cm between photos
    centres[0] = 0.0
    photo, point, xy = marks_for(R, FOCAL, WIDTH, HEIGHT, d, noise=0.5, seed=3, centers=centres, depths=depth)
    return photo, point, xy, [(WIDTH, HEIGHT)] * 8


def test_parallax_is_detected_and_reported():
    marks = _parallax_marks()
    sol = solve_rotations(marks=marks)
    assert sol.parallax
    assert sol.rms > 3.0
    assert len(sol.warnings) == 1
    message = sol.warnings[0]
    i, j = sol.worst_pair
    assert "parallax" in message and f"photo {i}" in message and f"photo {j}" in message
    assert sol.pair_rms[sol.worst_pair] == max(sol.pair_rms.values())
    with pytest.raises(DegenerateInput, match="parallax"):
        solve_rotations(marks=marks, strict=True)


def test_small_parallax_from_distant_points_is_accepted():
    """A camera moved 1 cm with points 20-50 m away: parallax below the marking noise."""
    rng = np.random.default_rng(5)
    R = ring_rotations(8, rng)
    d = random_directions(2000, rng)
    centres = rng.normal(scale=0.01, size=(8, 3))
    photo, point, xy = marks_for(R, FOCAL, WIDTH, HEIGHT, d, noise=0.5, seed=3, centers=centres,
                                 depths=rng.uniform(20.0, 50.0, len(d)))
    sol = solve_rotations(marks=(photo, point, xy, [(WIDTH, HEIGHT)] * 8))
    assert not sol.parallax and sol.warnings == []


def test_disconnected_photo_is_named():
    scene = ring_scene(6, seed=1, n_directions=800)
    photo, point, xy = scene["obs_photo"], scene["obs_point"], scene["obs_xy"]
    keep = photo != 3
    # photo 3 keeps only 2 marks: it cannot be linked to the others
    idx3 = np.flatnonzero(photo == 3)[:2]
    keep[idx3] = True
    with pytest.raises(NotEnoughData, match="photo 3"):
        solve_rotations(marks=(photo[keep], point[keep], xy[keep], [(WIDTH, HEIGHT)] * 6))


def test_bad_input_is_refused():
    with pytest.raises(InvalidInput):
        solve_rotations()
    with pytest.raises(InvalidInput, match="twice"):
        solve_rotations(marks=([0, 0], [1, 1], [[1, 2], [3, 4]], [(10, 10)] * 2))
    with pytest.raises(InvalidInput, match="NaN"):
        solve_rotations(marks=([0, 1], [0, 0], [[np.nan, 2], [3, 4]], [(10, 10)] * 2))
    with pytest.raises(NotEnoughData):
        solve_rotations(marks=([0], [0], [[1, 2]], [(10, 10)]))
    with pytest.raises(InvalidInput, match="focal"):
        solve_rotations(marks=([0, 1], [0, 0], [[1, 2], [3, 4]], [(10, 10)] * 2), focal=-5.0)
    with pytest.raises(InvalidInput, match="loss"):
        solve_rotations(marks=([0, 1], [0, 0], [[1, 2], [3, 4]], [(10, 10)] * 2), loss="l1")


def test_maximum_spanning_tree_prefers_heavy_edges():
    order, reached = maximum_spanning_tree(4, [(0, 1, 5), (1, 2, 1), (0, 2, 9), (2, 3, 4), (1, 3, 8)])
    assert reached == {0, 1, 2, 3}
    assert sorted(tuple(sorted(e)) for e in order) == [(0, 1), (0, 2), (1, 3)]


def test_wrong_marks_are_resisted_by_a_robust_loss(ring):
    scene, sol = ring
    photo, point, xy = scene["obs_photo"], scene["obs_point"], scene["obs_xy"].copy()
    rng = np.random.default_rng(4)
    bad = rng.choice(len(xy), size=15, replace=False)
    xy[bad] += rng.choice([-1, 1], size=(15, 2)) * rng.uniform(20, 40, size=(15, 2))  # misplaced marks
    marks = (photo, point, xy, [(WIDTH, HEIGHT)] * 10)
    robust = solve_rotations(marks=marks, loss="huber", loss_scale=1.0)
    assert rotation_angle_deg(robust.rotations, relative_to_first(scene["rotations"])).max() < 0.1
    assert abs(robust.focals[0] / FOCAL - 1.0) < 0.01
    # the residuals point at the wrong marks' points (a point marked twice cannot tell which of
    # its two marks is wrong, so both of them get about half the error)
    worst_marks = np.argsort(-np.linalg.norm(robust.residuals, axis=1))[:30]
    assert set(point[bad].tolist()) <= set(point[worst_marks].tolist())
    assert robust.warnings and "fit worst" in robust.warnings[0]


def test_known_focal_held_fixed_and_summary(ring):
    scene, _ = ring
    sol = solve_rotations(marks=scene["marks"], focal=FOCAL * 1.01, refine_focal=False)
    assert np.all(sol.focals == FOCAL * 1.01)
    assert sol.rms > 0.6  # a 1 % wrong focal cannot be absorbed by rotations on a closed ring
    doc = sol.to_dict()
    assert len(doc["photos"]) == 10 and doc["summary"]["rms"] == sol.rms
    assert doc["photos"][0]["K"][0][0] == FOCAL * 1.01


@pytest.mark.parametrize("options", [{"refine_k1": True}, {"single_axis": True, "focal": 455.0}])
def test_analytic_jacobian_matches_finite_differences(monkeypatch, options):
    import scipy.optimize
    from scipy.optimize._numdiff import approx_derivative

    real = scipy.optimize.least_squares
    checked = []

    def checking(fun, x0, jac=None, **kw):
        x = x0 + np.random.default_rng(0).normal(scale=1e-2, size=x0.shape)  # away from w = 0
        analytic = jac(x).toarray()
        numeric = approx_derivative(fun, x, method="3-point")
        checked.append(np.abs(analytic - numeric).max() / np.abs(numeric).max())
        return real(fun, x0, jac=jac, **kw)

    monkeypatch.setattr(scipy.optimize, "least_squares", checking)
    if options.get("single_axis"):
        rng = np.random.default_rng(7)
        R = np.stack([rotation_about_y(y) for y in np.radians(np.arange(6) * 60.0 + rng.uniform(-3, 3, 6))])
        photo, point, xy = marks_for(R, FOCAL, WIDTH, HEIGHT, random_directions(400, rng), noise=0.5, seed=3)
        marks = (photo, point, xy, [(WIDTH, HEIGHT)] * 6)
    else:
        marks = ring_scene(6, seed=2, k1=-0.05, n_directions=300)["marks"]
    solve_rotations(marks=marks, **options)
    assert checked and max(checked) < 1e-6


def test_progress_and_cancel():
    scene = ring_scene(6, seed=1, n_directions=600)
    seen = []
    solve_rotations(marks=scene["marks"], progress=lambda f, msg: seen.append(f))
    assert seen and seen[-1] == 1.0 and all(0 <= f <= 1 for f in seen)
    calls = []

    def cancel():
        calls.append(1)
        return len(calls) > 3

    with pytest.raises(Cancelled, match="cancelled"):
        solve_rotations(marks=scene["marks"], cancel=cancel)


def test_focal_uncertainty_and_unobservable_focal(ring):
    scene, sol = ring
    # the reported standard deviation matches the actual error (within a generous factor)
    assert 0.0 < sol.focal_sigma[0] < 0.002 * FOCAL
    assert abs(sol.focals[0] - FOCAL) < 5 * sol.focal_sigma[0]
    # two photos with (almost) no rotation between them: the focal length is not determined
    rng = np.random.default_rng(0)
    from panorama_scene import rotation_xyz

    R = np.stack([rotation_xyz(0, 0, 0), rotation_xyz(0.0, 0.5, 0.3)])
    photo, point, xy = marks_for(R, FOCAL, WIDTH, HEIGHT, random_directions(400, rng, 20.0), noise=0.5)
    weak = solve_rotations(marks=(photo, point, xy, [(WIDTH, HEIGHT)] * 2))
    assert any("poorly determined" in w for w in weak.warnings)
    assert weak.focal_sigma[0] > 0.02 * weak.focals[0]
