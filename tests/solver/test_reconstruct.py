"""``reconstruct(project)`` against synthetic multi-photo scenes with known cameras and points.

Scenes: ``synthetic.random_scene`` poses with the intrinsics of the project's camera groups
(principal point at the image centre, as the solver assumes), radial distortion, 10 % of the
marks missing and a few gross outliers. Solutions are compared with the truth after a
similarity alignment (the frame of a photo-only solve is arbitrary, notes 2.6), or directly
when control points or constraints fix the frame.
"""

import json
import subprocess
import sys

import numpy as np
import pytest

from solver import synthetic
from solver.alignment import apply_similarity, fit_similarity
from solver.camera import Camera, intrinsic_matrix
from solver.distortion import distort
from solver.errors import Cancelled, InvalidInput, NotEnoughData
from solver.factorization import affine_camera_from_orthographic, project_affine
from solver.frame import CAMERA_TO_WORLD_Z_UP
from solver.reconstruct import reconstruct
from solver.so3 import rotation_angle_deg

from helpers import random_rotation

WIDTH, HEIGHT = 1280, 960
TWO_GROUPS = (("canon", 1000.0, (-0.05, 0.01)), ("nikon", 1400.0, (0.03, 0.0)))


def scene(n_photos, n_points, seed, groups=TWO_GROUPS, arc=100.0, planar=False):
    """``(cameras, group name per photo, X)``: random_scene poses, the groups' intrinsics."""
    cams, X = synthetic.random_scene(n_points, n_photos, seed=seed, arc_deg=arc, planar=planar,
                                     width=WIDTH, height=HEIGHT)
    out, names = [], []
    for i, c in enumerate(cams):
        name, f, dist = groups[i % len(groups)]
        out.append(Camera(intrinsic_matrix(f, f, WIDTH / 2, HEIGHT / 2), c.R, c.t, dist, WIDTH, HEIGHT))
        names.append(name)
    return out, names, X


def project_doc(cams, group_of, x, groups, *, visible=None, focal_known=True, model="pinhole-radial", xyz=None):
    """A project document from marks ``x (M, N, 2)`` (only ``visible`` ones); ``xyz`` maps point
    indices to known coordinates (control points)."""
    M, N = x.shape[:2]
    visible = np.ones((M, N), bool) if visible is None else visible
    visible = visible & (x[..., 0] >= 0) & (x[..., 0] <= WIDTH) & (x[..., 1] >= 0) & (x[..., 1] <= HEIGHT)
    photos = [f"p{i}.jpg" for i in range(M)]
    points = [{"name": f"pt{j}"} for j in range(N)]
    for j, value in (xyz or {}).items():
        points[j]["xyz"] = [float(v) for v in value]
    return {
        "format": "epipole-project",
        "version": 1,
        "cameras": {g[0]: {"model": model, "focal_px": g[1] if focal_known else None, "fixed": []} for g in groups},
        "photos": [{"name": photos[i], "width": WIDTH, "height": HEIGHT, "camera": group_of[i]} for i in range(M)],
        "points": points,
        "marks": [
            {"photo": photos[i], "point": f"pt{j}", "x": float(x[i, j, 0]), "y": float(x[i, j, 1])}
            for i in range(M)
            for j in range(N)
            if visible[i, j]
        ],
        "constraints": [],
    }


def corrupt(x, visible, count, rng):
    """Move ``count`` visible marks by 20-60 px; returns their ``(photo, point)`` pairs."""
    idx = np.argwhere(visible)
    bad = idx[rng.choice(len(idx), count, replace=False)]
    for i, j in bad:
        x[i, j] += rng.choice([-1.0, 1.0], 2) * rng.uniform(20.0, 60.0, 2)
    return {(int(i), int(j)) for i, j in bad}


def flagged(result):
    p = result.project
    return {(int(p.marks_photo[k]), int(p.marks_point[k])) for k in np.flatnonzero(result.outliers)}


def expected_rms(result, noise):
    """RMS per mark (2-D norm) of a least-squares fit to marks with ``noise`` px per coordinate:
    ``noise sqrt(2) sqrt(1 - dof / (2K))`` over the K marks used, dof = 3 per point + 6 per photo
    - 7 (the similarity) + the intrinsics refined (focal, k1, k2 per group)."""
    p = result.project
    used = ~result.outliers & np.isfinite(result.residuals).all(axis=1)
    dof = 3 * len(np.unique(p.marks_point[used])) + 6 * sum(c is not None for c in result.cameras) - 7
    dof += 3 * len(p.cameras)
    return noise * np.sqrt(2.0) * np.sqrt(1.0 - dof / (2.0 * used.sum()))


