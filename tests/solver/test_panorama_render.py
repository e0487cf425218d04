"""Panorama projections, rendering, blending and exposure (solver/panorama_render.py).

Reference: the procedural "room" of panorama_scene.py evaluated exactly at each output
pixel's ray. (Issue 6 asks for a reference rendered by Cycles' panoramic camera; that is the
Blender side. Here the pattern itself is the reference, which is stricter: no renderer noise.)

PSNR threshold (:func:`psnr_threshold`). The photos are the pattern sampled exactly at their
pixel centres, so a render differs from the reference by (a) bilinear interpolation error, at
most ``h^2 / 8 max|f''|`` per axis with ``h`` = 1 photo pixel = 1 / 460 rad: the checker term
``A tanh(3 sin 12 lon ...)`` has ``|f''| <~ A (3 * 12)^2 = 156 / rad^2``, so <~ 1e-4; (b) the
registration error of the solved rotations, at most 0.1 degree (the solver's criterion) times
the pattern's gradient. The threshold is the PSNR of an error of (a) plus the RMS gradient
over the covered pixels times 0.1 degree (about 44 dB here); photos misregistered by 0.3 degree
fail it (:func:`test_a_wrong_rotation_fails_the_threshold`).
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from panorama_scene import pattern, render_photo, ring_scene

from solver.errors import Cancelled, InvalidInput
from solver.panorama import solve_rotations
from solver.so3 import rotation_from_vector
from solver.panorama_render import (
    box_reduce,
    coordinates_from_rays,
    cylindrical,
    equirectangular,
    exposure_gains,
    fit_projection,
    level_frame,
    planar,
    prefilter_factors,
    projection_rays,
    rays_from_coordinates,
    render_panorama,
    sample_bilinear,
)

N_PHOTOS = 10
ROTATION_TOLERANCE_DEG = 0.1  # the solver's accuracy criterion (test_panorama.py)


def psnr(image, reference, mask):
    err = (image - reference)[mask]
    return 10.0 * np.log10(1.0 / np.mean(err.astype(np.float64) ** 2))


@pytest.fixture(scope="module")
def stitched():
    scene = ring_scene(N_PHOTOS, seed=0)
    sol = solve_rotations(marks=scene["marks"])
    width, height = scene["size"]
    images = [render_photo(R, scene["focal"], width, height) for R in scene["rotations"]]
    # the solver's world is photo 0's camera frame: F = R_0 takes it back to the pattern's world
    frame = scene["rotations"][0].T
    return scene, sol, images, frame


def psnr_threshold(projection, frame, mask):
    """PSNR (dB) of an error equal to the registration error allowed by the solver's criterion:
    ``RMS over the covered pixels of |grad pattern| (per radian) x 0.1 degree``, plus the bilinear
    interpolation bound ``h^2 / 8 max|f''|`` (h = 1 / 460 rad, ``|f''| <~ 156 / rad^2``)."""
    rays = projection_rays(projection, 0, projection.height, 0, projection.width, dtype=np.float64)[mask]
    d = rays / np.linalg.norm(rays, axis=-1, keepdims=True)
    helper = np.zeros_like(d)
    helper[:, 0] = 1.0
    e1 = np.cross(d, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(d, e1)
    eps = 1e-4
    p0 = pattern(d).astype(np.float64)
    g2 = sum(np.sum((pattern(d + eps * e).astype(np.float64) - p0) ** 2, axis=1) for e in (e1, e2)) / eps**2
    g_rms = np.sqrt(np.mean(g2) / 3.0)  # per channel
    error = g_rms * np.radians(ROTATION_TOLERANCE_DEG) + (1.0 / 460.0) ** 2 / 8.0 * 156.0
    return -20.0 * np.log10(error)


def reference_of(projection):
    rays = projection_rays(projection, 0, projection.height, 0, projection.width, dtype=np.float64)
    return pattern(rays / np.linalg.norm(rays, axis=-1, keepdims=True))


def test_equirectangular_matches_the_pattern(stitched):
    scene, sol, images, frame = stitched
    proj = equirectangular(1024)
    image, coverage = render_panorama(images, sol, proj, frame=frame)
    assert image.dtype == np.float32 and image.shape == (512, 1024, 3)
    # the ring covers latitudes within about +-27 degrees at every longitude
    lat = np.degrees((np.arange(512) + 0.5 - 256) / proj.scale)
    assert coverage[np.abs(lat) < 20].all()
    assert not coverage[np.abs(lat) > 45].any()
    assert not image[~coverage].any()
    assert psnr(image, reference_of(proj), coverage) > psnr_threshold(proj, frame, coverage)


def test_cylindrical_matches_the_pattern(stitched):
    scene, sol, images, frame = stitched
    proj = cylindrical(1024, 300)
    image, coverage = render_panorama(images, sol, proj, frame=frame)
    h = (np.arange(300) + 0.5 - 150) / proj.scale  # height on the unit cylinder, tan(latitude)
    assert coverage[np.abs(h) < np.tan(np.radians(20))].all()
    assert not coverage[np.abs(h) > np.tan(np.radians(45))].any()
    assert psnr(image, reference_of(proj), coverage) > psnr_threshold(proj, frame, coverage)


def test_planar_extended_image_plane(stitched):
    """Photos 0, 1, 9 on photo 0's extended image plane (notes 1.4.1)."""
    scene, sol, images, frame = stitched
    keep = [9, 0, 1]
    sub = type(sol)(**{**sol.__dict__, "rotations": sol.rotations[keep], "focals": sol.focals[keep],
                       "principal_points": sol.principal_points[keep], "k1": sol.k1[keep], "sizes": sol.sizes[keep],
                       "photo_names": [sol.photo_names[k] for k in keep]})
    proj = planar(800, 340, 300.0)
    image, coverage = render_panorama([images[k] for k in keep], sub, proj, frame=np.eye(3))
    # the reference in photo 0's frame: pattern(R_0^T ray)
    rays = projection_rays(proj, 0, proj.height, 0, proj.width, dtype=np.float64)
    world = rays @ scene["rotations"][0]
    reference = pattern(world / np.linalg.norm(world, axis=-1, keepdims=True))
    assert coverage.mean() > 0.6
    assert psnr(image, reference, coverage) > psnr_threshold(proj, scene["rotations"][0].T, coverage)


