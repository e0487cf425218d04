"""Build Panorama against Cycles' own panoramic camera (issue 6, section 3, first bullet).

A room (cube of side 10 around the origin, seen from inside, an Emission shader of a smooth
noise colour plus a low-contrast checker on object coordinates, so lighting plays no part) is
rendered by Cycles from 8 perspective cameras at the origin (yaw 45 degrees apart, pitch up to
5 degrees, no roll, 200 x 150 px, focal 142.8 px). Marks are Blender's own projections
(``world_to_camera_view``) of random points on the walls seen by at least 2 photos, with
0.3 px noise. ``epipole.build_panorama`` (EQUIRECTANGULAR 512 x 256, then CYLINDRICAL 512
wide, fitted height) is compared with a Cycles render of the same room by a ``PANO`` camera at
the origin (``panorama_type`` ``EQUIRECTANGULAR`` / ``CENTRAL_CYLINDRICAL``, on the camera data
in 4.5 and 5.0), by PSNR over the pixels the stitched panorama covers.

Cylindrical conventions. Cycles' ``CENTRAL_CYLINDRICAL`` camera takes a longitude range
(``central_cylindrical_range_u_min/max``, radians, default -pi..pi, left to right) and a height
range (``central_cylindrical_range_v_min/max``, bottom to top, up positive) on a cylinder of
``central_cylindrical_radius`` 1; centre and frame as for the equirectangular camera. The
solver's cylindrical projection (notes 1.4.3, eq. 15) has ``a = (col + 0.5 - cx) / scale``,
``h = (row + 0.5 - cy) / scale`` (down positive), so ``u = [-cx, W - cx] / scale``,
``v = [-(H - cy), cy] / scale``. Checked: mirrored in u or v the match drops from 41 dB to 15 dB.

Thresholds. The ceiling (our renderer with the true cameras vs Cycles, measured 47.4-47.7 dB)
holds all the loss of resampling 8-bit 200 x 150 photos, Cycles' 16-sample antialiasing and the
8-bit output; the solved cameras may cost at most 1.5 dB more (measured 0.2-0.35 dB), with an
absolute floor of 25 dB. A one-pixel (0.7 degree) shift of the reference costs ~14 dB (33.6 dB)
and a mirrored mapping ~32 dB (15 dB): the test fails on any real mapping or rotation error.

Camera rotation of the reference. Cycles (``blender_camera_matrix`` in Cycles' Blender sync)
turns a panoramic camera so that a camera looking along world +X with +Z up (Euler XYZ
(90, 0, -90) degrees) renders exactly the environment-texture mapping that the operator's
image follows (``addon/panorama.py``: centre +X, +Y a quarter to the left, +Z the top row).
The operator's Blender world is the true world turned by ``T`` (the solve's gauge and level
frame); ``T`` is read from the placed photo cameras (``T_j = R_b_j^T R_true_j``, their chordal
mean), and the reference camera gets ``T^T M0``. The ceiling uses the true cameras in the true
world with ``M0`` itself, so it does not depend on the solve at all.
"""

import math

import numpy as np
import pytest
from epipole_helpers import addon_module

from solver.blender_camera import solver_rotation_from_blender
from solver.linalg import nearest_rotation

W, H = 200, 150
FOCAL = 100.0 / math.tan(math.radians(35.0))  # 70 degrees horizontal field of view
NAMES = [f"room_{c}.png" for c in "abcdefgh"]  # letters: a trailing number would open a sequence
PANO_W, PANO_H = 512, 256
SAMPLES = 16
# Euler XYZ of a camera looking along +X with +Z up: Cycles' panoramic camera then renders the
# environment-texture mapping (see module docstring)
M0_EULER = (math.pi / 2, 0.0, -math.pi / 2)


