"""Surfaces and textures (notes chapter 3): Delaunay meshes, planar faces, texture bakes.

Operators (all ``execute()`` paths, one undo step each; everything is computed before the
scene is touched, so an error, reported naming the photo or point, leaves the scene as it was):

* ``epipole.delaunay_mesh``: the marks of one photo (default: the photo marking most of the
  selected solved points; selection = selected point empties, else all solved points) are
  triangulated in the image (``solver.mesh.delaunay_mesh``, 3.1.1), lifted to the solved
  points, and made a mesh in the Epipole collection with UVs projected from that photo
  (``solver.mesh.projected_uvs``) and the photo as its texture. Edges the artist lists, or draws
  on the active Epipole mesh as loose edges, are kept (``delaunay_2d_cdt``).
* ``epipole.planar_face``: 3+ selected solved points -> least-squares plane, one polygon
  (``planar_polygon``, 3.3) facing the photos that mark it, UVs in the plane frame and a
  rectified texture from the photo that marks most of the corners and sees the plane most
  frontally (``rectify_plane_texture``, eq. 158-165).
* ``epipole.join_faces``: the selected Epipole faces and meshes (their vertices named by point)
  become one mesh over the solved points, corners shared by name, so planar faces meet exactly
  and the model can be baked as a whole (the sources are hidden).
* ``epipole.place_on_plane`` ("extend", 3.3): a point marked in the photos and known to lie on the
  plane of the selected solved points is placed where its rays meet that plane
  (``solver.mesh.place_on_plane``), e.g. a window corner seen in one photo only.
* ``epipole.bake_texture``: the active mesh (any), baked from every solved photo
  (``solver.bake.bake_texture``, 3.2); a mesh without UVs is unwrapped with
  ``polygon_atlas_uvs``, one chart per face at one texel density (reported). The image is saved
  as PNG beside the .blend, or packed when the
  file is unsaved.

Image rows: solver textures and photos are top row first (row 0 = v 1); Blender's
``image.pixels`` is bottom row first, RGBA: rows are flipped on every read and write.
"""

import os

import bpy
import numpy as np
from bpy.props import EnumProperty, IntProperty, StringProperty

from .errors import EpipoleError
from .jobs import ModalJobOperator, WorkerJob, run_in_place

MAX_TEXTURE = 8192
# Tiles baked on this many threads (NumPy releases the GIL in its loops; the result does not
# depend on it); each holds ~130 MiB of tile temporaries at tile 512.
BAKE_WORKERS = max(1, min(4, (os.cpu_count() or 1)))


def _solver():
    from .. import solver
    from ..solver import bake, mesh  # noqa: F401 -- makes solver.bake and solver.mesh attributes

    return solver


# --------------------------------------------------------------------------- helpers


def photo_camera(photo):
    from .overlays import photo_camera as _photo_camera

    return _photo_camera(photo)


def write_image(name, texture, context):
    """A new Blender image from ``texture (H, W, 3|4)`` (top row first); saved as PNG beside
    the .blend when it is saved, else packed. Returns ``(image, where)``."""
    H, W = texture.shape[:2]
    rgba = np.ones((H, W, 4), dtype=np.float32)
    rgba[:, :, : min(3, texture.shape[2])] = texture[:, :, :3]
    img = bpy.data.images.new(name, W, H, alpha=False)
    img.pixels.foreach_set(np.ascontiguousarray(rgba[::-1]).ravel())
    if bpy.data.filepath:
        path = os.path.join(os.path.dirname(bpy.data.filepath), bpy.path.clean_name(img.name) + ".png")
        img.filepath_raw = path
        img.file_format = "PNG"
        img.save()
        where = path
    else:
        img.pack()
        where = "packed into the .blend (save the file to write a PNG beside it)"
    return img, where


def image_material(name, image, emission=False):
    """A material: Image Texture -> Principled BSDF base colour (or Emission)."""
    mat = bpy.data.materials.new(name)
    if bpy.app.version < (5, 0, 0):  # 5.0 materials always have nodes (use_nodes is deprecated)
        mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    tex = nodes.new("ShaderNodeTexImage")
    tex.image = image
    tex.location = (-400, 300)
    bsdf = next((n for n in nodes if n.type == "BSDF_PRINCIPLED"), None)
    if emission or bsdf is None:
        out = next(n for n in nodes if n.type == "OUTPUT_MATERIAL")
        em = nodes.new("ShaderNodeEmission")
        links.new(tex.outputs["Color"], em.inputs["Color"])
        links.new(em.outputs["Emission"], out.inputs["Surface"])
    else:
        links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    return mat


