"""Cross-check with Blender's own solver (libmv, ``bpy.ops.clip.solve_camera``).

A short synthetic sequence in ONE clip (numbered PNG frames of one size, a camera moving
sideways while it keeps looking at the scene, 30 tracks with markers at the true projections
plus 0.25 px of noise on every frame) is solved by libmv headless, and the same marks (each
frame a photo) by Epipole's Solve operator. Both camera paths are aligned to the truth by the
similarity that maps each solve's 3D points onto the true points (Umeyama), and then both
must match the true camera centres and orientations. Both RMS values are printed (run
pytest with ``-s`` to see them). Measured (bpy 4.5): libmv RMS 0.286 px, Epipole 0.321 px;
both paths 0.36 % of the path length and 0.23 deg from the truth.
"""

import numpy as np
from epipole_helpers import addon_module, write_image

from solver.alignment import apply_similarity, fit_similarity
from solver.blender_camera import camera_pose_from_blender
from solver.camera import intrinsic_matrix
from solver.so3 import rotation_angle_deg
from solver.synthetic import camera_looking_at

W, H, F = 640, 480, 600.0
N_FRAMES, N_TRACKS, NOISE_PX = 15, 30, 0.25
# Agreement with the truth after alignment, as a fraction of the path length, and degrees.
CENTRE_TOL, ANGLE_TOL_DEG = 0.01, 0.5


def truth():
    rng = np.random.default_rng(11)
    X = rng.uniform([-1.5, -1.0, 0.0], [1.5, 1.0, 1.5], size=(N_TRACKS, 3))
    K = intrinsic_matrix(F, F, W / 2, H / 2)
    xs = np.linspace(-1.5, 1.5, N_FRAMES)
    cameras = [camera_looking_at((x, -6.0, 1.5), (0.3 * x, 0.0, 0.7), K, width=W, height=H) for x in xs]
    marks = np.stack([c.project(X) for c in cameras]) + rng.normal(scale=NOISE_PX, size=(N_FRAMES, N_TRACKS, 2))
    assert ((marks > 5) & (marks < [W - 5, H - 5])).all()
    return cameras, X, marks


def aligned_path_errors(points, centres, rotations, X, cameras):
    """(RMS centre error / path length, max orientation error in degrees) after the similarity
    that maps the solved ``points`` onto the true ``X``."""
    s, R, t = fit_similarity(points, X)
    c = apply_similarity(s, R, t, centres)
    true_c = np.array([cam.center for cam in cameras])
    length = np.linalg.norm(true_c[-1] - true_c[0])
    centre = float(np.sqrt(np.mean(np.sum((c - true_c) ** 2, axis=1))) / length)
    # A camera's world->camera rotation Rc becomes Rc @ R.T in the aligned world.
    angle = max(float(rotation_angle_deg(Rc @ R.T, cam.R)) for Rc, cam in zip(rotations, cameras, strict=True))
    return centre, angle


def libmv_solve(bpy, frames, marks):
    clip = bpy.data.movieclips.load(str(frames[0]))
    assert clip.frame_duration == N_FRAMES and tuple(clip.size) == (W, H)
    tracking = clip.tracking
    for j in range(N_TRACKS):
        track = tracking.tracks.new(name=f"p{j:02d}", frame=1)
        for f in range(N_FRAMES):
            x, y = marks[f, j]
            track.markers.insert_frame(f + 1, co=(x / W, 1.0 - y / H))
    tcam = tracking.camera
    tcam.sensor_width = 36.0
    tcam.units = "PIXELS"
    tcam.focal_length_pixels = F
    tcam.principal_point_pixels = (W / 2, H / 2)
    tcam.distortion_model = "POLYNOMIAL"
    tcam.k1 = tcam.k2 = tcam.k3 = 0.0
    obj = tracking.objects.active
    obj.keyframe_a, obj.keyframe_b = 1, N_FRAMES
    settings = tracking.settings
    settings.use_keyframe_selection = False
    settings.refine_intrinsics_focal_length = False
    settings.refine_intrinsics_principal_point = False
    settings.refine_intrinsics_radial_distortion = False
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, N_FRAMES
    window = bpy.context.window_manager.windows[0]
    area = window.screen.areas[0]
    area.type = "CLIP_EDITOR"
    space = area.spaces.active
    space.clip = clip
    region = next(r for r in area.regions if r.type == "WINDOW")
    with bpy.context.temp_override(window=window, area=area, region=region, space_data=space):
        assert bpy.ops.clip.solve_camera() == {"FINISHED"}
    rec = tracking.reconstruction
    assert rec.is_valid and len(rec.cameras) == N_FRAMES
    cams = sorted(rec.cameras, key=lambda c: c.frame)
    poses = [camera_pose_from_blender(np.array(c.matrix)) for c in cams]
    centres = np.array([np.array(c.matrix)[:3, 3] for c in cams])
    by_name = {t.name: t for t in tracking.tracks}
    points = np.array([by_name[f"p{j:02d}"].bundle for j in range(N_TRACKS)])
    assert all(by_name[f"p{j:02d}"].has_bundle for j in range(N_TRACKS))
    return float(rec.average_error), points, centres, [R for R, _ in poses]