def room_material(bpy):
    mat = bpy.data.materials.new("room")
    if bpy.app.version < (5, 0, 0):  # 5.0 deprecates Material.use_nodes (always nodes)
        mat.use_nodes = True
    nt = mat.node_tree
    nt.nodes.clear()
    coord = nt.nodes.new("ShaderNodeTexCoord")
    noise = nt.nodes.new("ShaderNodeTexNoise")
    noise.inputs["Scale"].default_value = 0.35
    noise.inputs["Detail"].default_value = 1.0
    checker = nt.nodes.new("ShaderNodeTexChecker")
    checker.inputs["Scale"].default_value = 0.4
    checker.inputs["Color1"].default_value = (0.9, 0.9, 0.9, 1.0)
    checker.inputs["Color2"].default_value = (0.5, 0.5, 0.5, 1.0)
    mix = nt.nodes.new("ShaderNodeMixRGB")
    mix.blend_type = "MULTIPLY"
    mix.inputs["Fac"].default_value = 1.0
    emission = nt.nodes.new("ShaderNodeEmission")
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    nt.links.new(coord.outputs["Object"], noise.inputs["Vector"])
    nt.links.new(coord.outputs["Object"], checker.inputs["Vector"])
    nt.links.new(noise.outputs["Color"], mix.inputs["Color1"])
    nt.links.new(checker.outputs["Color"], mix.inputs["Color2"])
    nt.links.new(mix.outputs["Color"], emission.inputs["Color"])
    nt.links.new(emission.outputs["Emission"], out.inputs["Surface"])
    return mat


def build_room(bpy):
    scene = bpy.context.scene
    bpy.ops.mesh.primitive_cube_add(size=10.0, location=(0.0, 0.0, 0.0))
    cube = bpy.context.active_object
    cube.name = "room"
    cube.data.materials.append(room_material(bpy))
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = SAMPLES
    scene.cycles.use_denoising = False
    scene.cycles.pixel_filter_type = "BOX"
    scene.render.film_transparent = False
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure, scene.view_settings.gamma = 0.0, 1.0
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGB"
    scene.render.resolution_percentage = 100
    return cube


def true_cameras(bpy):
    """8 perspective cameras at the origin (Blender camera objects); yaw 45 degrees apart."""
    rng = np.random.default_rng(3)
    cams = []
    for j in range(len(NAMES)):
        data = bpy.data.cameras.new(f"true_{j}")
        data.sensor_fit = "HORIZONTAL"
        data.sensor_width = 36.0
        data.lens = FOCAL * 36.0 / W
        obj = bpy.data.objects.new(f"true_{j}", data)
        bpy.context.scene.collection.objects.link(obj)
        pitch = rng.uniform(-5.0, 5.0)
        yaw = 45.0 * j + rng.uniform(-2.0, 2.0)
        obj.rotation_euler = (math.radians(90.0 + pitch), 0.0, math.radians(yaw))
        cams.append(obj)
    bpy.context.view_layer.update()
    return cams


def render_to(bpy, camera, path, width, height):
    scene = bpy.context.scene
    scene.camera = camera
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)


def image_rgba(image):
    w, h = image.size
    buf = np.empty(w * h * image.channels, dtype=np.float32)
    image.pixels.foreach_get(buf)
    return buf.reshape(h, w, image.channels)[::-1]


def load_rgb(bpy, path):
    img = bpy.data.images.load(str(path), check_existing=False)
    rgb = image_rgba(img)[..., :3].copy()
    bpy.data.images.remove(img)
    return rgb


def marks_from_walls(bpy, cams, n_points=900, noise=0.3, margin=2.0):
    """Contract pixels of random wall points in every photo that sees them (>= 2 photos)."""
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    scene = bpy.context.scene
    scene.render.resolution_x, scene.render.resolution_y = W, H
    rng = np.random.default_rng(11)
    # random points on the cube's surface |x|_inf = 5, latitudes the photos can see
    pts = rng.uniform(-5.0, 5.0, (n_points, 3))
    axis = rng.integers(0, 2, n_points)  # the four walls only (x or y = +-5)
    pts[np.arange(n_points), axis] = 5.0 * rng.choice([-1.0, 1.0], n_points)
    pts[:, 2] *= 0.75
    out = []
    for q, p in enumerate(pts):
        seen = []
        for j, cam in enumerate(cams):
            u, v, depth = world_to_camera_view(scene, cam, Vector(p))
            x, y = u * W, (1.0 - v) * H
            if depth > 0 and margin < x < W - margin and margin < y < H - margin:
                seen.append((j, x, y))
        if len(seen) >= 2:
            out.extend((j, q, x + rng.normal(0, noise), y + rng.normal(0, noise)) for j, x, y in seen)
    return out


