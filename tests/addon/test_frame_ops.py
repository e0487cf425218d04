"""Frame and scale operators: origin, axis, floor, distance and control points, after a solve;
the constraints reach the project in docs/reconstruct.md's formats and survive re-solving."""

import numpy as np
import pytest
from epipole_helpers import addon_module
from solve_helpers import PHOTOS, build_scene, solved_xyz

from solver.alignment import apply_similarity, fit_similarity
from solver.so3 import rotation_from_vector

TOL = 1e-4  # world units; noiseless marks


def shape_error(xyz, X, names):
    """RMS distance after the best similarity from the truth onto the solve (the shape)."""
    Y = np.array([xyz[n] for n in names])
    s, R, t = fit_similarity(X, Y)
    return float(np.sqrt(np.mean(np.sum((apply_similarity(s, R, t, X) - Y) ** 2, axis=1))))


def test_origin_floor_axis_distance_set_the_frame_and_survive_a_resolve(fresh, tmp_path):
    bpy = fresh
    _, X, names, _ = build_scene(bpy, tmp_path, photos=PHOTOS[:4])
    ops = bpy.ops.epipole
    assert ops.set_floor(point_a="p01", point_b="p02", point_c="p03") == {"FINISHED"}
    assert ops.set_axis(point_a="p01", point_b="p02", axis="X") == {"FINISHED"}
    assert ops.set_origin(point="p01") == {"FINISHED"}
    assert ops.set_distance(point_a="p04", point_b="p05", value=2.5) == {"FINISHED"}
    # Setting the origin again replaces it; a distance between the same points replaces it.
    assert ops.set_origin(point="p00") == {"FINISHED"}
    assert ops.set_distance(point_a="p05", point_b="p04", value=2.5) == {"FINISHED"}
    project = addon_module("bridge").project_from_scene(bpy.context)
    assert project["constraints"] == [
        {"type": "floor", "points": ["p01", "p02", "p03"]},
        {"type": "axis", "points": ["p01", "p02"], "axis": "x"},
        {"type": "origin", "points": ["p00"]},
        {"type": "distance", "points": ["p05", "p04"], "value": 2.5},
    ]
    assert ops.solve() == {"FINISHED"}
    xyz = solved_xyz(bpy)
    assert shape_error(xyz, X, names) < TOL * 2.5
    for n in ("p01", "p02", "p03"):
        assert abs(xyz[n][2]) < TOL, (n, xyz[n])  # floor z = 0
    assert np.hypot(*xyz["p00"][:2]) < TOL  # origin (its x, y: the floor stays at z = 0)
    d = xyz["p02"] - xyz["p01"]
    assert d[0] > 0 and abs(d[1]) < TOL  # p01 -> p02 along +X
    assert np.linalg.norm(xyz["p04"] - xyz["p05"]) == pytest.approx(2.5, abs=TOL)
    # The photos were taken from above the floor (+Z side).
    ep = bpy.context.scene.epipole
    assert all(p.camera.matrix_world.translation.z > 0 for p in ep.photos)
    # Re-solving reads the constraints again: the same frame.
    assert ops.solve() == {"FINISHED"}
    again = solved_xyz(bpy)
    assert max(np.linalg.norm(again[n] - xyz[n]) for n in names) < TOL
    assert len(ep.constraints) == 4


def test_bad_point_names_are_reported(fresh, tmp_path):
    bpy = fresh
    build_scene(bpy, tmp_path, photos=PHOTOS[:2], n_points=8)
    with pytest.raises(RuntimeError, match="Error: point 'nope' is not in the Epipole project"):
        bpy.ops.epipole.set_origin(point="nope")
    with pytest.raises(RuntimeError, match="Error: the points must be different"):
        bpy.ops.epipole.set_axis(point_a="p01", point_b="p01")
    assert len(bpy.context.scene.epipole.constraints) == 0


def test_control_points_from_empties_and_a_mesh_vertex_set_the_frame(fresh, tmp_path):
    """Known positions = the truth moved by a known similarity; the solve lands on them."""
    bpy = fresh
    _, X, names, _ = build_scene(bpy, tmp_path, photos=PHOTOS[:4])
    s, R, t = 2.0, rotation_from_vector([0.1, -0.2, 0.7]), np.array([1.0, -2.0, 0.5])
    known = apply_similarity(s, R, t, X)
    scene = bpy.context.scene
    for j in (0, 3, 7):  # empties
        empty = bpy.data.objects.new(f"known_{j}", None)
        scene.collection.objects.link(empty)
        empty.location = known[j]
        bpy.context.view_layer.objects.active = empty
        bpy.context.view_layer.update()
        assert bpy.ops.epipole.set_control_point(point=names[j]) == {"FINISHED"}
    # A vertex of a mesh, in edit mode: the active vertex, in world coordinates.
    import bmesh

    mesh = bpy.data.meshes.new("survey")
    offset = np.array([0.5, 0.25, -1.0])
    mesh.from_pydata([tuple(known[11] - offset), (9.0, 9.0, 9.0), (8.0, 8.0, 8.0)], [], [])
    obj = bpy.data.objects.new("survey", mesh)
    scene.collection.objects.link(obj)
    obj.location = offset
    bpy.context.view_layer.objects.active = obj
    bpy.context.view_layer.update()
    bpy.ops.object.mode_set(mode="EDIT")
    bm = bmesh.from_edit_mesh(mesh)
    bm.verts.ensure_lookup_table()
    for v in bm.verts:
        v.select = True  # several selected: the active one counts
    bm.select_history.add(bm.verts[0])
    assert bpy.ops.epipole.set_control_point(point=names[11]) == {"FINISHED"}
    bpy.ops.object.mode_set(mode="OBJECT")
    ep = scene.epipole
    assert np.allclose(ep.points[names[11]].control, known[11], atol=1e-5)
    project = addon_module("bridge").project_from_scene(bpy.context)
    with_xyz = {p["name"]: p["xyz"] for p in project["points"] if "xyz" in p}
    assert sorted(with_xyz) == sorted(names[j] for j in (0, 3, 7, 11))
    assert bpy.ops.epipole.solve() == {"FINISHED"}
    xyz = solved_xyz(bpy)
    err = max(np.linalg.norm(xyz[n] - known[j]) for j, n in enumerate(names))
    assert err < 2 * TOL * s, err
    # Nothing selected usable: a clear error.
    bpy.context.view_layer.objects.active = None
    with pytest.raises(RuntimeError, match="Error: select an empty or a mesh vertex"):
        bpy.ops.epipole.set_control_point(point=names[1])
