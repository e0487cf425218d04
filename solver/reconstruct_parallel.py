"""``reconstruct`` for parallel-projection photos (camera model "orthographic"), notes 4.2-4.4.

Every photo is a parallel camera ``x = A @ [X; 1]`` (``A`` 2 x 4, contract). The solve is the
Tomasi-Kanade factorisation of :func:`~.factorization.factorize_affine` (missing marks: the
largest complete block first, then the rest, then alternation), with the metric upgrade of
scaled orthographic cameras (square pixels, no skew) when there are 3 photos or more. Two
parallel photos give the shape only up to an affine map (notes 4.4), said in a warning.

Outliers: the factorisation is a least-squares method, so a gross mark error spreads over the
solution; the residual test of the perspective pipeline (robust sigma, ``outlier_sigmas``,
``min_outlier_px``) flags marks, and the factorisation is redone without them (up to 3 rounds).

Frame: parallel photos leave a mirror image in depth (the Necker reversal) undetermined. With
3 or more control points both mirror images are fitted to them and the better one is kept;
otherwise the solution is put in the default parallel frame of :mod:`.frame` (first photo
looking along +Y, Z up, points' centroid at the origin, RMS radius 1) and the ambiguity is
reported. Constraints apply as for perspective photos.
"""

import time

import numpy as np

from .errors import NotEnoughData, SolverError
from .factorization import MIN_POINTS, factorize_affine, necker_reversal, orthographic_parameters
from .frame import choose_frame, control_point_frame, default_parallel_frame
from .result import ReconstructionResult

FUNC = "reconstruct"
RAYLEIGH_MEDIAN = 1.1774
MAX_ROUNDS = 3


def _residuals(A, X, photo, point, xy):
    """``(k, 2)`` reprojection minus mark (``A`` indexed by ``photo``)."""
    Ak = A[photo]
    return np.einsum("kij,kj->ki", Ak[:, :, :3], X[point]) + Ak[:, :, 3] - xy


