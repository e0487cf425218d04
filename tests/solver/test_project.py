"""The project file: loading, round trip, and messages that name the photo and point at fault."""

import copy
import json

import numpy as np
import pytest

from solver import InvalidInput
from solver.project import load_project, save_project


def minimal_project():
    return {
        "format": "epipole-project",
        "version": 1,
        "cameras": {"canon": {"model": "pinhole-radial", "focal_px": 1000.0, "fixed": []}},
        "photos": [
            {"name": "a.jpg", "path": "photos/a.jpg", "width": 400, "height": 300, "camera": "canon"},
            {"name": "b.jpg", "path": "photos/b.jpg", "width": 640, "height": 480, "camera": "canon"},
        ],
        "points": [{"name": "roof_1"}, {"name": "corner", "xyz": [0, 0, 0]}],
        "marks": [
            {"photo": "a.jpg", "point": "roof_1", "x": 120.5, "y": 64.25},
            {"photo": "b.jpg", "point": "roof_1", "x": 10.0, "y": 20.0},
            {"photo": "b.jpg", "point": "corner", "x": 300.0, "y": 200.0},
        ],
        "constraints": [{"type": "distance", "points": ["corner", "roof_1"], "value": 3.2}],
    }


def test_loads_marks_as_arrays_in_file_order():
    p = load_project(minimal_project())
    assert [ph.name for ph in p.photos] == ["a.jpg", "b.jpg"]
    assert p.point_names == ["roof_1", "corner"]
    np.testing.assert_array_equal(p.marks_photo, [0, 1, 1])
    np.testing.assert_array_equal(p.marks_point, [0, 0, 1])
    np.testing.assert_array_equal(p.marks_xy, [[120.5, 64.25], [10, 20], [300, 200]])
    assert np.isnan(p.control_xyz[0]).all() and np.array_equal(p.control_xyz[1], [0, 0, 0])


def test_round_trip_through_a_file(tmp_path):
    path = tmp_path / "p.json"
    save_project(load_project(minimal_project()), path)
    again = load_project(path)
    doc = minimal_project()
    assert json.loads(path.read_text())["marks"] == [
        {**m, "x": float(m["x"]), "y": float(m["y"])} for m in doc["marks"]
    ]
    np.testing.assert_array_equal(again.marks_xy, load_project(doc).marks_xy)
    assert again.constraints == doc["constraints"]


def broken(change):
    doc = copy.deepcopy(minimal_project())
    change(doc)
    return doc


@pytest.mark.parametrize(
    "change, words",
    [
        (lambda d: d["marks"].append({"photo": "c.jpg", "point": "roof_1", "x": 1, "y": 1}), ["c.jpg"]),
        (lambda d: d["marks"].append({"photo": "a.jpg", "point": "chimney", "x": 1, "y": 1}), ["chimney", "a.jpg"]),
        (
            lambda d: d["marks"].append({"photo": "a.jpg", "point": "roof_1", "x": 2, "y": 2}),
            ["roof_1", "twice", "a.jpg"],
        ),
        (lambda d: d["marks"][0].update(x=float("nan")), ["roof_1", "a.jpg", "finite"]),
        (lambda d: d["marks"][0].update(x=401.0), ["roof_1", "a.jpg", "outside", "400 x 300"]),
        (lambda d: d["marks"][0].update(y=-0.5), ["roof_1", "a.jpg", "outside"]),
        (lambda d: d["photos"].append(dict(d["photos"][0])), ["a.jpg", "twice"]),
        (lambda d: d["points"].append({"name": "corner"}), ["corner", "twice"]),
        (lambda d: d["photos"][0].update(width=0), ["a.jpg", "width"]),
        (lambda d: d["points"][1].update(xyz=[0, None, 1]), ["corner", "xyz"]),
        (lambda d: d["constraints"].append({"type": "distance", "points": ["corner", "nope"], "value": 1}), ["nope"]),
        (
            lambda d: d["constraints"].append({"type": "distance", "points": ["corner", "roof_1"], "value": -1}),
            ["positive"],
        ),
        (lambda d: d["constraints"].append({"type": "bend", "points": []}), ["bend"]),
        (lambda d: d["cameras"]["canon"].update(model="fisheye-9000"), ["canon", "fisheye-9000"]),
        (lambda d: d.update(format="something-else"), ["epipole-project"]),
        (lambda d: d.update(version=7), ["version"]),
    ],
)
def test_bad_projects_name_what_is_wrong(change, words):
    with pytest.raises(InvalidInput) as info:
        load_project(broken(change))
    for word in words:
        assert word in str(info.value)


def test_missing_and_unreadable_files(tmp_path):
    with pytest.raises(InvalidInput, match="does not exist"):
        load_project(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{ not json")
    with pytest.raises(InvalidInput, match="not valid JSON"):
        load_project(bad)


def test_photo_without_camera_group_gets_its_own():
    doc = broken(lambda d: d["photos"][1].pop("camera"))
    p = load_project(doc)
    assert p.photos[1].camera == "b.jpg" and "b.jpg" in p.cameras
