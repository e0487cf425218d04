"""The project file of the contract: photos, named points, marks, control points, constraints.

``load_project`` accepts the parsed JSON (a dict) or a path, checks it, and returns a
:class:`Project` holding the marks as arrays, ready for the estimators. Every problem found is
reported with the photo and point it concerns, so an artist knows which mark to fix.
"""

import json
import math
import os
from dataclasses import dataclass, field

import numpy as np

from .errors import InvalidInput

FORMAT = "epipole-project"
VERSION = 1
CAMERA_MODELS = ("pinhole", "pinhole-radial", "pinhole-brown", "orthographic")
CONSTRAINT_TYPES = {"distance": 2, "origin": 1, "axis": 2, "floor": 3}


@dataclass
class CameraGroup:
    """Intrinsics shared by the photos taken with one camera body and lens setting."""

    name: str
    model: str = "pinhole-radial"
    focal_px: float | None = None
    fixed: tuple = ()
    extra: dict = field(default_factory=dict)


@dataclass
class Photo:
    name: str
    path: str | None
    width: int
    height: int
    camera: str
    extra: dict = field(default_factory=dict)


@dataclass
class Project:
    """A checked project. ``marks_*`` arrays have one row per mark."""

    cameras: dict
    photos: list
    point_names: list
    control_xyz: np.ndarray  # (N, 3), NaN where the point has no known coordinates
    marks_photo: np.ndarray  # (K,) photo index
    marks_point: np.ndarray  # (K,) point index
    marks_xy: np.ndarray  # (K, 2) pixels
    constraints: list
    base_dir: str | None = None
    raw: dict = field(default_factory=dict)

    @property
    def photo_index(self):
        return {p.name: i for i, p in enumerate(self.photos)}

    @property
    def point_index(self):
        return {name: i for i, name in enumerate(self.point_names)}

    def marks_of_photo(self, i):
        """``(point indices, xy)`` of the marks on photo ``i``."""
        sel = self.marks_photo == i
        return self.marks_point[sel], self.marks_xy[sel]

    def to_dict(self):
        """The project as the contract's JSON document."""
        points = []
        for i, name in enumerate(self.point_names):
            entry = {"name": name}
            if np.all(np.isfinite(self.control_xyz[i])):
                entry["xyz"] = self.control_xyz[i].tolist()
            points.append(entry)
        return {
            "format": FORMAT,
            "version": VERSION,
            "cameras": {
                g.name: {"model": g.model, "focal_px": g.focal_px, "fixed": list(g.fixed), **g.extra}
                for g in self.cameras.values()
            },
            "photos": [
                {"name": p.name, "path": p.path, "width": p.width, "height": p.height, "camera": p.camera, **p.extra}
                for p in self.photos
            ],
            "points": points,
            "marks": [
                {
                    "photo": self.photos[int(ph)].name,
                    "point": self.point_names[int(pt)],
                    "x": float(xy[0]),
                    "y": float(xy[1]),
                }
                for ph, pt, xy in zip(self.marks_photo, self.marks_point, self.marks_xy, strict=True)
            ],
            "constraints": list(self.constraints),
        }


def _finite_number(value, what):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InvalidInput(f"{what} must be a finite number, got {value!r}")
    return float(value)


def _read(source):
    if isinstance(source, dict):
        return source, None
    path = os.fspath(source)
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh), os.path.dirname(os.path.abspath(path))
    except FileNotFoundError as exc:
        raise InvalidInput(f"project file {path!r} does not exist") from exc
    except json.JSONDecodeError as exc:
        raise InvalidInput(f"project file {path!r} is not valid JSON: {exc}") from exc


