"""Bundle adjustment against Ceres (pycolmap) and SciPy, side by side in one process.

Problems (all solved by every available peer, one after the other, same start):

* ``synthetic 20x2000`` and ``synthetic 50x10000``: cameras on a full ring around a cloud of
  points; a point is seen by the cameras within about 70 degrees of its (random) surface
  normal, so each point has ~8-30 marks; 0.5 px Gaussian noise; start perturbed (0.01 rad
  rotation, 0.05 translation, 0.05 point noise; scene radius 6); fixed K, poses and points
  refined, linear loss.
* ``BAL 49`` (``shared/data/bal/problem-49-7776-pre.txt``, Bundle Adjustment in the Large,
  Agarwal et al. 2010): 49 cameras, 7776 points, 31843 marks; refines pose, f, k1, k2 per
  camera. BAL cameras look down -z (``P = R X + t``, ``p = -P / P.z``, ``f r(p) p`` with
  ``r = 1 + k1 |p|^2 + k2 |p|^4``); converted to ours by ``diag(1, -1, -1)`` on the camera
  frame, and the y of the marks flipped (principal point 0).

Peers: ``pycolmap`` (COLMAP's Ceres bundle adjuster, Levenberg-Marquardt with its automatic
choice of Schur solver; PINHOLE cameras held constant for the synthetic problems, RADIAL
cameras with focal and extra parameters refined for BAL) and
``scipy.optimize.least_squares`` (``method="trf"``, ``tr_solver="lsmr"``, ``x_scale="jac"``,
finite-difference Jacobian with ``jac_sparsity``, as in SciPy's BAL cookbook). Tolerances:
relative cost decrease 1e-6 for all three (Ceres ``function_tolerance``, SciPy ``ftol``,
ours ``function_tolerance``); Ceres' gradient tolerance is its default. Every solution is
scored by the same code: the cost ``0.5 * sum |r|^2`` and the RMS per mark (``solver.bundle.rms``) of the
reprojection error.

Times are wall-clock seconds of the solve call alone (building pycolmap's Reconstruction and
SciPy's sparsity pattern is not timed; our time includes input checks and planning), after
one untimed warm-up solve (the solver imports SciPy lazily on its first call).

Threads are pinned to one for everybody (``OMP_NUM_THREADS``, ``OPENBLAS_NUM_THREADS``,
``MKL_NUM_THREADS`` set to 1 before NumPy is imported; Ceres ``num_threads = 1``): the
reference machine has 2 cores shared with other work, and one thread each keeps the
comparison fair.

Run (pycolmap is a benchmark peer only, never a product dependency)::

    python3.11 -m venv /tmp/bavenv && /tmp/bavenv/bin/pip install numpy scipy pycolmap
    /tmp/bavenv/bin/python bench/bundle.py            # all problems, all peers (~3-5 min)
    /tmp/bavenv/bin/python bench/bundle.py --quick    # the 20x2000 problem only
    /tmp/bavenv/bin/python bench/bundle.py --no-scipy # skip SciPy (the slow peer)

Without pycolmap installed its rows are skipped (and said so).
"""

import os

for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_name] = "1"

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from solver.bundle import bundle_adjust, rms  # noqa: E402
from solver.camera import Camera, intrinsic_matrix  # noqa: E402
from solver.so3 import rotation_from_vector, vector_from_rotation  # noqa: E402
from solver.synthetic import camera_looking_at  # noqa: E402

FTOL = 1e-6
BAL_PATH = Path(os.environ.get("EPIPOLE_SHARED", REPO.parent / "shared")) / "data" / "bal" / "problem-49-7776-pre.txt"


# ---------------------------------------------------------------------------- problems
class Problem:
    """One bundle-adjustment problem: start cameras/points, marks and what to refine."""

    def __init__(self, name, cameras, points, obs_camera, obs_point, obs_xy, refine=()):
        self.name = name
        self.cameras = cameras
        self.points = points
        self.obs_camera = obs_camera
        self.obs_point = obs_point
        self.obs_xy = obs_xy
        self.refine = tuple(refine)

    def residuals(self, cameras, points):
        """Reprojection errors ``(K, 2)``, also for points behind a camera (BAL has a few)."""
        r = np.empty((len(self.obs_camera), 2))
        for j, cam in enumerate(cameras):
            m = self.obs_camera == j
            Xc = points[self.obs_point[m]] @ cam.R.T + cam.t
            r[m] = cam.pixels_from_normalized(Xc[:, :2] / Xc[:, 2:3]) - self.obs_xy[m]
        return r


