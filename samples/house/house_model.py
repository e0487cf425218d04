"""The sample house: geometry, named points, planar faces with true UVs, procedural textures.

A 6 x 4 m box house (walls 3 m high) with a gable roof (ridge along X at 4.5 m), a chimney on
the back slope, a crate and a low wall on a ground plane. World Z is up (as in Blender), metres;
the front wall is the plane ``y = 0``, its bottom-left corner (``wall_front_bl``) the origin.

Door, windows and a vent are *painted* into the wall textures (not geometry); their corners are
named points like the geometric corners. Names say what an artist would mark: ``wall_front_bl``
(bottom-left of the front wall as seen from outside), ``roof_ridge_l``, ``chimney_top_1``,
``door_tr``, ``crate_5``...

**Materials are emission only** (Emission shader, strength 1, colour = the texture) and the
scene is rendered with the view transform 'Standard' (look None, exposure 0, gamma 1): a
rendered pixel is then the texture value itself (sRGB in, sRGB out), up to the render's pixel
filter and JPEG, so a texture baked from the photos is directly comparable (PSNR) with the true
texture -- :func:`albedo_at` gives the true colour of any point on a face.

This module imports ``bpy`` only inside :func:`build_scene` and :func:`apply_render_settings`:
the geometry, the textures and :func:`albedo_at` work without Blender (the solver tests use
them). Textures are deterministic from :data:`TEXTURE_SEED`.
"""

import os

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
TEXTURE_DIR = os.path.join(HERE, "textures")
TEXTURE_SEED = 2026

# House dimensions (m).
WIDTH, DEPTH, WALL_H, RIDGE_H = 6.0, 4.0, 3.0, 4.5
PX_PER_M = 100  # texture density of the painted walls (1 px = 1 cm)


# --------------------------------------------------------------------------- named points


def _box_corners(prefix, center_xy, size, height, yaw_deg=0.0, z0=0.0):
    """8 corners ``prefix_1..4`` (bottom, counter-clockwise from above) and ``_5..8`` (top)."""
    sx, sy = size
    local = np.array([[-sx, -sy], [sx, -sy], [sx, sy], [-sx, sy]]) / 2.0
    a = np.radians(yaw_deg)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    xy = local @ rot.T + np.asarray(center_xy, float)
    out = {}
    for i, (x, y) in enumerate(xy):
        out[f"{prefix}_{i + 1}"] = (x, y, z0)
        out[f"{prefix}_{i + 5}"] = (x, y, z0 + height)
    return out


def _roof_z_back(y):
    """Height of the back roof slope (from the ridge at y = DEPTH/2 down to the back eave)."""
    return RIDGE_H - (RIDGE_H - WALL_H) * (y - DEPTH / 2) / (DEPTH / 2)


# Painted features: (name, wall, s0, s1, z0, z1), s measured along the wall from its left end
# as seen from outside, z up (m).
FEATURES = (
    ("door", "front", 2.5, 3.5, 0.0, 2.1),
    ("window_fl", "front", 0.8, 1.8, 1.1, 2.2),
    ("window_fr", "front", 4.2, 5.2, 1.1, 2.2),
    ("window_back", "back", 2.4, 3.6, 1.2, 2.2),
    ("window_left", "left", 1.4, 2.6, 1.0, 2.0),
    ("vent", "right", 1.75, 2.25, 3.3, 3.8),
)

# Each wall: (origin = bottom-left seen from outside, unit direction of s).
WALLS = {
    "front": ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0)),
    "right": ((WIDTH, 0.0, 0.0), (0.0, 1.0, 0.0)),
    "back": ((WIDTH, DEPTH, 0.0), (-1.0, 0.0, 0.0)),
    "left": ((0.0, DEPTH, 0.0), (0.0, -1.0, 0.0)),
}

