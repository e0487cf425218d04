"""The world frame of a reconstruction: control points, constraints, or a documented default.

A reconstruction from photos alone is known up to a similarity (notes 2.6: rotation,
translation and scale are not observable; 4.4 for parallel photos, plus a mirror image). This
module chooses that similarity ``X_world = s R X + t`` from what the artist gave, in this
order:

1. **Control points** (points with known ``xyz``): when 3 or more of them (not on one line)
   are solved, the similarity that best maps them onto their known coordinates (least squares,
   :func:`~.alignment.fit_similarity`; the shape itself is not bent to fit them). Constraints
   are then ignored (a warning says so). With 1 or 2 solved control points the frame falls
   back to constraints / default, with a warning.
2. **Default frame**: the first photo of the initial pair at the origin, looking along world
   +Y with its image "up" along +Z (world Z up, as in Blender; world X is the photo's
   rightward direction), and the second photo of the initial pair at distance 1 (unit
   baseline). For parallel photos (which have no centre) the first photo looks along +Y in the
   same way, the points' centroid is at the origin and their RMS distance from it is 1.
3. **Constraints**, applied to the default frame in this order (each is a JSON object of the
   project's ``constraints`` list; point names refer to the project's points):

   * ``{"type": "floor", "points": [a, b, c]}``: the plane through the three points becomes
     ``z = 0``, its normal ``+Z`` pointing to the side where most photos were taken from
     (the camera centres; for parallel photos, the side they look from). Orientation of the
     axes within the floor: kept as close to the default as the rotation allows.
   * ``{"type": "axis", "points": [a, b], "axis": "x"}``: the direction from ``a`` to ``b``
     becomes world ``+X`` (``"axis"`` one of ``"x"``, ``"y"``, ``"z"``; default ``"x"``).
     With a floor, only the rotation about Z is set (the direction is projected onto the
     floor), and ``"z"`` is refused with a warning (the floor already sets Z).
     Without a floor, the smallest rotation that aligns the direction.
   * ``{"type": "origin", "points": [a]}``: point ``a`` moves to ``(0, 0, 0)``; with a floor
     only its x and y (the floor stays at ``z = 0``, ``a`` lies on the Z axis).
   * ``{"type": "distance", "points": [a, b], "value": d}``: the scale makes ``|a - b| = d``
     (scaling about the world origin, so the floor and the origin stay put). Several distances:
     the least-squares scale ``sum(d_i v_i) / sum(d_i^2)``; a warning if they disagree by more
     than 2 %.

   A constraint naming a point that was not solved is skipped with a warning. Without an
   origin the default translation stays (the first photo at the origin; with a floor, above
   the origin at its height over the floor).
"""

from dataclasses import dataclass, field

import numpy as np

from .alignment import fit_similarity
from .errors import DegenerateInput, InvalidInput
from .so3 import rotation_from_vector

#: Camera frame (x right, y down, z forward) -> default world (X right, Y forward, Z up).
CAMERA_TO_WORLD_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
AXES = {"x": 0, "y": 1, "z": 2}
DISTANCE_AGREEMENT = 0.02


@dataclass
class Similarity:
    """``X_new = s * R @ X + t``; compose with :meth:`then`, apply with :meth:`apply`."""

    s: float = 1.0
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def apply(self, X):
        """Map points ``(N, 3)`` (NaN rows stay NaN)."""
        return self.s * np.asarray(X, dtype=np.float64) @ self.R.T + self.t

    def then(self, other):
        """The similarity ``other(self(X))``."""
        return Similarity(other.s * self.s, other.R @ self.R, other.s * other.R @ self.t + other.t)

    def camera(self, R_cam, t_cam):
        """New ``(R, t)`` of a perspective camera ``x_cam = R_cam X + t_cam`` after the map.

        With ``X = R^T (X_new - t) / s`` the camera frame is scaled by ``s`` (which does not
        change the image): ``R_new = R_cam R^T``, ``t_new = s t_cam - R_new t``.
        """
        R_new = R_cam @ self.R.T
        return R_new, self.s * np.asarray(t_cam) - R_new @ self.t

    def affine(self, A):
        """New parallel camera ``A (2, 4)`` after the map (``x = A [X; 1]`` unchanged)."""
        M = A[:, :3] @ self.R.T / self.s
        return np.hstack([M, (A[:, 3] - M @ self.t)[:, None]])


