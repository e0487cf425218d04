"""The Epipole project stored in the .blend: ``scene.epipole`` (:class:`EPIPOLE_PG_project`).

What the artist made lives in Blender's own data where Blender has it -- a photo is a movie
clip, a mark is a tracking marker on frame :data:`MARK_FRAME` of that clip, a point is the set
of tracks with one name across the clips -- and everything else here: photos (which clip and
camera object, intrinsics group, orthographic flag), intrinsics groups, known coordinates of
points, constraints, overlay settings and the last solve's results. All of it persists in the
.blend and takes part in undo.
"""

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

# The clip frame holding a photo's marks (one photo per clip; see photos.py).
MARK_FRAME = 1

CAMERA_MODEL_ITEMS = [
    ("pinhole", "Pinhole", "No lens distortion"),
    ("pinhole-radial", "Pinhole + radial", "Radial distortion k1, k2"),
    ("pinhole-brown", "Pinhole + Brown", "Radial and tangential distortion"),
    ("orthographic", "Orthographic", "Parallel projection"),
]
CONSTRAINT_ITEMS = [
    ("distance", "Distance", "Known distance between two points"),
    ("origin", "Origin", "A point at the world origin"),
    ("axis", "Axis", "Two points along a world axis"),
    ("floor", "Floor", "Three points on the floor plane"),
]
AXIS_ITEMS = [("X", "X", ""), ("Y", "Y", ""), ("Z", "Z", "")]


class EPIPOLE_PG_group(bpy.types.PropertyGroup):
    """Intrinsics shared by photos from one camera body and focal length (``name`` is the key)."""

    focal_px: FloatProperty(name="Focal (px)", description="Focal length in pixels; 0 = unknown", min=0.0)
    model: EnumProperty(name="Model", items=CAMERA_MODEL_ITEMS, default="pinhole-radial")
    fix_focal: BoolProperty(name="Fixed focal", description="Keep the focal length during the solve")
    fix_principal_point: BoolProperty(name="Fixed principal point", default=True)
    fix_distortion: BoolProperty(name="Fixed distortion")
    sensor_width_mm: FloatProperty(name="Sensor (mm)", description="Sensor size along the photo's longer side",
                                   default=36.0, min=1.0)
    focal_mm: FloatProperty(name="Lens (mm)", description="Lens focal length (EXIF or guess)", min=0.0)
    focal_source: StringProperty(name="Focal from", description="Where the lens came from (EXIF or a guess)")
    make: StringProperty(name="Make")
    camera_model: StringProperty(name="Camera model")
    # Last solve
    solved: BoolProperty()
    K: FloatVectorProperty(size=9, default=(0.0,) * 9)
    dist: FloatVectorProperty(size=5, default=(0.0,) * 5, description="k1, k2, p1, p2, k3")


class EPIPOLE_PG_photo(bpy.types.PropertyGroup):
    """One photo (``name`` is unique in the project)."""

    filepath: StringProperty(name="File", subtype="FILE_PATH")
    width: IntProperty(name="Width", min=0)
    height: IntProperty(name="Height", min=0)
    group: StringProperty(name="Intrinsics group")
    orthographic: BoolProperty(name="Orthographic", description="A parallel projection (drawing, far telephoto)")
    clip: PointerProperty(type=bpy.types.MovieClip, name="Clip")
    camera: PointerProperty(type=bpy.types.Object, name="Camera")
    exif_orientation: IntProperty(name="EXIF orientation", default=1, min=0, max=8)
    # Pixel aspect of the photo's camera (non-square pixels; set by a solve)
    pixel_aspect_x: FloatProperty(default=1.0, min=1.0)
    pixel_aspect_y: FloatProperty(default=1.0, min=1.0)
    # Last solve
    solved: BoolProperty()
    rms: FloatProperty(name="RMS (px)", default=-1.0)
    K: FloatVectorProperty(size=9, default=(0.0,) * 9)
    dist: FloatVectorProperty(size=5, default=(0.0,) * 5)
    # Panorama (addon/panorama.py): member of the rotating set (none marked = all photos)
    in_panorama: BoolProperty(name="In panorama", description="This photo belongs to the rotating set of "
                              "Build Panorama (if no photo is marked, all photos are used)")


class EPIPOLE_PG_point(bpy.types.PropertyGroup):
    """A named point: known coordinates (control point) and the last solve's result."""

    use_control: BoolProperty(name="Known position", description="The point's world coordinates are known")
    control: FloatVectorProperty(name="Known xyz", size=3, subtype="XYZ")
    solved: BoolProperty()
    xyz: FloatVectorProperty(size=3, subtype="XYZ")
    rms: FloatProperty(default=-1.0)
    angle_deg: FloatProperty(default=-1.0)
    empty: PointerProperty(type=bpy.types.Object)


class EPIPOLE_PG_constraint(bpy.types.PropertyGroup):
    type: EnumProperty(name="Type", items=CONSTRAINT_ITEMS, default="distance")
    point_a: StringProperty(name="Point A")
    point_b: StringProperty(name="Point B")
    point_c: StringProperty(name="Point C")
    value: FloatProperty(name="Value", default=1.0)
    axis: EnumProperty(name="Axis", items=AXIS_ITEMS, default="X")