def test_a_wrong_rotation_fails_the_threshold(stitched):
    """The PSNR criterion is sharp enough to see photos misregistered by 0.3 degree."""
    scene, sol, images, frame = stitched
    rng = np.random.default_rng(1)
    axes = rng.normal(size=(N_PHOTOS, 3))
    axes *= np.radians(0.3) / np.linalg.norm(axes, axis=1, keepdims=True)
    bad = type(sol)(**{**sol.__dict__, "rotations": rotation_from_vector(axes) @ sol.rotations})
    proj = equirectangular(1024)
    image, coverage = render_panorama(images, bad, proj, frame=frame)
    assert psnr(image, reference_of(proj), coverage) < psnr_threshold(proj, frame, coverage)


def test_tiles_threads_and_uint8_agree(stitched):
    scene, sol, images, frame = stitched
    proj = equirectangular(512)
    a, ca = render_panorama(images, sol, proj, frame=frame, tile=512)
    b, cb = render_panorama(images, sol, proj, frame=frame, tile=64, workers=2)
    np.testing.assert_array_equal(ca, cb)
    np.testing.assert_allclose(a, b, atol=1e-6)
    as_uint8 = [np.clip(np.rint(im * 255), 0, 255).astype(np.uint8) for im in images]
    c, cc = render_panorama(as_uint8, sol, proj, frame=frame)
    np.testing.assert_array_equal(ca, cc)
    # quantising to 8 bits (0.5 / 255), then rounding the prefilter's block means (0.5 / 255)
    assert np.abs(a - c).max() <= 1.0 / 255 + 1e-6


