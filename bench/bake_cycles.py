"""The Cycles side of ``bench/bake.py``: two Cycles bakes of the same mesh and photos in Blender.

Needs ``bpy`` (``.venv/bpy45``; checked against the true texture by
``tests/addon/test_bake_cycles_peer.py``). Common to both: the mesh (vertices, triangles,
per-corner UVs) as one object; each photo as a float RGBA image (rows flipped: Blender stores
the bottom row first), linear colour space (no transform), sampled by an Image Texture node
with Linear interpolation and Clip extension; the photo's lens in math nodes (the same
Brown-Conrady distortion as ``Camera.pixels_from_normalized``, then ``K`` and the image's UV
``U = u / w``, ``V = 1 - v / h``: :func:`_image_uv`); CPU, 1 sample (the texel centre), margin
as ours (extend), ``threads`` fixed.

:func:`cycles_projection_bake`, the single projection bake:

* one emission material per photo; its camera is an Empty at the Blender pose of the solver
  camera (``blender_pose_from_camera``) and the material takes Texture Coordinate -> Object (the
  shading point in that Empty's frame: Blender camera axes x, -y, -z of the solver's);
* each face gets the material of one photo (``face_photo``: the benchmark passes the per-face
  choice of ``bake_texture(mode="best")``), and one ``bpy.ops.object.bake(type='EMIT')`` bakes
  the 2048^2 image on the mesh's UVs.
* What it does not do: no visibility test (a projection paints an occluder's colour on whatever
  is behind it), no per-texel view-angle / resolution / border weighting, no blending of
  several photos, no fallback for texels the chosen photo does not see (Clip black).

:func:`cycles_visibility_blend_bake`, the same job as ours (``bake_texture(mode="blend")``):
every photo a point light at its camera centre and a material that projects the photo,
visibility by Cycles' shadow rays, weights ``cos(theta) / d^2`` times ours' border feather, two
``DIFFUSE`` bakes per photo (colour times weight, and weight) summed and divided. Read its
docstring for the details and for what still differs from ours (the weights' resolution term; no
eroded-edge rule at occluding silhouettes).
"""

import contextlib
import ctypes
import os
import re
import sys
import tempfile
import time

import numpy as np

from solver.blender_camera import blender_matrix_world, blender_pose_from_camera
from solver.distortion import full_coefficients


def _reset_scene(threads):
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 1
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.use_denoising = False
    scene.render.threads_mode = "FIXED"
    scene.render.threads = threads
    return scene


class _Nodes:
    """Tiny expression builder over ShaderNodeMath: keeps the projection readable."""

    def __init__(self, tree):
        self.tree = tree

    def op(self, operation, a, b=None):
        node = self.tree.nodes.new("ShaderNodeMath")
        node.operation = operation
        for k, x in enumerate((a, b)):
            if x is None:
                continue
            if isinstance(x, (int, float)):
                node.inputs[k].default_value = float(x)
            else:
                self.tree.links.new(x, node.inputs[k])
        return node.outputs[0]

    def add(self, a, b):
        return self.op("ADD", a, b)

    def mul(self, a, b):
        return self.op("MULTIPLY", a, b)

    def div(self, a, b):
        return self.op("DIVIDE", a, b)


def _image_uv(n, x, y, cam, w, h):
    """Math-node outputs ``(U, V)``: the image UV of normalised camera coordinates ``(x, y)``
    (the solver frame) through ``cam``'s Brown-Conrady lens (``Camera.pixels_from_normalized``)
    and ``K``: ``U = u / w``, ``V = 1 - v / h`` (Blender images store the bottom row first)."""
    k1, k2, p1, p2, k3 = full_coefficients(cam.dist)
    if cam.dist:
        r2 = n.add(n.mul(x, x), n.mul(y, y))
        radial = n.add(1.0, n.mul(r2, n.add(k1, n.mul(r2, n.add(k2, n.mul(r2, k3))))))
        xy = n.mul(x, y)
        xd = n.add(n.add(n.mul(x, radial), n.mul(xy, 2.0 * p1)), n.mul(n.add(r2, n.mul(n.mul(x, x), 2.0)), p2))
        yd = n.add(n.add(n.mul(y, radial), n.mul(n.add(r2, n.mul(n.mul(y, y), 2.0)), p1)), n.mul(xy, 2.0 * p2))
    else:
        xd, yd = x, y
    K = cam.K
    u = n.add(n.add(n.mul(xd, K[0, 0] / w), n.mul(yd, K[0, 1] / w)), K[0, 2] / w)
    v = n.add(n.mul(yd, -K[1, 1] / h), 1.0 - K[1, 2] / h)  # V = 1 - (fy yd + cy) / h
    return u, v