CHIMNEY_X, CHIMNEY_Y, CHIMNEY_TOP = (4.0, 4.6), (2.6, 3.2), 5.2
CRATE = dict(center_xy=(7.3, -1.1), size=(0.8, 0.8), height=0.8, yaw_deg=25.0)
LOW_WALL = dict(center_xy=(-1.7, -1.6), size=(2.2, 0.4), height=0.5, yaw_deg=-10.0)


def _wall_point(wall, s, z):
    origin, direction = WALLS[wall]
    return tuple(np.asarray(origin) + s * np.asarray(direction) + (0.0, 0.0, z))


def named_points():
    """``{name: (x, y, z)}`` in metres, world Z up: the 58 points an artist would mark."""
    pts = {}
    # The house corners, named on the front and back walls (left/right as seen from outside).
    for wall in ("front", "back"):
        pts[f"wall_{wall}_bl"] = _wall_point(wall, 0.0, 0.0)
        pts[f"wall_{wall}_br"] = _wall_point(wall, WIDTH, 0.0)
        pts[f"wall_{wall}_tl"] = _wall_point(wall, 0.0, WALL_H)
        pts[f"wall_{wall}_tr"] = _wall_point(wall, WIDTH, WALL_H)
    pts["roof_ridge_l"] = (0.0, DEPTH / 2, RIDGE_H)
    pts["roof_ridge_r"] = (WIDTH, DEPTH / 2, RIDGE_H)
    (x0, x1), (y0, y1) = CHIMNEY_X, CHIMNEY_Y
    # Base corners: where the chimney's vertical edges pierce the back roof slope.
    for i, (x, y) in enumerate([(x0, y0), (x1, y0), (x1, y1), (x0, y1)]):
        pts[f"chimney_base_{i + 1}"] = (x, y, float(_roof_z_back(y)))
        pts[f"chimney_top_{i + 1}"] = (x, y, CHIMNEY_TOP)
    for name, wall, s0, s1, z0, z1 in FEATURES:
        pts[f"{name}_bl"] = _wall_point(wall, s0, z0)
        pts[f"{name}_br"] = _wall_point(wall, s1, z0)
        pts[f"{name}_tr"] = _wall_point(wall, s1, z1)
        pts[f"{name}_tl"] = _wall_point(wall, s0, z1)
    pts.update(_box_corners("crate", **CRATE))
    pts.update(_box_corners("lowwall", **LOW_WALL))
    return {k: tuple(float(c) for c in v) for k, v in pts.items()}


# --------------------------------------------------------------------------- faces


# Textures: file name -> (width m, height m, px per m) of the area one copy of the image covers.
TEXTURES = {
    "wall_front.png": (WIDTH, WALL_H, PX_PER_M),
    "wall_back.png": (WIDTH, WALL_H, PX_PER_M),
    "wall_left.png": (DEPTH, RIDGE_H, PX_PER_M),  # side wall and its gable in one image
    "wall_right.png": (DEPTH, RIDGE_H, PX_PER_M),
    "roof_tiles.png": (3.0, 2.0, 100),  # repeats
    "chimney_bricks.png": (1.0, 1.05, 160),  # repeats (14 courses of 7.5 cm)
    "crate_planks.png": (0.8, 0.8, 160),
    "stone_blocks.png": (1.0, 0.5, 160),  # repeats
    "ground_gravel.png": (6.0, 6.0, 48),  # repeats
}


def faces_of_points(point_names=None, tol=1e-6):
    """``{point name: [face dicts]}``: the faces each named point lies on (its plane, within the
    face's bounding box). A corner lies on several faces, a painted feature on its wall only."""
    pts = named_points()
    names = list(pts) if point_names is None else list(point_names)
    X = np.array([pts[n] for n in names])
    out = {n: [] for n in names}
    for face in faces():
        lo, hi = face["xyz"].min(axis=0) - tol, face["xyz"].max(axis=0) + tol
        on = (np.abs((X - face["xyz"][0]) @ face["normal"]) < tol) & np.all((X >= lo) & (X <= hi), axis=1)
        for i in np.flatnonzero(on):
            out[names[i]].append(face)
    return out