def _set_uvs(mesh, uvs, name="UVMap"):
    """Per-corner UVs ``(L, 2)`` in loop order."""
    layer = mesh.uv_layers.get(name) or mesh.uv_layers.new(name=name)
    layer.data.foreach_set("uv", np.asarray(uvs, dtype=np.float32).ravel())
    return layer


def new_mesh_object(context, name, vertices, faces, uvs=None):
    """A mesh object in the Epipole collection; ``uvs`` per corner ``(F, k, 2)`` (face order)."""
    from . import photos as photos_module

    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([tuple(map(float, v)) for v in vertices], [], [tuple(map(int, f)) for f in faces])
    mesh.update()
    if uvs is not None:
        _set_uvs(mesh, np.concatenate([np.asarray(u, dtype=np.float64).reshape(-1, 2) for u in uvs]))
    obj = bpy.data.objects.new(name, mesh)
    photos_module.epipole_collection(context.scene).objects.link(obj)
    return obj


def name_vertices(obj, names):
    """Vertex ``i`` of ``obj`` is point ``names[i]``: one vertex group per point (weight 1), which
    is how ``epipole.join_faces`` finds the shared corners."""
    for i, n in enumerate(names):
        obj.vertex_groups.new(name=n).add([i], 1.0, "REPLACE")


def vertex_point_names(obj):
    """The point name of each vertex of ``obj`` (see :func:`name_vertices`), None where a vertex
    belongs to no group."""
    groups = {g.index: g.name for g in obj.vertex_groups}
    return [next((groups[g.group] for g in v.groups if g.group in groups), None) for v in obj.data.vertices]


def selected_points(context):
    """Solved points: those whose empty is selected, else all solved points."""
    ep = context.scene.epipole
    solved = [p for p in ep.points if p.solved]
    chosen = [p for p in solved if p.empty is not None and p.empty.name in bpy.data.objects
              and p.empty.select_get()]
    return chosen or solved


def best_marking_photo(context, points):
    """The solved photo marking most of ``points`` (first in the list on a tie), or None."""
    from . import bridge

    names = {p.name for p in points}
    best, best_n = None, 0
    for photo in context.scene.epipole.photos:
        if photo_camera(photo) is None:
            continue
        n = sum(1 for m in bridge.photo_marks(photo) if m[0] in names)
        if n > best_n:
            best, best_n = photo, n
    return best




# --------------------------------------------------------------------------- Delaunay mesh


def constrained_delaunay(xy, edges, names, photo_name):
    """Faces ``(F, 3)`` of the constrained Delaunay triangulation of the marks ``xy (N, 2)`` with the
    artist's ``edges (E, 2)`` (``mathutils.geometry.delaunay_2d_cdt``, the true CDT, rather than the
    solver's edge flips). Crossing edges would need a vertex no mark has: refused, naming them."""
    from mathutils import Vector
    from mathutils.geometry import delaunay_2d_cdt

    # Pixel y points down; the CDT's orientation does not matter, delaunay_mesh re-orients faces.
    verts = [Vector((float(x), float(y))) for x, y in xy]
    out_verts, _, out_faces, orig_verts, orig_edges, _ = delaunay_2d_cdt(
        verts, [tuple(map(int, e)) for e in edges], [], 0, 1e-9 * float(np.ptp(xy) or 1.0), True)
    vertex_of = []
    for i, originals in enumerate(orig_verts):
        if not originals:
            crossing = [f"{names[a]}-{names[b]}" for k, (a, b) in enumerate(edges)
                        if any(k in oe for oe in orig_edges if oe)]
            raise EpipoleError(f"photo {photo_name!r}: the edges {', '.join(crossing[:4])} cross in the photo at "
                               f"pixel ({out_verts[i].x:.1f}, {out_verts[i].y:.1f}); a mesh edge cannot cross "
                               "another: remove one of them")
        vertex_of.append(min(originals))
    faces = [[vertex_of[v] for v in f] for f in out_faces]
    tris = [(f[0], f[k], f[k + 1]) for f in faces for k in range(1, len(f) - 1)]
    return np.array(tris, dtype=np.int64).reshape(-1, 3)


