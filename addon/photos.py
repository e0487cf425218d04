"""Importing photos: one movie clip, one Blender camera and one project photo per file.

**One clip per photo.** Each photo keeps its own resolution (a clip has one size) and its own
tracking camera. Blender opens any image as a ``SEQUENCE`` clip and, when the file name ends
in a number (``IMG_0001.jpg``), takes the numbered neighbours in the folder as further frames
(it stops at the first gap; the source is read-only, there is no "single image" option). We
keep that harmless: a photo *is* frame :data:`~.properties.MARK_FRAME` (= 1) of its clip --
Blender maps frame 1 to the file the clip was loaded from -- the clip's ``frame_start`` and
``frame_offset`` are set so that scene frame 1 shows it, marks are read only on that frame,
and "look through photo" sets the scene to frame 1 (the camera background follows the scene
frame). A swallowed sequence is detected (``clip.frame_duration > 1``) and reported.

**Lens and sensor** (``lens_from_exif``), in this order:

1. EXIF 35 mm equivalent focal length ``f35``: lens ``f35`` mm on a 36 mm sensor (the longer
   side of full frame), i.e. ``focal_px = f35 / 36 * max(W, H)``;
2. EXIF focal length plus focal-plane resolution (sensor size): that lens on that sensor;
3. otherwise a guess: ``1.2 * max(W, H)`` pixels, a 43.2 mm lens on 36 mm (a 43 mm-equivalent,
   "normal" lens, the same guess the solver makes: ``solver.two_view.FOCAL_GUESS``). The
   group's ``focal_px`` stays 0 (unknown) so the solver estimates it.

Photos with the same camera make, model, lens and image size share an intrinsics group;
photos without EXIF share one group per image size.
"""

import os

import bpy

from . import exif as exif_module
from .errors import EpipoleError
from .properties import MARK_FRAME

COLLECTION_NAME = "Epipole"
EXTENSIONS = (".jpg", ".jpeg", ".png", ".tif", ".tiff")
_MAGIC = {b"\xff\xd8": "JPEG", b"\x89P": "PNG", b"II": "TIFF", b"MM": "TIFF"}
FOCAL_GUESS = 1.2  # focal length in units of the larger image side (solver.two_view.FOCAL_GUESS)
FULL_FRAME_LONG_SIDE_MM = 36.0


def check_photo_file(path):
    """Raise :class:`EpipoleError` naming ``path`` unless it is a readable JPEG, PNG or TIFF."""
    name = os.path.basename(path)
    if not os.path.isfile(path):
        raise EpipoleError(f"photo {name!r} not found at {path!r}; check the path")
    if not path.lower().endswith(EXTENSIONS):
        raise EpipoleError(f"photo {name!r} is not a JPEG, PNG or TIFF file (by its extension)")
    try:
        with open(path, "rb") as fh:
            head = fh.read(2)
    except OSError as exc:
        raise EpipoleError(f"photo {name!r} cannot be read: {exc.strerror}") from exc
    if head not in _MAGIC:
        raise EpipoleError(f"photo {name!r} is not a JPEG, PNG or TIFF image (its content is something else)")


def lens_from_exif(info, width, height):
    """``(lens_mm, sensor_mm, focal_px, source)`` for a ``width x height`` photo with
    :class:`~.exif.Exif` ``info`` (or None). ``sensor_mm`` is the sensor's longer side;
    ``focal_px`` is 0 when the lens is a guess; ``source`` says which rule gave it (module
    docstring)."""
    long_side = max(width, height)
    if info is not None and info.focal_35mm:
        lens = info.focal_35mm
        return lens, FULL_FRAME_LONG_SIDE_MM, lens / FULL_FRAME_LONG_SIDE_MM * long_side, "EXIF 35 mm equivalent"
    if info is not None and info.focal_mm and (info.sensor_width_mm or info.sensor_height_mm):
        # Sensor size along x (or y) -> along the longer side; pixels are square.
        if info.sensor_width_mm:
            sensor = info.sensor_width_mm * long_side / width
        else:
            sensor = info.sensor_height_mm * long_side / height
        if sensor >= 1.0:
            return info.focal_mm, sensor, info.focal_mm / sensor * long_side, "EXIF focal length and sensor size"
    lens = FOCAL_GUESS * FULL_FRAME_LONG_SIDE_MM
    return lens, FULL_FRAME_LONG_SIDE_MM, 0.0, f"guess: {FOCAL_GUESS} x the longer side ({lens:g} mm on 36 mm)"


