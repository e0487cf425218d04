"""Surfaces operators on a solved synthetic scene (solve_helpers): Delaunay mesh, planar face,
texture bake compared with an analytic texture; bad input (no UVs, missing photo file)."""

import os

import numpy as np
import pytest
from epipole_helpers import Reports, addon_module, census
from solve_helpers import PHOTOS, build_scene

# The wall of the bake test, in true world coordinates: X = C0 + a EU + b EV, (a, b) in [0, 1].
C0 = np.array([-1.5, 0.3, -0.2])
EU = np.array([3.0, 0.0, 0.0])
EV = np.array([0.0, 0.0, 1.8])
# The issue asks >= 28 dB; 40 dB is used. The texture is smooth (periods >= 0.6 m, texels 2.3 cm,
# photo pixels ~1 cm), so bilinear resampling errs < 1e-3; 8-bit photos and image add ~2e-3 RMS
# (~54 dB); a solve with exact marks puts cameras within 1e-3 px. Measured: 58 dB (blend), both
# bpy 4.5 and 5.0. A wrong row flip, UV or camera convention gives < 15 dB.
PSNR_MIN_DB = 40.0


def wall_texture(a, b):
    return np.stack([0.5 + 0.35 * np.sin(2 * np.pi * (2 * a + b)),
                     0.5 + 0.35 * np.cos(2 * np.pi * 3 * b),
                     0.5 + 0.3 * np.sin(2 * np.pi * a) * np.cos(2 * np.pi * b)], axis=-1)


@pytest.fixture
def solved(bpy, dev_addon, tmp_path):
    bpy.ops.wm.read_homefile(use_empty=True)
    cameras, X, names, marks = build_scene(bpy, tmp_path)
    assert bpy.ops.epipole.solve() == {"FINISHED"}
    yield bpy, cameras, X, names, marks
    bpy.ops.wm.read_homefile(use_empty=True)


def test_delaunay_mesh_vertices_on_points_faces_towards_photo(solved):
    bpy, cameras, X, names, marks = solved
    ep = bpy.context.scene.epipole
    assert bpy.ops.epipole.delaunay_mesh() == {"FINISHED"}
    obj = next(o for o in bpy.data.objects if o.name.startswith("Epipole Mesh "))
    photo = ep.photos[obj.name.removeprefix("Epipole Mesh ")]
    mesh = obj.data
    xyz = {p.name: np.array(p.xyz) for p in ep.points}
    V = np.array([v.co[:] for v in mesh.vertices])
    vnames = [obj.vertex_groups[v.groups[0].group].name for v in mesh.vertices]
    assert np.allclose(V, [xyz[n] for n in vnames], atol=1e-5)
    # every point marked in the photo (all lie inside or on the hull of the marks) is a vertex of a face
    used = {vnames[i] for p in mesh.polygons for i in p.vertices}
    assert used == {pt for (ph, pt) in marks if ph == photo.name}
    centre = np.array(photo.camera.matrix_world.translation)
    for p in mesh.polygons:
        assert np.dot(np.array(p.normal), centre - np.array(p.center)) > 0
    assert mesh.uv_layers.active is not None and len(mesh.polygons) >= len(names)


def test_planar_face_is_one_planar_polygon(solved):
    bpy = solved[0]
    ep = bpy.context.scene.epipole
    for p in list(ep.points)[:6]:
        p.empty.select_set(True)
    before = len(bpy.data.objects)
    assert bpy.ops.epipole.planar_face(size=64) == {"FINISHED"}
    assert len(bpy.data.objects) == before + 1
    obj = bpy.data.objects["Epipole Plane"]
    assert len(obj.data.polygons) == 1
    V = np.array([v.co[:] for v in obj.data.vertices], dtype=np.float64)
    centred = V - V.mean(axis=0)
    normal = np.linalg.svd(centred)[2][2]
    assert np.abs(centred @ normal).max() < 1e-6 * max(1.0, np.abs(V).max())  # float32 storage
    image = obj.data.materials[0].node_tree.nodes["Image Texture"].image
    assert image is not None and tuple(image.size)[0] > 0