def build_delaunay(context, photo_name="", edges=(), min_angle_deg=1.0, max_edge_ratio=0.0):
    """``(photo, vertices (N, 3), faces (F, 3), uvs (F, 3, 2), names, info)``; no scene change."""
    from . import bridge

    solver = _solver()
    ep = context.scene.epipole
    points = selected_points(context)
    if not points:
        raise EpipoleError("no solved points: solve the cameras first")
    if photo_name:
        photo = ep.photos.get(photo_name)
        if photo is None:
            raise EpipoleError(f"photo {photo_name!r} is not in the project")
    else:
        photo = best_marking_photo(context, points)
        if photo is None:
            raise EpipoleError("no solved photo marks the selected points")
    cam = photo_camera(photo)
    if cam is None:
        raise EpipoleError(f"photo {photo.name!r} is not solved (or not a perspective photo)")
    xyz = {p.name: tuple(p.xyz) for p in points}
    marks = [(n, x, y) for n, x, y in bridge.photo_marks(photo) if n in xyz]
    if len(marks) < 3:
        raise EpipoleError(f"photo {photo.name!r} marks {len(marks)} of the selected solved points; need 3")
    names = [m[0] for m in marks]
    xy = np.array([m[1:] for m in marks], dtype=np.float64)
    X = np.array([xyz[n] for n in names], dtype=np.float64)
    index = {n: i for i, n in enumerate(names)}
    constrained, cdt_faces = None, None
    if edges:
        missing = [n for e in edges for n in e if n not in index]
        if missing:
            raise EpipoleError(f"point {missing[0]!r} of an edge is not marked in photo {photo.name!r}")
        constrained = np.array([(index[a], index[b]) for a, b in edges], dtype=np.int64)
        cdt_faces = constrained_delaunay(xy, constrained, names, photo.name)
    try:
        faces, info = solver.mesh.delaunay_mesh(xy, X, camera=cam, min_angle_deg=min_angle_deg,
                                                max_edge_ratio=max_edge_ratio or None,
                                                constrained_edges=constrained, faces=cdt_faces)
        if len(faces) == 0:
            raise EpipoleError(f"photo {photo.name!r}: every triangle was degenerate")
        uvs = solver.mesh.projected_uvs(cam, X, faces)
    except solver.SolverError as exc:
        raise EpipoleError(f"photo {photo.name!r}: {exc}") from exc
    return photo, X, faces, uvs, names, info


def drawn_edges(obj):
    """Point-name pairs of the loose edges (in no face) of an Epipole mesh: the edges an artist drew
    on a Delaunay mesh in Edit Mode (two vertices selected, F) to keep in the next one."""
    if obj is None or obj.type != "MESH" or not obj.vertex_groups:
        return []
    if obj.mode == "EDIT":
        obj.update_from_editmode()
    names = vertex_point_names(obj)
    pairs = (tuple(e.vertices) for e in obj.data.edges if e.is_loose)
    return [(names[a], names[b]) for a, b in pairs if names[a] and names[b]]


def _parse_edges(text):
    """``"a-b, c-d"`` -> ``[("a", "b"), ("c", "d")]``."""
    out = []
    for item in (s.strip() for s in text.split(",")):
        if not item:
            continue
        a, sep, b = item.partition("-")
        if not sep or not a.strip() or not b.strip():
            raise EpipoleError(f"edge {item!r}: write edges as point-point, separated by commas")
        out.append((a.strip(), b.strip()))
    return out


