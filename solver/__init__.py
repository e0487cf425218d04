"""Epipole's solver: multi-view geometry in NumPy and SciPy, no Blender needed.

Conventions and the public names are fixed by the project's contract (``docs/contract.md``
in the shared folder); equation numbers in docstrings refer to the lecture notes "Geometric
Computing in Image Analysis and Visualization". Importing this package loads NumPy only:
SciPy is imported inside the functions that need it, so Blender starts fast.
"""

from .alignment import apply_similarity, fit_similarity
from .bake import bake_texture
from .bundle import BundleResult, bundle_adjust
from .camera import Camera, intrinsic_matrix
from .errors import Cancelled, CheiralityError, DegenerateInput, InvalidInput, NotEnoughData, SolverError
from .essential import decompose_essential, fit_essential, relative_pose
from .factorization import factorize_affine, orthographic_parameters, project_affine
from .fundamental import fit_fundamental, fundamental_7point, projective_cameras, sampson_distance
from .homography import apply_homography, fit_homography
from .mesh import delaunay_mesh, fit_plane, place_on_plane, planar_polygon, rectify_plane_texture
from .panorama import PanoramaSolution, solve_rotations
from .panorama_render import Projection, render_panorama
from .planar_calibration import PlanarCalibration, calibrate_planar
from .project import load_project, save_project
from .ransac import ransac_fundamental, ransac_homography, ransac_pnp, ransac_relative_pose
from .reconstruct import reconstruct
from .resect import decompose_projection, resect
from .result import ReconstructionResult
from .rotating_camera import (
    estimate_pan_angle,
    focal_from_homography,
    rotation_and_focal_from_homography,
    rotation_from_homography,
)
from .space_homography import apply_space_homography, fit_space_homography
from .triangulation import triangulate

__all__ = [
    "Camera",
    "intrinsic_matrix",
    "SolverError",
    "InvalidInput",
    "NotEnoughData",
    "DegenerateInput",
    "CheiralityError",
    "Cancelled",
    "fit_homography",
    "apply_homography",
    "fit_fundamental",
    "fundamental_7point",
    "sampson_distance",
    "fit_essential",
    "decompose_essential",
    "relative_pose",
    "resect",
    "decompose_projection",
    "triangulate",
    "projective_cameras",
    "fit_space_homography",
    "apply_space_homography",
    "factorize_affine",
    "project_affine",
    "orthographic_parameters",
    "calibrate_planar",
    "PlanarCalibration",
    "ransac_homography",
    "ransac_fundamental",
    "ransac_relative_pose",
    "ransac_pnp",
    "bundle_adjust",
    "reconstruct",
    "ReconstructionResult",
    "BundleResult",
    "estimate_pan_angle",
    "rotation_from_homography",
    "focal_from_homography",
    "rotation_and_focal_from_homography",
    "fit_similarity",
    "apply_similarity",
    "solve_rotations",
    "PanoramaSolution",
    "Projection",
    "render_panorama",
    "delaunay_mesh",
    "fit_plane",
    "planar_polygon",
    "rectify_plane_texture",
    "place_on_plane",
    "bake_texture",
    "load_project",
    "save_project",
]