def group_name(info, lens, source, width, height):
    """Name of the intrinsics group of a photo: camera body, lens and size, or size alone."""
    if info is not None and (info.make or info.model) and not source.startswith("guess"):
        body = " ".join(s for s in (info.make, info.model) if s)
        return f"{body} {lens:g}mm {width}x{height}"
    return f"unknown {width}x{height}"


def epipole_collection(scene):
    """The scene's ``Epipole`` collection (created and linked on first use)."""
    coll = bpy.data.collections.get(COLLECTION_NAME)
    if coll is None:
        coll = bpy.data.collections.new(COLLECTION_NAME)
    if coll.name not in scene.collection.children and scene.collection.children.get(coll.name) is None:
        scene.collection.children.link(coll)
    return coll


def unique_photo_name(project, name):
    names = {p.name for p in project.photos}
    if name not in names:
        return name
    stem, ext = os.path.splitext(name)
    i = 2
    while f"{stem}_{i}{ext}" in names:
        i += 1
    return f"{stem}_{i}{ext}"


def _load_clip(path):
    """The clip of one photo; raises :class:`EpipoleError` (no clip left behind) if unreadable."""
    name = os.path.basename(path)
    # Decode it as an image first: Blender 5.0 aborts the whole process when
    # movieclips.load is given a file it cannot decode (it falls back to opening a movie),
    # while images.load just reports a 0 x 0 size.
    try:
        image = bpy.data.images.load(path)
    except RuntimeError as exc:
        raise EpipoleError(f"photo {name!r} cannot be opened: {exc}") from exc
    readable = min(image.size) > 0
    bpy.data.images.remove(image)
    if not readable:
        raise EpipoleError(f"photo {name!r} cannot be read as an image; is the file damaged?")
    try:
        clip = bpy.data.movieclips.load(path)
    except RuntimeError as exc:
        raise EpipoleError(f"photo {name!r} cannot be opened: {exc}") from exc
    # A file Blender cannot decode as an image is tried as a movie: no frames, a dummy size.
    if clip.source != "SEQUENCE" or clip.frame_duration < 1 or min(clip.size) <= 0:
        bpy.data.movieclips.remove(clip)
        raise EpipoleError(f"photo {name!r} cannot be read as an image; is the file damaged?")
    clip.frame_start = 1
    clip.frame_offset = 0
    return clip


def set_camera_intrinsics(cam_data, lens, sensor_mm):
    cam_data.type = "PERSP"
    cam_data.sensor_fit = "AUTO"
    cam_data.sensor_width = sensor_mm
    cam_data.lens = lens
    cam_data.shift_x = cam_data.shift_y = 0.0


def _camera_for(clip, name, lens, sensor_mm, collection):
    data = bpy.data.cameras.new(name)
    set_camera_intrinsics(data, lens, sensor_mm)
    data.show_background_images = True
    bg = data.background_images.new()
    bg.source = "MOVIE_CLIP"
    bg.clip = clip
    bg.use_camera_clip = False
    bg.alpha = 1.0
    # STRETCH: the photo fills the camera frame exactly (look-through gives the frame the
    # photo's shape, pixel aspect included).
    bg.frame_method = "STRETCH"
    bg.clip_user.use_render_undistorted = False
    obj = bpy.data.objects.new(name, data)
    collection.objects.link(obj)
    return obj


def _ensure_group(project, name, info, lens, sensor_mm, focal_px, source):
    group = project.groups.get(name)
    if group is None:
        group = project.groups.add()
        group.name = name
        group.focal_px = focal_px
        group.focal_mm = lens
        group.sensor_width_mm = sensor_mm
        group.focal_source = source
        group.make = (info.make if info else None) or ""
        group.camera_model = (info.model if info else None) or ""
    return group