def reconstruct_parallel(proj, opts, progress, cancel, started):
    """Solve a project whose photos are all parallel projections (module docstring)."""
    M, N = len(proj.photos), len(proj.point_names)
    mp, mpt, xy = proj.marks_photo, proj.marks_point, proj.marks_xy
    warnings = []
    timings = {}
    per_photo = np.bincount(mp, minlength=M)
    allowed = per_photo >= MIN_POINTS
    for i in np.flatnonzero(~allowed):
        warnings.append(f"photo {proj.photos[i].name!r} has {per_photo[i]} marks; a parallel photo needs at least "
                        f"{MIN_POINTS}: it was left unsolved")
    photos = np.flatnonzero(allowed)
    if len(photos) < 2:
        raise NotEnoughData(f"{FUNC}: parallel projection needs 2 photos with {MIN_POINTS} marks or more, "
                            f"the project has {len(photos)}")
    per_point = np.bincount(mpt, minlength=N)
    once = np.flatnonzero(per_point == 1)
    if len(once):
        warnings.append(f"{len(once)} point(s) marked on one photo only cannot be solved: "
                        f"{', '.join(repr(proj.point_names[j]) for j in once[:5])}; mark them on a second photo")
    metric = len(photos) >= 3
    if not metric:
        warnings.append("two parallel photos fix the shape only up to an affine map (notes 4.4): it may be sheared or "
                        "stretched in depth; a third photo from another direction gives the metric shape")
    row = np.full(M, -1)
    row[photos] = np.arange(len(photos))
    sel = allowed[mp]
    x = np.full((len(photos), N, 2), np.nan)
    x[row[mp[sel]], mpt[sel]] = xy[sel]
    visible = np.zeros((len(photos), N), bool)
    visible[row[mp[sel]], mpt[sel]] = True

    t0 = time.perf_counter()
    outliers = np.zeros(len(xy), bool)
    limit = np.nan
    for round_ in range(MAX_ROUNDS):
        if cancel is not None and cancel():
            from .errors import Cancelled

            raise Cancelled(f"{FUNC}: cancelled by the caller during the factorisation")
        if progress is not None:
            progress(0.2 + 0.6 * round_ / MAX_ROUNDS, "factorisation of the parallel photos")
        vis = visible.copy()
        vis[row[mp[outliers]], mpt[outliers]] = False
        try:
            A_sub, X = factorize_affine(x, vis, metric=metric)
        except SolverError as exc:
            raise type(exc)(f"{FUNC} (parallel photos {', '.join(proj.photos[i].name for i in photos[:4])}"
                            f"{'...' if len(photos) > 4 else ''}): {exc}") from None
        A = np.zeros((M, 2, 4))
        A[photos] = A_sub
        k = np.flatnonzero(sel & np.isfinite(X[mpt]).all(axis=1))
        err = np.linalg.norm(_residuals(A, X, mp[k], mpt[k], xy[k]), axis=1)
        base = err[~outliers[k]]
        sigma = np.median(base) / RAYLEIGH_MEDIAN if len(base) else 0.0
        limit = max(opts.outlier_sigmas * sigma, opts.min_outlier_px)
        new = np.zeros(len(xy), bool)
        new[k] = err > limit
        if np.array_equal(new, outliers):
            break
        outliers = new
    timings["factorisation"] = time.perf_counter() - t0

    # frame: control points (choosing the mirror image), constraints, or the default
    t0 = time.perf_counter()
    ortho = orthographic_parameters(A[photos])
    if metric:
        mirrored = necker_reversal(A[photos], X)
        frame_a = control_point_frame(X, proj.control_xyz, proj.point_names)[0]
        frame_b = control_point_frame(mirrored[1], proj.control_xyz, proj.point_names)[0]
        if frame_a is not None and frame_b is not None:
            known = np.isfinite(proj.control_xyz).all(axis=1) & np.isfinite(X).all(axis=1)
            err_a = np.linalg.norm(frame_a.apply(X[known]) - proj.control_xyz[known])
            err_b = np.linalg.norm(frame_b.apply(mirrored[1][known]) - proj.control_xyz[known])
            if err_b < err_a:
                A[photos], X = mirrored
                ortho = orthographic_parameters(A[photos])
        else:
            warnings.append("parallel photos cannot tell the shape from its mirror image in depth (the Necker "
                            "reversal); one of the two was chosen: give 3 control points to decide")
    default = default_parallel_frame(ortho.R[0], X)
    eye = -ortho.R[:, 2]  # parallel photos look along R[2]; the scene-to-photo direction is its opposite
    frame, reports, more = choose_frame(X, proj.control_xyz, proj.constraints, proj.point_names, default, eye,
                                        default_report="default frame: first photo looking along +Y, Z up, points' "
                                        "centroid at the origin, RMS radius 1")
    warnings += more
    affine = {int(i): frame.affine(A[i]) for i in photos}
    points = frame.apply(X)
    timings["frame"] = time.perf_counter() - t0
    if outliers.any():
        listed = ", ".join(f"{proj.point_names[mpt[k]]!r} on {proj.photos[mp[k]].name!r}"
                           for k in np.flatnonzero(outliers)[:5])
        warnings.append(f"{int(outliers.sum())} mark(s) flagged as outliers (reprojection error above {limit:.2f} px) "
                        f"and left out of the solve: {listed}")
    unsolved = np.flatnonzero(~np.isfinite(points).all(axis=1) & (per_point >= 2))
    if len(unsolved):
        listed = ", ".join(repr(proj.point_names[j]) for j in unsolved[:5])
        warnings.append(f"{len(unsolved)} point(s) not solved: {listed}")
    stats = {
        "geometry": "parallel" if metric else "parallel (affine shape)",
        "frame": reports,
        "outlier_limit_px": float(limit),
        "timings": timings,
    }
    if progress is not None:
        progress(1.0, "done")
    return ReconstructionResult(proj, [None] * M, points, outliers=outliers, warnings=warnings,
                                seconds=time.perf_counter() - started, stats=stats, affine=affine)
