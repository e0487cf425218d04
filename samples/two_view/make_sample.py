"""Make the two-view sample: a synthetic house seen by two photos with known cameras.

Writes ``project.json`` (what an artist would have marked: the projected corners with 0.5 px
noise, a distance constraint for scale) and ``truth.json`` (the true cameras and points, for
``check_result.py``). Run from anywhere: ``python samples/two_view/make_sample.py``.
"""

import json
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", ".."))

from solver.camera import intrinsic_matrix  # noqa: E402
from solver.synthetic import camera_looking_at  # noqa: E402


def house_points(rng):
    """Named corners of a 6 x 4 x 3 m house with a ridge roof, plus points on the walls."""
    w, d, h, ridge = 6.0, 4.0, 3.0, 4.5
    named = {}
    for i, (x, y) in enumerate([(0, 0), (w, 0), (w, d), (0, d)]):
        named[f"ground_{i}"] = (x, y, 0.0)
        named[f"eave_{i}"] = (x, y, h)
    named["ridge_0"] = (0.0, d / 2, ridge)
    named["ridge_1"] = (w, d / 2, ridge)
    for k in range(8):  # window corners on the front (y = 0) and side (x = w) walls
        named[f"front_{k}"] = (rng.uniform(0.5, w - 0.5), 0.0, rng.uniform(0.5, h - 0.5))
        named[f"side_{k}"] = (w, rng.uniform(0.5, d - 0.5), rng.uniform(0.5, h - 0.5))
    return named


def main():
    rng = np.random.default_rng(7)
    named = house_points(rng)
    names = list(named)
    X = np.array([named[n] for n in names])
    width, height, focal = 1600, 1200, 1400.0
    K = intrinsic_matrix(focal, focal, width / 2, height / 2)
    target = np.array([3.0, 2.0, 1.5])
    cams = [
        camera_looking_at([9.0, -9.0, 3.0], target, K, (), width, height),
        camera_looking_at([14.0, -3.5, 4.0], target, K, (), width, height),
    ]
    photos = ["east_a.jpg", "east_b.jpg"]
    marks = []
    for photo, cam in zip(photos, cams, strict=True):
        xy = cam.project(X) + rng.normal(scale=0.5, size=(len(X), 2))
        for name, (x, y) in zip(names, xy, strict=True):
            if 0 <= x <= width and 0 <= y <= height:
                marks.append({"photo": photo, "point": name, "x": round(float(x), 3), "y": round(float(y), 3)})
    project = {
        "format": "epipole-project",
        "version": 1,
        "cameras": {"body": {"model": "pinhole", "focal_px": focal, "fixed": ["focal", "principal_point"]}},
        "photos": [{"name": p, "path": None, "width": width, "height": height, "camera": "body"} for p in photos],
        "points": [{"name": n} for n in names],
        "marks": marks,
        "constraints": [{"type": "distance", "points": ["ground_0", "ground_1"], "value": 6.0}],
    }
    truth = {
        "points": {n: list(map(float, x)) for n, x in zip(names, X, strict=True)},
        "photos": {
            p: {"K": c.K.tolist(), "R": c.R.tolist(), "t": c.t.tolist()} for p, c in zip(photos, cams, strict=True)
        },
        "noise_px": 0.5,
    }
    for name, doc in (("project.json", project), ("truth.json", truth)):
        with open(os.path.join(HERE, name), "w", encoding="utf-8") as fh:
            json.dump(doc, fh, indent=1)
    print(f"wrote {len(marks)} marks of {len(names)} points on {len(photos)} photos to {HERE}")


if __name__ == "__main__":
    main()