def aligned_errors(result, cams, X):
    """Point and camera-centre errors after the similarity that best maps the solution onto the truth,
    relative to the scene's extent."""
    ok = np.isfinite(result.points).all(axis=1)
    s, R, t = fit_similarity(result.points[ok], X[ok])
    extent = np.ptp(X, axis=0).max()
    point_err = np.linalg.norm(apply_similarity(s, R, t, result.points[ok]) - X[ok], axis=1) / extent
    solved = [i for i, c in enumerate(result.cameras) if c is not None]
    centres = apply_similarity(s, R, t, np.array([result.cameras[i].center for i in solved]))
    centre_err = np.linalg.norm(centres - np.array([cams[i].center for i in solved]), axis=1) / extent
    rot_err = [rotation_angle_deg(result.cameras[i].R @ R.T, cams[i].R) for i in solved]
    return point_err, centre_err, np.array(rot_err)


# --------------------------------------------------------------------------- general scenes
@pytest.mark.parametrize(("n_photos", "n_points", "seed"), [(3, 60, 0), (12, 80, 1), (30, 50, 2)])
def test_scene_with_two_groups_distortion_missing_marks_and_outliers(n_photos, n_points, seed):
    rng = np.random.default_rng(seed)
    cams, groups, X = scene(n_photos, n_points, seed)
    x = synthetic.project_all(cams, X, noise=0.5, seed=seed)
    visible = rng.random(x.shape[:2]) >= 0.1
    bad = corrupt(x, visible, max(2, n_photos // 3), rng)
    result = reconstruct(project_doc(cams, groups, x, TWO_GROUPS, visible=visible))

    assert all(c is not None for c in result.cameras)
    clean = visible.copy()
    clean[tuple(np.array(sorted(bad)).T)] = False
    solvable = clean.sum(axis=0) >= 2  # points with two good marks
    assert np.isfinite(result.points[solvable]).all(axis=1).mean() > 0.95
    assert not np.isfinite(result.points[visible.sum(axis=0) < 2]).any()
    point_err, centre_err, rot_err = aligned_errors(result, cams, X)
    assert np.sqrt(np.mean(point_err**2)) < 2e-3  # 0.2 % of the scene size at 0.5 px noise
    assert centre_err.max() < 5e-3 and rot_err.max() < 0.1
    # RMS per mark (2-D norm): 0.5 px per coordinate is 0.71 px, less what the fit absorbs
    assert 0.85 < result.rms / expected_rms(result, 0.5) < 1.15
    # every gross outlier flagged, at most one mark flagged that is not one
    assert bad <= flagged(result)
    assert len(flagged(result) - bad) <= 1
    # known focal lengths kept, distortion recovered over the part of the image that was marked
    # (k1 and k2 trade off beyond it: the marks only reach ~40 % of the way to the corners)
    for i, cam in enumerate(result.cameras):
        assert cam.K[0, 0] == cams[i].K[0, 0]
        xn = cams[i].normalized_from_pixels(x[i][visible[i]])
        reach = np.quantile(np.linalg.norm(xn, axis=1), 0.9)
        probe = np.linspace(0.0, reach, 10)[:, None] * np.array([[0.8, 0.6]])
        assert np.abs(distort(probe, cam.dist) - distort(probe, cams[i].dist)).max() * cam.K[0, 0] < 0.3


def test_shared_unknown_focal_is_recovered_within_two_percent():
    groups = (("body", 1100.0, ()),)
    cams, names, X = scene(6, 60, seed=4, groups=groups, arc=90)
    x = synthetic.project_all(cams, X, noise=0.5, seed=4)
    result = reconstruct(project_doc(cams, names, x, groups, focal_known=False, model="pinhole"))
    focal = {c.K[0, 0] for c in result.cameras}
    assert len(focal) == 1
    assert abs(focal.pop() / 1100.0 - 1.0) < 0.02
    assert result.stats["focal_source"] == {"body": "self-calibration"}
    point_err, _, _ = aligned_errors(result, cams, X)
    assert np.sqrt(np.mean(point_err**2)) < 3e-3


@pytest.mark.parametrize(("noise", "tolerance"), [(0.0, 1e-6), (0.1, 0.02)])
def test_unknown_focal_from_five_control_points_by_the_projective_upgrade(noise, tolerance):
    # two photos, 5 control points seen in both: projective reconstruction upgraded by them
    # (notes 2.9-2.11). Five points are the minimum (15 equations, 15 unknowns): exact without
    # noise, and as sensitive to it as any minimal solver.
    groups = (("body", 900.0, ()),)
    cams, names, X = scene(2, 40, seed=6, groups=groups, arc=40)
    x = synthetic.project_all(cams, X, noise=noise, seed=6)
    doc = project_doc(cams, names, x, groups, focal_known=False, model="pinhole", xyz={j: X[j] for j in range(5)})
    result = reconstruct(doc)
    assert result.stats["focal_source"] == {"body": "projective + control points"}
    assert abs(result.cameras[0].K[0, 0] / 900.0 - 1.0) < tolerance
    # the control points fix the frame: the points come out in the truth's coordinates
    assert np.abs(result.points - X).max() < max(20 * tolerance, 1e-6) * np.ptp(X, axis=0).max()


def test_unknown_focal_from_a_photo_seeing_six_control_points():
    groups = (("body", 900.0, ()),)
    cams, names, X = scene(2, 40, seed=5, groups=groups, arc=40)
    x = synthetic.project_all(cams, X, noise=0.2, seed=5)
    doc = project_doc(cams, names, x, groups, focal_known=False, model="pinhole", xyz={j: X[j] for j in range(10)})
    result = reconstruct(doc)
    assert result.stats["focal_source"] == {"body": "control points"}
    assert abs(result.cameras[0].K[0, 0] / 900.0 - 1.0) < 0.02


# --------------------------------------------------------------------------- degenerate sets
def test_pure_rotation_is_reported_not_solved_as_a_scene():
    rng = np.random.default_rng(6)
    X = rng.uniform(-3, 3, (40, 3)) + [0, 12, 0]
    K = intrinsic_matrix(1000.0, 1000.0, WIDTH / 2, HEIGHT / 2)
    cams = [synthetic.camera_looking_at([0, 0, 0], [np.sin(a) * 12, np.cos(a) * 12, 0.5], K, (), WIDTH, HEIGHT)
            for a in np.radians([-8.0, 0.0, 8.0, 14.0])]
    x = synthetic.project_all(cams, X, noise=0.3, seed=6)
    groups = (("body", 1000.0, ()),)
    result = reconstruct(project_doc(cams, ["body"] * 4, x, groups, model="pinhole"))
    assert result.stats["geometry"] == "pure rotation"
    assert any("pure rotation" in w for w in result.warnings)
    assert not np.isfinite(result.points).any()
    # the orientations are what a rotating camera allows: right relative rotations, one centre
    for i in range(1, 4):
        rel = result.cameras[i].R @ result.cameras[0].R.T
        assert rotation_angle_deg(rel, cams[i].R @ cams[0].R.T) < 0.05
        assert np.allclose(result.cameras[i].center, 0.0)


@pytest.mark.parametrize(("n_photos", "seed"), [(3, 18), (3, 19), (6, 7)])
def test_planar_scene_is_detected_and_reported(n_photos, seed):
    # two photos of a plane fit two relative poses; the third photo must pick the right one
    groups = (("body", 1000.0, ()),)
    cams, names, X = scene(n_photos, 60, seed=seed, groups=groups, planar=True)
    x = synthetic.project_all(cams, X, noise=0.3, seed=seed)
    result = reconstruct(project_doc(cams, names, x, groups, model="pinhole"))
    assert result.stats["geometry"] == "planar"
    assert any("plane" in w for w in result.warnings)
    point_err, centre_err, _ = aligned_errors(result, cams, X)
    assert np.sqrt(np.mean(point_err**2)) < 2e-3 and centre_err.max() < (2e-2 if n_photos == 3 else 5e-3)


# --------------------------------------------------------------------------- frame
def test_default_frame_first_photo_at_origin_looking_along_y_unit_baseline():
    groups = (("body", 1000.0, ()),)
    cams, names, X = scene(4, 40, seed=8, groups=groups)
    result = reconstruct(project_doc(cams, names, synthetic.project_all(cams, X), groups, model="pinhole"))
    a, b = (int(n[1:].split(".")[0]) for n in result.stats["initial_pair"])
    assert np.allclose(result.cameras[a].center, 0.0, atol=1e-9)
    assert np.allclose(result.cameras[a].R, CAMERA_TO_WORLD_Z_UP.T, atol=1e-9)  # looks along +Y, image up = +Z
    assert np.isclose(np.linalg.norm(result.cameras[b].center), 1.0)


def test_control_points_put_the_solution_in_their_frame():
    cams, groups, X = scene(5, 50, seed=9)
    x = synthetic.project_all(cams, X, noise=0.3, seed=9)
    result = reconstruct(project_doc(cams, groups, x, TWO_GROUPS, xyz={j: X[j] for j in (0, 5, 10, 15)}))
    assert np.abs(result.points - X).max() < 5e-3 * np.ptp(X, axis=0).max()
    assert "control points" in result.stats["frame"][0]


def test_floor_axis_origin_and_distance_constraints_set_the_frame():
    groups = (("body", 1000.0, ()),)
    cams, names, X = scene(5, 40, seed=10, groups=groups)
    X[:3] = [[0.0, 0.0, 0.0], [1.2, 0.0, 0.0], [0.3, 1.0, 0.0]]  # on the floor z = 0, cameras above it
    x = synthetic.project_all(cams, X, noise=0.2, seed=10)
    doc = project_doc(cams, names, x, groups, model="pinhole")
    doc["constraints"] = [
        {"type": "floor", "points": ["pt0", "pt1", "pt2"]},
        {"type": "axis", "points": ["pt0", "pt1"], "axis": "x"},
        {"type": "origin", "points": ["pt0"]},
        {"type": "distance", "points": ["pt0", "pt1"], "value": 1.2},
    ]
    result = reconstruct(doc)
    assert np.abs(result.points - X).max() < 0.01


# --------------------------------------------------------------------------- parallel photos
def test_orthographic_photos_give_the_shape_up_to_similarity_and_mirror_image():
    rng = np.random.default_rng(11)
    X = rng.uniform(-1.0, 1.0, (30, 3))
    A = np.array([affine_camera_from_orthographic(random_rotation(rng), rng.uniform(-0.2, 0.2, 2),
                                                  rng.uniform(150.0, 220.0), (WIDTH / 2, HEIGHT / 2))
                  for _ in range(5)])
    x = project_affine(A, X) + rng.normal(scale=0.3, size=(5, 30, 2))
    visible = rng.random((5, 30)) >= 0.1
    groups = (("ortho", None, ()),)
    result = reconstruct(project_doc([None] * 5, ["ortho"] * 5, x, groups, visible=visible, focal_known=False,
                                     model="orthographic"))
    doc = result.to_json()
    assert all(ph["solved"] and ph["A"] is not None and ph["K"] is None for ph in doc["photos"])
    ok = np.isfinite(result.points).all(axis=1)
    errors = []
    for mirror in (1.0, -1.0):
        Y = result.points[ok] * [1.0, 1.0, mirror]
        s, R, t = fit_similarity(Y, X[ok])
        errors.append(np.abs(apply_similarity(s, R, t, Y) - X[ok]).max())
    assert min(errors) < 0.01
    assert result.rms < 0.6
    assert any("mirror image" in w for w in result.warnings)


def test_mixing_parallel_and_perspective_photos_is_refused():
    groups = (("body", 1000.0, ()),)
    cams, names, X = scene(3, 20, seed=12, groups=groups)
    doc = project_doc(cams, names, synthetic.project_all(cams, X), groups, model="pinhole")
    doc["cameras"]["flat"] = {"model": "orthographic"}
    doc["photos"][2]["camera"] = "flat"
    with pytest.raises(InvalidInput, match=r"mixes parallel.*'p2.jpg'.*'p0.jpg'"):
        reconstruct(doc)


# --------------------------------------------------------------------------- bad projects
def small_project(n_photos=4, seed=13):
    groups = (("body", 1000.0, ()),)
    cams, names, X = scene(n_photos, 30, seed=seed, groups=groups)
    return project_doc(cams, names, synthetic.project_all(cams, X, noise=0.3, seed=seed), groups, model="pinhole")


def test_photo_with_two_marks_is_left_unsolved_and_named():
    doc = small_project()
    doc["marks"] = [m for m in doc["marks"] if m["photo"] != "p3.jpg" or m["point"] in ("pt0", "pt1")]
    result = reconstruct(doc)
    assert result.cameras[3] is None and all(c is not None for c in result.cameras[:3])
    assert any("'p3.jpg' has 2 marks" in w for w in result.warnings)


def test_two_photos_one_with_two_marks_cannot_be_solved():
    doc = small_project(2)
    doc["marks"] = [m for m in doc["marks"] if m["photo"] != "p1.jpg" or m["point"] in ("pt0", "pt1")]
    with pytest.raises(NotEnoughData, match=r"'p1.jpg' \(2 marks\)"):
        reconstruct(doc)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d["marks"].append({"photo": "p1.jpg", "point": "roof", "x": 5.0, "y": 5.0}),
         r"photo 'p1.jpg' names point 'roof'"),
        (lambda d: d["marks"].append(dict(d["marks"][3])), r"point 'pt3' is marked twice on photo 'p0.jpg'"),
        (lambda d: d["marks"][4].update(x=float("nan")), r"point 'pt4' on photo 'p0.jpg'"),
        (lambda d: d["marks"].append({"photo": "p9.jpg", "point": "pt0", "x": 5.0, "y": 5.0}), r"photo 'p9.jpg'"),
        (lambda d: d["cameras"]["body"].update(fixed=["zoom"]), r"camera 'body'.*'zoom'"),
        (lambda d: d["constraints"].append({"type": "axis", "points": ["pt0", "pt1"], "axis": "w"}),
         r"axis constraint on 'pt0' -> 'pt1'"),
    ],
)
def test_bad_projects_name_the_photo_and_the_point(change, message):
    doc = small_project()
    change(doc)
    with pytest.raises(InvalidInput, match=message):
        reconstruct(doc)