class EPIPOLE_OT_delaunay_mesh(bpy.types.Operator):
    """Mesh the selected solved points by a Delaunay triangulation of their marks in one photo"""

    bl_idname = "epipole.delaunay_mesh"
    bl_label = "Delaunay Mesh"
    bl_options = {"REGISTER", "UNDO"}

    photo: StringProperty(name="Photo", description="Photo whose marks are triangulated (empty = the one "
                          "marking most of the selected points)")
    edges: StringProperty(name="Edges", description="Edges to keep, as point-point pairs separated by commas")
    use_drawn_edges: bpy.props.BoolProperty(
        name="Keep drawn edges", default=True,
        description="Also keep the loose edges drawn on the active Epipole mesh (Edit Mode: two vertices, F)")
    min_angle_deg: bpy.props.FloatProperty(name="Min angle", default=1.0, min=0.0, max=30.0,
                                           description="Drop triangles whose smallest 3D angle is below this")
    max_edge_ratio: bpy.props.FloatProperty(
        name="Max edge ratio", default=0.0, min=0.0, max=100.0,
        description="Drop triangles whose longest 3D edge is this many times their neighbours' (0 = keep all)")

    def execute(self, context):
        try:
            edges = _parse_edges(self.edges)
            drawn = drawn_edges(context.active_object) if self.use_drawn_edges else []
            edges += [e for e in drawn if e not in edges and e[::-1] not in edges]
            photo, X, faces, uvs, names, info = build_delaunay(
                context, self.photo, edges, self.min_angle_deg, self.max_edge_ratio)
            image = bpy.data.images.load(bpy.path.abspath(photo.filepath), check_existing=True) \
                if os.path.isfile(bpy.path.abspath(photo.filepath)) else None
        except EpipoleError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        obj = new_mesh_object(context, f"Epipole Mesh {photo.name}", X, faces, uvs)
        name_vertices(obj, names)
        if image is not None:
            obj.data.materials.append(image_material(f"Epipole {photo.name}", image))
        dropped = sum(len(info[k]) for k in ("dropped_degenerate", "dropped_long", "dropped_backfacing"))
        self.report({"INFO"}, f"mesh from photo {photo.name!r}: {len(X)} vertices, {len(faces)} triangles"
                    + (f", {dropped} dropped" if dropped else "")
                    + (f", {len(edges)} edges kept" if edges else ""))
        return {"FINISHED"}


# --------------------------------------------------------------------------- planar face


def _in_view(cam, X):
    """True if ``X (3,)`` is in front of ``cam`` and projects inside its photo."""
    depth = (cam.R @ X + cam.t)[2]
    if depth <= 0:
        return False
    x, y = cam.project(X[None])[0]
    return 0 <= x < cam.width and 0 <= y < cam.height


def build_planar_face(context, texture_size=512):
    """``(vertices, polygon, uvs (k, 2), texture (H, W, 3), photo, names)``; no scene change."""
    from . import bridge

    solver = _solver()
    ep = context.scene.epipole
    points = selected_points(context)
    if len(points) < 3:
        raise EpipoleError(f"a planar face needs 3 or more solved points, {len(points)} selected")
    names = [p.name for p in points]
    X = np.array([tuple(p.xyz) for p in points], dtype=np.float64)
    # Only photos that mark the face's corners see its front side (a photo from behind the wall
    # would rectify whatever hides it): those marking the most corners, then the most frontal.
    wanted = set(names)
    cams = [(ph, photo_camera(ph), sum(1 for m in bridge.photo_marks(ph) if m[0] in wanted)) for ph in ep.photos]
    cams = [(ph, c, n) for ph, c, n in cams if c is not None]
    if not cams:
        raise EpipoleError("no solved photo: solve the cameras first")
    most = max(n for _, _, n in cams)
    if most > 0:
        cams = [(ph, c) for ph, c, n in cams if n == most]
    else:  # corners marked nowhere (typed-in points): photos with the face's centre in view
        cams = [(ph, c) for ph, c, _ in cams if _in_view(c, X.mean(axis=0))]
        if not cams:
            raise EpipoleError(f"no solved photo sees the face of points {', '.join(names[:6])}")
    try:
        normal, _, _ = solver.mesh.fit_plane(X)
        centroid = X.mean(axis=0)

        def frontality(cam):  # cosine between the plane normal and the ray to the camera
            ray = cam.center - centroid
            return abs(normal @ ray) / np.linalg.norm(ray)

        photo, cam = max(cams, key=lambda pc: frontality(pc[1]))
        vertices, polygon, frame = solver.mesh.planar_polygon(X, camera=cam)
        ab = frame.to_plane(vertices)
        a0, b0 = ab.min(axis=0)
        a1, b1 = ab.max(axis=0)
        span = max(a1 - a0, b1 - b0)
        W = max(8, int(round(texture_size * (a1 - a0) / span)))
        H = max(8, int(round(texture_size * (b1 - b0) / span)))
        pixels = bridge.read_photo_pixels(photo)
        texture = solver.mesh.rectify_plane_texture(pixels, cam, frame, (a0, b0, a1, b1), (W, H))
    except solver.SolverError as exc:
        raise EpipoleError(f"planar face of points {', '.join(names[:6])}: {exc}") from exc
    uvs = np.stack([(ab[:, 0] - a0) / (a1 - a0), (ab[:, 1] - b0) / (b1 - b0)], axis=1)
    return vertices, polygon, uvs, texture, photo, names