@pytest.mark.parametrize("workers", [1, 2])
def test_render_reports_progress_and_cancels(stitched, workers):
    scene, sol, images, frame = stitched
    proj = equirectangular(256)
    calls = []
    a, _ = render_panorama(images, sol, proj, frame=frame, tile=64, workers=workers,
                           progress=lambda f, m: calls.append(f))
    b, _ = render_panorama(images, sol, proj, frame=frame, tile=64)
    np.testing.assert_array_equal(a, b)
    assert len(calls) == 8 and calls[-1] == 1.0 and calls == sorted(calls)  # 4 x 2 tiles
    seen = []
    with pytest.raises(Cancelled, match="after 3 of 8 tiles"):
        render_panorama(images, sol, proj, frame=frame, tile=64, workers=workers,
                        progress=lambda f, m: seen.append(f), cancel=lambda: len(seen) >= 3)


def test_feathering_hides_an_exposure_step(stitched):
    """With one photo 20 % brighter, feathering spreads the step over the overlap; the
    largest jump between neighbouring output pixels stays far below the 20 % step."""
    scene, sol, images, frame = stitched
    bright = [im * (1.2 if j == 2 else 1.0) for j, im in enumerate(images)]
    proj = equirectangular(1024)
    feather, cov = render_panorama(bright, sol, proj, frame=frame)
    reference = reference_of(proj)
    ratio = feather[..., 1] / reference[..., 1]
    row = ratio[256][cov[256]]
    assert np.abs(np.diff(row)).max() < 0.02
    average, _ = render_panorama(bright, sol, proj, frame=frame, blend="average")
    row_avg = (average[..., 1] / reference[..., 1])[256][cov[256]]
    assert np.abs(np.diff(row_avg)).max() > 0.05  # a visible seam without feathering


def test_exposure_gains_recover_known_gains(stitched):
    scene, sol, _, frame = stitched
    true_gains = np.array([1.0, 0.9, 1.12, 0.95, 1.05, 0.87, 1.1, 1.0, 0.92, 1.08])
    base_images = stitched[2]  # render_photo(..., gain=g) is g times the photo: reuse them
    images = [im * np.float32(g) for im, g in zip(base_images, true_gains, strict=True)]
    gains = exposure_gains(images, sol, frame=frame)
    corrected = gains * true_gains  # should be one common level
    np.testing.assert_allclose(corrected / corrected.mean(), 1.0, atol=0.02)
    image, coverage = render_panorama(images, sol, equirectangular(1024), frame=frame, gains=gains)
    level = corrected.mean()
    # gain errors within 2 % of intensities <~ 0.65: errors <~ 0.013, 37 dB; registration adds little
    assert psnr(image / level, reference_of(equirectangular(1024)), coverage) > 35.0


