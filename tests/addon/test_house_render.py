"""The whole job on the sample house (``samples/house``), against its ground truth.

The sample's photos were rendered with Cycles from known cameras (``make_sample.py``), with
emission-only materials, so a photo pixel is the texture value itself. Here the add-on solves the
marks, builds the planar faces and the model mesh exactly as ``samples/demo.py`` does, bakes the
model's texture from the photos, and checks:

* the planar faces face outwards (the side the photos marking them see) and are planar;
* the baked texture against the true texture at the same surface points (PSNR over the texels
  some photo saw);
* a Cycles render of the reconstructed textured model against a render of the original model
  (``house_model.build_scene``) from a viewpoint none of the photos has.
"""

import importlib.util
import json
import math
import sys

import numpy as np
import pytest
from addon_helpers import REPO_ROOT
from epipole_helpers import addon_module

from solver.alignment import apply_similarity, fit_similarity

SAMPLE = REPO_ROOT / "samples" / "house"
TEXTURE = 512
# The photos resolve ~2 cm per pixel and the true textures 1 cm per texel (bricks with 1.2 cm
# mortar lines), so the bake cannot hold the true texture's finest detail: it is compared with
# the truth averaged over each texel's footprint (4 x 4 samples per texel, what a perfect bake at
# this size would hold). Measured: 30.0 dB (bpy 4.5). The true front wall against itself
# moved by 5 mm scores 26.2 dB (1 cm: 21.3 dB), so 28 dB (the floor) fails a bake that is
# off by half a centimetre. The render comparison (Cycles noise at 8 samples, JPEG, the blur of
# the photos): 29.5 dB / silhouette IoU 0.999 on bpy 4.5, 27.2 dB / 0.988 on bpy 5.0.
BAKE_PSNR_MIN_DB = 28.0
RENDER_PSNR_MIN_DB = 25.0


def _load(name, path):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def house(bpy, dev_addon, tmp_path_factory):
    """The demo pipeline on the sample: solved scene, planar faces, baked model."""
    model_module = _load("house_model_for_tests", SAMPLE / "house_model.py")
    png = _load("house_png_for_tests", SAMPLE / "png.py")
    sys.path.insert(0, str(REPO_ROOT / "samples"))
    try:
        demo = _load("epipole_demo_for_tests", REPO_ROOT / "samples" / "demo.py")
    finally:
        sys.path.remove(str(REPO_ROOT / "samples"))
    bridge = addon_module("bridge")
    out = tmp_path_factory.mktemp("house")
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.save_as_mainfile(filepath=str(out / "house.blend"))
    result = bridge.solve_photos(bpy.context, str(SAMPLE / "project.json"))
    ep = bpy.context.scene.epipole
    faces = json.loads((SAMPLE / "faces.json").read_text())["faces"]
    truth = json.loads((SAMPLE / "truth.json").read_text())
    names = sorted(truth["points"])
    solved = np.array([ep.points[n].xyz[:] for n in names])
    true_xyz = np.array([truth["points"][n] for n in names])
    s, R, t = fit_similarity(solved, true_xyz)
    face_objects = demo.build_faces(ep, faces, 32)
    model = demo.join_faces(face_objects, "Model")
    for obj in face_objects:
        bpy.data.objects.remove(obj)
    demo.select_only([model])
    assert bpy.ops.epipole.bake_texture(size=TEXTURE, mode="blend") == {"FINISHED"}
    images = {f: png.read_png(str(SAMPLE / "textures" / f)) for f in {face["texture"] for face in faces}}
    true_faces = {f["name"]: f for f in model_module.faces()}
    yield dict(bpy=bpy, ep=ep, result=result, surfaces=addon_module("surfaces"), faces=faces, true_faces=true_faces,
               model=model, to_true=(s, R, t), demo=demo, house_model=model_module, images=images, truth=truth,
               out=out)
    bpy.ops.wm.read_homefile(use_empty=True)