def _umeyama(src, dst):
    """Similarity ``dst ~ s R src + t``."""
    ms, md = src.mean(0), dst.mean(0)
    U, S, Vt = np.linalg.svd((dst - md).T @ (src - ms))
    D = np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = np.trace(np.diag(S) @ D) / ((src - ms) ** 2).sum()
    return s, R, md - s * R @ ms


def _render_wall(cam):
    jj, ii = np.mgrid[0:cam.height, 0:cam.width]
    px = np.stack([ii.ravel() + 0.5, jj.ravel() + 0.5], axis=1)
    xn = cam.normalized_from_pixels(px)
    dirs = np.column_stack([xn, np.ones(len(xn))]) @ cam.R
    n = np.cross(EU, EV)
    lam = ((C0 - cam.center) @ n) / (dirs @ n)
    P = cam.center + lam[:, None] * dirs
    a = (P - C0) @ EU / (EU @ EU)
    b = (P - C0) @ EV / (EV @ EV)
    img = np.full((len(px), 3), 0.1)
    hit = (a >= 0) & (a <= 1) & (b >= 0) & (b <= 1) & (lam > 0)
    img[hit] = wall_texture(a[hit], b[hit])
    return img.reshape(cam.height, cam.width, 3)


def _save_png(bpy, path, rgb):
    H, W = rgb.shape[:2]
    img = bpy.data.images.new("wall-photo", W, H)
    rgba = np.ones((H, W, 4), dtype=np.float32)
    rgba[..., :3] = rgb[::-1]
    img.pixels.foreach_set(rgba.ravel())
    img.filepath_raw = str(path)
    img.file_format = "PNG"
    img.save()
    bpy.data.images.remove(img)


def _wall_object(bpy, s, R, t, uvs=True):
    corners = np.array([C0, C0 + EU, C0 + EU + EV, C0 + EV])
    mesh = bpy.data.meshes.new("wall")
    mesh.from_pydata([tuple(s * R @ c + t) for c in corners], [], [(0, 1, 2, 3)])
    if uvs:
        layer = mesh.uv_layers.new(name="UVMap")
        layer.data.foreach_set("uv", np.array([0, 0, 1, 0, 1, 1, 0, 1], dtype=np.float32))
    obj = bpy.data.objects.new("wall", mesh)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    return obj


def _wall_scene(bpy, cameras, X, tmp_path):
    """Photo files replaced by renders of the wall through the true cameras; returns (s, R, t)
    from the true frame to the solved one."""
    ep = bpy.context.scene.epipole
    solved = np.array([ep.points[f"p{j:02d}"].xyz[:] for j in range(len(X))])
    s, R, t = _umeyama(X, solved)
    assert np.abs(s * X @ R.T + t - solved).max() < 1e-3
    for (name, *_), cam in zip(PHOTOS, cameras, strict=True):
        _save_png(bpy, tmp_path / name, _render_wall(cam))
    return s, R, t