def _face(name, points, xyz, texture, origin, u_dir, v_dir):
    """A planar face: vertices ``xyz (n, 3)`` counter-clockwise seen from outside, and the
    affine map ``uv = uv_from_xyz @ [X; 1]`` (Blender UVs: origin bottom-left of the image, v up)
    -- ``u`` along ``u_dir``, ``v`` along ``v_dir`` from ``origin``, in copies of the texture."""
    width_m, height_m, _ = TEXTURES[texture]
    u_dir, v_dir, origin = (np.asarray(a, float) for a in (u_dir, v_dir, origin))
    A = np.zeros((2, 4))
    A[0, :3], A[1, :3] = u_dir / width_m, v_dir / height_m
    A[:, 3] = -A[:, :3] @ origin
    xyz = np.asarray(xyz, float)
    normal = np.cross(xyz[1] - xyz[0], xyz[2] - xyz[0])
    return {
        "name": name,
        "points": list(points),
        "xyz": xyz,
        "uv": xyz @ A[:, :3].T + A[:, 3],
        "texture": texture,
        "uv_from_xyz": A,
        "normal": normal / np.linalg.norm(normal),
    }


def _box_faces(corner_names, pts, texture, part):
    """4 sides and the top of a box whose 8 ``corner_names`` are ordered as :func:`_box_corners`
    makes them (bottom 1-4 counter-clockwise from above, then the top 5-8); the bottom is on
    the ground or inside the roof, not shown."""
    c = list(corner_names)
    faces = []
    for i in range(4):
        a, b = i, (i + 1) % 4
        names = [c[a], c[b], c[b + 4], c[a + 4]]
        xyz = np.array([pts[n] for n in names])
        u_dir = (xyz[1] - xyz[0]) / np.linalg.norm(xyz[1] - xyz[0])
        faces.append(_face(f"{part}_side_{i + 1}", names, xyz, texture, xyz[0], u_dir, (0, 0, 1)))
    names = c[4:]
    xyz = np.array([pts[n] for n in names])
    u_dir = (xyz[1] - xyz[0]) / np.linalg.norm(xyz[1] - xyz[0])
    v_dir = (xyz[3] - xyz[0]) / np.linalg.norm(xyz[3] - xyz[0])
    faces.append(_face(f"{part}_top", names, xyz, texture, xyz[0], u_dir, v_dir))
    return faces


