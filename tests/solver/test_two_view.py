"""The two-photo pipeline and the command line, against synthetic scenes with known cameras."""

import json
import subprocess
import sys

import numpy as np
import pytest

from solver import NotEnoughData, synthetic
from solver.alignment import apply_similarity, fit_similarity
from solver.two_view import solve_two_view


def project_from_scene(cameras, X, noise, seed=0, focal_known=True):
    x = synthetic.project_all(cameras, X, noise=noise, seed=seed)
    photos = [f"p{i}.jpg" for i in range(len(cameras))]
    return {
        "format": "epipole-project",
        "version": 1,
        "cameras": {"body": {"model": "pinhole", "focal_px": float(cameras[0].K[0, 0]) if focal_known else None}},
        "photos": [
            {"name": n, "width": c.width, "height": c.height, "camera": "body"}
            for n, c in zip(photos, cameras, strict=True)
        ],
        "points": [{"name": f"pt{j}"} for j in range(len(X))],
        "marks": [
            {"photo": photos[i], "point": f"pt{j}", "x": float(x[i, j, 0]), "y": float(x[i, j, 1])}
            for i in range(len(cameras))
            for j in range(len(X))
        ],
        "constraints": [],
    }


def scene(seed=0):
    cams, X = synthetic.random_scene(40, 2, seed=seed, arc_deg=40)
    # one shared K, since the project has one camera group with a centred principal point
    K = synthetic.intrinsic_matrix(1000.0, 1000.0, 640.0, 480.0)
    return [synthetic.Camera(K, c.R, c.t, (), 1280, 960) for c in cams], X


def test_noise_free_scene_is_recovered_up_to_similarity():
    cams, X = scene()
    result = solve_two_view(project_from_scene(cams, X, noise=0.0))
    s, R, t = fit_similarity(result.points, X)
    assert np.abs(apply_similarity(s, R, t, result.points) - X).max() < 1e-8
    assert result.rms < 1e-8
    # first photo at the origin, unit baseline (the documented default frame)
    assert np.allclose(result.cameras[0].center, 0) and np.isclose(np.linalg.norm(result.cameras[1].center), 1)


def test_noisy_scene_residuals_at_noise_level():
    cams, X = scene(seed=3)
    result = solve_two_view(project_from_scene(cams, X, noise=0.5, seed=3))
    # 4 residuals per point, 3 taken by the point, 5 pose dof over 160 residuals: the expected
    # RMS is 0.5 * sqrt(1 - (3 * 40 + 5) / 160) = 0.23 px for a least-squares fit; the linear
    # pipeline is not optimal, so allow up to the noise level itself.
    assert 0.15 < result.rms < 0.5
    s, R, t = fit_similarity(result.points, X)
    err = np.linalg.norm(apply_similarity(s, R, t, result.points) - X, axis=1)
    assert np.sqrt(np.mean(err**2)) < 0.02 * np.ptp(X, axis=0).max()


def test_distance_constraint_sets_the_scale():
    cams, X = scene()
    doc = project_from_scene(cams, X, noise=0.0)
    true = float(np.linalg.norm(X[0] - X[1]))
    doc["constraints"] = [{"type": "distance", "points": ["pt0", "pt1"], "value": true}]
    result = solve_two_view(doc)
    s, _, _ = fit_similarity(result.points, X)
    assert abs(s - 1) < 1e-8


def test_too_few_shared_points_names_the_photos():
    cams, X = scene()
    doc = project_from_scene(cams, X[:7], noise=0.0)
    with pytest.raises(NotEnoughData, match=r"'p0.jpg' and 'p1.jpg' share 7 marked points"):
        solve_two_view(doc)


def test_result_document_follows_the_contract():
    cams, X = scene()
    doc = solve_two_view(project_from_scene(cams, X, noise=0.5)).to_json()
    assert doc["format"] == "epipole-result" and doc["version"] == 1
    assert set(doc["cameras"]["body"]) == {"fx", "fy", "cx", "cy", "skew", "dist"}
    assert all(p["solved"] and len(p["R"]) == 3 and p["A"] is None for p in doc["photos"])
    assert all(0 < p["angle_deg"] < 90 for p in doc["points"])
    assert doc["summary"]["photos_solved"] == 2 and doc["summary"]["points_solved"] == 40
    # the residual of each mark is what the reported camera and point give
    ph = doc["photos"][1]
    cam = synthetic.Camera(ph["K"], ph["R"], ph["t"])
    mark = next(m for m in doc["marks"] if m["photo"] == ph["name"])
    point = next(p for p in doc["points"] if p["name"] == mark["point"])
    json_mark = next(m for m in project_from_scene(cams, X, 0.5)["marks"] if m["photo"] == ph["name"])
    assert np.allclose(cam.project([point["xyz"]])[0] - [json_mark["x"], json_mark["y"]], mark["residual"])


def test_command_line(tmp_path, repo_root):
    cams, X = scene()
    project = tmp_path / "p.json"
    project.write_text(json.dumps(project_from_scene(cams, X, noise=0.5)))
    out = tmp_path / "r.json"
    run = subprocess.run(
        [sys.executable, "-m", "solver", "two-view", str(project), "-o", str(out)],
        cwd=repo_root,
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr
    assert "solved 2/2 photos" in run.stdout and json.loads(out.read_text())["format"] == "epipole-result"

    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(project_from_scene(cams, X[:5], noise=0.5)))
    run = subprocess.run(
        [sys.executable, "-m", "solver", "two-view", str(bad)], cwd=repo_root, capture_output=True, text=True
    )
    assert run.returncode == 1 and "NotEnoughData" in run.stderr and "share 5 marked points" in run.stderr
    run = subprocess.run([sys.executable, "-m", "solver", "--help"], cwd=repo_root, capture_output=True, text=True)
    assert run.returncode == 0 and "two-view" in run.stdout