@pytest.mark.parametrize("mode", ["blend", "best"])
def test_bake_reproduces_the_analytic_texture(solved, tmp_path, mode):
    bpy, cameras, X, names, marks = solved
    s, R, t = _wall_scene(bpy, cameras, X, tmp_path)
    obj = _wall_object(bpy, s, R, t)
    size = 128
    saved = mode == "best"  # one run with a saved .blend: the PNG is written beside it
    if saved:
        bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "scene.blend"))
    assert bpy.ops.epipole.bake_texture(size=size, mode=mode) == {"FINISHED"}
    image = obj.data.materials[0].node_tree.nodes["Image Texture"].image
    assert tuple(image.size) == (size, size)
    if saved:
        path = bpy.path.abspath(image.filepath)
        assert os.path.dirname(path) == str(tmp_path) and path.endswith(".png")
        assert os.path.isfile(path) and image.packed_file is None
    else:
        assert image.packed_file is not None
    got = np.empty(size * size * 4, dtype=np.float32)
    image.pixels.foreach_get(got)
    got = got.reshape(size, size, 4)[::-1, :, :3]
    a, b = np.meshgrid((np.arange(size) + 0.5) / size, 1.0 - (np.arange(size) + 0.5) / size)
    truth = wall_texture(a, b)
    # covered texels: the wall point is well inside at least one photo
    P = C0 + a.ravel()[:, None] * EU + b.ravel()[:, None] * EV
    seen = np.zeros(len(P), dtype=bool)
    for cam in cameras:
        px = cam.project(P)
        seen |= (px[:, 0] > 6) & (px[:, 0] < cam.width - 6) & (px[:, 1] > 6) & (px[:, 1] < cam.height - 6)
    seen &= (np.abs(a.ravel() - 0.5) < 0.49) & (np.abs(b.ravel() - 0.5) < 0.49)  # off the seam padding
    assert seen.mean() > 0.5
    mse = np.mean((got.reshape(-1, 3)[seen] - truth.reshape(-1, 3)[seen]) ** 2)
    psnr = 10 * np.log10(1.0 / mse)
    print(f"bake PSNR {psnr:.1f} dB on {seen.sum()} texels")
    assert psnr >= PSNR_MIN_DB, psnr
    assert obj["epipole_unseen_faces"] == 0


def test_bake_unwraps_a_mesh_without_uvs(solved, tmp_path):
    bpy, cameras, X, *_ = solved
    s, R, t = _wall_scene(bpy, cameras, X, tmp_path)
    obj = _wall_object(bpy, s, R, t, uvs=False)
    assert obj.data.uv_layers.active is None
    size = 128
    assert bpy.ops.epipole.bake_texture(size=size) == {"FINISHED"}
    assert obj.data.uv_layers.active is not None and obj["epipole_unwrapped"]
    assert len(obj.data.polygons) == 1  # the quad stays one face, one chart
    uv = np.empty(8)
    obj.data.uv_layers.active.data.foreach_get("uv", uv)
    uv = uv.reshape(4, 2)  # corners C0, C0 + EU, C0 + EU + EV, C0 + EV
    # the chart is the wall's true shape (3.0 x 1.8 m): an affine map (a, b) -> uv with equal scales
    A = np.column_stack([uv[1] - uv[0], uv[3] - uv[0]])
    assert np.allclose(uv[2], uv[0] + A @ [1, 1], atol=1e-6)
    assert np.isclose(np.linalg.norm(A[:, 0]) / np.linalg.norm(A[:, 1]), 3.0 / 1.8, rtol=1e-5)
    image = obj.data.materials[0].node_tree.nodes["Image Texture"].image
    got = np.empty(size * size * 4, dtype=np.float32)
    image.pixels.foreach_get(got)
    got = got.reshape(size, size, 4)[:, :, :3]  # bottom row first: row r is v = (r + 0.5) / size
    cu, cv = np.meshgrid((np.arange(size) + 0.5) / size, (np.arange(size) + 0.5) / size)
    ab = np.linalg.solve(A, np.stack([cu.ravel() - uv[0, 0], cv.ravel() - uv[0, 1]]))
    inner = np.all((ab > 0.02) & (ab < 0.98), axis=0)
    P = C0 + ab[0][:, None] * EU + ab[1][:, None] * EV
    seen = np.zeros(len(P), dtype=bool)
    for cam in cameras:
        px = cam.project(P)
        seen |= (px[:, 0] > 6) & (px[:, 0] < cam.width - 6) & (px[:, 1] > 6) & (px[:, 1] < cam.height - 6)
    inner &= seen
    assert inner.sum() > 0.3 * size * size
    truth = wall_texture(ab[0], ab[1])
    mse = np.mean((got.reshape(-1, 3)[inner] - truth[inner]) ** 2)
    assert 10 * np.log10(1.0 / mse) >= PSNR_MIN_DB