def ring_problem(n_cameras, n_points, seed=0, noise=0.5, min_cos=0.3):
    rng = np.random.default_rng(seed)
    cameras = []
    for j in range(n_cameras):
        azimuth = 2 * np.pi * j / n_cameras
        elevation = np.radians(25 + rng.uniform(-5, 5))
        center = 6 * np.array(
            [np.cos(azimuth) * np.cos(elevation), np.sin(azimuth) * np.cos(elevation), np.sin(elevation)]
        )
        center += rng.normal(scale=0.1, size=3)
        f = 1000 * rng.uniform(0.95, 1.05)
        K = intrinsic_matrix(f, f, 640 + rng.uniform(-10, 10), 480 + rng.uniform(-10, 10))
        cameras.append(camera_looking_at(center, rng.normal(scale=0.1, size=3), K, (), 1280, 960))
    centers = np.array([c.center for c in cameras])
    X = rng.uniform(-1.5, 1.5, size=(3 * n_points, 3))
    normal = rng.normal(size=X.shape)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    ray = centers[None] - X[:, None]
    ray /= np.linalg.norm(ray, axis=2, keepdims=True)
    visible = np.einsum("nk,nmk->nm", normal, ray) > min_cos
    ok = visible.sum(axis=1) >= 2
    X, visible = X[ok][:n_points], visible[ok][:n_points]
    obs_point, obs_camera = np.nonzero(visible)
    xy = np.empty((len(obs_point), 2))
    for j, cam in enumerate(cameras):
        m = obs_camera == j
        xy[m] = cam.project(X[obs_point[m]])
    xy += rng.normal(scale=noise, size=xy.shape)
    start = [
        Camera(
            c.K,
            rotation_from_vector(rng.normal(scale=0.01, size=3)) @ c.R,
            c.t + rng.normal(scale=0.05, size=3),
            (),
            c.width,
            c.height,
        )
        for c in cameras
    ]
    X0 = X + rng.normal(scale=0.05, size=X.shape)
    return Problem(f"synthetic {n_cameras}x{n_points}", start, X0, obs_camera, obs_point, xy)


def bal_problem(path=BAL_PATH):
    """Read a BAL file and convert it to the contract's conventions (see the module docstring)."""
    with open(path) as f:
        n_cameras, n_points, n_obs = (int(v) for v in f.readline().split())
        obs = np.loadtxt(f, max_rows=n_obs)
        params = np.loadtxt(f).ravel()
    cam_params = params[: 9 * n_cameras].reshape(n_cameras, 9)
    points = params[9 * n_cameras :].reshape(n_points, 3)
    flip = np.diag([1.0, -1.0, -1.0])
    cameras = []
    for rvec, t, (f_, k1, k2) in zip(cam_params[:, :3], cam_params[:, 3:6], cam_params[:, 6:], strict=True):
        R = flip @ rotation_from_vector(rvec)
        cameras.append(Camera(intrinsic_matrix(f_, f_, 0.0, 0.0), R, flip @ t, (k1, k2), 0, 0))
    xy = obs[:, 2:4] * [1.0, -1.0]
    return Problem(
        "BAL 49", cameras, points, obs[:, 0].astype(int), obs[:, 1].astype(int), xy, refine=("focal", "k1", "k2")
    )


# ---------------------------------------------------------------------------- solvers
def run_ours(problem):
    t0 = time.perf_counter()
    res = bundle_adjust(
        problem.cameras,
        problem.points,
        problem.obs_camera,
        problem.obs_point,
        problem.obs_xy,
        refine_intrinsics=problem.refine,
        function_tolerance=FTOL,
    )
    seconds = time.perf_counter() - t0
    return res.cameras, res.points, seconds, res.iterations


