"""The result document of the contract, built from solved cameras and points.

Residuals, per-photo and per-point RMS and triangulation angles are computed here from the
solution itself, so every solver path reports its errors the same way.
"""

import json

import numpy as np

FORMAT = "epipole-result"
VERSION = 1


def triangulation_angles_deg(centers, points, obs_camera, obs_point, directions=None):
    """Largest angle in degrees between any two rays that see each point.

    ``centers (M, 3)`` camera centres, ``points (N, 3)``, one observation per row of
    ``obs_camera, obs_point``. Points seen by fewer than two cameras get NaN.
    ``directions (M, 3)``, optional: for parallel cameras (no centre) the direction of their
    rays, used where the row of ``centers`` is NaN.
    """
    n = len(points)
    rays = centers[obs_camera] - points[obs_point]
    if directions is not None:
        parallel = ~np.isfinite(centers[obs_camera]).all(axis=1)
        rays[parallel] = directions[obs_camera[parallel]]
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    best = np.full(n, np.nan)
    if len(rays) == 0:
        return best
    # The widest pair of rays of a point includes (nearly) the ray furthest from the mean ray;
    # one pass against that extreme ray keeps this O(K) instead of O(K^2).
    mean = np.zeros((n, 3))
    np.add.at(mean, obs_point, rays)
    mean /= np.maximum(np.linalg.norm(mean, axis=1, keepdims=True), 1e-300)
    dev = np.einsum("ij,ij->i", rays, mean[obs_point])
    order = np.lexsort((dev, obs_point))
    first = np.ones(len(order), dtype=bool)
    first[1:] = obs_point[order][1:] != obs_point[order][:-1]
    extreme = np.empty((n, 3))
    extreme[obs_point[order][first]] = rays[order][first]
    cos = np.clip(np.einsum("ij,ij->i", rays, extreme[obs_point]), -1.0, 1.0)
    angle = np.degrees(np.arccos(cos))
    np.fmax.at(best, obs_point, angle)
    counts = np.bincount(obs_point, minlength=n)
    best[counts < 2] = np.nan
    return best


WORST_MARKS = 3  # marks listed per photo and per point in the result document