def test_missing_photo_file_is_reported_and_scene_unchanged(solved, tmp_path):
    bpy, cameras, X, *_ = solved
    obj = _wall_object(bpy, 1.0, np.eye(3), np.zeros(3), uvs=False)  # not unwrapped on error either
    os.remove(tmp_path / "c.png")
    before = (census(bpy), len(bpy.data.images), len(bpy.data.materials), len(obj.data.materials),
              len(obj.data.polygons), len(obj.data.uv_layers))
    with pytest.raises(RuntimeError, match="Error: photo 'c.png': its file .* is missing"):
        bpy.ops.epipole.bake_texture(size=32)
    assert before == (census(bpy), len(bpy.data.images), len(bpy.data.materials), len(obj.data.materials),
                      len(obj.data.polygons), len(obj.data.uv_layers))


def _named_edges(obj):
    group = {g.index: g.name for g in obj.vertex_groups}
    names = [group[v.groups[0].group] for v in obj.data.vertices]
    return {frozenset((names[a], names[b])) for a, b in (e.vertices for e in obj.data.edges)}


def test_delaunay_mesh_keeps_artist_edges_and_rejects_unknown_points(solved):
    bpy = solved[0]
    ep = bpy.context.scene.epipole
    assert bpy.ops.epipole.delaunay_mesh(photo="a.png", min_angle_deg=0.0) == {"FINISHED"}
    plain = _named_edges(bpy.data.objects["Epipole Mesh a.png"])
    # an edge the plain Delaunay triangulation does not have (the constraint must change it)
    names = sorted({n for e in plain for n in e})
    edge = next((a, b) for a in names for b in names if a < b and frozenset((a, b)) not in plain)
    assert bpy.ops.epipole.delaunay_mesh(photo="a.png", edges=f"{edge[0]}-{edge[1]}",
                                         min_angle_deg=0.0) == {"FINISHED"}
    constrained = _named_edges(bpy.data.objects["Epipole Mesh a.png.001"])
    assert frozenset(edge) in constrained
    before = census(bpy)
    with pytest.raises(RuntimeError, match="Error: point 'nope' of an edge is not marked in photo 'a.png'"):
        bpy.ops.epipole.delaunay_mesh(photo="a.png", edges="p00-nope")
    assert census(bpy) == before
    assert ep.photos["a.png"].solved


def test_face_seen_by_no_photo_is_reported_and_left_neutral(solved, tmp_path):
    bpy, cameras, X, *_ = solved
    s, R, t = _wall_scene(bpy, cameras, X, tmp_path)
    # the wall (UV left half) and a quad behind it facing away from every camera (UV right half)
    back = C0 + np.array([0.0, 0.5, 0.0])
    corners = np.array([C0, C0 + EU, C0 + EU + EV, C0 + EV, back, back + EV, back + EU + EV, back + EU])
    mesh = bpy.data.meshes.new("two")
    mesh.from_pydata([tuple(s * R @ c + t) for c in corners], [], [(0, 1, 2, 3), (4, 5, 6, 7)])
    uv = [0, 0, 0.45, 0, 0.45, 1, 0, 1, 0.55, 0, 0.55, 1, 1, 1, 1, 0]
    mesh.uv_layers.new(name="UVMap").data.foreach_set("uv", np.array(uv, dtype=np.float32))
    obj = bpy.data.objects.new("two", mesh)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    size = 64
    assert bpy.ops.epipole.bake_texture(size=size) == {"FINISHED"}
    assert obj["epipole_unseen_faces"] == 1
    image = obj.data.materials[0].node_tree.nodes["Image Texture"].image
    got = np.empty(size * size * 4, dtype=np.float32)
    image.pixels.foreach_get(got)
    got = got.reshape(size, size, 4)[:, :, :3]
    assert np.allclose(got[4:-4, 40:-4], 0.5, atol=0.01)  # neutral grey inside the back face
    assert np.abs(got[4:-4, 4:24] - 0.5).max() > 0.2  # the wall got the photos' texture