class EPIPOLE_PG_mark_result(bpy.types.PropertyGroup):
    """Residual of one mark after the last solve (``name`` is ``photo/point``)."""

    photo: StringProperty()
    point: StringProperty()
    residual: FloatVectorProperty(size=2)
    has_residual: BoolProperty()
    outlier: BoolProperty()


class EPIPOLE_PG_warning(bpy.types.PropertyGroup):
    """A warning of the last solve (``name`` is the text)."""


class EPIPOLE_PG_settings(bpy.types.PropertyGroup):
    show_overlays: BoolProperty(name="Overlays", default=True, description="Draw Epipole overlays in the Clip Editor")
    show_epipolar_lines: BoolProperty(name="Epipolar lines", default=True)
    show_residuals: BoolProperty(name="Residuals", default=True)
    residual_scale: FloatProperty(name="Residual scale", default=10.0, min=0.1,
                                  description="Residual vectors are drawn this many times longer")
    point_display: EnumProperty(
        name="Points as", default="EMPTIES",
        items=[("EMPTIES", "Empties", "One empty per point, named after it"),
               ("POINT_CLOUD", "Point cloud", "One mesh object, a vertex per point (vertex groups and a "
                "'point_name' attribute name them)")],
        description="How a solve shows the solved points")
    worst_marks_shown: IntProperty(name="Worst marks", default=5, min=0, max=50,
                                   description="How many of the worst marks the panel lists")


PANORAMA_PROJECTION_ITEMS = [
    ("EQUIRECTANGULAR", "Equirectangular", "Full 360 x 180 degree sphere (usable as a World background)"),
    ("CYLINDRICAL", "Cylindrical", "Cylinder around the vertical axis, fitted to the photos (notes 1.4.3)"),
    ("PLANAR", "Planar", "The extended image plane (notes 1.4.1; sets narrower than ~120 degrees)"),
]


class EPIPOLE_PG_panorama(bpy.types.PropertyGroup):
    """Settings and last result of Build Panorama (addon/panorama.py)."""

    projection: EnumProperty(name="Projection", items=PANORAMA_PROJECTION_ITEMS, default="EQUIRECTANGULAR")
    width: IntProperty(name="Width", default=4096, min=16, max=65536, description="Panorama width in pixels")
    height: IntProperty(name="Height", default=0, min=0, max=65536,
                        description="Panorama height in pixels; 0 = automatic (width / 2 for equirectangular, "
                        "fitted to the photos otherwise)")
    blend: EnumProperty(name="Blend", default="FEATHER",
                        items=[("FEATHER", "Feather", "Weights fall off towards each photo's border"),
                               ("AVERAGE", "Average", "Equal weights where photos overlap")])
    exposure: BoolProperty(name="Exposure compensation", default=True,
                           description="Solve one gain per photo so that overlaps agree")
    set_world: BoolProperty(name="Set as World background", default=False,
                            description="Use an equirectangular result as the scene World's environment texture")
    filepath: StringProperty(name="Output", subtype="FILE_PATH",
                             description="PNG file to write; empty = beside the .blend (packed if it is unsaved)")
    # Last result
    solved: BoolProperty()
    rms: FloatProperty(name="Residual (px)", default=-1.0)
    worst_pair_rms: FloatProperty(default=-1.0)
    parallax: BoolProperty(name="Not a pure rotation")
    focal_px: FloatProperty(default=0.0)
    image: PointerProperty(type=bpy.types.Image, name="Panorama image")
    warnings: CollectionProperty(type=EPIPOLE_PG_warning)


class EPIPOLE_PG_project(bpy.types.PropertyGroup):
    photos: CollectionProperty(type=EPIPOLE_PG_photo)
    active_photo_index: IntProperty(default=0)
    groups: CollectionProperty(type=EPIPOLE_PG_group)
    active_group_index: IntProperty(default=0)
    points: CollectionProperty(type=EPIPOLE_PG_point)
    active_point_index: IntProperty(default=0)
    active_point: StringProperty(name="Active point", description="The point kept when stepping between photos")
    constraints: CollectionProperty(type=EPIPOLE_PG_constraint)
    active_constraint_index: IntProperty(default=0)
    settings: PointerProperty(type=EPIPOLE_PG_settings)
    # Last solve
    solved: BoolProperty()
    rms: FloatProperty(default=-1.0)
    mark_results: CollectionProperty(type=EPIPOLE_PG_mark_result)
    warnings: CollectionProperty(type=EPIPOLE_PG_warning)
    panorama: PointerProperty(type=EPIPOLE_PG_panorama)


# Dependencies first: a PropertyGroup must be registered before one that points to it.
classes = (
    EPIPOLE_PG_group,
    EPIPOLE_PG_photo,
    EPIPOLE_PG_point,
    EPIPOLE_PG_constraint,
    EPIPOLE_PG_mark_result,
    EPIPOLE_PG_warning,
    EPIPOLE_PG_settings,
    EPIPOLE_PG_panorama,
    EPIPOLE_PG_project,
)

_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()
    bpy.types.Scene.epipole = PointerProperty(type=EPIPOLE_PG_project)


def unregister():
    del bpy.types.Scene.epipole
    _unregister_classes()