class ReconstructionResult:
    """Solved photos and points of a project.

    ``cameras``: one :class:`~.camera.Camera` or ``None`` (unsolved) per photo, in project
    order; ``points (N, 3)`` with NaN rows for unsolved points; ``outliers (K,)`` flags marks;
    ``affine``: ``{photo index: A (2, 4)}`` for solved parallel-projection photos (their entry
    of ``cameras`` is ``None``; ``x = A @ [X; 1]``).
    """

    def __init__(self, project, cameras, points, *, outliers=None, warnings=(), seconds=0.0, stats=None, affine=None):
        self.project = project
        self.cameras = list(cameras)
        self.affine = {int(i): np.asarray(A, dtype=np.float64) for i, A in (affine or {}).items()}
        self.points = np.asarray(points, dtype=np.float64)
        k = len(project.marks_xy)
        self.outliers = np.zeros(k, dtype=bool) if outliers is None else np.asarray(outliers, dtype=bool)
        self.warnings = list(warnings)
        self.seconds = float(seconds)
        self.stats = dict(stats or {})
        self.residuals = self._residuals()

    def _residuals(self):
        """``(K, 2)`` reprojection minus mark, NaN where photo or point is unsolved."""
        p = self.project
        res = np.full((len(p.marks_xy), 2), np.nan)
        for i, cam in enumerate(self.cameras):
            if cam is None:
                continue
            sel = np.flatnonzero(p.marks_photo == i)
            pts = self.points[p.marks_point[sel]]
            ok = np.isfinite(pts).all(axis=1)
            if ok.any():
                res[sel[ok]] = cam.project(pts[ok]) - p.marks_xy[sel[ok]]
        for i, A in self.affine.items():
            sel = np.flatnonzero(p.marks_photo == i)
            pts = self.points[p.marks_point[sel]]
            ok = np.isfinite(pts).all(axis=1)
            res[sel[ok]] = pts[ok] @ A[:, :3].T + A[:, 3] - p.marks_xy[sel[ok]]
        return res

    def solved_photo(self, i):
        """Whether photo ``i`` is solved (perspective camera or parallel ``A``)."""
        return self.cameras[i] is not None or i in self.affine

    def worst_marks(self, index, count, other_index, other_names, key):
        """Per group of marks (``index (K,)`` in ``[0, count)``), the :data:`WORST_MARKS` largest
        residuals as ``[{key: name, "error": px, "outlier": bool}, ...]``, largest first."""
        err = np.linalg.norm(self.residuals, axis=1)
        ok = np.flatnonzero(np.isfinite(err))
        order = ok[np.lexsort((-err[ok], index[ok]))]
        out = [[] for _ in range(count)]
        if not len(order):
            return out
        # rank of each mark within its group (0 = largest error), then keep the first few
        starts = np.flatnonzero(np.r_[True, np.diff(index[order]) != 0])
        rank = np.arange(len(order)) - np.repeat(starts, np.diff(np.r_[starts, len(order)]))
        for k in order[rank < WORST_MARKS]:
            out[index[k]].append({key: other_names[other_index[k]], "error": float(err[k]),
                                  "outlier": bool(self.outliers[k])})
        return out

    @property
    def rms(self):
        """Reprojection RMS in pixels over all solved marks that are not outliers."""
        ok = np.isfinite(self.residuals).all(axis=1) & ~self.outliers
        return float(np.sqrt(np.mean(np.sum(self.residuals[ok] ** 2, axis=1)))) if ok.any() else float("nan")

    def _group_rms(self, index, count):
        sq = np.sum(self.residuals**2, axis=1)
        ok = np.isfinite(sq) & ~self.outliers
        sums = np.bincount(index[ok], weights=sq[ok], minlength=count)
        n = np.bincount(index[ok], minlength=count)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(n > 0, np.sqrt(sums / np.maximum(n, 1)), np.nan)

    def to_json(self):
        """The contract's result document (a dict ready for ``json.dump``)."""
        p = self.project
        photo_rms = self._group_rms(p.marks_photo, len(p.photos))
        point_rms = self._group_rms(p.marks_point, len(p.point_names))
        solved = [i for i in range(len(self.cameras)) if self.solved_photo(i)]
        centers = np.array([c.center if c is not None else [np.nan] * 3 for c in self.cameras]).reshape(-1, 3)
        directions = np.zeros_like(centers)
        for i, A in self.affine.items():
            d = np.cross(A[0, :3], A[1, :3])  # viewing direction of a parallel camera
            directions[i] = d / max(np.linalg.norm(d), 1e-300)
        usable = (np.isin(p.marks_photo, solved) & np.isfinite(self.points[p.marks_point]).all(axis=1)
                  & ~self.outliers)
        angles = np.full(len(p.point_names), np.nan)
        if usable.any():
            angles = triangulation_angles_deg(centers, np.nan_to_num(self.points), p.marks_photo[usable],
                                              p.marks_point[usable], directions)
        photo_worst = self.worst_marks(p.marks_photo, len(p.photos), p.marks_point, p.point_names, "point")
        point_worst = self.worst_marks(p.marks_point, len(p.point_names), p.marks_photo,
                                       [ph.name for ph in p.photos], "photo")
        n_marks = np.bincount(p.marks_photo, minlength=len(p.photos))
        n_outliers = np.bincount(p.marks_photo[self.outliers], minlength=len(p.photos))

        groups = {}
        for i, photo in enumerate(p.photos):
            if i in self.affine and photo.camera not in groups:
                groups[photo.camera] = {"model": "orthographic", "fx": None, "fy": None, "cx": None, "cy": None,
                                        "skew": None, "dist": []}
        for photo, cam in zip(p.photos, self.cameras, strict=True):
            if cam is not None and photo.camera not in groups:
                K = cam.K
                groups[photo.camera] = {
                    "fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "skew": K[0, 1], "dist": list(cam.dist),
                }

        def num(v):
            return None if v is None or not np.isfinite(v) else float(v)

        return {
            "format": FORMAT,
            "version": VERSION,
            "cameras": {
                name: {k: (num(v) if k not in ("dist", "model") else v) for k, v in g.items()}
                for name, g in groups.items()
            },
            "photos": [
                {
                    "name": photo.name,
                    "camera": photo.camera,
                    "solved": self.solved_photo(i),
                    "K": cam.K.tolist() if cam is not None else None,
                    "R": cam.R.tolist() if cam is not None else None,
                    "t": cam.t.tolist() if cam is not None else None,
                    "dist": list(cam.dist) if cam is not None else None,
                    "A": self.affine[i].tolist() if i in self.affine else None,
                    "rms": num(photo_rms[i]),
                    "marks": int(n_marks[i]),
                    "outliers": int(n_outliers[i]),
                    "worst_marks": photo_worst[i],
                }
                for i, (photo, cam) in enumerate(zip(p.photos, self.cameras, strict=True))
            ],
            "points": [
                {
                    "name": name,
                    "xyz": self.points[j].tolist() if np.isfinite(self.points[j]).all() else None,
                    "rms": num(point_rms[j]),
                    "angle_deg": num(angles[j]),
                    "worst_marks": point_worst[j],
                }
                for j, name in enumerate(p.point_names)
            ],
            "marks": [
                {
                    "photo": p.photos[int(ph)].name,
                    "point": p.point_names[int(pt)],
                    "residual": self.residuals[k].tolist() if np.isfinite(self.residuals[k]).all() else None,
                    "outlier": bool(self.outliers[k]),
                }
                for k, (ph, pt) in enumerate(zip(p.marks_photo, p.marks_point, strict=True))
            ],
            "summary": {
                "rms": num(self.rms),
                "photos_solved": len(solved),
                "points_solved": int(np.isfinite(self.points).all(axis=1).sum()),
                "warnings": self.warnings,
                "seconds": self.seconds,
                **self.stats,
            },
        }

    def save(self, path):
        with open(path, "w", encoding="utf-8") as fh:
            json.dump(self.to_json(), fh, indent=1)

    def summary_text(self):
        """A few human-readable lines for the command line."""
        doc = self.to_json()
        s = doc["summary"]
        rms = "n/a" if s["rms"] is None else f"{s['rms']:.3f} px"
        lines = [
            f"solved {s['photos_solved']}/{len(doc['photos'])} photos, "
            f"{s['points_solved']}/{len(doc['points'])} points, RMS {rms}, {s['seconds']:.3f} s"
        ]
        for ph in doc["photos"]:
            state = f"RMS {ph['rms']:.3f} px" if ph["rms"] is not None else "no residuals"
            worst = ph.get("worst_marks") or []
            detail = f", worst {worst[0]['point']} {worst[0]['error']:.2f} px" if worst else ""
            flagged = f", {ph['outliers']} outlier(s)" if ph.get("outliers") else ""
            solved = "solved" if ph["solved"] else "NOT solved"
            lines.append(f"  photo {ph['name']}: {solved}, {state}{detail}{flagged}")
        worst = sorted((m for m in doc["marks"] if m["residual"]), key=lambda m: -np.hypot(*m["residual"]))[:3]
        for m in worst:
            flag = " (outlier)" if m["outlier"] else ""
            lines.append(f"  worst mark: point {m['point']} on {m['photo']}: {np.hypot(*m['residual']):.3f} px{flag}")
        timings = s.get("timings")
        if timings:
            lines.append("  timings: " + ", ".join(f"{k} {v:.3f} s" for k, v in timings.items()))
        lines += [f"  warning: {w}" for w in s["warnings"]]
        return "\n".join(lines)