def faces():
    """The visible planar faces, each a dict: ``name``, ``part`` (the Blender object it belongs
    to), ``points`` (names of its corners where they are named points, else ``None`` entries),
    ``xyz (n, 3)`` corners counter-clockwise seen from outside, ``uv (n, 2)`` their true UVs,
    ``texture`` (file in ``textures/``), ``uv_from_xyz (2, 4)`` (the UVs of any point of the
    plane), ``normal (3,)`` outward."""
    p = named_points()
    out = []

    def add(part, face):
        face["part"] = part
        out.append(face)

    for wall in ("front", "back"):
        names = [f"wall_{wall}_bl", f"wall_{wall}_br", f"wall_{wall}_tr", f"wall_{wall}_tl"]
        origin, s_dir = WALLS[wall]
        add("house", _face(f"wall_{wall}", names, [p[n] for n in names], f"wall_{wall}.png", origin, s_dir, (0, 0, 1)))
    # Side walls seen from outside: the right wall (x = WIDTH) runs from the front-right corner
    # to the back-left (as seen from the back) corner; the gable above it up to the ridge.
    sides = {
        "right": (["wall_front_br", "wall_back_bl", "wall_back_tl", "wall_front_tr"], "roof_ridge_r"),
        "left": (["wall_back_br", "wall_front_bl", "wall_front_tl", "wall_back_tr"], "roof_ridge_l"),
    }
    for wall, (names, ridge) in sides.items():
        origin, s_dir = WALLS[wall]
        tex = f"wall_{wall}.png"
        add("house", _face(f"wall_{wall}", names, [p[n] for n in names], tex, origin, s_dir, (0, 0, 1)))
        gable = [names[3], names[2], ridge]
        add("house", _face(f"gable_{wall}", gable, [p[n] for n in gable], tex, origin, s_dir, (0, 0, 1)))
    slope = np.array([0.0, DEPTH / 2, RIDGE_H - WALL_H])
    slope /= np.linalg.norm(slope)
    front_roof = ["wall_front_tl", "wall_front_tr", "roof_ridge_r", "roof_ridge_l"]
    add("house", _face("roof_front", front_roof, [p[n] for n in front_roof], "roof_tiles.png",
                       p["wall_front_tl"], (1, 0, 0), slope))
    back_roof = ["wall_back_tl", "wall_back_tr", "roof_ridge_l", "roof_ridge_r"]
    back_slope = slope * [1, -1, 1]
    add("house", _face("roof_back", back_roof, [p[n] for n in back_roof], "roof_tiles.png",
                       p["wall_back_tl"], (-1, 0, 0), back_slope))
    # Chimney: the four sides above the roof (trapezoids) and the top.
    chimney = [f"chimney_base_{i}" for i in range(1, 5)] + [f"chimney_top_{i}" for i in range(1, 5)]
    boxes = (("chimney", chimney, "chimney_bricks.png"),
             ("crate", [f"crate_{i}" for i in range(1, 9)], "crate_planks.png"),
             ("lowwall", [f"lowwall_{i}" for i in range(1, 9)], "stone_blocks.png"))
    for part, corners, texture in boxes:
        for face in _box_faces(corners, p, texture, part):
            add(part, face)
    g = 80.0  # far enough that no photo sees its edge
    ground = [(-g, -g, 0.0), (g, -g, 0.0), (g, g, 0.0), (-g, g, 0.0)]
    add("ground", _face("ground", [None] * 4, ground, "ground_gravel.png", (0, 0, 0), (1, 0, 0), (0, 1, 0)))
    return out


# --------------------------------------------------------------------------- textures


def _noise(rng, shape, scale_px, periodic=True):
    """Smooth random field, unit RMS, correlation length ~``scale_px`` (FFT-filtered, so it tiles)."""
    white = rng.standard_normal(shape)
    fy = np.fft.fftfreq(shape[0])[:, None]
    fx = np.fft.fftfreq(shape[1])[None, :]
    field = np.real(np.fft.ifft2(np.fft.fft2(white) * np.exp(-((fx**2 + fy**2) * (np.pi * scale_px) ** 2) / 2)))
    return field / max(field.std(), 1e-12)


