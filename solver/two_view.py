"""Two-photo reconstruction of a project with known (or guessed) focal lengths.

The calibrated pipeline of notes 2.7: essential matrix from the shared marks, the relative
pose with the cheirality test (2.5.2), linear triangulation (2.1), then the frame: camera 1 at
the origin, unit baseline, or the project's distance constraint for scale (2.6: the
reconstruction is known up to scale only).
"""

import time

import numpy as np

from .camera import Camera, intrinsic_matrix
from .essential import relative_pose
from .errors import InvalidInput, NotEnoughData
from .project import load_project
from .result import ReconstructionResult
from .triangulation import triangulate

FOCAL_GUESS = 1.2  # focal length in units of the larger image side when nothing is known


def guessed_intrinsics(project, photo_index):
    """``(K, guessed)`` of a photo: the group's ``focal_px`` or a guess, centred principal point."""
    photo = project.photos[photo_index]
    group = project.cameras[photo.camera]
    guessed = group.focal_px is None
    f = FOCAL_GUESS * max(photo.width, photo.height) if guessed else group.focal_px
    return intrinsic_matrix(f, f, photo.width / 2.0, photo.height / 2.0), guessed


def _apply_distance_constraint(project, points, baseline_scale):
    for c in project.constraints:
        if c.get("type") != "distance":
            continue
        a, b = (project.point_index[n] for n in c["points"])
        d = np.linalg.norm(points[a] - points[b])
        if np.isfinite(d) and d > 0:
            return float(c["value"]) / d, f"scale set by the distance {c['points'][0]}-{c['points'][1]} = {c['value']}"
    return baseline_scale, "no distance constraint: the scale is a unit baseline between the two photos"


def solve_two_view(source, photos=None):
    """Solve two photos of a project (dict, path or :class:`~.project.Project`).

    ``photos``: the two photo names; default the project's first two. Returns a
    :class:`~.result.ReconstructionResult`. Raises :class:`NotEnoughData` naming the photos
    when they share fewer than 8 marked points.
    """
    start = time.perf_counter()
    project = source if hasattr(source, "marks_xy") else load_project(source)
    if len(project.photos) < 2:
        raise NotEnoughData(f"a two-view solve needs 2 photos, the project has {len(project.photos)}")
    names = photos or [p.name for p in project.photos[:2]]
    index = project.photo_index
    for name in names:
        if name not in index:
            raise InvalidInput(f"photo {name!r} is not in the project")
    ia, ib = index[names[0]], index[names[1]]
    pts_a, xy_a = project.marks_of_photo(ia)
    pts_b, xy_b = project.marks_of_photo(ib)
    shared, sel_a, sel_b = np.intersect1d(pts_a, pts_b, return_indices=True)
    if len(shared) < 8:
        raise NotEnoughData(
            f"photos {names[0]!r} and {names[1]!r} share {len(shared)} marked points; "
            "a two-view solve needs 8: mark more points on both photos"
        )
    warnings = []
    K_a, guess_a = guessed_intrinsics(project, ia)
    K_b, guess_b = guessed_intrinsics(project, ib)
    for name, guessed in ((names[0], guess_a), (names[1], guess_b)):
        if guessed:
            warnings.append(f"photo {name!r}: no focal length known, guessed {FOCAL_GUESS} x the larger image side")
    R, t = relative_pose(xy_a[sel_a], xy_b[sel_b], K_a, K_b)

    cam_a = Camera(K_a, np.eye(3), np.zeros(3), (), project.photos[ia].width, project.photos[ia].height)
    cam_b = Camera(K_b, R, t, (), project.photos[ib].width, project.photos[ib].height)
    x = np.stack([xy_a[sel_a], xy_b[sel_b]])
    X_shared = triangulate(np.stack([cam_a.P, cam_b.P]), x)

    points = np.full((len(project.point_names), 3), np.nan)
    points[shared] = X_shared
    scale, how = _apply_distance_constraint(project, points, 1.0)
    warnings.append(how)
    points *= scale
    cam_b = Camera(K_b, R, t * scale, (), cam_b.width, cam_b.height)
    cameras = [None] * len(project.photos)
    cameras[ia], cameras[ib] = cam_a, cam_b
    unsolved = len(project.photos) - 2
    if unsolved:
        warnings.append(f"{unsolved} more photos were left out: the two-view solve uses {names[0]!r} and {names[1]!r}")
    return ReconstructionResult(project, cameras, points, warnings=warnings, seconds=time.perf_counter() - start)