def rotation_between(u, v):
    """The smallest rotation taking direction ``u`` to direction ``v`` (both ``(3,)``)."""
    u = u / np.linalg.norm(u)
    v = v / np.linalg.norm(v)
    axis = np.cross(u, v)
    sin, cos = np.linalg.norm(axis), float(u @ v)
    if sin < 1e-12:
        if cos > 0:
            return np.eye(3)
        # opposite directions: half a turn about any axis perpendicular to u
        perp = np.cross(u, np.eye(3)[int(np.argmin(np.abs(u)))])
        return rotation_from_vector(np.pi * perp / np.linalg.norm(perp))
    return rotation_from_vector(axis / sin * np.arctan2(sin, cos))


def default_frame(R_first, center_first, center_second):
    """The default similarity: the first photo at the origin looking along +Y, Z up, unit
    baseline to the second photo (module docstring)."""
    baseline = float(np.linalg.norm(np.asarray(center_second) - center_first))
    s = 1.0 / baseline if baseline > 0 and np.isfinite(baseline) else 1.0
    R = CAMERA_TO_WORLD_Z_UP @ R_first
    return Similarity(s, R, -s * R @ center_first)


def default_parallel_frame(R_first, X):
    """Default frame of parallel photos: first photo looking along +Y (Z up), the solved
    points' centroid at the origin and their RMS distance from it 1."""
    solved = np.isfinite(X).all(axis=1)
    R = CAMERA_TO_WORLD_Z_UP @ R_first
    centroid = X[solved].mean(axis=0)
    spread = np.sqrt(np.mean(np.sum((X[solved] - centroid) ** 2, axis=1)))
    s = 1.0 / spread if spread > 0 else 1.0
    return Similarity(s, R, -s * R @ centroid)


def _check_constraint(c, index):
    if c["type"] == "axis":
        axis = c.get("axis", "x")
        if axis not in AXES:
            raise InvalidInput(
                f"axis constraint on {c['points'][0]!r} -> {c['points'][1]!r}: 'axis' must be one of "
                f"'x', 'y', 'z', got {axis!r}"
            )
    return [index[n] for n in c["points"]]


def control_point_frame(X, control_xyz, names):
    """``(Similarity or None, report, warnings)`` from the solved control points (>= 3).

    ``X (N, 3)`` current points (NaN unsolved), ``control_xyz (N, 3)`` NaN where unknown. The
    report gives the RMS distance between the mapped and the known coordinates.
    """
    known = np.isfinite(control_xyz).all(axis=1)
    usable = known & np.isfinite(X).all(axis=1)
    warnings = []
    if known.any() and usable.sum() < 3:
        missing = [names[i] for i in np.flatnonzero(known & ~usable)]
        warnings.append(
            f"{int(usable.sum())} of the {int(known.sum())} control points are solved; 3 are needed to set the frame "
            "by them, so they were not used for it"
            + (f" (not solved: {', '.join(map(repr, missing[:5]))})" if missing else "")
        )
        return None, None, warnings
    if not known.any():
        return None, None, warnings
    try:
        s, R, t = fit_similarity(X[usable], control_xyz[usable])
    except DegenerateInput:
        warnings.append("the solved control points lie on one line; they cannot set the frame, so they were not used")
        return None, None, warnings
    frame = Similarity(s, R, t)
    err = np.linalg.norm(frame.apply(X[usable]) - control_xyz[usable], axis=1)
    worst = int(np.argmax(err))
    report = (
        f"frame set by {int(usable.sum())} control points (RMS {np.sqrt(np.mean(err**2)):.4g}, worst "
        f"{names[np.flatnonzero(usable)[worst]]!r} {err[worst]:.4g})"
    )
    return frame, report, warnings