def _photo_lookup(tree, u, v, image):
    """Image Texture node (Linear, Clip: black outside the photo) at ``(U, V)``: its colour output."""
    comb = tree.nodes.new("ShaderNodeCombineXYZ")
    tree.links.new(u, comb.inputs[0])
    tree.links.new(v, comb.inputs[1])
    tex = tree.nodes.new("ShaderNodeTexImage")
    tex.image = image
    tex.interpolation = "Linear"
    tex.extension = "CLIP"
    tree.links.new(comb.outputs[0], tex.inputs["Vector"])
    return tex.outputs["Color"]


def _bake_target_node(tree, target):
    """The bake target: an unconnected, active Image Texture node."""
    bake_node = tree.nodes.new("ShaderNodeTexImage")
    bake_node.image = target
    tree.nodes.active = bake_node
    bake_node.select = True


def _camera_uv(tree, n, cam, empty):
    """Math-node outputs ``(U, V, front)`` of the shading point seen by ``cam``: Texture
    Coordinate -> Object of ``empty`` (an Empty at the Blender pose of ``cam``: the shading point
    in Blender camera axes x, -y, -z of the solver's), through the lens and ``K``; ``front`` is
    1 in front of the camera, else 0."""
    coord = tree.nodes.new("ShaderNodeTexCoord")
    coord.object = empty
    sep = tree.nodes.new("ShaderNodeSeparateXYZ")
    tree.links.new(coord.outputs["Object"], sep.inputs[0])
    xb, yb, zb = sep.outputs[0], sep.outputs[1], sep.outputs[2]
    # solver camera frame (x, y, z) = Blender camera frame (x, -y, -z)
    u, v = _image_uv(n, n.div(xb, n.mul(zb, -1.0)), n.div(yb, zb), cam, cam.width, cam.height)
    return u, v, n.op("LESS_THAN", zb, 0.0)


def _empty_material(name):
    """A new node material with no nodes: ``(material, node tree, _Nodes of it)``."""
    import bpy

    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    tree = mat.node_tree
    tree.nodes.clear()
    return mat, tree, _Nodes(tree)


def _projection_material(name, cam, image, target, empty):
    """Emission material: colour of ``image`` at the projection of the shading point by ``cam``."""
    mat, tree, n = _empty_material(name)
    u, v, _ = _camera_uv(tree, n, cam, empty)
    emit = tree.nodes.new("ShaderNodeEmission")
    emit.inputs["Strength"].default_value = 1.0
    tree.links.new(_photo_lookup(tree, u, v, image), emit.inputs["Color"])
    out = tree.nodes.new("ShaderNodeOutputMaterial")
    tree.links.new(emit.outputs[0], out.inputs["Surface"])
    _bake_target_node(tree, target)
    return mat


