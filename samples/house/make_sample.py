"""Make the house sample: 10 Cycles photos of the model in ``house_model.py`` and the marks.

    .venv/bpy45/bin/python samples/house/make_sample.py            # everything (renders ~1 min)
    .venv/bpy45/bin/python samples/house/make_sample.py --no-render  # marks and truth only

Writes, next to this file:

* ``textures/*.png``: the procedural textures (deterministic, see ``house_model.py``);
* ``photos/*.jpg``: 6 photos of camera group ``wide`` (960 x 640, 24 mm lens on a 36 mm
  sensor: fx = 640 px) and 4 of group ``tele`` (800 x 800, 50 mm: fx = 1111.1 px), rendered
  with Cycles on the CPU (emission-only materials, 16 samples, no denoiser), JPEG quality 90;
* ``project.json``: the contract's project: both groups ``pinhole`` with no focal prior, every
  named point projected into every photo that sees it (in the frame, on a face seen less
  obliquely than 78 degrees, and not occluded: a ``scene.ray_cast`` from the camera centre
  towards the point), plus Gaussian noise (sigma 0.3 px per coordinate); as an artist would,
  only points seen by two photos or more are marked, and about 10 % of the marks are dropped at
  random (never leaving a point with fewer than 2); constraints as an
  artist would set them: the house's footprint is the floor, its front wall the X axis, its
  front-left corner the origin and its width 6 m -- the solve then lands in the model's frame;
* ``faces.json``: the planar faces an artist would build (walls, gables, roof slopes, chimney,
  crate and low-wall sides and tops) by their corner points, with their textures and true UVs
  (``samples/demo.py`` builds one planar face per entry);
* ``truth.json``: the true cameras (``K``, ``R``, ``t`` in the contract's convention, read back
  from the Blender cameras through ``solver.blender_camera.camera_from_blender``, so the
  conventions cannot drift), image sizes, true points, the noise and what was dropped.

Everything is seeded: running it again writes the same files (renders included: Cycles' seed
is fixed).
"""

import argparse
import json
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REPO_ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path[:0] = [HERE, REPO_ROOT]

import bpy  # noqa: E402
import house_model  # noqa: E402

from solver.blender_camera import blender_pose_from_camera, blender_matrix_world, camera_from_blender  # noqa: E402
from solver.synthetic import look_at  # noqa: E402

SEED = 5
NOISE_PX = 0.3
DROP_FRACTION = 0.1
SENSOR_MM = 36.0
SAMPLES = 16

GROUPS = {
    "wide": {"lens": 24.0, "width": 960, "height": 640},
    "tele": {"lens": 50.0, "width": 800, "height": 800},
}

# (photo, group, azimuth deg (0 = in front of the house, +90 = its right side), distance m,
# camera height m, aim point). Azimuths walk around the house so neighbours overlap.
HOUSE_CENTRE = np.array([house_model.WIDTH / 2, house_model.DEPTH / 2, 1.8])
SHOTS = (
    ("wide_01.jpg", "wide", -35.0, 9.5, 1.7, (1.6, 0.6, 1.4)),
    ("wide_02.jpg", "wide", 5.0, 9.0, 3.2, (3.2, 0.5, 1.6)),
    ("wide_03.jpg", "wide", 45.0, 10.0, 1.6, (3.8, 1.0, 1.6)),
    ("wide_04.jpg", "wide", 118.0, 9.0, 4.5, (3.8, 2.0, 2.0)),
    ("wide_05.jpg", "wide", 200.0, 9.5, 2.2, (2.8, 2.5, 2.0)),
    ("wide_06.jpg", "wide", 250.0, 9.5, 5.0, (1.5, 2.0, 1.8)),
    ("tele_01.jpg", "tele", -60.0, 15.0, 5.5, (2.0, 1.2, 1.8)),
    ("tele_02.jpg", "tele", 22.0, 15.5, 2.0, (3.4, 1.8, 2.2)),
    ("tele_03.jpg", "tele", 100.0, 14.5, 4.5, (4.0, 2.0, 2.3)),
    ("tele_04.jpg", "tele", 175.0, 16.0, 6.0, (3.0, 2.4, 2.0)),
)


def reset_scene():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