def run_pycolmap(problem):
    import pycolmap

    M = len(problem.cameras)
    refine = bool(problem.refine)
    rec = pycolmap.Reconstruction()
    for j, c in enumerate(problem.cameras):
        if refine:  # BAL: f, cx, cy, k1, k2
            cam = pycolmap.Camera(
                model="RADIAL",
                width=max(c.width, 1),
                height=max(c.height, 1),
                params=[c.K[0, 0], c.K[0, 2], c.K[1, 2], c.dist[0], c.dist[1]],
                camera_id=j + 1,
            )
        else:
            cam = pycolmap.Camera(
                model="PINHOLE",
                width=c.width,
                height=c.height,
                params=[c.K[0, 0], c.K[1, 1], c.K[0, 2], c.K[1, 2]],
                camera_id=j + 1,
            )
        rec.add_camera_with_trivial_rig(cam)
    order = np.argsort(problem.obs_camera, kind="stable")
    bounds = np.searchsorted(problem.obs_camera[order], np.arange(M + 1))
    index_in_image = np.empty(len(order), int)
    for j, c in enumerate(problem.cameras):
        sel = order[bounds[j] : bounds[j + 1]]
        index_in_image[sel] = np.arange(len(sel))
        points2d = pycolmap.Point2DList([pycolmap.Point2D(xy) for xy in problem.obs_xy[sel]])
        image = pycolmap.Image(name=str(j), points2D=points2d, camera_id=j + 1, image_id=j + 1)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(pycolmap.Rotation3d(c.R), c.t))
    porder = np.argsort(problem.obs_point, kind="stable")
    pbounds = np.searchsorted(problem.obs_point[porder], np.arange(len(problem.points) + 1))
    point_ids = []
    for i in range(len(problem.points)):
        sel = porder[pbounds[i] : pbounds[i + 1]]
        track = pycolmap.Track(
            [pycolmap.TrackElement(int(problem.obs_camera[k]) + 1, int(index_in_image[k])) for k in sel]
        )
        point_ids.append(rec.add_point3D(problem.points[i], track))
    options = pycolmap.BundleAdjustmentOptions()
    options.refine_focal_length = refine
    options.refine_extra_params = refine
    options.refine_principal_point = False
    options.print_summary = False
    solver_options = options.ceres.solver_options
    solver_options.num_threads = 1
    solver_options.function_tolerance = FTOL
    config = pycolmap.BundleAdjustmentConfig()
    for j in range(M):
        config.add_image(j + 1)
    config.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
    adjuster = pycolmap.create_default_bundle_adjuster(options, config, rec)
    t0 = time.perf_counter()
    summary = adjuster.solve()
    seconds = time.perf_counter() - t0
    ceres = summary.ceres_summary
    cameras = []
    for j, c in enumerate(problem.cameras):
        pose = rec.image(j + 1).cam_from_world()
        matrix = pose.matrix()
        params = rec.camera(j + 1).params
        if refine:
            K, dist = intrinsic_matrix(params[0], params[0], params[1], params[2]), (params[3], params[4])
        else:
            K, dist = c.K, c.dist
        cameras.append(Camera(K, matrix[:, :3], matrix[:, 3], dist, c.width, c.height))
    points = np.array([rec.point3D(pid).xyz for pid in point_ids])
    return cameras, points, seconds, ceres.num_successful_steps + ceres.num_unsuccessful_steps