def import_photos(context, paths):
    """Import photo files into ``context.scene``'s project; returns ``(names, warnings)``.

    All files are checked before anything is created, and whatever was created is removed
    again if one fails, so an error leaves the scene as it was. Raises :class:`EpipoleError`.
    """
    paths = [os.path.abspath(bpy.path.abspath(p)) for p in paths]
    if not paths:
        raise EpipoleError("no photos selected; pick one or more JPEG, PNG or TIFF files")
    for path in paths:
        check_photo_file(path)
    scene = context.scene
    project = scene.epipole
    known = {os.path.normcase(os.path.abspath(bpy.path.abspath(p.filepath))): p.name for p in project.photos}
    skipped = [(path, known[os.path.normcase(path)]) for path in paths if os.path.normcase(path) in known]
    paths = [path for path in paths if os.path.normcase(path) not in known]
    created_clips, created_objects = [], []
    n_photos, n_groups = len(project.photos), len(project.groups)
    had_collection = bpy.data.collections.get(COLLECTION_NAME) is not None
    names = []
    warnings = [f"{path!r} is already in the project as photo {name!r}; not imported again" for path, name in skipped]
    try:
        collection = epipole_collection(scene)
        for path in paths:
            clip = _load_clip(path)
            created_clips.append(clip)
            width, height = (int(v) for v in clip.size)
            info = exif_module.read_exif(path)
            lens, sensor_mm, focal_px, source = lens_from_exif(info, width, height)
            name = unique_photo_name(project, os.path.basename(path))
            clip.name = name
            if clip.frame_duration > 1:
                warnings.append(
                    f"photo {name!r}: Blender reads {clip.frame_duration} numbered files from here on as one "
                    f"sequence; Epipole uses only frame {MARK_FRAME} (this photo) -- mark on frame {MARK_FRAME}"
                )
            group = _ensure_group(project, group_name(info, lens, source, width, height), info, lens, sensor_mm,
                                  focal_px, source)
            obj = _camera_for(clip, name, lens, sensor_mm, collection)
            created_objects.append(obj)
            # Tracking camera: the same lens, so Blender's own tracking tools agree.
            tcam = clip.tracking.camera
            tcam.sensor_width = sensor_mm * width / max(width, height)
            tcam.focal_length = lens
            photo = project.photos.add()
            photo.name = name
            photo.filepath = path
            photo.width, photo.height = width, height
            photo.group = group.name
            photo.clip = clip
            photo.camera = obj
            photo.exif_orientation = (info.orientation if info and info.orientation else 1)
            if photo.exif_orientation not in (0, 1):
                warnings.append(
                    f"photo {name!r}: EXIF orientation {photo.exif_orientation} is ignored; Blender shows "
                    "and Epipole measures the pixels as stored"
                )
            names.append(name)
    except Exception:
        while len(project.photos) > n_photos:
            project.photos.remove(len(project.photos) - 1)
        while len(project.groups) > n_groups:
            project.groups.remove(len(project.groups) - 1)
        for obj in created_objects:
            data = obj.data
            bpy.data.objects.remove(obj)
            bpy.data.cameras.remove(data)
        for clip in created_clips:
            bpy.data.movieclips.remove(clip)
        if not had_collection and bpy.data.collections.get(COLLECTION_NAME) is not None:
            bpy.data.collections.remove(bpy.data.collections[COLLECTION_NAME])
        raise
    project.active_photo_index = len(project.photos) - 1
    return names, warnings


def remove_photo(scene, name):
    """Remove a photo from the project with its camera object and its clip (marks included)."""
    project = scene.epipole
    index = project.photos.find(name)
    if index < 0:
        return
    photo = project.photos[index]
    obj, clip = photo.camera, photo.clip
    project.photos.remove(index)
    if obj is not None:
        data = obj.data
        bpy.data.objects.remove(obj)
        if data is not None and data.users == 0:
            bpy.data.cameras.remove(data)
    if clip is not None:
        bpy.data.movieclips.remove(clip)
    project.active_photo_index = min(project.active_photo_index, max(len(project.photos) - 1, 0))