def _weighted_photo_material(name, cam, image, target, empty, border_px=4.0):
    """Diffuse material whose colour is ``image`` projected by ``cam`` times the weight's
    border feather (with ``image=None``: the feather alone, for the weight-only bake).

    The feather is ours (``bake._weights``): 0 beyond half a pixel from the photo's border,
    behind the camera and on faces turned away from it, ramping to 1 over ``border_px``
    pixels. Both bakes of a photo use the same one (a Linear lookup alone would also colour
    half a pixel beyond the border, where the weight is 0).
    """
    mat, tree, n = _empty_material(name)
    u, v, front = _camera_uv(tree, n, cam, empty)
    w, h = cam.width, cam.height
    border = n.op("MINIMUM", n.op("MINIMUM", n.mul(u, w), n.add(w, n.mul(u, -w))),
                  n.op("MINIMUM", n.mul(v, h), n.add(h, n.mul(v, -h))))
    feather = n.mul(n.add(border, -0.5), 1.0 / border_px)
    feather.node.use_clamp = True
    feather = n.mul(feather, front)
    # 0 on faces turned away from the camera centre (Blender 5.0's bakes light them from behind)
    geometry = tree.nodes.new("ShaderNodeNewGeometry")
    to_camera = tree.nodes.new("ShaderNodeVectorMath")
    to_camera.operation = "SUBTRACT"
    to_camera.inputs[0].default_value = [float(c) for c in cam.center]
    tree.links.new(geometry.outputs["Position"], to_camera.inputs[1])
    facing = tree.nodes.new("ShaderNodeVectorMath")
    facing.operation = "DOT_PRODUCT"
    tree.links.new(to_camera.outputs["Vector"], facing.inputs[0])
    tree.links.new(geometry.outputs["Normal"], facing.inputs[1])
    feather = n.mul(feather, n.op("GREATER_THAN", facing.outputs["Value"], 0.0))
    diffuse = tree.nodes.new("ShaderNodeBsdfDiffuse")
    if image is not None:
        scale = tree.nodes.new("ShaderNodeVectorMath")
        scale.operation = "SCALE"
        tree.links.new(_photo_lookup(tree, u, v, image), scale.inputs[0])
        tree.links.new(feather, scale.inputs["Scale"])
        tree.links.new(scale.outputs["Vector"], diffuse.inputs["Color"])
    else:
        tree.links.new(feather, diffuse.inputs["Color"])
    out = tree.nodes.new("ShaderNodeOutputMaterial")
    tree.links.new(diffuse.outputs[0], out.inputs["Surface"])
    _bake_target_node(tree, target)
    return mat


def _point_light(name, location, strength):
    """A point light of radius 0: one exact shadow ray per texel, so one sample has no noise."""
    import bpy

    light = bpy.data.lights.new(name, "POINT")
    light.shadow_soft_size = 0.0
    light.use_soft_falloff = False
    light.energy = strength
    obj = bpy.data.objects.new(name, light)
    obj.location = [float(c) for c in location]
    obj.hide_render = True
    return obj


def _float_image(name, pixels_rgb):
    """A float RGBA Blender image from an ``(h, w, 3)`` top-row-first array (rows flipped)."""
    import bpy

    h, w = pixels_rgb.shape[:2]
    img = bpy.data.images.new(name, w, h, alpha=False, float_buffer=True)
    img.colorspace_settings.name = "Non-Color"
    rgba = np.ones((h, w, 4), dtype=np.float32)
    rgba[..., :3] = pixels_rgb[::-1]
    img.pixels.foreach_set(rgba.ravel())
    del rgba
    return img


def _camera_empty(scene, cam, name):
    """An Empty at the Blender pose of the solver camera ``cam`` (its Object coordinates are the
    Blender camera frame), linked to ``scene``."""
    import bpy
    from mathutils import Matrix

    empty = bpy.data.objects.new(name, None)
    loc, rot = blender_pose_from_camera(cam)
    empty.matrix_world = Matrix(blender_matrix_world(loc, rot).tolist())  # rows
    scene.collection.objects.link(empty)
    return empty


def _mesh_object(scene, vertices, faces, uvs):
    """The benchmark mesh as one selected, active object (per-corner UVs as given)."""
    import bpy

    mesh = bpy.data.meshes.new("bench_mesh")
    mesh.from_pydata(np.asarray(vertices).tolist(), [], np.asarray(faces).tolist())
    mesh.update()
    uv_layer = mesh.uv_layers.new(name="UVMap")
    # from_pydata keeps the face order and the corner order, so loop k is corner k % 3 of face k // 3
    uv_layer.data.foreach_set("uv", np.asarray(uvs, dtype=np.float32).ravel())
    obj = bpy.data.objects.new("bench_object", mesh)
    scene.collection.objects.link(obj)
    return obj


def _prepare_bake(scene, obj, margin):
    import bpy

    bpy.context.view_layer.update()
    for o in scene.objects:
        o.select_set(False)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    bake = scene.render.bake
    bake.margin = margin
    bake.margin_type = "EXTEND"
    bake.use_clear = True
    bake.target = "IMAGE_TEXTURES"