class EPIPOLE_OT_planar_face(bpy.types.Operator):
    """One planar polygon through 3 or more selected solved points, textured from the best photo"""

    bl_idname = "epipole.planar_face"
    bl_label = "Planar Face"
    bl_options = {"REGISTER", "UNDO"}

    size: IntProperty(name="Texture size", default=512, min=16, max=MAX_TEXTURE)
    name: StringProperty(name="Name", description="Name of the face's object and texture "
                         "(empty: 'Epipole Plane')")

    def execute(self, context):
        try:
            vertices, polygon, uvs, texture, photo, names = build_planar_face(context, self.size)
        except EpipoleError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        name = self.name.strip() or "Epipole Plane"
        # only the polygon's corners: selected points inside the hull would be loose vertices
        obj = new_mesh_object(context, name, vertices[polygon], [range(len(polygon))], [uvs[polygon]])
        name_vertices(obj, [names[i] for i in polygon])
        image, where = write_image(f"{name} {photo.name}", texture, context)
        obj.data.materials.append(image_material(image.name, image))
        self.report({"INFO"}, f"planar face of {len(polygon)} corners, texture from photo {photo.name!r} ({where})")
        return {"FINISHED"}


# --------------------------------------------------------------------------- join


def plan_join_faces(context, objects):
    """``(names, polygons, skipped)`` of one mesh over the solved points from Epipole meshes
    (planar faces, Delaunay meshes: vertices named by point, :func:`name_vertices`). A corner is
    shared by name, so the faces meet exactly; a polygon repeated (same corners) is kept once.
    Raises :class:`EpipoleError`; changes nothing."""
    ep = context.scene.epipole
    meshes = [o for o in objects if o.type == "MESH"]
    if not meshes:
        raise EpipoleError("select the Epipole faces or meshes to join")
    names, index, polygons, seen, skipped = [], {}, [], set(), []
    for obj in meshes:
        vnames = vertex_point_names(obj)
        if not obj.vertex_groups or any(n is None for n in vnames):
            skipped.append(obj.name)
            continue
        for poly in obj.data.polygons:
            corner_names = [vnames[i] for i in poly.vertices]
            unsolved = [n for n in corner_names if ep.points.get(n) is None or not ep.points[n].solved]
            if unsolved:
                raise EpipoleError(f"mesh {obj.name!r}: point {unsolved[0]!r} is not solved; solve again or "
                                   "leave that mesh out")
            key = frozenset(corner_names)
            if key in seen:
                continue
            seen.add(key)
            for n in corner_names:
                if n not in index:
                    index[n] = len(names)
                    names.append(n)
            polygons.append([index[n] for n in corner_names])
    if not polygons:
        raise EpipoleError("none of the selected meshes has corners named by points (make them with Planar Face or "
                           "Delaunay Mesh)")
    return names, polygons, skipped


class EPIPOLE_OT_join_faces(bpy.types.Operator):
    """Join the selected Epipole faces and meshes into one mesh over the solved points (corners shared)"""

    bl_idname = "epipole.join_faces"
    bl_label = "Join Faces"
    bl_options = {"REGISTER", "UNDO"}

    name: StringProperty(name="Name", default="Epipole Model")
    hide_sources: bpy.props.BoolProperty(name="Hide the joined meshes", default=True)

    def execute(self, context):
        sources = list(context.selected_objects)
        try:
            names, polygons, skipped = plan_join_faces(context, sources)
        except EpipoleError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        ep = context.scene.epipole
        obj = new_mesh_object(context, self.name.strip() or "Epipole Model",
                              [tuple(ep.points[n].xyz) for n in names], polygons)
        name_vertices(obj, names)
        if self.hide_sources:
            for src in sources:
                if src.type == "MESH" and src.name not in skipped:
                    src.hide_set(True)
                    src.hide_render = True
        for src in context.selected_objects:
            src.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        if skipped:
            self.report({"WARNING"}, f"left out (vertices not named by points): {', '.join(skipped[:6])}")
        self.report({"INFO"}, f"{obj.name!r}: {len(polygons)} faces over {len(names)} solved points; bake its "
                    "texture with Bake Texture from Photos")
        return {"FINISHED"}


