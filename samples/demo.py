"""The whole Epipole job on a sample, headless: photos and marks in, a textured model and a render out.

    make demo                                               (sets up .venv/bpy45 and runs this)
    python samples/demo.py [--sample samples/house] [--out out/demo]   (a Python with bpy)
    blender -b --python samples/demo.py -- [--sample ...] [--out ...]

Steps, each through the add-on's own operators and bridge, as an artist's clicks would run them:

1. import the sample's photos and load its marks and constraints (``project.json``), solve
   (``solver.reconstruct``) and place the cameras and points;
2. build one planar face per wall, roof slope and box side listed in ``faces.json`` (the artist's
   "these points are one plane": select their empties, ``epipole.planar_face``, notes 3.3), each
   textured by rectifying the photo that sees it most squarely (kept in a hidden collection);
3. join the faces into the model, one mesh over the solved points with the corners shared
   (``epipole.join_faces``), and bake its texture from every solved photo with visibility
   against the whole model (``epipole.bake_texture``, notes 3.2; the mesh has no UVs, so the bake
   unwraps it, one chart per face);
4. also a Delaunay mesh of the marks of the photo that marks most points (``epipole.delaunay_mesh``,
   notes 3.1), kept in a hidden collection beside the rectified faces, for comparison;
5. save ``demo.blend`` (textures as PNGs beside it) and render ``preview.png`` with Cycles from a
   viewpoint no photo was taken from (a sun, a sky and a plain ground plane for the look).

It prints the solve summary (RMS per photo, warnings), the meshes and where the files are. With a
``truth.json`` beside the project (synthetic samples) it also prints the camera errors against
the truth. Exit status 1 with a one-line message on bad input.
"""

import argparse
import importlib
import json
import math
import os
import sys
import time

import bpy

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from solve_photos import epipole_extension  # noqa: E402  (samples/ is not a package)

HIDDEN_COLLECTION = "Epipole Demo Parts"


def parse_args(argv):
    if "--" in argv:
        argv = argv[argv.index("--") + 1:]
    elif argv and argv[0].endswith(".py"):
        argv = argv[1:]
    else:
        argv = []
    parser = argparse.ArgumentParser(prog="demo.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("--sample", default=os.path.join(HERE, "house"),
                        help="sample folder with project.json (photo paths relative to it) and faces.json")
    parser.add_argument("--out", default="out/demo", help="output folder (demo.blend, preview.png, textures)")
    parser.add_argument("--texture", type=int, default=2048, help="baked texture size in texels")
    parser.add_argument("--face-texture", type=int, default=512, help="rectified face texture size")
    parser.add_argument("--samples", type=int, default=32, help="Cycles samples of the preview render")
    parser.add_argument("--resolution", type=int, nargs=2, default=(960, 640), metavar=("W", "H"))
    return parser.parse_args(argv)


def say(message):
    print(f"demo: {message}", flush=True)


def call(op, **kwargs):
    """Run an Epipole operator; its error report arrives as a RuntimeError naming the cause."""
    result = op(**kwargs)
    if result != {"FINISHED"}:
        raise RuntimeError(f"{op.idname_py()} did not finish: {result}")


def select_only(objects):
    for obj in bpy.context.view_layer.objects:
        obj.select_set(False)
    for obj in objects:
        obj.select_set(True)
    if objects:
        bpy.context.view_layer.objects.active = objects[0]


def hidden_collection(scene):
    coll = bpy.data.collections.get(HIDDEN_COLLECTION)
    if coll is None:
        coll = bpy.data.collections.new(HIDDEN_COLLECTION)
        scene.collection.children.link(coll)
    coll.hide_render = True
    layer = bpy.context.view_layer.layer_collection.children.get(coll.name)
    if layer is not None:
        layer.hide_viewport = True
    return coll


def move_to(obj, coll):
    for c in list(obj.users_collection):
        c.objects.unlink(obj)
    coll.objects.link(obj)


def build_faces(ep, faces, texture_size):
    """One ``epipole.planar_face`` per face whose corners are all solved; returns the objects."""
    objects, skipped = [], []
    for face in faces:
        points = [ep.points.get(n) for n in face["points"]]
        if any(p is None or not p.solved or p.empty is None for p in points):
            skipped.append(face["name"])
            continue
        select_only([p.empty for p in points])
        before = set(bpy.data.objects)
        call(bpy.ops.epipole.planar_face, size=texture_size, name=f"Face {face['name']}")
        obj = next(o for o in bpy.data.objects if o not in before)
        objects.append(obj)
    if skipped:
        say(f"faces skipped (a corner is not solved): {', '.join(skipped)}")
    return objects