def psnr(a, b):
    return 10.0 * math.log10(1.0 / float(np.mean((a - b) ** 2)))


def pano_camera(bpy, matrix3, projection=None):
    """A Cycles panoramic camera at the origin with world-from-camera rotation ``matrix3``:
    equirectangular, or central cylindrical matching the solver's cylindrical ``projection``."""
    from mathutils import Matrix

    data = bpy.data.cameras.new("pano")
    data.type = "PANO"
    if projection is None:
        data.panorama_type = "EQUIRECTANGULAR"  # 4.0+: on the camera data, not data.cycles
    else:
        # Cycles' central cylindrical camera: longitude range (radians, left to right) and
        # height range on a cylinder of radius 1 (bottom to top, up positive); the solver's is
        # a = (col + 0.5 - cx) / scale and h = (row + 0.5 - cy) / scale, down positive.
        p = projection
        data.panorama_type = "CENTRAL_CYLINDRICAL"
        data.central_cylindrical_radius = 1.0
        data.central_cylindrical_range_u_min = (0.0 - p.cx) / p.scale
        data.central_cylindrical_range_u_max = (p.width - p.cx) / p.scale
        data.central_cylindrical_range_v_min = -(p.height - p.cy) / p.scale
        data.central_cylindrical_range_v_max = -(0.0 - p.cy) / p.scale
    obj = bpy.data.objects.new("pano", data)
    bpy.context.scene.collection.objects.link(obj)
    M = np.eye(4)
    M[:3, :3] = matrix3
    obj.matrix_world = Matrix(M.tolist())
    bpy.context.view_layer.update()
    return obj


def placed_projection(ep, pr_solver, pr_addon, width):
    """The cylindrical ``Projection`` the operator fitted, recomputed from the placed photo
    cameras: their solver rotations in Blender's world with ``frame = PAN_FROM_BLENDER`` give
    the same rays as the solver's world with ``level_frame`` (``R_b G F^T = R_b P^T``)."""
    from types import SimpleNamespace

    photos = [ep.photos[n] for n in NAMES]
    K = [np.array(p.K).reshape(3, 3) for p in photos]
    sol = SimpleNamespace(
        rotations=np.array([solver_rotation_from_blender(np.array(p.camera.matrix_world)[:3, :3]) for p in photos]),
        focals=np.array([k[0, 0] for k in K]), principal_points=np.array([k[:2, 2] for k in K]),
        k1=np.array([p.dist[0] for p in photos]), sizes=np.tile([W, H], (len(photos), 1)).astype(float))
    return pr_solver.fit_projection(sol, "cylindrical", width, frame=pr_addon.PAN_FROM_BLENDER)