def run_scipy(problem):
    """SciPy's BAL cookbook: angle-axis, t (and f, k1, k2), points; FD Jacobian with sparsity."""
    import scipy.sparse
    from scipy.optimize import least_squares

    M, N = len(problem.cameras), len(problem.points)
    refine = bool(problem.refine)
    n_cam = 9 if refine else 6
    cam0 = np.array(
        [
            np.concatenate([vector_from_rotation(c.R), c.t] + ([[c.K[0, 0], *c.dist[:2]]] if refine else []))
            for c in problem.cameras
        ]
    )
    fixed_K = np.array([c.K for c in problem.cameras])
    ci, pi, xy = problem.obs_camera, problem.obs_point, problem.obs_xy

    def rotate(points, rvec):
        theta = np.linalg.norm(rvec, axis=1)[:, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            v = np.nan_to_num(rvec / theta)
        dot = np.sum(points * v, axis=1)[:, None]
        cos, sin = np.cos(theta), np.sin(theta)
        return cos * points + sin * np.cross(v, points) + dot * (1 - cos) * v

    def fun(x):
        cams = x[: M * n_cam].reshape(M, n_cam)
        pts = x[M * n_cam :].reshape(N, 3)
        c = cams[ci]
        P = rotate(pts[pi], c[:, :3]) + c[:, 3:6]
        p = P[:, :2] / P[:, 2:3]
        if refine:
            r2 = np.sum(p**2, axis=1)
            proj = p * (c[:, 6] * (1 + c[:, 7] * r2 + c[:, 8] * r2**2))[:, None]
        else:
            K = fixed_K[ci]
            proj = np.column_stack(
                [K[:, 0, 0] * p[:, 0] + K[:, 0, 1] * p[:, 1] + K[:, 0, 2], K[:, 1, 1] * p[:, 1] + K[:, 1, 2]]
            )
        return (proj - xy).ravel()

    rows = np.arange(len(ci))
    A = scipy.sparse.lil_matrix((2 * len(ci), M * n_cam + 3 * N), dtype=int)
    for s in range(n_cam):
        A[2 * rows, ci * n_cam + s] = 1
        A[2 * rows + 1, ci * n_cam + s] = 1
    for s in range(3):
        A[2 * rows, M * n_cam + pi * 3 + s] = 1
        A[2 * rows + 1, M * n_cam + pi * 3 + s] = 1
    x0 = np.concatenate([cam0.ravel(), problem.points.ravel()])
    t0 = time.perf_counter()
    res = least_squares(fun, x0, jac_sparsity=A, method="trf", tr_solver="lsmr", x_scale="jac", ftol=FTOL)
    seconds = time.perf_counter() - t0
    cams = res.x[: M * n_cam].reshape(M, n_cam)
    points = res.x[M * n_cam :].reshape(N, 3)
    cameras = []
    for c, p in zip(problem.cameras, cams, strict=True):
        K = intrinsic_matrix(p[6], p[6], 0.0, 0.0) if refine else c.K
        dist = (p[7], p[8]) if refine else c.dist
        cameras.append(Camera(K, rotation_from_vector(p[:3]), p[3:6], dist, c.width, c.height))
    return cameras, points, seconds, res.nfev


# ---------------------------------------------------------------------------- table
def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="only the 20x2000 synthetic problem")
    parser.add_argument("--no-scipy", action="store_true", help="skip scipy.optimize.least_squares")
    parser.add_argument("--no-bal", action="store_true", help="skip the BAL problem")
    args = parser.parse_args()

    problems = [lambda: ring_problem(20, 2000)]
    if not args.quick:
        problems.append(lambda: ring_problem(50, 10000))
        if not args.no_bal:
            problems.append(bal_problem)
    peers = [("ours", run_ours)]
    try:
        import pycolmap

        peers.append((f"pycolmap {pycolmap.__version__}", run_pycolmap))
    except ImportError:
        print("pycolmap not installed: its rows are skipped (pip install pycolmap in a bench venv)")
    if not args.no_scipy:
        peers.append(("scipy trf/lsmr", run_scipy))

    # Warm-up (not timed): the solver imports SciPy lazily, on its first call.
    warm = ring_problem(5, 50, seed=1)
    bundle_adjust(warm.cameras, warm.points, warm.obs_camera, warm.obs_point, warm.obs_xy)
    print(f"threads pinned to 1 (OMP/OPENBLAS/MKL_NUM_THREADS, Ceres num_threads); ftol {FTOL}")
    header = (
        f"{'problem':<20} {'solver':<17} {'marks':>7} {'time s':>8} {'ours/peer':>9} {'initial rms':>11} "
        f"{'final rms':>10} {'final cost':>13} {'vs best':>9} {'iter':>5}"
    )
    print(header)
    print("-" * len(header))
    for make in problems:
        problem = make()
        initial = rms(problem.residuals(problem.cameras, problem.points))
        rows = []
        for name, run in peers:
            cameras, points, seconds, iterations = run(problem)
            r = problem.residuals(cameras, points)
            rows.append((name, seconds, rms(r), 0.5 * float((r**2).sum()), iterations))
        best = min(row[3] for row in rows)
        ours_time = rows[0][1]
        for name, seconds, final, cost, iterations in rows:
            ratio = "" if name == "ours" else f"{ours_time / seconds:9.3f}"
            print(
                f"{problem.name:<20} {name:<17} {len(problem.obs_camera):>7} {seconds:>8.3f} {ratio:>9} "
                f"{initial:>11.4f} {final:>10.5f} {cost:>13.6e} {100 * (cost / best - 1):>8.4f}% {iterations:>5}"
            )
        sys.stdout.flush()


if __name__ == "__main__":
    main()