def _bake_call(margin, **kwargs):
    """One ``bpy.ops.object.bake`` call: ``(seconds, Cycles' stdout)``."""
    import bpy

    try:
        with _captured_stdout() as out:
            t0 = time.perf_counter()
            bpy.ops.object.bake(margin=margin, margin_type="EXTEND", use_clear=True, **kwargs)
            seconds = time.perf_counter() - t0
    except Exception:
        sys.stderr.write(out["text"])
        raise
    return seconds, out["text"]


def _peaks(log):
    # Blender's status lines: "Mem:<MB>M (Peak <MB>M)" of Blender's allocator (its copies of the
    # photos included), "Mem:<MB>M, Peak:<MB>M" of Cycles' device memory (images, BVH, buffers)
    blender_peak = max((float(m) for m in re.findall(r"\(Peak ([0-9.]+)M\)", log)), default=float("nan"))
    cycles_peak = max((float(m) for m in re.findall(r"Peak:([0-9.]+)M", log)), default=float("nan"))
    return {"blender_peak_mib": blender_peak, "cycles_peak_mib": cycles_peak}


def _read_image(image):
    """``(H, W, 3)`` float32, top row first, of a Blender float image."""
    W, H = image.size
    buf = np.empty(W * H * 4, dtype=np.float32)
    image.pixels.foreach_get(buf)
    return buf.reshape(H, W, 4)[::-1, :, :3].copy()


def cycles_projection_bake(vertices, faces, uvs, photos, size, face_photo, *, margin=4, threads=2, calls=2):
    """Bake ``size = (W, H)`` with Cycles, face ``f`` projected from photo ``face_photo[f]``.

    ``vertices (V, 3)``, ``faces (F, 3)``, ``uvs (F, 3, 2)``, ``photos`` ``[(Camera, (h, w, 3)
    float32)]``, ``face_photo (F,)`` photo index per face. Returns ``(texture (H, W, 3) float32
    top row first, info)`` with ``info`` the timings: ``setup`` (scene, images, materials: the
    counterpart of handing arrays to ours, not timed as the bake), ``bake`` (the fastest of
    ``calls`` identical ``bpy.ops.object.bake`` calls, each a full Cycles session: sync, image
    upload, BVH, kernels, margin; ``calls`` lists them all), ``readback``, and the peak memory
    Blender reports (``blender_peak_mib``: its allocator; ``cycles_peak_mib``: Cycles' device).
    """
    import bpy

    W, H = size
    t0 = time.perf_counter()
    scene = _reset_scene(threads)
    target = bpy.data.images.new("baked", W, H, alpha=False, float_buffer=True)
    target.colorspace_settings.name = "Non-Color"
    obj = _mesh_object(scene, vertices, faces, uvs)
    mesh = obj.data
    for j, (cam, pixels) in enumerate(photos):
        empty = _camera_empty(scene, cam, f"camera_{j}")
        image = _float_image(f"photo_{j}", pixels)
        mesh.materials.append(_projection_material(f"project_{j}", cam, image, target, empty))
    mesh.polygons.foreach_set("material_index", np.asarray(face_photo, dtype=np.int32))
    mesh.update()
    _prepare_bake(scene, obj, margin)
    setup = time.perf_counter() - t0
    seconds, log = [], ""
    for _ in range(calls):
        sec, text = _bake_call(margin, type="EMIT")
        seconds.append(sec)
        log += text
    t0 = time.perf_counter()
    texture = _read_image(target)
    readback = time.perf_counter() - t0
    return texture, {"setup": setup, "bake": min(seconds), "calls": seconds, "readback": readback, **_peaks(log)}


