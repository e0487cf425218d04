"""A synthetic Epipole scene with known cameras for the solve, frame and overlay tests.

Photo files of two sizes are written with Blender's image API and imported with the import
operator; marks are inserted as tracking markers at the true projections (``bridge.set_mark``,
marker co = (x / W, 1 - y / H)).
"""

import numpy as np
from epipole_helpers import addon_module, write_image

from solver.camera import intrinsic_matrix
from solver.synthetic import camera_looking_at

# (name, width, height, focal px, centre): photos of the same size share an intrinsics group
# on import ("unknown WxH"), so they share the true K here too.
PHOTOS = [
    ("a.png", 640, 480, 620.0, (-4.0, -5.5, 2.0)),
    ("b.png", 640, 480, 620.0, (-1.0, -6.5, 2.8)),
    ("c.png", 480, 640, 700.0, (2.0, -6.0, 1.2)),
    ("d.png", 640, 480, 620.0, (4.5, -4.5, 2.5)),
    ("e.png", 480, 640, 700.0, (0.5, -7.0, 4.0)),
]
TARGET = (0.0, 0.0, 0.6)


def true_scene(n_points=20, seed=3, photos=PHOTOS):
    """``(cameras, X (N, 3), names)``: the truth."""
    rng = np.random.default_rng(seed)
    X = rng.uniform([-1.2, -1.0, 0.0], [1.2, 1.0, 1.4], size=(n_points, 3))
    cameras = [camera_looking_at(c, TARGET, intrinsic_matrix(f, f, W / 2, H / 2), width=W, height=H)
               for _, W, H, f, c in photos]
    return cameras, X, [f"p{j:02d}" for j in range(n_points)]


def build_scene(bpy, tmp_path, n_points=20, seed=3, photos=PHOTOS, marks=True, skip=()):
    """Import the photos and place the true marks (except ``(photo, point)`` pairs in ``skip``).

    Returns ``(cameras, X, names, marks {(photo, point): (x, y)})``.
    """
    cameras, X, names = true_scene(n_points, seed, photos)
    for name, W, H, _, _ in photos:
        write_image(bpy, tmp_path / name, W, H)
    assert bpy.ops.epipole.import_photos(directory=str(tmp_path), files=[{"name": p[0]} for p in photos]) \
        == {"FINISHED"}
    bridge = addon_module("bridge")
    ep = bpy.context.scene.epipole
    placed = {}
    if marks:
        for (name, W, H, _, _), cam in zip(photos, cameras, strict=True):
            x = cam.project(X)
            assert ((x > 0) & (x < [W, H])).all(), name
            for point, (u, v) in zip(names, x, strict=True):
                if (name, point) in skip:
                    continue
                bridge.set_mark(ep.photos[name], point, float(u), float(v))
                placed[(name, point)] = (float(u), float(v))
    return cameras, X, names, placed


def solved_xyz(bpy):
    """``{point: xyz}`` from the scene objects (empties, or the point cloud's vertex groups)."""
    ep = bpy.context.scene.epipole
    cloud = bpy.data.objects.get("Epipole Point Cloud")
    if cloud is not None:
        out = {}
        M = np.array(cloud.matrix_world)
        for v in cloud.data.vertices:
            for g in v.groups:
                co = M @ np.append(np.array(v.co), 1.0)
                out[cloud.vertex_groups[g.group].name] = co[:3]
        return out
    return {p.name: np.array(p.empty.location) for p in ep.points if p.empty is not None}


def start_undo(bpy):
    """Headless an operator called from Python pushes no undo step and the first push only
    starts the stack: push twice before the operator and once after it (as the UI does)."""
    bpy.ops.ed.undo_push(message="start undo")
    bpy.ops.ed.undo_push(message="before")