def test_planar_face_texture_is_the_rectified_wall(solved, tmp_path):
    bpy, cameras, X, *_ = solved
    s, R, t = _wall_scene(bpy, cameras, X, tmp_path)
    ep = bpy.context.scene.epipole
    for p in ep.points:  # only the wall's corners count as solved points (none selected: all used)
        p.solved = False
    for k, c in enumerate([C0 + 0.1 * EU + 0.1 * EV, C0 + 0.9 * EU + 0.1 * EV, C0 + 0.9 * EU + 0.9 * EV,
                           C0 + 0.1 * EU + 0.9 * EV]):
        p = ep.points.add()
        p.name, p.solved, p.xyz = f"w{k}", True, tuple(s * R @ c + t)
    assert bpy.ops.epipole.planar_face(size=96) == {"FINISHED"}
    obj = bpy.data.objects["Epipole Plane"]
    V = np.array([v.co[:] for v in obj.data.vertices])
    loops = [obj.data.loops[i].vertex_index for i in obj.data.polygons[0].loop_indices]
    uv = np.array([obj.data.uv_layers.active.data[i].uv[:] for i in obj.data.polygons[0].loop_indices])
    A, *_ = np.linalg.lstsq(np.column_stack([uv, np.ones(len(uv))]), V[loops], rcond=None)  # uv -> world
    image = obj.data.materials[0].node_tree.nodes["Image Texture"].image
    W, H = image.size
    got = np.empty(W * H * 4, dtype=np.float32)
    image.pixels.foreach_get(got)
    got = got.reshape(H, W, 4)[:, :, :3]  # bottom row first: row r is v = (r + 0.5) / H
    u, v = np.meshgrid((np.arange(W) + 0.5) / W, (np.arange(H) + 0.5) / H)
    P = np.column_stack([u.ravel(), v.ravel(), np.ones(u.size)]) @ A
    Pt = (P - t) @ R / s  # back to the true frame
    a = (Pt - C0) @ EU / (EU @ EU)
    b = (Pt - C0) @ EV / (EV @ EV)
    mse = np.mean((got.reshape(-1, 3) - wall_texture(a, b)) ** 2)
    assert 10 * np.log10(1.0 / mse) >= PSNR_MIN_DB


def test_delaunay_mesh_refuses_crossing_artist_edges(solved):
    bpy, cameras, X, names, marks = solved
    # two diagonals of a convex quadrilateral of marks in photo a.png cross each other
    xy = {pt: np.array(v) for (ph, pt), v in marks.items() if ph == "a.png"}
    order = sorted(xy, key=lambda n: xy[n][0])
    left, right = order[:2], order[-2:]
    a, b = sorted(left, key=lambda n: xy[n][1])
    c, d = sorted(right, key=lambda n: xy[n][1])
    before = census(bpy)
    with pytest.raises(RuntimeError, match=r"Error: photo 'a.png': the edges .* cross in the photo"):
        bpy.ops.epipole.delaunay_mesh(photo="a.png", edges=f"{a}-{d}, {b}-{c}")
    assert census(bpy) == before


