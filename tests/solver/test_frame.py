"""The world frame of a solve (``solver.frame``): similarities, control points, constraints."""

import numpy as np
import pytest

from solver import synthetic
from solver.camera import intrinsic_matrix
from solver.errors import InvalidInput
from solver.factorization import affine_camera_from_orthographic, project_affine
from solver.frame import (
    CAMERA_TO_WORLD_Z_UP,
    Similarity,
    choose_frame,
    constraint_frame,
    control_point_frame,
    default_frame,
    rotation_between,
)

from helpers import random_rotation

NAMES = [f"pt{j}" for j in range(20)]
INDEX = {n: j for j, n in enumerate(NAMES)}


def random_similarity(rng):
    return Similarity(float(np.exp(rng.uniform(-1, 1))), random_rotation(rng), rng.uniform(-5, 5, 3))


def test_rotation_between_takes_u_to_v_including_opposite_directions():
    rng = np.random.default_rng(0)
    for _ in range(20):
        u, v = rng.normal(size=3), rng.normal(size=3)
        R = rotation_between(u, v)
        assert np.allclose(R @ u / np.linalg.norm(u), v / np.linalg.norm(v))
        assert np.isclose(np.linalg.det(R), 1.0)
    for u in (np.array([0, 0, 1.0]), np.array([1.0, 2.0, -0.5])):
        R = rotation_between(u, -u)
        assert np.allclose(R @ u, -u) and np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(rotation_between(np.array([1.0, 0, 0]), np.array([2.0, 0, 0])), np.eye(3))


def test_similarity_moves_cameras_and_points_together():
    rng = np.random.default_rng(1)
    cams, X = synthetic.random_scene(15, 3, seed=1)
    S = random_similarity(rng)
    for cam in cams:
        R, t = S.camera(cam.R, cam.t)
        moved = synthetic.Camera(cam.K, R, t, cam.dist, cam.width, cam.height)
        assert np.allclose(moved.project(S.apply(X)), cam.project(X))
        assert np.allclose(moved.center, S.apply(cam.center[None])[0])
    A = affine_camera_from_orthographic(random_rotation(rng), (0.1, -0.2), 250.0, (640, 480))
    assert np.allclose(project_affine(S.affine(A), S.apply(X)), project_affine(A, X))
    T = random_similarity(rng)
    assert np.allclose(S.then(T).apply(X), T.apply(S.apply(X)))


def test_default_frame_puts_the_first_photo_at_the_origin_looking_along_y():
    K = intrinsic_matrix(1000.0, 1000.0, 640, 480)
    a = synthetic.camera_looking_at([3.0, -4.0, 2.0], [0, 0, 0], K)
    b = synthetic.camera_looking_at([5.0, -1.0, 2.5], [0, 0, 0], K)
    S = default_frame(a.R, a.center, b.center)
    R, t = S.camera(a.R, a.t)
    assert np.allclose(-R.T @ t, 0.0) and np.allclose(R, CAMERA_TO_WORLD_Z_UP.T)
    # the camera's viewing direction (+z of its frame) is world +Y and its image up (-y) is +Z
    assert np.allclose(R.T @ [0, 0, 1], [0, 1, 0]) and np.allclose(R.T @ [0, -1, 0], [0, 0, 1])
    assert np.isclose(np.linalg.norm(S.apply(b.center[None])[0]), 1.0)


def test_control_points_fix_the_frame_and_report_the_fit():
    rng = np.random.default_rng(2)
    X = rng.uniform(-1, 1, (20, 3))
    S = random_similarity(rng)
    control = np.full((20, 3), np.nan)
    control[[1, 4, 7, 9]] = X[[1, 4, 7, 9]]
    frame, report, warnings = control_point_frame(S.apply(X), control, NAMES)
    assert np.allclose(frame.apply(S.apply(X)), X) and "4 control points" in report and not warnings
    # two solved control points cannot fix a frame: said so, not used
    Y = S.apply(X)
    Y[[4, 7]] = np.nan
    frame, _, warnings = control_point_frame(Y, control, NAMES)
    assert frame is None and "2 of the 4 control points" in warnings[0] and "'pt4'" in warnings[0]