def load_project(source):
    """Parse and check a project (dict or path to JSON). Returns a :class:`Project`.

    Raises :class:`InvalidInput` naming the photo, point or mark at fault: a wrong format tag,
    duplicate photo or point names, marks on unknown photos or points, the same point marked
    twice on one photo, NaN coordinates, or a mark outside its photo.
    """
    doc, base_dir = _read(source)
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise InvalidInput(f'not an Epipole project: expected "format": "{FORMAT}"')
    if doc.get("version") != VERSION:
        raise InvalidInput(f"project version {doc.get('version')!r} is not supported (this solver reads {VERSION})")

    cameras = {}
    for name, spec in (doc.get("cameras") or {}).items():
        spec = dict(spec or {})
        model = spec.pop("model", "pinhole-radial")
        if model not in CAMERA_MODELS:
            raise InvalidInput(f"camera {name!r}: unknown model {model!r}; use one of {', '.join(CAMERA_MODELS)}")
        focal = spec.pop("focal_px", None)
        if focal is not None:
            focal = _finite_number(focal, f"camera {name!r} focal_px")
            if focal <= 0:
                raise InvalidInput(f"camera {name!r}: focal_px must be positive, got {focal}")
        cameras[name] = CameraGroup(name, model, focal, tuple(spec.pop("fixed", ()) or ()), spec)

    photos = []
    seen = set()
    for entry in doc.get("photos") or []:
        entry = dict(entry)
        name = entry.pop("name", None)
        if not name:
            raise InvalidInput("a photo has no name; every photo needs a unique name")
        if name in seen:
            raise InvalidInput(f"photo {name!r} appears twice; photo names must be unique")
        seen.add(name)
        width, height = entry.pop("width", None), entry.pop("height", None)
        for value, what in ((width, "width"), (height, "height")):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
                raise InvalidInput(f"photo {name!r}: {what} must be a positive number of pixels, got {value!r}")
        group = entry.pop("camera", None) or name
        if group not in cameras:
            cameras[group] = CameraGroup(group)
        photos.append(Photo(name, entry.pop("path", None), int(width), int(height), group, entry))

    point_names, control = [], []
    for entry in doc.get("points") or []:
        name = entry.get("name")
        if not name:
            raise InvalidInput("a point has no name; every point needs a unique name")
        if name in point_names:
            raise InvalidInput(f"point {name!r} appears twice; point names must be unique")
        point_names.append(name)
        xyz = entry.get("xyz")
        if xyz is None:
            control.append([np.nan] * 3)
        else:
            if len(xyz) != 3:
                raise InvalidInput(f"point {name!r}: xyz must have 3 numbers, got {xyz!r}")
            control.append([_finite_number(v, f"point {name!r} xyz") for v in xyz])

    photo_index = {p.name: i for i, p in enumerate(photos)}
    point_index = {n: i for i, n in enumerate(point_names)}
    rows, seen_marks = [], {}
    for k, mark in enumerate(doc.get("marks") or []):
        photo, point = mark.get("photo"), mark.get("point")
        if photo not in photo_index:
            raise InvalidInput(f"mark {k} is on photo {photo!r}, which is not in the project's photos")
        if point not in point_index:
            raise InvalidInput(
                f"mark {k} on photo {photo!r} names point {point!r}, which is not in the project's points"
            )
        key = (photo, point)
        if key in seen_marks:
            raise InvalidInput(
                f"point {point!r} is marked twice on photo {photo!r} (marks {seen_marks[key]} and {k}); delete one"
            )
        seen_marks[key] = k
        x = _finite_number(mark.get("x"), f"mark of point {point!r} on photo {photo!r}: x")
        y = _finite_number(mark.get("y"), f"mark of point {point!r} on photo {photo!r}: y")
        ph = photos[photo_index[photo]]
        if not (0.0 <= x <= ph.width and 0.0 <= y <= ph.height):
            raise InvalidInput(
                f"mark of point {point!r} on photo {photo!r} at ({x:g}, {y:g}) is outside the "
                f"{ph.width} x {ph.height} image; move it onto the photo"
            )
        rows.append((photo_index[photo], point_index[point], x, y))

    constraints = []
    for c in doc.get("constraints") or []:
        kind = c.get("type")
        if kind not in CONSTRAINT_TYPES:
            raise InvalidInput(f"unknown constraint type {kind!r}; use one of {', '.join(CONSTRAINT_TYPES)}")
        names = c.get("points") or []
        if len(names) != CONSTRAINT_TYPES[kind]:
            raise InvalidInput(f"a {kind} constraint takes {CONSTRAINT_TYPES[kind]} points, got {names!r}")
        for n in names:
            if n not in point_index:
                raise InvalidInput(f"{kind} constraint names point {n!r}, which is not in the project's points")
        if kind == "distance" and not (_finite_number(c.get("value"), f"distance {names} value") > 0):
            raise InvalidInput(f"distance between {names[0]!r} and {names[1]!r} must be positive")
        constraints.append(dict(c))

    arr = np.array(rows, dtype=np.float64).reshape(-1, 4)
    return Project(
        cameras=cameras,
        photos=photos,
        point_names=point_names,
        control_xyz=np.array(control, dtype=np.float64).reshape(-1, 3),
        marks_photo=arr[:, 0].astype(np.intp),
        marks_point=arr[:, 1].astype(np.intp),
        marks_xy=arr[:, 2:4].copy(),
        constraints=constraints,
        base_dir=base_dir,
        raw=doc,
    )


def save_project(project, path):
    """Write ``project`` (a :class:`Project` or a dict) as JSON."""
    doc = project.to_dict() if isinstance(project, Project) else project
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(doc, fh, indent=1)