# --------------------------------------------------------------------------- extend


def _names(text):
    return [n.strip() for n in text.split(",") if n.strip()]


def plan_place_on_plane(context, targets, plane_names=()):
    """``({point name: xyz}, plane point names, photo count per point)`` for "extend" (3.3): each
    target point, marked in solved photos, goes where its rays meet the least-squares plane of the
    plane points (``solver.mesh.place_on_plane``). No scene change."""
    from . import bridge

    solver = _solver()
    ep = context.scene.epipole
    if not targets:
        raise EpipoleError("name the point to place (or make it the active point)")
    for name in targets:
        if ep.points.get(name) is None:
            raise EpipoleError(f"point {name!r} is not in the project")
    if plane_names:
        plane = [ep.points.get(n) for n in plane_names]
        missing = [n for n, p in zip(plane_names, plane, strict=True) if p is None or not p.solved]
        if missing:
            raise EpipoleError(f"plane point {missing[0]!r} is not a solved point")
    else:
        plane = [p for p in selected_points(context) if p.name not in targets]
    if len(plane) < 3:
        raise EpipoleError(f"the plane needs 3 or more solved points (select their empties), got {len(plane)}")
    X = np.array([tuple(p.xyz) for p in plane], dtype=np.float64)
    names = [p.name for p in plane]
    try:
        normal, d, _ = solver.mesh.fit_plane(X)
    except solver.SolverError as exc:
        raise EpipoleError(f"plane of {', '.join(names[:6])}: {exc}") from exc
    solved_photos = [(ph, photo_camera(ph)) for ph in ep.photos]
    solved_photos = [(ph, cam) for ph, cam in solved_photos if cam is not None]
    placed, counts = {}, {}
    for name in targets:
        cams, marks = [], []
        for ph, cam in solved_photos:
            for n, x, y in bridge.photo_marks(ph):
                if n == name:
                    cams.append(cam)
                    marks.append((x, y))
        if not cams:
            raise EpipoleError(f"point {name!r} is marked in no solved photo: mark it in one, then place it")
        try:
            placed[name] = solver.mesh.place_on_plane(cams, np.array(marks), (normal, d))
        except solver.SolverError as exc:
            raise EpipoleError(f"point {name!r}: {exc}") from exc
        counts[name] = len(cams)
    return placed, names, counts


class EPIPOLE_OT_place_on_plane(bpy.types.Operator):
    """Place a point marked in the photos on the plane of the selected solved points ("extend")"""

    bl_idname = "epipole.place_on_plane"
    bl_label = "Place on Plane"
    bl_options = {"REGISTER", "UNDO"}

    point: StringProperty(name="Point", description="Point(s) to place, separated by commas "
                          "(empty = the active point)")
    plane: StringProperty(name="Plane points", description="Solved points spanning the plane, separated by "
                          "commas (empty = the selected point empties)")

    def execute(self, context):
        from . import bridge

        ep = context.scene.epipole
        targets = _names(self.point) or ([ep.active_point] if ep.active_point else [])
        try:
            placed, plane, counts = plan_place_on_plane(context, targets, _names(self.plane))
        except EpipoleError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        for name, xyz in placed.items():
            bridge.place_point(context.scene, ep.points[name], tuple(float(v) for v in xyz))
        context.view_layer.update()
        self.report({"INFO"}, ", ".join(f"{n!r} placed from {counts[n]} photo(s)" for n in placed)
                    + f" on the plane of {', '.join(plane[:6])}" + ("..." if len(plane) > 6 else ""))
        return {"FINISHED"}


# --------------------------------------------------------------------------- bake