def floor_scene(rng):
    """Points with pt0 = origin, pt1 on +X, pt2 on the floor z = 0, the rest above; eyes above."""
    X = rng.uniform(-1, 1, (20, 3)) + [0, 0, 1.5]
    X[:3] = [[0, 0, 0], [2.0, 0, 0], [0.5, 1.5, 0]]
    return X, np.array([[0.0, -5.0, 3.0], [4.0, -4.0, 2.0]])


def test_floor_axis_origin_distance_recover_the_frame():
    rng = np.random.default_rng(3)
    X, eyes = floor_scene(rng)
    S = random_similarity(rng)
    constraints = [
        {"type": "distance", "points": ["pt0", "pt1"], "value": 2.0},
        {"type": "origin", "points": ["pt0"]},
        {"type": "axis", "points": ["pt0", "pt1"], "axis": "x"},
        {"type": "floor", "points": ["pt2", "pt1", "pt0"]},  # order does not decide the up side
    ]
    frame, reports, warnings = constraint_frame(S.apply(X), constraints, INDEX, (eyes - X.mean(0)) @ S.R.T)
    assert np.allclose(frame.apply(S.apply(X)), X) and not warnings
    assert len(reports) == 4


def test_floor_normal_points_to_the_photos_and_origin_keeps_the_floor():
    rng = np.random.default_rng(4)
    X, eyes = floor_scene(rng)
    X[3] = [0.3, 0.2, 0.8]  # the origin point is above the floor
    constraints = [{"type": "floor", "points": ["pt0", "pt1", "pt2"]}, {"type": "origin", "points": ["pt3"]}]
    flipped = X * [1, 1, -1]  # the scene upside down, photos below it
    frame, _, _ = constraint_frame(flipped, constraints, INDEX, (eyes - X.mean(0)) * [1, 1, -1])
    Y = frame.apply(flipped)
    assert np.allclose(Y[:3, 2], 0.0) and np.allclose(Y[3], [0, 0, 0.8])
    assert (Y[4:, 2] > 0).all()  # up again: the photos are above the floor


def test_constraints_on_unsolved_points_and_conflicts_give_warnings():
    rng = np.random.default_rng(5)
    X, eyes = floor_scene(rng)
    X[5] = np.nan
    constraints = [
        {"type": "distance", "points": ["pt5", "pt1"], "value": 1.0},
        {"type": "floor", "points": ["pt0", "pt1", "pt2"]},
        {"type": "axis", "points": ["pt0", "pt3"], "axis": "z"},
        {"type": "distance", "points": ["pt0", "pt1"], "value": 2.0},
        {"type": "distance", "points": ["pt0", "pt2"], "value": 1.0},  # truth: 1.58, disagrees
    ]
    _, _, warnings = constraint_frame(X, constraints, INDEX, eyes)
    text = " | ".join(warnings)
    assert "'pt5'" in text and "not solved" in text
    assert "axis constraint along z skipped" in text
    assert "distance constraints disagree" in text


def test_axis_constraint_must_name_a_known_axis():
    X = np.random.default_rng(6).normal(size=(20, 3))
    with pytest.raises(InvalidInput, match=r"axis constraint on 'pt0' -> 'pt1': 'axis' must be one of"):
        constraint_frame(X, [{"type": "axis", "points": ["pt0", "pt1"], "axis": "up"}], INDEX, np.zeros((1, 3)))


def test_choose_frame_prefers_control_points_and_says_constraints_are_ignored():
    rng = np.random.default_rng(7)
    X = rng.uniform(-1, 1, (20, 3))
    S = random_similarity(rng)
    control = np.full((20, 3), np.nan)
    control[:3] = X[:3]
    frame, reports, warnings = choose_frame(S.apply(X), control, [{"type": "origin", "points": ["pt5"]}], NAMES,
                                            Similarity(), np.zeros((1, 3)))
    assert np.allclose(frame.apply(S.apply(X)), X)
    assert "control points" in reports[0] and "ignored" in warnings[0]
