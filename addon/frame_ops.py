"""Frame and scale of a solve: origin, axis, floor, known distance, control points.

Each operator writes ``scene.epipole.constraints`` (or a point's known xyz) so that
``bridge.project_from_scene`` emits them in the formats of docs/reconstruct.md::

    {"type": "origin",   "points": [a]}
    {"type": "axis",     "points": [a, b], "axis": "x" | "y" | "z"}
    {"type": "floor",    "points": [a, b, c]}
    {"type": "distance", "points": [a, b], "value": d}
    points[j]["xyz"] = [x, y, z]              (control point)

The solver uses only the first origin, axis and floor constraint, so setting one replaces the
earlier one of that type; a distance replaces an earlier distance between the same two points
and is added otherwise (several are fitted in least squares). They are stored in the .blend
and every later solve reads them again ("re-solving keeps them"). They take effect at the
next solve (they are solve inputs, not a transform of the current result).
"""

import bpy
from bpy.props import EnumProperty, FloatProperty, StringProperty

from .errors import EpipoleError
from .properties import AXIS_ITEMS


def _known_points(scene):
    from . import bridge

    return set(bridge.point_mark_counts(scene))


def _check_points(scene, names):
    """Raise :class:`EpipoleError` unless the names are distinct, non-empty, known points."""
    names = [n.strip() for n in names]
    if any(not n for n in names):
        raise EpipoleError(f"give {len(names)} point name{'s' if len(names) > 1 else ''}")
    if len(set(names)) != len(names):
        raise EpipoleError(f"the points must be different, got {', '.join(map(repr, names))}")
    known = _known_points(scene)
    unknown = [n for n in names if n not in known]
    if unknown:
        raise EpipoleError(f"point {unknown[0]!r} is not in the Epipole project; mark it or check its name")
    return names


def set_constraint(scene, kind, names, value=None, axis=None):
    """Add or replace a constraint (module docstring); returns it."""
    names = _check_points(scene, names)
    cons = scene.epipole.constraints
    for i in reversed(range(len(cons))):
        c = cons[i]
        same_pair = {c.point_a, c.point_b} == set(names)
        if c.type == kind and (kind != "distance" or same_pair):
            cons.remove(i)
    item = cons.add()
    item.type = kind
    padded = names + ["", "", ""]
    item.point_a, item.point_b, item.point_c = padded[:3]
    item.name = f"{kind}: {' '.join(names)}"
    if value is not None:
        item.value = value
    if axis is not None:
        item.axis = axis
    return item


def selected_location(context):
    """World location of the active vertex (edit mode) or of the active object; raises
    :class:`EpipoleError` when there is neither."""
    obj = context.active_object
    if obj is None:
        raise EpipoleError("select an empty or a mesh vertex whose position is known")
    if obj.type == "MESH" and obj.mode == "EDIT":
        import bmesh

        bm = bmesh.from_edit_mesh(obj.data)
        active = bm.select_history.active
        if not isinstance(active, bmesh.types.BMVert):
            selected = [v for v in bm.verts if v.select]
            if len(selected) != 1:
                raise EpipoleError(f"mesh {obj.name!r}: make one vertex active (click it) to use its position")
            active = selected[0]
        return obj.matrix_world @ active.co
    return obj.matrix_world.translation.copy()


def set_control_point(scene, name, xyz):
    """Give point ``name`` known world coordinates ``xyz``."""
    (name,) = _check_points(scene, [name])
    ep = scene.epipole
    point = ep.points.get(name)
    if point is None:
        point = ep.points.add()
        point.name = name
    point.use_control = True
    point.control = tuple(xyz)
    return point


class _PointsOperator:
    bl_options = {"REGISTER", "UNDO"}

    def invoke(self, context, event):
        # From the panel: ask for the point names, the active point filled in.
        active = context.scene.epipole.active_point
        for prop in ("point", "point_a"):
            if hasattr(self, prop) and not getattr(self, prop) and active:
                setattr(self, prop, active)
        return context.window_manager.invoke_props_dialog(self)

    def run(self, context):
        raise NotImplementedError

    def execute(self, context):
        try:
            self.run(context)
        except EpipoleError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, "frame set: it takes effect at the next solve")
        return {"FINISHED"}


class EPIPOLE_OT_set_origin(_PointsOperator, bpy.types.Operator):
    """This point becomes the world origin (at the next solve)"""

    bl_idname = "epipole.set_origin"
    bl_label = "Set Origin"
    point: StringProperty(name="Point")

    def run(self, context):
        set_constraint(context.scene, "origin", [self.point])


class EPIPOLE_OT_set_axis(_PointsOperator, bpy.types.Operator):
    """The direction from the first point to the second becomes a world axis (at the next solve)"""

    bl_idname = "epipole.set_axis"
    bl_label = "Set Axis"
    point_a: StringProperty(name="From")
    point_b: StringProperty(name="To")
    axis: EnumProperty(name="Axis", items=AXIS_ITEMS, default="X")

    def run(self, context):
        set_constraint(context.scene, "axis", [self.point_a, self.point_b], axis=self.axis)


class EPIPOLE_OT_set_floor(_PointsOperator, bpy.types.Operator):
    """The plane through three points becomes the floor, z = 0 (at the next solve)"""

    bl_idname = "epipole.set_floor"
    bl_label = "Set Floor"
    point_a: StringProperty(name="Point A")
    point_b: StringProperty(name="Point B")
    point_c: StringProperty(name="Point C")

    def run(self, context):
        set_constraint(context.scene, "floor", [self.point_a, self.point_b, self.point_c])


class EPIPOLE_OT_set_distance(_PointsOperator, bpy.types.Operator):
    """A known distance between two points sets the scale (at the next solve)"""

    bl_idname = "epipole.set_distance"
    bl_label = "Set Distance"
    point_a: StringProperty(name="Point A")
    point_b: StringProperty(name="Point B")
    value: FloatProperty(name="Distance", default=1.0, min=1e-9, subtype="DISTANCE")

    def run(self, context):
        set_constraint(context.scene, "distance", [self.point_a, self.point_b], value=self.value)


class EPIPOLE_OT_set_control_point(_PointsOperator, bpy.types.Operator):
    """The point's world position is known: take it from the active object or the active vertex"""

    bl_idname = "epipole.set_control_point"
    bl_label = "Set Known Position"
    point: StringProperty(name="Point")

    def run(self, context):
        set_control_point(context.scene, self.point, selected_location(context))


class EPIPOLE_OT_clear_frame(bpy.types.Operator):
    """Remove all frame constraints (known positions stay)"""

    bl_idname = "epipole.clear_frame"
    bl_label = "Clear Frame Constraints"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        context.scene.epipole.constraints.clear()
        return {"FINISHED"}


classes = (EPIPOLE_OT_set_origin, EPIPOLE_OT_set_axis, EPIPOLE_OT_set_floor, EPIPOLE_OT_set_distance,
           EPIPOLE_OT_set_control_point, EPIPOLE_OT_clear_frame)

register, unregister = bpy.utils.register_classes_factory(classes)