def test_place_on_plane_puts_a_new_point_on_the_wall(solved, tmp_path):
    bpy, cameras, X, *_ = solved
    ep = bpy.context.scene.epipole
    bridge = addon_module("bridge")
    solved_pts = np.array([ep.points[f"p{j:02d}"].xyz[:] for j in range(len(X))])
    s, R, t = _umeyama(X, solved_pts)
    for k, (a, b) in enumerate([(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]):
        p = ep.points.add()
        p.name, p.solved, p.xyz = f"w{k}", True, tuple(s * R @ (C0 + a * EU + b * EV) + t)
    true_q = C0 + 0.37 * EU + 0.61 * EV
    for (name, *_), cam in zip(PHOTOS[:2], cameras[:2], strict=True):  # marked in two photos only
        bridge.set_mark(ep.photos[name], "q", *map(float, cam.project(true_q[None])[0]))
    bridge.sync_points(bpy.context.scene)
    assert not ep.points["q"].solved
    before = census(bpy)
    with pytest.raises(RuntimeError, match="Error: the plane needs 3 or more solved points"):
        bpy.ops.epipole.place_on_plane(point="q", plane="w0, w1")
    with pytest.raises(RuntimeError, match="Error: point 'nope' is not in the project"):
        bpy.ops.epipole.place_on_plane(point="nope", plane="w0, w1, w2, w3")
    assert census(bpy) == before
    assert bpy.ops.epipole.place_on_plane(point="q", plane="w0, w1, w2, w3") == {"FINISHED"}
    q = ep.points["q"]
    assert q.solved and q.empty is not None
    expected = s * R @ true_q + t
    assert np.linalg.norm(np.array(q.xyz) - expected) < 1e-4 * s
    assert np.allclose(q.empty.location[:], q.xyz[:], atol=1e-6)


def test_bake_job_of_the_modal_path_runs_in_a_thread_and_cancels(solved, tmp_path):
    bpy, cameras, X, *_ = solved
    s, R, t = _wall_scene(bpy, cameras, X, tmp_path)
    obj = _wall_object(bpy, s, R, t, uvs=False)
    surfaces, jobs = addon_module("surfaces"), addon_module("jobs")
    plan = surfaces.plan_bake(bpy.context, obj, 64, 4)
    before = (census(bpy), len(bpy.data.images), obj.data.uv_layers.active)
    # cancelled before it starts: the bake stops at its first check, nothing is applied
    job = jobs.WorkerJob(lambda progress, cancel: surfaces.compute_bake(plan, "blend", progress, cancel))
    job.cancel()
    job.start()
    job.wait(60)
    op = Reports()
    assert job.failed(op, "bake") == {"CANCELLED"}
    assert op.reports == [("WARNING", "bake cancelled; the scene is unchanged")]
    assert (census(bpy), len(bpy.data.images), obj.data.uv_layers.active) == before
    # run to the end in the thread, then applied on the main thread
    job = jobs.WorkerJob(lambda progress, cancel: surfaces.compute_bake(plan, "blend", progress, cancel))
    job.start()
    job.wait(60)
    assert not job.running and job.error is None and job.fraction == 1.0
    assert obj.data.uv_layers.active is None  # the worker changed nothing in the scene
    op = Reports()
    assert job.failed(op, "bake") is None
    assert surfaces.apply_bake(op, bpy.context, plan, job.result) == {"FINISHED"}
    assert obj.data.uv_layers.active is not None and obj["epipole_unseen_faces"] == 0
    assert any(kind == "INFO" and "baked 64 x 64 from 5 photos" in msg for kind, msg in op.reports)


@pytest.mark.parametrize("op", ["delaunay_mesh", "planar_face", "bake_texture", "place_on_plane"])
def test_undo_after_a_surface_operator_restores_the_scene(solved, tmp_path, op):
    bpy, cameras, X, *_ = solved
    from solve_helpers import start_undo

    ep = bpy.context.scene.epipole
    if op == "bake_texture":
        s, R, t = _wall_scene(bpy, cameras, X, tmp_path)
        _wall_object(bpy, s, R, t, uvs=False)
    if op == "place_on_plane":
        bridge = addon_module("bridge")
        bridge.set_mark(ep.photos["a.png"], "q", 100.0, 120.0)
        bridge.sync_points(bpy.context.scene)
        kwargs = dict(point="q", plane="p00, p01, p02")
    else:
        kwargs = {"size": 32} if op in ("planar_face", "bake_texture") else {}
    start_undo(bpy)
    before = (census(bpy), len(bpy.data.images), len(bpy.data.materials), ep.points["p00"].solved,
              ep.points.get("q") and ep.points["q"].solved)
    assert getattr(bpy.ops.epipole, op)(**kwargs) == {"FINISHED"}
    bpy.ops.ed.undo_push(message=f"after {op}")
    ep = bpy.context.scene.epipole
    after = (census(bpy), len(bpy.data.images), len(bpy.data.materials), ep.points["p00"].solved,
             ep.points.get("q") and ep.points["q"].solved)
    assert after != before
    bpy.ops.ed.undo()
    bpy.context.view_layer.update()
    ep = bpy.context.scene.epipole
    assert (census(bpy), len(bpy.data.images), len(bpy.data.materials), ep.points["p00"].solved,
            ep.points.get("q") and ep.points["q"].solved) == before


def test_join_faces_shares_corners_by_point_and_refuses_unnamed_meshes(solved):
    bpy = solved[0]
    ep = bpy.context.scene.epipole
    empties = {p.name: p.empty for p in ep.points}
    faces = []
    for k, corners in enumerate((["p00", "p01", "p02", "p03"], ["p02", "p03", "p04"])):
        for obj in bpy.context.view_layer.objects:
            obj.select_set(obj in [empties[n] for n in corners])
        assert bpy.ops.epipole.planar_face(size=16, name=f"face{k}") == {"FINISHED"}
        faces.append(bpy.data.objects[f"face{k}"])
        assert len(faces[-1].data.vertices) == len(faces[-1].data.polygons[0].vertices)  # no loose vertices
    surfaces = addon_module("surfaces")
    for obj in bpy.context.view_layer.objects:
        obj.select_set(obj in faces)
    assert bpy.ops.epipole.join_faces(name="joined") == {"FINISHED"}
    joined = bpy.data.objects["joined"]
    names = surfaces.vertex_point_names(joined)
    assert sorted(names) == ["p00", "p01", "p02", "p03", "p04"]  # p02, p03 shared
    V = np.array([v.co[:] for v in joined.data.vertices])
    assert np.allclose(V, [ep.points[n].xyz[:] for n in names], atol=1e-6)
    polys = [frozenset(names[i] for i in p.vertices) for p in joined.data.polygons]
    assert polys == [frozenset(["p00", "p01", "p02", "p03"]), frozenset(["p02", "p03", "p04"])]
    # each face keeps the side it faced (towards the photos marking it)
    for src, poly in zip(faces, joined.data.polygons, strict=True):
        assert np.dot(src.data.polygons[0].normal, poly.normal) > 0.9
        assert src.hide_get() and src.hide_render
    # a mesh whose vertices are not points cannot be joined
    bpy.ops.mesh.primitive_cube_add()
    cube = bpy.context.active_object
    for obj in bpy.context.view_layer.objects:
        obj.select_set(obj is cube)
    before = census(bpy)
    with pytest.raises(RuntimeError, match="none of the selected meshes has corners named by points"):
        bpy.ops.epipole.join_faces()
    assert census(bpy) == before


def test_delaunay_mesh_keeps_edges_drawn_on_the_active_mesh(solved):
    bpy = solved[0]
    assert bpy.ops.epipole.delaunay_mesh(photo="a.png", min_angle_deg=0.0) == {"FINISHED"}
    first = bpy.data.objects["Epipole Mesh a.png"]
    plain = _named_edges(first)
    names = addon_module("surfaces").vertex_point_names(first)
    a, b = next((i, j) for i in range(len(names)) for j in range(i + 1, len(names))
                if frozenset((names[i], names[j])) not in plain)
    # the artist draws an edge between two vertices (a loose edge, in no face) ...
    mesh = first.data
    mesh.edges.add(1)
    mesh.edges[-1].vertices = (a, b)
    mesh.update()
    assert mesh.edges[-1].is_loose
    bpy.context.view_layer.objects.active = first
    # ... and the next mesh keeps it; without the option it does not
    assert bpy.ops.epipole.delaunay_mesh(photo="a.png", min_angle_deg=0.0) == {"FINISHED"}
    assert frozenset((names[a], names[b])) in _named_edges(bpy.data.objects["Epipole Mesh a.png.001"])
    assert bpy.ops.epipole.delaunay_mesh(photo="a.png", min_angle_deg=0.0, use_drawn_edges=False) == {"FINISHED"}
    assert _named_edges(bpy.data.objects["Epipole Mesh a.png.002"]) == plain