def _speckle(rng, shape, block=2):
    """White noise in ``block x block`` pixel cells (unit RMS): detail at the scale the photos
    resolve (about 2 cm), and about a quarter of the PNG size of per-pixel noise."""
    cells = rng.standard_normal((-(-shape[0] // block), -(-shape[1] // block)))
    return np.repeat(np.repeat(cells, block, axis=0), block, axis=1)[: shape[0], : shape[1]]


def _grid(width_m, height_m, ppm):
    """Pixel-centre coordinates ``(s, z)`` in metres, row 0 at the top (z = height)."""
    w, h = int(round(width_m * ppm)), int(round(height_m * ppm))
    s = (np.arange(w) + 0.5) / ppm
    z = height_m - (np.arange(h) + 0.5) / ppm
    return np.meshgrid(s, z)


def _bricks(rng, s, z, colour, course=0.075, length=0.25, mortar=0.012, mortar_colour=(0.72, 0.70, 0.66)):
    """Running-bond bricks: per-brick tone, mortar joints, fine speckle. Returns ``(H, W, 3)`` in [0, 1]."""
    row = np.floor(z / course).astype(int)
    shifted = s + (row % 2) * length / 2
    col = np.floor(shifted / length).astype(int)
    joint = ((z - row * course) < mortar) | ((shifted - col * length) < mortar)
    n_rows, n_cols = row.max() + 2, col.max() + 2
    tone = rng.normal(0.0, 0.07, (n_rows, n_cols, 1)) + rng.normal(0.0, 0.025, (n_rows, n_cols, 3))
    img = np.asarray(colour) + tone[row % n_rows, col % n_cols]
    img = np.where(joint[..., None], np.asarray(mortar_colour), img)
    img += 0.05 * _speckle(rng, s.shape)[..., None]  # detail for registration
    return img


def _window(img, s, z, s0, s1, z0, z1, rng, frame=0.07, bar=0.04):
    """Paint a white-framed window with a cross bar and a sky reflection streak."""
    inside = (s >= s0) & (s < s1) & (z >= z0) & (z < z1)
    glass_area = (s >= s0 + frame) & (s < s1 - frame) & (z >= z0 + frame) & (z < z1 - frame)
    sm, zm = (s0 + s1) / 2, (z0 + z1) / 2
    bars = (np.abs(s - sm) < bar / 2) | (np.abs(z - zm) < bar / 2)
    streak = 0.5 + 0.5 * np.cos(2 * np.pi * ((s - s0) + (z - z0)) / ((s1 - s0) * 0.9))
    glass = np.stack([0.18 + 0.2 * streak, 0.26 + 0.22 * streak, 0.36 + 0.2 * streak], axis=-1)
    glass += 0.03 * _speckle(rng, s.shape)[..., None]
    frame_colour = np.array([0.93, 0.93, 0.9]) + 0.02 * _speckle(rng, s.shape)[..., None]
    img[inside] = frame_colour[inside]
    sel = glass_area & ~bars
    img[sel] = glass[sel]


def _door(img, s, z, s0, s1, z0, z1, rng, frame=0.06):
    inside = (s >= s0) & (s < s1) & (z >= z0) & (z < z1)
    planks = np.floor((s - s0) / 0.125).astype(int)
    grain = 0.05 * np.sin(2 * np.pi * z * 9 + 3 * np.sin(planks * 1.7)) + 0.04 * _speckle(rng, s.shape)
    wood = np.stack([0.45 + grain, 0.26 + grain * 0.8, 0.12 + grain * 0.5], axis=-1)
    wood *= (0.9 + 0.1 * ((planks * 7) % 3) / 2)[..., None]
    gap = ((s - s0) % 0.125) < 0.008
    wood[gap] *= 0.5
    edge = inside & ((s < s0 + frame) | (s >= s1 - frame) | (z >= z1 - frame))
    knob = (s - (s1 - 0.15)) ** 2 + (z - 1.0) ** 2 < 0.035**2
    img[inside] = wood[inside]
    img[edge] = np.array([0.9, 0.88, 0.82])
    img[knob] = np.array([0.85, 0.7, 0.2])


def _vent(img, s, z, s0, s1, z0, z1):
    inside = (s >= s0) & (s < s1) & (z >= z0) & (z < z1)
    slats = ((z - z0) % 0.06) < 0.025
    img[inside] = np.array([0.3, 0.32, 0.33])
    img[inside & slats] = np.array([0.62, 0.64, 0.66])
    border = inside & ((s < s0 + 0.03) | (s >= s1 - 0.03) | (z < z0 + 0.03) | (z >= z1 - 0.03))
    img[border] = np.array([0.9, 0.9, 0.9])


def _wall_texture(wall, rng):
    width_m, height_m, ppm = TEXTURES[f"wall_{wall}.png"]
    s, z = _grid(width_m, height_m, ppm)
    colours = {"front": (0.62, 0.30, 0.22), "back": (0.58, 0.32, 0.25), "left": (0.64, 0.34, 0.24),
               "right": (0.60, 0.28, 0.22)}
    img = _bricks(rng, s, z, colours[wall])
    img *= (1.0 + 0.04 * _noise(rng, s.shape, 40))[..., None]  # weathering, large scale
    for name, on, s0, s1, z0, z1 in FEATURES:
        if on != wall:
            continue
        if name == "door":
            _door(img, s, z, s0, s1, z0, z1, rng)
        elif name == "vent":
            _vent(img, s, z, s0, s1, z0, z1)
        else:
            _window(img, s, z, s0, s1, z0, z1, rng)
    return img


def _roof_texture(rng):
    width_m, height_m, ppm = TEXTURES["roof_tiles.png"]
    s, z = _grid(width_m, height_m, ppm)
    tile_w, tile_h = 0.3, 0.2
    row = np.floor(z / tile_h).astype(int)
    shifted = (s + (row % 2) * tile_w / 2) % width_m
    col = np.floor(shifted / tile_w).astype(int)
    n_rows, n_cols = int(round(height_m / tile_h)), int(round(width_m / tile_w))
    tone = rng.normal(0.0, 0.06, (n_rows, n_cols, 1)) + rng.normal(0.0, 0.02, (n_rows, n_cols, 3))
    within = (z - row * tile_h) / tile_h  # 0 at a tile's lower (overlapping) edge
    shade = 0.65 + 0.35 * np.clip(within * 3, 0, 1)  # the shadow under the tile above
    img = (np.array([0.55, 0.2, 0.14]) + tone[row % n_rows, col % n_cols]) * shade[..., None]
    gap = ((shifted - col * tile_w) < 0.01)
    img[gap] *= 0.45
    img += 0.04 * _speckle(rng, s.shape)[..., None]
    return img


def _planks_texture(rng):
    width_m, height_m, ppm = TEXTURES["crate_planks.png"]
    s, z = _grid(width_m, height_m, ppm)
    plank = np.floor(z / 0.2).astype(int)
    grain = 0.06 * np.sin(2 * np.pi * (s * 14 + 0.8 * _noise(rng, s.shape, 6))) + 0.04 * _speckle(rng, s.shape)
    img = np.stack([0.72 + grain, 0.55 + grain * 0.9, 0.32 + grain * 0.6], axis=-1)
    img *= (0.85 + 0.05 * (plank % 4))[..., None]
    gap = ((z % 0.2) < 0.012) | (s < 0.05) | (s > width_m - 0.05)
    img[gap] *= 0.55
    brace = np.abs((s - 0.05) - (z - 0.05)) < 0.05  # diagonal brace: a feature that is not axis-aligned
    img[brace & ~gap] = (img[brace & ~gap] * 0.8 + 0.1)
    return img


def _stone_texture(rng):
    width_m, height_m, ppm = TEXTURES["stone_blocks.png"]
    s, z = _grid(width_m, height_m, ppm)
    return _bricks(rng, s, z, (0.55, 0.55, 0.52), course=0.25, length=0.5, mortar=0.015,
                   mortar_colour=(0.35, 0.35, 0.33)) + 0.05 * _noise(rng, s.shape, 3)[..., None]


def _chimney_texture(rng):
    width_m, height_m, ppm = TEXTURES["chimney_bricks.png"]
    s, z = _grid(width_m, height_m, ppm)
    return _bricks(rng, s, z, (0.5, 0.22, 0.18))


def _ground_texture(rng):
    width_m, height_m, ppm = TEXTURES["ground_gravel.png"]
    s, _ = _grid(width_m, height_m, ppm)
    shape = s.shape
    grass = _noise(rng, shape, 30)
    img = np.stack([0.36 + 0.05 * grass, 0.42 + 0.06 * grass, 0.25 + 0.03 * grass], axis=-1)
    pebbles = _noise(rng, shape, 1.5)
    img += 0.08 * pebbles[..., None]
    return img


def texture_arrays(seed=TEXTURE_SEED):
    """``{file name: (H, W, 3) uint8}``: every texture, sRGB-encoded, row 0 at the image top.
    Deterministic from ``seed`` (one generator per texture, so textures do not depend on each
    other)."""
    makers = {
        "wall_front.png": lambda r: _wall_texture("front", r),
        "wall_back.png": lambda r: _wall_texture("back", r),
        "wall_left.png": lambda r: _wall_texture("left", r),
        "wall_right.png": lambda r: _wall_texture("right", r),
        "roof_tiles.png": _roof_texture,
        "chimney_bricks.png": _chimney_texture,
        "crate_planks.png": _planks_texture,
        "stone_blocks.png": _stone_texture,
        "ground_gravel.png": _ground_texture,
    }
    out = {}
    for i, (name, make) in enumerate(makers.items()):
        img = make(np.random.default_rng([seed, i]))
        out[name] = np.clip(np.round(img * 255.0), 0, 255).astype(np.uint8)
    return out


def write_textures(folder=TEXTURE_DIR, seed=TEXTURE_SEED):
    """Write :func:`texture_arrays` as PNGs into ``folder``; returns ``{name: path}``."""
    from png import write_png  # samples/house/png.py (this folder is on sys.path when run)

    os.makedirs(folder, exist_ok=True)
    paths = {}
    for name, img in texture_arrays(seed).items():
        paths[name] = os.path.join(folder, name)
        write_png(paths[name], img)
    return paths


def albedo_at(face, X, images):
    """True colour ``(N, 3)`` in [0, 1] (sRGB-encoded, as the PNG) at points ``X (N, 3)`` on
    ``face`` (from :func:`faces`), bilinear with wrap-around as Blender's 'Linear' image
    interpolation with 'Repeat' extension. ``images`` maps texture names to ``(H, W, 3) uint8``."""
    img = images[face["texture"]].astype(np.float64) / 255.0
    h, w, _ = img.shape
    X = np.atleast_2d(np.asarray(X, float))
    uv = X @ face["uv_from_xyz"][:, :3].T + face["uv_from_xyz"][:, 3]
    # Blender UV (0, 0) is the bottom-left of the image; texel centres at (i + 0.5) / w.
    px = uv[:, 0] * w - 0.5
    py = (1.0 - uv[:, 1]) * h - 0.5
    x0, y0 = np.floor(px).astype(int), np.floor(py).astype(int)
    fx, fy = (px - x0)[:, None], (py - y0)[:, None]
    def texel(yy, xx):
        return img[yy % h, xx % w]
    return ((1 - fy) * ((1 - fx) * texel(y0, x0) + fx * texel(y0, x0 + 1))
            + fy * ((1 - fx) * texel(y0 + 1, x0) + fx * texel(y0 + 1, x0 + 1)))


# --------------------------------------------------------------------------- Blender


def apply_render_settings(scene, samples=16):
    """Cycles on the CPU, ``samples`` per pixel, no denoiser, no bounces (emission only), and
    the colour management that makes a pixel equal its texture value: view 'Standard', look
    None, exposure 0, gamma 1."""
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.use_denoising = False
    scene.cycles.seed = 0
    scene.cycles.max_bounces = 0
    scene.render.resolution_percentage = 100
    scene.render.pixel_aspect_x = scene.render.pixel_aspect_y = 1.0
    scene.render.film_transparent = False
    vs = scene.view_settings
    scene.display_settings.display_device = "sRGB"
    vs.view_transform = "Standard"
    vs.look = "None"
    vs.exposure = 0.0
    vs.gamma = 1.0
    scene.sequencer_colorspace_settings.name = "sRGB"
    scene.render.image_settings.file_format = "JPEG"
    scene.render.image_settings.quality = 90
    scene.render.image_settings.color_mode = "RGB"
    # No metadata (date, time, render time...) in the files: re-running writes the same bytes.
    for name in dir(scene.render):
        if name.startswith("use_stamp"):
            setattr(scene.render, name, False)


def _emission_material(bpy, name, image):
    mat = bpy.data.materials.new(name)
    if hasattr(mat, "use_nodes"):
        try:
            mat.use_nodes = True  # deprecated (always on) in Blender 5
        except Exception:  # noqa: BLE001
            pass
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    nodes.clear()
    tex = nodes.new("ShaderNodeTexImage")
    tex.image = image
    tex.interpolation = "Linear"
    tex.extension = "REPEAT"
    emit = nodes.new("ShaderNodeEmission")
    emit.inputs["Strength"].default_value = 1.0
    out = nodes.new("ShaderNodeOutputMaterial")
    links.new(tex.outputs["Color"], emit.inputs["Color"])
    links.new(emit.outputs["Emission"], out.inputs["Surface"])
    return mat


def build_scene(scene=None, texture_dir=TEXTURE_DIR, sky=(0.55, 0.7, 0.9)):
    """Build the house in ``scene`` (default: the current one) from :func:`faces`, with one
    object per part (house, chimney, crate, lowwall, ground), emission materials on the PNGs
    in ``texture_dir`` (written first if missing) and a plain sky (linear RGB ``sky``).
    Returns ``{part: object}``."""
    import bpy

    scene = scene or bpy.context.scene
    if not all(os.path.exists(os.path.join(texture_dir, n)) for n in TEXTURES):
        write_textures(texture_dir)
    materials = {}
    for name in TEXTURES:
        image = bpy.data.images.load(os.path.join(texture_dir, name), check_existing=True)
        image.colorspace_settings.name = "sRGB"
        materials[name] = _emission_material(bpy, name.removesuffix(".png"), image)
    by_part = {}
    for face in faces():
        by_part.setdefault(face["part"], []).append(face)
    objects = {}
    for part, part_faces in by_part.items():
        verts, polys, uvs, mat_index, mats = [], [], [], [], []
        for face in part_faces:
            start = len(verts)
            verts.extend(map(tuple, face["xyz"]))
            polys.append(list(range(start, start + len(face["xyz"]))))
            uvs.extend(map(tuple, face["uv"]))
            if face["texture"] not in mats:
                mats.append(face["texture"])
            mat_index.append(mats.index(face["texture"]))
        mesh = bpy.data.meshes.new(part)
        mesh.from_pydata(verts, [], polys)
        # Each polygon has its own vertices, so loop i is vertex i: UVs in vertex order.
        layer = mesh.uv_layers.new(name="UVMap")
        loop_vert = np.empty(len(mesh.loops), dtype=np.int32)
        mesh.loops.foreach_get("vertex_index", loop_vert)
        layer.data.foreach_set("uv", np.asarray(uvs, np.float32)[loop_vert].ravel())
        for m in mats:
            mesh.materials.append(materials[m])
        mesh.polygons.foreach_set("material_index", np.asarray(mat_index, np.int32))
        mesh.update()
        obj = bpy.data.objects.new(part, mesh)
        scene.collection.objects.link(obj)
        objects[part] = obj
    world = scene.world or bpy.data.worlds.new("World")
    scene.world = world
    try:
        world.use_nodes = True
    except Exception:  # noqa: BLE001
        pass
    bg = world.node_tree.nodes.get("Background")
    if bg is None:
        bg = world.node_tree.nodes.new("ShaderNodeBackground")
        out = world.node_tree.nodes.get("World Output") or world.node_tree.nodes.new("ShaderNodeOutputWorld")
        world.node_tree.links.new(bg.outputs["Background"], out.inputs["Surface"])
    bg.inputs["Color"].default_value = (*sky, 1.0)
    bg.inputs["Strength"].default_value = 1.0
    return objects