def add_camera(scene, name, group, azimuth_deg, distance, height, aim):
    """A Blender camera at ``distance`` (horizontal, from the house centre) and ``height``,
    looking at ``aim``; pose from the solver's look-at through the contract's conversion."""
    a = np.radians(azimuth_deg)
    centre = HOUSE_CENTRE[:2] + distance * np.array([np.sin(a), -np.cos(a)])
    centre = np.array([centre[0], centre[1], height])
    R = look_at(centre, aim)
    location, rotation = blender_pose_from_camera((R, -R @ centre))
    data = bpy.data.cameras.new(name)
    data.lens = GROUPS[group]["lens"]
    data.sensor_width = SENSOR_MM
    data.sensor_fit = "AUTO"
    data.shift_x = data.shift_y = 0.0
    data.clip_start, data.clip_end = 0.1, 200.0
    obj = bpy.data.objects.new(name, data)
    scene.collection.objects.link(obj)
    obj.matrix_world = blender_matrix_world(location, rotation).T.tolist()  # mathutils is row-major
    return obj


def solver_camera(obj, group):
    """The contract camera of a Blender camera object, rendered at the group's size."""
    d, g = obj.data, GROUPS[group]
    return camera_from_blender(
        np.array(obj.matrix_world), d.lens, d.sensor_width, d.sensor_height, d.sensor_fit,
        d.shift_x, d.shift_y, g["width"], g["height"],
    )