def cycles_visibility_blend_bake(vertices, faces, uvs, photos, size, *, margin=4, threads=2, strength=1000.0):
    """The same job as ``bake_texture(mode="blend")`` done with Cycles: visibility and weights.

    Cycles has no shader node that tests whether a surface point is visible from a point, but a
    light's shadow ray is exactly that test. So every photo gets a point light at its camera
    centre (:func:`_point_light`, radius 0: one exact shadow ray per texel, so one sample is
    noise-free), and the mesh a diffuse material whose colour is the photo projected through
    the camera times ours' border feather (:func:`_weighted_photo_material`, same lens and
    ``K`` as the photo). Baked with ``type='DIFFUSE'``, ``pass_filter={'DIRECT', 'COLOR'}``
    from that light alone it gives per texel ``A_j = c_j * w_j``, ``c_j`` the photo's colour and
    ``w_j = feather * visible * cos(theta) / d^2`` (view angle and distance; zero for faces
    turned away, behind the camera or outside the photo); the same bake with the feather alone
    as the colour gives ``B_j = w_j``. The texture is ``sum_j A_j / sum_j B_j`` where
    ``sum_j B_j > 0`` (black elsewhere): 2 bakes per photo, each a full Cycles session (sync,
    BVH, the one photo its material uses, kernels, margin). Ours weights by ``cos(theta)
    min(1, footprint) feather`` instead, which changes which photo dominates a texel but not
    what a texel's colour is made of; and ours treats texels next to an occluding silhouette as
    hidden (its eroded depth buffer), which Cycles' exact shadow rays do not.

    Returns ``(texture (H, W, 3) float32 top row first, info)``: ``bake`` is the whole job in
    seconds (every bake call, the read-backs and the NumPy sums: what it takes to get the
    texture), ``calls`` the bake calls, ``setup`` (scene, lights, images, materials; not timed
    as the bake) and the peak memory of :func:`cycles_projection_bake`.
    """
    import bpy

    W, H = size
    t0 = time.perf_counter()
    scene = _reset_scene(threads)
    world = bpy.data.worlds.new("black")
    world.color = (0.0, 0.0, 0.0)
    scene.world = world  # no light but the photo's
    # no Russian roulette on weak light samples (its default 0.01 skips shadow rays at random on
    # faces seen obliquely: unbiased, but noise at one sample)
    scene.cycles.light_sampling_threshold = 0.0
    target = bpy.data.images.new("baked", W, H, alpha=False, float_buffer=True)
    target.colorspace_settings.name = "Non-Color"
    obj = _mesh_object(scene, vertices, faces, uvs)
    per_photo = []
    for j, (cam, pixels) in enumerate(photos):
        empty = _camera_empty(scene, cam, f"camera_{j}")
        light = _point_light(f"light_{j}", cam.center, strength)
        scene.collection.objects.link(light)
        image = _float_image(f"photo_{j}", pixels)
        per_photo.append((light, _weighted_photo_material(f"colour_{j}", cam, image, target, empty),
                          _weighted_photo_material(f"weight_{j}", cam, None, target, empty)))
    obj.data.materials.append(per_photo[0][1])
    _prepare_bake(scene, obj, margin)
    setup = time.perf_counter() - t0
    acc = np.zeros((H, W, 3), dtype=np.float32)
    wsum = np.zeros((H, W), dtype=np.float32)
    seconds, log = [], ""
    t_job = time.perf_counter()
    for light, colour_mat, weight_mat in per_photo:
        light.hide_render = False
        for mat in (colour_mat, weight_mat):
            obj.data.materials[0] = mat
            sec, text = _bake_call(margin, type="DIFFUSE", pass_filter={"DIRECT", "COLOR"})
            seconds.append(sec)
            log += text
            baked = _read_image(target)
            if mat is colour_mat:
                acc += baked
            else:
                wsum += baked[..., 0]
        light.hide_render = True
    seen = wsum > 0
    texture = np.zeros((H, W, 3), dtype=np.float32)
    texture[seen] = acc[seen] / wsum[seen][:, None]
    job = time.perf_counter() - t_job
    return texture, {"setup": setup, "bake": job, "calls": seconds, **_peaks(log)}


@contextlib.contextmanager
def _captured_stdout():
    """Capture the process's stdout (file descriptor 1, where Cycles prints) into ``captured["text"]``."""
    sys.stdout.flush()
    saved = os.dup(1)
    captured = {"text": ""}
    with tempfile.TemporaryFile(mode="w+") as tmp:
        os.dup2(tmp.fileno(), 1)
        try:
            yield captured
        finally:
            sys.stdout.flush()
            ctypes.CDLL(None).fflush(None)  # C stdio buffers (Cycles' printf) go to the file too
            os.dup2(saved, 1)
            os.close(saved)
            tmp.seek(0)
            captured["text"] = tmp.read()