def mesh_arrays(obj, loop_uvs=None):
    """``(vertices (V, 3) world, triangles (T, 3), uvs (T, 3, 2) or None, polygon_of (T,))``;
    UVs from ``loop_uvs (L, 2)`` if given, else from the active UV layer."""
    mesh = obj.data
    mesh.calc_loop_triangles()
    V = np.empty(len(mesh.vertices) * 3, dtype=np.float64)
    mesh.vertices.foreach_get("co", V)
    V = V.reshape(-1, 3)
    M = np.array(obj.matrix_world, dtype=np.float64)
    V = V @ M[:3, :3].T + M[:3, 3]
    T = len(mesh.loop_triangles)
    tri = np.empty(T * 3, dtype=np.int64)
    mesh.loop_triangles.foreach_get("vertices", tri)
    loops = np.empty(T * 3, dtype=np.int64)
    mesh.loop_triangles.foreach_get("loops", loops)
    poly = np.empty(T, dtype=np.int64)
    mesh.loop_triangles.foreach_get("polygon_index", poly)
    uvs = None
    layer = mesh.uv_layers.active
    if loop_uvs is None and layer is not None:
        loop_uvs = np.empty(len(mesh.loops) * 2, dtype=np.float64)
        layer.data.foreach_get("uv", loop_uvs)
    if loop_uvs is not None:
        uvs = np.asarray(loop_uvs, dtype=np.float64).reshape(-1, 2)[loops].reshape(T, 3, 2)
    return V, tri.reshape(T, 3), uvs, poly


def polygon_atlas_plan(obj, size, margin_texels):
    """For a mesh without UVs: per-loop UVs ``(L, 2)`` of a one-chart-per-polygon atlas at one
    texel density (``solver.mesh.polygon_atlas_uvs``, world-space sizes); the mesh is not changed
    (:func:`apply_unwrap` writes the layer once the bake has succeeded)."""
    solver = _solver()
    mesh = obj.data
    V = np.empty(len(mesh.vertices) * 3, dtype=np.float64)
    mesh.vertices.foreach_get("co", V)
    M = np.array(obj.matrix_world, dtype=np.float64)
    V = V.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3]
    polys = [tuple(p.vertices) for p in mesh.polygons]
    charts = solver.mesh.polygon_atlas_uvs(V, polys, margin_texels=margin_texels, size=size)
    loop_uvs = np.empty((len(mesh.loops), 2), dtype=np.float64)
    for p, uv in zip(mesh.polygons, charts, strict=True):
        loop_uvs[p.loop_start:p.loop_start + p.loop_total] = uv
    return loop_uvs


def apply_unwrap(obj, loop_uvs):
    _set_uvs(obj.data, loop_uvs)


def plan_bake(context, obj, size, padding):
    """Everything the bake needs, gathered on the main thread: ``dict`` of the mesh arrays (an
    unwrap when the mesh has no UVs) and the solved photos' cameras and pixels. Raises
    :class:`EpipoleError`; changes nothing."""
    from . import bridge

    solver = _solver()
    if obj is None or obj.type != "MESH" or len(obj.data.polygons) == 0:
        raise EpipoleError("select a mesh object with faces to bake")
    photos = []
    for ph in context.scene.epipole.photos:
        cam = photo_camera(ph)
        if cam is None:
            continue
        pixels = bridge.read_photo_pixels(ph)
        if pixels.shape[:2] != (ph.height, ph.width):
            raise EpipoleError(f"photo {ph.name!r}: its file is {pixels.shape[1]} x {pixels.shape[0]}, "
                               f"the project expects {ph.width} x {ph.height}")
        photos.append((cam, pixels))
    if not photos:
        raise EpipoleError("no solved photo: solve the cameras first")
    unwrap = None
    if obj.data.uv_layers.active is None:
        try:
            unwrap = polygon_atlas_plan(obj, size, padding + 2)
        except solver.SolverError as exc:
            raise EpipoleError(f"mesh {obj.name!r} could not be unwrapped: {exc}") from exc
    V, tri, uvs, poly = mesh_arrays(obj, unwrap)
    return dict(object_name=obj.name, V=V, tri=tri, uvs=uvs, poly=poly, unwrap=unwrap, photos=photos,
                size=size, padding=padding)