def test_point_marked_once_is_reported():
    doc = small_project()
    doc["marks"] = [m for m in doc["marks"] if m["point"] != "pt7" or m["photo"] == "p2.jpg"]
    result = reconstruct(doc)
    assert not np.isfinite(result.points[7]).any()
    assert any("'pt7' (on 'p2.jpg')" in w for w in result.warnings)


# --------------------------------------------------------------------------- progress, cancel, document, CLI
def test_progress_is_reported_and_cancel_stops_the_solve():
    doc = small_project()
    seen = []
    reconstruct(doc, progress=lambda f, m: seen.append(f))
    assert seen[0] == 0.0 and seen[-1] == 1.0 and all(0.0 <= f <= 1.0 for f in seen) and len(seen) > 5
    calls = []

    def cancel():
        calls.append(1)
        return len(calls) > 3

    with pytest.raises(Cancelled, match="cancelled by the caller"):
        reconstruct(doc, cancel=cancel)


def test_result_document_reports_rms_worst_marks_and_angles():
    doc = small_project()
    doc["marks"][10]["x"] += 40.0
    bad_photo, bad_point = doc["marks"][10]["photo"], doc["marks"][10]["point"]
    out = reconstruct(doc).to_json()
    assert out["format"] == "epipole-result" and out["summary"]["photos_solved"] == 4
    json.dumps(out)  # plain JSON types throughout
    photo = next(p for p in out["photos"] if p["name"] == bad_photo)
    assert photo["worst_marks"][0]["point"] == bad_point and photo["worst_marks"][0]["outlier"]
    assert photo["A"] is None and len(photo["K"]) == 3 and photo["outliers"] == 1
    point = next(p for p in out["points"] if p["name"] == bad_point)
    assert point["worst_marks"][0]["photo"] == bad_photo and point["angle_deg"] > 5.0
    mark = next(m for m in out["marks"] if m["photo"] == bad_photo and m["point"] == bad_point)
    assert mark["outlier"] and np.hypot(*mark["residual"]) > 20.0
    assert set(out["summary"]["timings"]) >= {"initial pair", "adding photos", "final bundle adjustment"}


def test_command_line_writes_the_result_and_fails_cleanly(tmp_path, repo_root):
    doc = small_project()
    path = tmp_path / "project.json"
    path.write_text(json.dumps(doc))
    out = tmp_path / "result.json"
    run = subprocess.run([sys.executable, "-m", "solver", "reconstruct", str(path), "-o", str(out)],
                         capture_output=True, text=True, cwd=repo_root)
    assert run.returncode == 0, run.stderr
    assert "solved 4/4 photos" in run.stdout
    assert json.loads(out.read_text())["summary"]["photos_solved"] == 4
    doc["marks"] = doc["marks"][:5]
    path.write_text(json.dumps(doc))
    run = subprocess.run([sys.executable, "-m", "solver", "reconstruct", str(path)], capture_output=True, text=True,
                         cwd=repo_root)
    assert run.returncode == 1 and "NotEnoughData" in run.stderr