def epipole_solve(bpy, tmp_path, frames, marks):
    names = [f.name for f in frames]
    assert bpy.ops.epipole.import_photos(directory=str(tmp_path), files=[{"name": n} for n in names]) == {"FINISHED"}
    ep = bpy.context.scene.epipole
    (group,) = ep.groups
    group.focal_px, group.fix_focal, group.model = F, True, "pinhole"  # what libmv was given
    bridge = addon_module("bridge")
    for f, name in enumerate(names):
        for j in range(N_TRACKS):
            bridge.set_mark(ep.photos[name], f"p{j:02d}", *map(float, marks[f, j]))
    assert bpy.ops.epipole.solve() == {"FINISHED"}
    assert all(p.solved for p in ep.photos)
    points = np.array([ep.points[f"p{j:02d}"].xyz for j in range(N_TRACKS)])
    poses = [camera_pose_from_blender(np.array(ep.photos[n].camera.matrix_world)) for n in names]
    centres = np.array([np.array(ep.photos[n].camera.matrix_world)[:3, 3] for n in names])
    return float(ep.rms), points, centres, [R for R, _ in poses]


def test_libmv_and_epipole_agree_on_the_camera_path(fresh, tmp_path):
    bpy = fresh
    cameras, X, marks = truth()
    frames = [tmp_path / f"frame_{f + 1:04d}.png" for f in range(N_FRAMES)]
    for path in frames:
        write_image(bpy, path, W, H)
    libmv_rms, libmv_points, libmv_centres, libmv_R = libmv_solve(bpy, frames, marks)
    epi_rms, epi_points, epi_centres, epi_R = epipole_solve(bpy, tmp_path, frames, marks)
    libmv_err = aligned_path_errors(libmv_points, libmv_centres, libmv_R, X, cameras)
    epi_err = aligned_path_errors(epi_points, epi_centres, epi_R, X, cameras)
    print(f"\nlibmv solve_camera: RMS {libmv_rms:.4f} px, camera centres off by {100 * libmv_err[0]:.3f} % of the "
          f"path, orientations by {libmv_err[1]:.3f} deg")
    print(f"Epipole solve:      RMS {epi_rms:.4f} px, camera centres off by {100 * epi_err[0]:.3f} % of the "
          f"path, orientations by {epi_err[1]:.3f} deg")
    for name, (centre, angle) in (("libmv", libmv_err), ("Epipole", epi_err)):
        assert centre < CENTRE_TOL, (name, centre)
        assert angle < ANGLE_TOL_DEG, (name, angle)
    # Both see the same noise: the RMS values agree within a factor of 2 (0.25 px per
    # coordinate; libmv's average_error is its own RMS measure).
    assert 0.05 < libmv_rms < 1.0 and 0.05 < epi_rms < 1.0
    assert 0.5 < epi_rms / libmv_rms < 2.0
    # The two solves agree with each other more closely than either with the truth.
    assert np.abs(np.array(libmv_err) - np.array(epi_err)).max() < 0.2 * max(max(libmv_err), max(epi_err))