def test_panoramas_match_cycles_panoramic_camera(fresh, tmp_path):
    from types import SimpleNamespace

    from mathutils import Euler

    import solver.panorama_render as prs

    bpy = fresh
    build_room(bpy)
    cams = true_cameras(bpy)
    photos_dir = tmp_path / "photos"
    photos_dir.mkdir()
    for cam, name in zip(cams, NAMES, strict=True):
        render_to(bpy, cam, photos_dir / name, W, H)
    marks = marks_from_walls(bpy, cams)
    assert bpy.ops.epipole.import_photos(directory=str(photos_dir), files=[{"name": n} for n in NAMES]) == {"FINISHED"}
    ep = bpy.context.scene.epipole
    bridge = addon_module("bridge")
    for j, q, x, y in marks:
        bridge.set_mark(ep.photos[NAMES[j]], f"p{q:04d}", float(x), float(y))
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "pano.blend"))
    pr = addon_module("panorama")
    photos_px = [addon_module("bridge").read_photo_pixels(ep.photos[n]) for n in NAMES]
    # true cameras as solver rotations (world -> camera) in the true Blender world
    R_true = np.array([solver_rotation_from_blender(np.array(c.matrix_world)[:3, :3]) for c in cams])
    truth = SimpleNamespace(rotations=R_true, focals=np.full(8, FOCAL),
                            principal_points=np.tile([W / 2, H / 2], (8, 1)), k1=np.zeros(8),
                            sizes=np.tile([W, H], (8, 1)).astype(float), photo_names=NAMES)
    M0 = np.array(Euler(M0_EULER, "XYZ").to_matrix())
    pano = ep.panorama
    results = {}
    for kind in ("EQUIRECTANGULAR", "CYLINDRICAL"):
        pano.projection, pano.width, pano.set_world, pano.exposure = kind, PANO_W, False, False
        pano.height = PANO_H if kind == "EQUIRECTANGULAR" else 0  # cylindrical: fitted height
        assert bpy.ops.epipole.build_panorama() == {"FINISHED"}
        assert pano.solved and not pano.parallax and pano.focal_px == pytest.approx(FOCAL, rel=0.01)
        got = image_rgba(pano.image)
        covered = got[..., 3] > 0.5
        if kind == "EQUIRECTANGULAR":
            projection = prs.equirectangular(PANO_W, PANO_H)
        else:
            projection = placed_projection(ep, prs, pr, PANO_W)
            # a full circle: the Cycles camera's longitude range is then symmetric, -pi..pi
            assert projection.cx == pytest.approx(PANO_W / 2)
            assert projection.scale == pytest.approx(PANO_W / (2 * np.pi))
        assert (projection.height, projection.width) == got.shape[:2]
        # pitches of +-5 degrees leave ragged top and bottom edges
        assert covered.mean() > (0.25 if kind == "EQUIRECTANGULAR" else 0.75)

        # T: the true world -> the operator's Blender world (solve gauge and level frame)
        T_j = [solver_rotation_from_blender(np.array(ep.photos[n].camera.matrix_world)[:3, :3]).T @ R_true[j]
               for j, n in enumerate(NAMES)]
        T = nearest_rotation(np.sum(T_j, axis=0))
        cyl = None if kind == "EQUIRECTANGULAR" else projection
        render_to(bpy, pano_camera(bpy, T.T @ M0, cyl), tmp_path / f"cycles_solved_{kind}.png",
                  projection.width, projection.height)
        ref_solved = load_rgb(bpy, tmp_path / f"cycles_solved_{kind}.png")
        # the ceiling: our renderer with the true cameras vs Cycles with M0 (no solve involved)
        render_to(bpy, pano_camera(bpy, M0, cyl), tmp_path / f"cycles_true_{kind}.png",
                  projection.width, projection.height)
        ref_true = load_rgb(bpy, tmp_path / f"cycles_true_{kind}.png")
        ours_true, cov_true = prs.render_panorama(photos_px, truth, projection, frame=pr.PAN_FROM_BLENDER)
        ours_true = np.round(np.clip(ours_true, 0, 1) * 255.0) / 255.0  # 8-bit like the saved PNG
        cov_true = cov_true > 0.5

        solved_psnr = psnr(got[..., :3][covered], ref_solved[covered])
        true_psnr = psnr(ours_true[cov_true], ref_true[cov_true])
        # sensitivity: the same comparison one panorama pixel (0.7 degree) off, and mirrored
        shifted_psnr = psnr(got[..., :3][covered], np.roll(ref_solved, 1, axis=1)[covered])
        mirrored_psnr = psnr(got[..., :3][covered], ref_solved[:, ::-1][covered])
        results[kind] = (solved_psnr, true_psnr)
        print(f"{kind} {projection.width} x {projection.height} vs Cycles PANO: solved {solved_psnr:.2f} dB, "
              f"true cameras {true_psnr:.2f} dB, 1 px off {shifted_psnr:.2f} dB, mirrored {mirrored_psnr:.2f} dB, "
              f"coverage {covered.mean():.3f}, cy {projection.cy:.2f}")
        assert true_psnr > 35.0, (kind, true_psnr)
        assert solved_psnr > 25.0 and solved_psnr > true_psnr - 1.5, (kind, solved_psnr, true_psnr)
        assert mirrored_psnr < solved_psnr - 10.0 and shifted_psnr < solved_psnr - 3.0, kind