def constraint_frame(X, constraints, index, eye_offsets):
    """``(Similarity, reports, warnings)`` applying the constraints to points already in the
    default frame (module docstring for the formats and their order).

    ``X (N, 3)``: points (NaN unsolved), ``index``: point name -> row, ``eye_offsets (M, 3)``:
    vectors from the scene towards each photo (for the floor's up side).
    """
    reports, warnings = [], []
    frame = Similarity()
    solved = np.isfinite(X).all(axis=1)
    by_type = {"floor": [], "axis": [], "origin": [], "distance": []}
    for c in constraints:
        rows = _check_constraint(c, index)
        missing = [n for n, r in zip(c["points"], rows, strict=True) if not solved[r]]
        if missing:
            warnings.append(f"{c['type']} constraint on {', '.join(map(repr, c['points']))} skipped: point "
                            f"{', '.join(map(repr, missing))} not solved")
            continue
        by_type[c["type"]].append((c, rows))

    def current(rows):
        return frame.apply(X[rows])

    floor = None
    if by_type["floor"]:
        if len(by_type["floor"]) > 1:
            warnings.append("several floor constraints: only the first one is used")
        c, rows = by_type["floor"][0]
        a, b, cc = current(rows)
        normal = np.cross(b - a, cc - a)
        if np.linalg.norm(normal) <= 1e-9 * max(np.linalg.norm(b - a) * np.linalg.norm(cc - a), 1e-300):
            warnings.append(f"floor constraint skipped: {', '.join(map(repr, c['points']))} lie on one line")
        else:
            normal /= np.linalg.norm(normal)
            eyes = np.asarray(eye_offsets, dtype=np.float64).reshape(-1, 3) @ frame.R.T
            if np.sum(np.sign(eyes @ normal)) < 0:
                normal = -normal
            R = rotation_between(normal, np.array([0.0, 0.0, 1.0]))
            frame = frame.then(Similarity(1.0, R, np.zeros(3)))
            height = float(current(rows[:1])[0, 2])
            frame = frame.then(Similarity(1.0, np.eye(3), np.array([0.0, 0.0, -height])))
            floor = c
            reports.append(f"floor: the plane through {', '.join(map(repr, c['points']))} is z = 0, +Z up")

    for c, rows in by_type["axis"][:1]:
        axis = c.get("axis", "x")
        a, b = current(rows)
        d = b - a
        target = np.eye(3)[AXES[axis]]
        if floor is not None:
            if axis == "z":
                warnings.append("axis constraint along z skipped: the floor constraint already sets the Z axis")
                continue
            d = np.array([d[0], d[1], 0.0])
        if np.linalg.norm(d) <= 1e-12 * max(np.linalg.norm(b), np.linalg.norm(a), 1e-300):
            warnings.append(f"axis constraint skipped: {c['points'][0]!r} and {c['points'][1]!r} coincide"
                            + (" when seen from above the floor" if floor is not None else ""))
            continue
        frame = frame.then(Similarity(1.0, rotation_between(d, target), np.zeros(3)))
        reports.append(f"axis: {c['points'][0]!r} -> {c['points'][1]!r} along +{axis.upper()}")
    if len(by_type["axis"]) > 1:
        warnings.append("several axis constraints: only the first one is used")

    for c, rows in by_type["origin"][:1]:
        p = current(rows)[0]
        shift = -p if floor is None else np.array([-p[0], -p[1], 0.0])
        frame = frame.then(Similarity(1.0, np.eye(3), shift))
        reports.append(f"origin at {c['points'][0]!r}")
    if len(by_type["origin"]) > 1:
        warnings.append("several origin constraints: only the first one is used")

    if by_type["distance"]:
        d = np.array([np.linalg.norm(np.subtract(*current(rows))) for _, rows in by_type["distance"]])
        v = np.array([float(c["value"]) for c, _ in by_type["distance"]])
        if (d > 0).any():
            s = float(d @ v / (d @ d))
            frame = frame.then(Similarity(s, np.eye(3), np.zeros(3)))
            spread = np.abs(s * d / v - 1.0)
            names = [f"{c['points'][0]}-{c['points'][1]}" for c, _ in by_type["distance"]]
            reports.append(f"scale set by the distance {', '.join(names)}")
            if spread.max() > DISTANCE_AGREEMENT:
                k = int(np.argmax(spread))
                warnings.append(
                    f"the distance constraints disagree: {names[k]} comes out {s * d[k]:.4g} instead of {v[k]:.4g} "
                    f"({100 * spread[k]:.1f} %); check the values"
                )
    return frame, reports, warnings


def choose_frame(X, control_xyz, constraints, point_names, default, eye_offsets, default_report=None):
    """The similarity to the world frame and a description (module docstring).

    ``X (N, 3)`` points in the solver's working frame (NaN unsolved), ``default`` the
    :class:`Similarity` of the default frame, ``eye_offsets (M, 3)`` (working frame) vectors from
    the scene towards the photos. Returns ``(Similarity, reports, warnings)``.
    """
    control, report, warnings = control_point_frame(X, control_xyz, point_names)
    if control is not None:
        reports = [report]
        if constraints:
            warnings.append(f"{len(constraints)} constraint(s) ignored: the control points set the frame")
        return control, reports, warnings
    index = {n: i for i, n in enumerate(point_names)}
    Xd = default.apply(X)
    extra, reports, more = constraint_frame(Xd, constraints, index, np.asarray(eye_offsets) @ default.R.T)
    if not reports:
        reports = [default_report or "default frame: first photo of the initial pair at the origin looking along "
                   "+Y, Z up, unit baseline to the second"]
    return default.then(extra), reports, warnings + more