def join_faces(face_objects, name):
    """``epipole.join_faces`` of the faces: one mesh over the solved points, corners shared. It has
    no UVs: the bake unwraps it with one chart per face."""
    select_only(face_objects)
    call(bpy.ops.epipole.join_faces, name=name)
    return bpy.data.objects[name]


def look_at(location, target):
    from mathutils import Vector

    direction = Vector(target) - Vector(location)
    return direction.to_track_quat("-Z", "Y").to_euler()


def preview_camera(scene, ep, model):
    """A camera on the photographed side, higher than every photo: a view no photo has. Returns
    it and its angle to the nearest photo's viewing direction (degrees)."""
    from mathutils import Vector

    corners = [model.matrix_world @ v.co for v in model.data.vertices]
    centre = sum(corners, Vector()) / len(corners)
    radius = max((c - centre).length for c in corners)
    rays = [(p.camera.matrix_world.translation - centre).normalized()
            for p in ep.photos if p.solved and p.camera is not None]
    mean = sum(rays, Vector()).normalized()
    horizontal = Vector((mean.x, mean.y, 0.0)).normalized()
    highest = max(math.asin(max(-1.0, min(1.0, r.z))) for r in rays)
    elevation = min(math.radians(80), highest + math.radians(20))  # floor constraint: z is up
    direction = horizontal * math.cos(elevation) + Vector((0.0, 0.0, math.sin(elevation)))
    location = centre + direction * 2.4 * radius
    data = bpy.data.cameras.new("Preview")
    data.lens, data.sensor_width = 30.0, 36.0
    cam = bpy.data.objects.new("Preview", data)
    cam.location = location
    cam.rotation_euler = look_at(location, centre)
    scene.collection.objects.link(cam)
    nearest = min(math.degrees(direction.angle(r)) for r in rays)
    return cam, nearest


def add_ground(scene, model):
    """A plain ground plane under the model (z is up in the sample's floor-constrained frame),
    only for the preview's shadows."""
    corners = [model.matrix_world @ v.co for v in model.data.vertices]
    z = min(c.z for c in corners)
    cx = sum(c.x for c in corners) / len(corners)
    cy = sum(c.y for c in corners) / len(corners)
    r = 4.0 * max(max(abs(c.x - cx), abs(c.y - cy)) for c in corners)
    mesh = bpy.data.meshes.new("Preview Ground")
    mesh.from_pydata([(cx - r, cy - r, z), (cx + r, cy - r, z), (cx + r, cy + r, z), (cx - r, cy + r, z)], [],
                     [(0, 1, 2, 3)])
    mat = bpy.data.materials.new("Preview Ground")
    mat.diffuse_color = (0.3, 0.29, 0.27, 1.0)
    if bpy.app.version < (5, 0, 0):
        mat.use_nodes = True
    bsdf = next((n for n in mat.node_tree.nodes if n.type == "BSDF_PRINCIPLED"), None)
    if bsdf is not None:
        bsdf.inputs["Base Color"].default_value = (0.3, 0.29, 0.27, 1.0)
    mesh.materials.append(mat)
    ground = bpy.data.objects.new("Preview Ground", mesh)
    scene.collection.objects.link(ground)
    return ground


def render_preview(scene, camera, path, samples, resolution):
    world = scene.world or bpy.data.worlds.new("Epipole Demo World")
    scene.world = world
    if bpy.app.version < (5, 0, 0):
        world.use_nodes = True
    bg = world.node_tree.nodes.get("Background")
    if bg is not None:
        bg.inputs["Color"].default_value = (0.8, 0.85, 0.9, 1.0)
        bg.inputs["Strength"].default_value = 0.7
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy = 3.5
    sun.rotation_euler = (math.radians(40), 0.0, camera.rotation_euler.z + math.radians(50))
    scene.collection.objects.link(sun)
    scene.camera = camera
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.use_denoising = False
    scene.render.resolution_x, scene.render.resolution_y = resolution
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)


def truth_report(truth_path, result):
    """Camera centres and focal lengths of the result against ``truth.json`` (``photos``: name ->
    ``K``, ``R``, ``t``; same frame: the sample's constraints fix it), as printed lines."""
    import numpy as np

    with open(truth_path, encoding="utf-8") as fh:
        truth = json.load(fh)
    true_cams = truth.get("photos") or {}
    errors, focal = [], []
    for entry in result["photos"]:
        t = true_cams.get(entry["name"])
        if t is None or not entry.get("solved") or entry.get("K") is None:
            continue
        C = -np.array(entry["R"]).T @ np.array(entry["t"])
        Ct = -np.array(t["R"]).T @ np.array(t["t"])
        errors.append(np.linalg.norm(C - Ct))
        focal.append(abs(entry["K"][0][0] / t["K"][0][0] - 1))
    if not errors:
        return ["no camera of the truth file matched the result"]
    return [f"camera centres vs truth: median {np.median(errors):.3f}, worst {max(errors):.3f} scene units",
            f"focal lengths vs truth: worst {100 * max(focal):.2f} %"]