def test_level_frame_finds_up(stitched):
    scene, sol, _, _ = stitched
    F = level_frame(sol)
    true_down_in_solver_world = scene["rotations"][0] @ np.array([0.0, 1.0, 0.0])
    angle = np.degrees(np.arccos(np.clip(F[1] @ true_down_in_solver_world, -1, 1)))
    assert angle < 2.0  # cameras tilted and rolled by up to 4 and 3 degrees: their mean error
    np.testing.assert_allclose(F @ F.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(F) > 0


def test_fit_projection_covers_the_photos(stitched):
    _, sol, _, frame = stitched
    proj = fit_projection(sol, "equirectangular", 2048, frame=frame)
    assert proj.width == 2048 and abs(proj.scale - 2048 / (2 * np.pi)) < 1e-9
    lat_extent = proj.height / proj.scale
    assert np.radians(50) < lat_extent < np.radians(70)  # vfov 55 degrees plus tilt
    with pytest.raises(InvalidInput, match="cylindrical or equirectangular"):
        fit_projection(sol, "planar", 800)  # a 360 degree ring has no extended image plane


def test_sample_bilinear_reproduces_pixels_and_linear_ramps():
    rng = np.random.default_rng(0)
    img = rng.random((7, 9, 2)).astype(np.float32)
    jj, ii = np.mgrid[0:7, 0:9]
    out = sample_bilinear(img, ii.ravel() + 0.5, jj.ravel() + 0.5)
    np.testing.assert_allclose(out, img.reshape(-1, 2), atol=1e-6)
    ramp = (0.1 * ii + 0.03 * jj).astype(np.float32)[..., None]
    px, py = rng.uniform(0.5, 8.5, 50), rng.uniform(0.5, 6.5, 50)
    np.testing.assert_allclose(sample_bilinear(ramp, px, py)[:, 0], 0.1 * (px - 0.5) + 0.03 * (py - 0.5), atol=1e-5)


@settings(max_examples=40, deadline=None)
@given(kind=st.sampled_from(["planar", "cylindrical", "equirectangular"]),
       a=st.floats(-3.0, 3.0), b=st.floats(-1.4, 1.4))
def test_projection_coordinates_round_trip(kind, a, b):
    if kind == "planar":
        a, b = np.tan(a / 2.1), np.tan(b)
    ray = rays_from_coordinates(kind, np.array(a), np.array(b))
    a2, b2 = coordinates_from_rays(kind, ray * 3.7)  # any positive scale of the ray
    np.testing.assert_allclose([a2, b2], [a, b], atol=1e-9 * max(1.0, abs(a), abs(b)))


def test_bad_inputs_are_refused(stitched):
    _, sol, images, _ = stitched
    with pytest.raises(InvalidInput, match="one image per photo"):
        render_panorama(images[:3], sol, equirectangular(64))
    with pytest.raises(InvalidInput, match="is 3 x 2"):
        render_panorama([np.zeros((2, 3, 3), np.float32)] * N_PHOTOS, sol, equirectangular(64))
    with pytest.raises(InvalidInput, match="blend"):
        render_panorama(images, sol, equirectangular(64), blend="multiband")
    with pytest.raises(InvalidInput, match="kind"):
        fit_projection(sol, "fisheye")


def test_prefilter_removes_aliasing(stitched):
    """Photos of white noise rendered ~5x smaller: plain bilinear sampling keeps most of the
    noise's variance (aliasing: each output pixel reads a few random photo pixels); the box
    prefilter averages ~25 photo pixels per output pixel, so the variance drops ~25-fold."""
    _, sol, images, frame = stitched
    rng = np.random.default_rng(3)
    noise = [rng.random(im.shape, dtype=np.float32) for im in images]
    proj = equirectangular(512)
    assert prefilter_factors(sol, proj).min() == 5
    plain, cov = render_panorama(noise, sol, proj, frame=frame, prefilter=False)
    filtered, cov2 = render_panorama(noise, sol, proj, frame=frame)
    np.testing.assert_array_equal(cov, cov2)
    var_photo = 1.0 / 12.0
    assert plain[cov].var() > 0.3 * var_photo
    assert filtered[cov].var() < 0.1 * var_photo
    assert abs(filtered[cov].mean() - 0.5) < 0.01


def test_box_reduce_averages_blocks():
    img = np.arange(6 * 9 * 2, dtype=np.float32).reshape(6, 9, 2)
    red = box_reduce(img, 3)
    assert red.shape == (2, 3, 2)
    np.testing.assert_allclose(red[1, 2], img[3:6, 6:9].reshape(-1, 2).mean(axis=0))
    as_uint8 = box_reduce(np.full((4, 4, 3), 255, np.uint8), 2)
    assert as_uint8.dtype == np.uint8 and np.all(as_uint8 == 255)