def compute_bake(plan, mode, progress=None, cancel=None):
    """``(texture, coverage, report)`` of ``solver.bake.bake_texture``: NumPy only, safe in a
    worker thread (raises ``SolverError``, ``Cancelled``)."""
    solver = _solver()
    try:
        return solver.bake.bake_texture(plan["V"], plan["tri"], plan["uvs"], plan["photos"],
                                        (plan["size"], plan["size"]), mode=mode, padding=plan["padding"],
                                        tile=512, workers=BAKE_WORKERS, progress=progress, cancel=cancel)
    except solver.Cancelled:
        raise
    except solver.SolverError as exc:
        raise type(exc)(f"mesh {plan['object_name']!r}: {exc}") from exc


def apply_bake(op, context, plan, output):
    """Write the image, the material and (for a mesh that had none) the UVs; report."""
    obj = bpy.data.objects.get(plan["object_name"])
    if obj is None or obj.type != "MESH":
        op.report({"ERROR"}, f"mesh {plan['object_name']!r} was removed during the bake; nothing changed")
        return {"CANCELLED"}
    texture, _, report = output
    size = plan["size"]
    if plan["unwrap"] is not None:
        apply_unwrap(obj, plan["unwrap"])
        obj["epipole_unwrapped"] = True
        op.report({"WARNING"}, f"mesh {obj.name!r} had no UVs: unwrapped automatically (one chart per face)")
    image, where = write_image(f"{obj.name} baked", texture, context)
    mat = image_material(f"{obj.name} baked", image)
    obj.data.materials.clear()
    obj.data.materials.append(mat)
    poly = plan["poly"]
    unseen = np.unique(poly[np.asarray(report["unseen_faces"], dtype=np.int64).ravel()]) \
        if len(report["unseen_faces"]) else np.empty(0, np.int64)
    obj["epipole_unseen_faces"] = len(unseen)
    if len(unseen):
        op.report({"WARNING"}, f"{len(unseen)} faces of {obj.name!r} are seen by no photo "
                  f"(left neutral grey): {unseen[:10].tolist()}")
    op.report({"INFO"}, f"baked {size} x {size} from {len(plan['photos'])} photos, "
              f"{report['texels_covered']} texels covered; image {where}")
    return {"FINISHED"}


class EPIPOLE_OT_bake_texture(ModalJobOperator, bpy.types.Operator):
    """Bake an image texture for the active mesh from all solved photos (Esc cancels)"""

    bl_idname = "epipole.bake_texture"
    bl_label = "Bake Texture from Photos"
    bl_options = {"REGISTER", "UNDO"}
    job_verb = "baking"

    size: IntProperty(name="Size", default=1024, min=16, max=MAX_TEXTURE)
    mode: EnumProperty(name="Mode", items=[("blend", "Blend", "Weighted mean over the photos"),
                                          ("best", "Best photo", "Per face, the photo seeing it best")],
                       default="blend")
    padding: IntProperty(name="Padding", default=4, min=0, max=64)

    def _plan(self, context):
        try:
            return plan_bake(context, context.active_object, self.size, self.padding)
        except EpipoleError as exc:
            self.report({"ERROR"}, str(exc))
            return None

    def execute(self, context):
        plan = self._plan(context)
        if plan is None:
            return {"CANCELLED"}
        output = run_in_place(self, context, "bake", lambda progress: compute_bake(plan, self.mode, progress))
        return {"CANCELLED"} if output is None else apply_bake(self, context, plan, output)

    # ---- modal path (UI only): the bake runs in a worker thread, Esc cancels

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        plan = self._plan(context)
        if plan is None:
            return {"CANCELLED"}
        self._plan_data = plan
        mode = self.mode
        return self.run_modal(context, WorkerJob(lambda progress, cancel: compute_bake(plan, mode, progress, cancel),
                                                 name="epipole-bake"))

    def job_finished(self, context, job):
        return job.failed(self, "bake") or apply_bake(self, context, self._plan_data, job.result)


# --------------------------------------------------------------------------- register

classes = (EPIPOLE_OT_delaunay_mesh, EPIPOLE_OT_planar_face, EPIPOLE_OT_join_faces, EPIPOLE_OT_place_on_plane,
           EPIPOLE_OT_bake_texture)

register, unregister = bpy.utils.register_classes_factory(classes)