def run(args):
    project_path = os.path.join(args.sample, "project.json")
    faces_path = os.path.join(args.sample, "faces.json")
    for path in (project_path, faces_path):
        if not os.path.isfile(path):
            say(f"error: {path} not found (run samples/house/make_sample.py to make the sample)")
            return 1
    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)
    blend = os.path.join(out, "demo.blend")
    preview = os.path.join(out, "preview.png")
    bpy.ops.wm.read_homefile(use_empty=True)
    t0 = time.perf_counter()
    with epipole_extension() as module:
        bridge = importlib.import_module(f"{module}.addon.bridge")
        solver = importlib.import_module(f"{module}.solver")
        context = bpy.context
        # saved first, so that the textures are written as PNGs beside it
        bpy.ops.wm.save_as_mainfile(filepath=blend)
        try:
            result = bridge.solve_photos(context, project_path, progress=lambda f, m="": None)
        except (bridge.EpipoleError, solver.SolverError) as exc:
            say(f"error: {exc}")
            return 1
        ep = context.scene.epipole
        s = result["summary"]
        say(f"solved {s['photos_solved']}/{len(result['photos'])} photos, {s['points_solved']}/"
            f"{len(result['points'])} points, RMS {s['rms']:.3f} px ({time.perf_counter() - t0:.1f} s)")
        for entry in result["photos"]:
            rms = "not solved" if entry.get("rms") is None else f"{entry['rms']:.3f} px"
            say(f"  photo {entry['name']}: {rms}")
        for w in ep.warnings:
            say(f"  warning: {w.name}")
        truth = os.path.join(args.sample, "truth.json")
        if os.path.isfile(truth):
            for line in truth_report(truth, result):
                say(f"  {line}")

        with open(faces_path, encoding="utf-8") as fh:
            faces = json.load(fh)["faces"]
        t1 = time.perf_counter()
        face_objects = build_faces(ep, faces, args.face_texture)
        if not face_objects:
            say("error: no face has all its corners solved")
            return 1
        model = join_faces(face_objects, "Model")
        parts = hidden_collection(context.scene)
        for obj in face_objects:
            move_to(obj, parts)
        say(f"built {len(face_objects)} planar faces with rectified textures, in the hidden collection "
            f"'{HIDDEN_COLLECTION}', and joined them into 'Model' ({time.perf_counter() - t1:.1f} s)")

        t1 = time.perf_counter()
        select_only([model])
        call(bpy.ops.epipole.bake_texture, size=args.texture, mode="blend")
        image = model.data.materials[0].node_tree.nodes["Image Texture"].image
        say(f"baked a {args.texture} x {args.texture} texture for 'Model' ({len(model.data.polygons)} faces) from "
            f"{sum(p.solved for p in ep.photos)} photos: {bpy.path.abspath(image.filepath)} "
            f"({time.perf_counter() - t1:.1f} s)")
        if model.get("epipole_unseen_faces"):
            say(f"  {model['epipole_unseen_faces']} faces seen by no photo (neutral grey)")

        select_only([])
        before = set(bpy.data.objects)
        call(bpy.ops.epipole.delaunay_mesh, min_angle_deg=2.0)
        delaunay = next(o for o in bpy.data.objects if o not in before)
        move_to(delaunay, parts)
        say(f"Delaunay mesh '{delaunay.name}': {len(delaunay.data.polygons)} triangles (hidden collection)")

        camera, off = preview_camera(context.scene, ep, model)
        add_ground(context.scene, model)
        bpy.ops.wm.save_as_mainfile(filepath=blend)
        t1 = time.perf_counter()
        render_preview(context.scene, camera, preview, args.samples, args.resolution)
        say(f"rendered the preview from a new viewpoint ({off:.0f} degrees from the nearest photo) with Cycles "
            f"({time.perf_counter() - t1:.1f} s)")
        bpy.ops.wm.save_as_mainfile(filepath=blend)
        say(f"wrote {blend}")
        say(f"wrote {preview}")
        say(f"done in {time.perf_counter() - t0:.1f} s")
        return 0


if __name__ == "__main__":
    status = run(parse_args(sys.argv))
    if status:
        sys.exit(status)