def test_planar_faces_face_outwards_and_are_planar(house):
    bpy, ep, demo = house["bpy"], house["ep"], house["demo"]
    _, R, _ = house["to_true"]
    faces = [f for f in house["faces"] if f["part"] == "house" or f["name"].startswith("crate")]
    objects = demo.build_faces(ep, faces, 32)
    assert len(objects) == len(faces)
    for face, obj in zip(faces, objects, strict=True):
        V = np.array([v.co[:] for v in obj.data.vertices])
        poly = obj.data.polygons[0]
        normal = R @ np.array(poly.normal[:])  # into the true frame
        assert normal @ np.array(face["normal"]) > 0.99, face["name"]
        distance = (V - V.mean(axis=0)) @ np.array(poly.normal[:])
        assert np.abs(distance).max() < 1e-5, face["name"]  # float32 vertices
        assert obj.name == f"Face {face['name']}"
    for obj in objects:
        bpy.data.objects.remove(obj)


def _texel_truth(house, supersample=4):
    """Baked texels and the true colour at their surface points, over every model face:
    ``(baked (N, 3), truth (N, 3))`` for the texels 2 or more texels inside their face's chart."""
    model, faces, images = house["model"], house["faces"], house["images"]
    s, R, t = house["to_true"]
    albedo_at = house["house_model"].albedo_at
    mesh = model.data
    image = mesh.materials[0].node_tree.nodes["Image Texture"].image
    size = image.size[0]
    pixels = np.empty(size * size * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    pixels = pixels.reshape(size, size, 4)[..., :3]  # row r holds v = (r + 0.5) / size
    loop_uv = np.empty(len(mesh.loops) * 2)
    mesh.uv_layers.active.data.foreach_get("uv", loop_uv)
    loop_uv = loop_uv.reshape(-1, 2)
    V = np.array([v.co[:] for v in mesh.vertices])
    cu, cv = np.meshgrid((np.arange(size) + 0.5) / size, (np.arange(size) + 0.5) / size)
    centres = np.stack([cu.ravel(), cv.ravel()], axis=1)
    offsets = (np.stack(np.meshgrid(np.arange(supersample), np.arange(supersample)), -1).reshape(-1, 2)
               + 0.5) / supersample - 0.5
    baked, truth = [], []
    names = house["surfaces"].vertex_point_names(model)
    by_corners = {frozenset(f["points"]): f for f in faces}
    assert len(mesh.polygons) == len(faces)
    for poly in mesh.polygons:
        face = by_corners[frozenset(names[i] for i in poly.vertices)]
        uv = loop_uv[poly.loop_start:poly.loop_start + poly.loop_total]
        X = V[list(poly.vertices)]
        A, *_ = np.linalg.lstsq(np.column_stack([uv, np.ones(len(uv))]), X, rcond=None)
        inside = np.ones(len(centres), dtype=bool)
        for a, b in zip(uv, np.roll(uv, -1, axis=0), strict=True):  # convex, counter-clockwise
            e = b - a
            cross = e[0] * (centres[:, 1] - a[1]) - e[1] * (centres[:, 0] - a[0])
            inside &= cross / np.linalg.norm(e) > 2.0 / size
        idx = np.flatnonzero(inside)
        samples = centres[idx, None, :] + offsets[None] / size  # (n, S, 2)
        Xs = np.concatenate([samples.reshape(-1, 2), np.ones((samples.shape[0] * samples.shape[1], 1))], 1) @ A
        colour = albedo_at(house["true_faces"][face["name"]], apply_similarity(s, R, t, Xs), images)
        colour = colour.reshape(len(idx), -1, 3).mean(axis=1)
        baked.append(pixels.reshape(-1, 3)[idx])
        truth.append(colour)
    return np.concatenate(baked), np.concatenate(truth)


def test_baked_texture_matches_the_true_texture(house):
    baked, truth = _texel_truth(house)
    seen = np.abs(baked - 0.5).max(axis=1) > 1e-3  # unseen texels are exactly the neutral grey
    assert seen.mean() > 0.6, seen.mean()  # the photos see most of the model
    mse = np.mean((baked[seen] - truth[seen]) ** 2)
    psnr = 10 * np.log10(1.0 / mse)
    print(f"baked vs true texture: {psnr:.1f} dB on {seen.sum()} texels ({100 * seen.mean():.0f} % seen)")
    assert psnr >= BAKE_PSNR_MIN_DB, psnr


def _render(house, scene, camera, path, size=(360, 240)):
    bpy = house["bpy"]
    scene.camera = camera
    house["house_model"].apply_render_settings(scene, samples=8)
    scene.render.film_transparent = True
    scene.render.resolution_x, scene.render.resolution_y = size
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGBA"
    scene.render.filepath = str(path)
    with bpy.context.temp_override(scene=scene):
        bpy.ops.render.render(write_still=True, scene=scene.name)
    img = bpy.data.images.load(str(path))
    px = np.empty(size[0] * size[1] * 4, dtype=np.float32)
    img.pixels.foreach_get(px)
    bpy.data.images.remove(img)
    return px.reshape(size[1], size[0], 4)


def _emission_only(bpy, obj):
    """The model's baked material rewired to emit its texture (as the sample's materials do)."""
    mat = obj.data.materials[0]
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    tex = nodes["Image Texture"]
    out = next(n for n in nodes if n.type == "OUTPUT_MATERIAL")
    emit = nodes.new("ShaderNodeEmission")
    links.new(tex.outputs["Color"], emit.inputs["Color"])
    links.new(emit.outputs["Emission"], out.inputs["Surface"])


def test_render_of_the_reconstruction_matches_the_original_from_a_new_viewpoint(house):
    bpy, ep, model = house["bpy"], house["ep"], house["model"]
    s, R, t = house["to_true"]
    _emission_only(bpy, model)
    solved_scene = bpy.context.scene
    # the viewpoint: higher than every photo, on their side (samples/demo.py's preview camera)
    camera, nearest_deg = house["demo"].preview_camera(solved_scene, ep, model)
    assert nearest_deg > 10
    bpy.context.view_layer.update()
    for obj in list(solved_scene.objects):  # only the model in this render
        obj.hide_render = obj is not model and obj is not camera
    recon = _render(house, solved_scene, camera, house["out"] / "recon.png")

    original = bpy.data.scenes.new("Original")
    parts = house["house_model"].build_scene(original)
    parts["ground"].hide_render = True
    # the same camera in the original's frame (the true frame, via the similarity)
    M = np.array(camera.matrix_world)
    cam_true = bpy.data.objects.new("Preview (true frame)", camera.data)
    Rt = R @ M[:3, :3] / np.linalg.norm(M[:3, 0])
    from mathutils import Matrix

    T = np.eye(4)
    T[:3, :3] = Rt
    T[:3, 3] = apply_similarity(s, R, t, M[:3, 3][None])[0]
    cam_true.matrix_world = Matrix(T.tolist())
    original.collection.objects.link(cam_true)
    truth = _render(house, original, cam_true, house["out"] / "original.png")

    a_recon, a_true = recon[..., 3] > 0.99, truth[..., 3] > 0.99
    iou = (a_recon & a_true).sum() / (a_recon | a_true).sum()
    both = a_recon & a_true
    mse = np.mean((recon[..., :3][both] - truth[..., :3][both]) ** 2)
    psnr = 10 * np.log10(1.0 / mse)
    print(f"render vs original from {nearest_deg:.0f} degrees off the photos: silhouette IoU {iou:.3f}, "
          f"PSNR {psnr:.1f} dB on {both.sum()} pixels")
    assert both.sum() > 0.1 * both.size
    assert iou > 0.95, iou
    assert psnr >= RENDER_PSNR_MIN_DB, psnr
    assert math.isfinite(psnr)