def visible_mask(scene, camera, names, X, margin_px=1.0, eps_m=0.01, max_incidence_deg=78.0):
    """``(N,) bool``: in front of the camera, inside the frame (``margin_px`` from the border),
    on at least one face seen less obliquely than ``max_incidence_deg`` from its normal (an
    artist does not mark a window on a wall seen edge-on), and not occluded (nothing hit
    between the centre and ``eps_m`` short of the point)."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    xy = camera.project(X)
    depth = camera.to_camera(X)[:, 2]
    size = np.array([camera.width, camera.height])
    inside = (depth > 0) & np.all((xy >= margin_px) & (xy <= size - margin_px), axis=1)
    C = camera.center
    on_faces = house_model.faces_of_points(names)
    to_camera = (C - X) / np.linalg.norm(C - X, axis=1, keepdims=True)
    best_cos = np.array([max((f["normal"] @ v for f in on_faces[n]), default=-1.0)
                         for n, v in zip(names, to_camera, strict=True)])
    inside &= best_cos >= np.cos(np.radians(max_incidence_deg))
    out = np.zeros(len(X), bool)
    for i in np.flatnonzero(inside):  # one ray per point: bpy has no batched ray cast
        ray = X[i] - C
        dist = np.linalg.norm(ray)
        hit = scene.ray_cast(depsgraph, tuple(C), tuple(ray / dist), distance=float(dist - eps_m))[0]
        out[i] = not hit
    return out


def strip_jpeg_comments(path):
    """Remove the JPEG comment (COM) segments Blender fills with render statistics (render
    and sync times change on every run), so a re-run writes byte-identical photos."""
    with open(path, "rb") as fh:
        data = fh.read()
    out, pos = [data[:2]], 2
    while pos + 4 <= len(data) and data[pos] == 0xFF and data[pos + 1] != 0xDA:  # up to start of scan
        end = pos + 2 + int.from_bytes(data[pos + 2 : pos + 4], "big")
        if data[pos + 1] != 0xFE:
            out.append(data[pos:end])
        pos = end
    out.append(data[pos:])
    with open(path, "wb") as fh:
        fh.write(b"".join(out))


def render(scene, obj, group, path, samples=SAMPLES, percentage=100):
    g = GROUPS[group]
    scene.camera = obj
    scene.render.resolution_x, scene.render.resolution_y = g["width"], g["height"]
    house_model.apply_render_settings(scene, samples=samples)
    scene.render.resolution_percentage = percentage
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
    strip_jpeg_comments(path)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--no-render", action="store_true", help="write marks and truth, no photos")
    parser.add_argument("--preview", metavar="DIR", help="render small previews into DIR instead of photos/")
    parser.add_argument("--only", nargs="*", help="render only these photos")
    args = parser.parse_args(argv)

    scene = reset_scene()
    house_model.write_textures()
    house_model.build_scene(scene)
    points = house_model.named_points()
    names = list(points)
    X = np.array([points[n] for n in names])

    rng = np.random.default_rng(SEED)
    cams = {}
    for photo, group, az, dist, height, aim in SHOTS:
        obj = add_camera(scene, photo.removesuffix(".jpg"), group, az, dist, height, aim)
        bpy.context.view_layer.update()  # blender-notes: matrix_world is stale until then
        cams[photo] = (obj, group, solver_camera(obj, group))
    photos = list(cams)
    seen = np.array([visible_mask(scene, cams[p][2], names, X) for p in photos])  # (M, N)
    noisy = np.array([cams[p][2].project(X) for p in photos]) + rng.normal(0.0, NOISE_PX, (len(photos), len(X), 2))
    # Drop ~10 % of the marks at random, but an artist marks a point on two photos or not at
    # all: points seen by one photo are left out, and no drop leaves a point with fewer than 2.
    drop = seen & (rng.random(seen.shape) < DROP_FRACTION)
    too_few = (seen & ~drop).sum(axis=0) < 2
    drop[:, too_few] = False
    marked = seen & ~drop & (seen.sum(axis=0) >= 2)
    marks = [{"photo": photos[i], "point": names[j], "x": round(float(noisy[i, j, 0]), 3),
              "y": round(float(noisy[i, j, 1]), 3)} for i, j in zip(*np.nonzero(marked), strict=True)]
    dropped = [{"photo": photos[i], "point": names[j]} for i, j in zip(*np.nonzero(drop), strict=True)]
    for i, photo in enumerate(photos):
        print(f"{photo}: {int(seen[i].sum())} points visible, {int(marked[i].sum())} marked")
    print("points seen by one photo only (not marked):", [names[j] for j in np.flatnonzero(seen.sum(axis=0) == 1)])
    print("points seen by no photo:", [names[j] for j in np.flatnonzero(seen.sum(axis=0) == 0)])

    project = {
        "format": "epipole-project",
        "version": 1,
        "cameras": {g: {"model": "pinhole", "focal_px": None, "fixed": []} for g in GROUPS},
        "photos": [{"name": p, "path": f"photos/{p}", "width": c.width, "height": c.height, "camera": g}
                   for p, (_, g, c) in cams.items()],
        # A point no photo sees is not one an artist would have created.
        "points": [{"name": n} for n in names if n in {m["point"] for m in marks}],
        "marks": marks,
        "constraints": [
            {"type": "floor", "points": ["wall_front_bl", "wall_front_br", "wall_back_bl"]},
            {"type": "axis", "points": ["wall_front_bl", "wall_front_br"], "axis": "x"},
            {"type": "origin", "points": ["wall_front_bl"]},
            {"type": "distance", "points": ["wall_front_bl", "wall_front_br"], "value": house_model.WIDTH},
        ],
    }
    truth = {
        "format": "epipole-sample-truth",
        "version": 1,
        "description": "samples/house: true cameras (contract convention: x_cam = R X + t, pixels from the "
                       "top-left corner, y down) and true points (metres, world Z up)",
        "noise_px": NOISE_PX,
        "drop_fraction": DROP_FRACTION,
        "cameras": {g: {"lens_mm": v["lens"], "sensor_mm": SENSOR_MM,
                        "focal_px": v["lens"] * max(v["width"], v["height"]) / SENSOR_MM} for g, v in GROUPS.items()},
        "photos": {p: {"camera": g, "width": c.width, "height": c.height, "K": c.K.tolist(), "R": c.R.tolist(),
                       "t": c.t.tolist(), "center": c.center.tolist()} for p, (_, g, c) in cams.items()},
        "points": {n: list(points[n]) for n in names},
        "dropped_marks": dropped,
    }
    faces = {
        "description": "samples/house: the planar faces of the model (corners counter-clockwise seen from "
                       "outside; uv = Blender UVs of the texture in textures/, origin bottom-left, v up; "
                       "uv_from_xyz: 2 x 4 affine map of the face's plane); the ground is not listed",
        "faces": [{"name": f["name"], "part": f["part"], "points": f["points"], "texture": f["texture"],
                   "xyz": f["xyz"].tolist(), "uv": f["uv"].tolist(), "uv_from_xyz": f["uv_from_xyz"].tolist(),
                   "normal": f["normal"].tolist()}
                  for f in house_model.faces() if f["part"] != "ground"],
    }
    for name, doc in (("project.json", project), ("truth.json", truth), ("faces.json", faces)):
        with open(os.path.join(HERE, name), "w", encoding="utf-8") as fh:
            json.dump(doc, fh, indent=1)
            fh.write("\n")
    print(f"wrote {len(marks)} marks of {len(names)} points on {len(cams)} photos ({len(dropped)} dropped)")

    if args.no_render:
        return
    folder = args.preview or os.path.join(HERE, "photos")
    os.makedirs(folder, exist_ok=True)
    for photo, (obj, group, _) in cams.items():
        if args.only and photo not in args.only:
            continue
        if args.preview:
            render(scene, obj, group, os.path.join(folder, photo), samples=4, percentage=50)
        else:
            render(scene, obj, group, os.path.join(folder, photo))


if __name__ == "__main__":
    main()
