"""Compare a two-view result with the sample's ground truth (``truth.json``).

The result is in its own frame (first photo at the origin, scale from the distance
constraint); it is aligned to the truth by the least-squares similarity of the points
(Umeyama) before measuring, so only the shape and the camera placement are judged.
Usage: ``python samples/two_view/check_result.py RESULT.json``.
"""

import json
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", ".."))

from solver.alignment import fit_similarity  # noqa: E402


def main(path):
    with open(path, encoding="utf-8") as fh:
        result = json.load(fh)
    with open(os.path.join(HERE, "truth.json"), encoding="utf-8") as fh:
        truth = json.load(fh)
    names = [p["name"] for p in result["points"] if p["xyz"] is not None]
    est = np.array([p["xyz"] for p in result["points"] if p["xyz"] is not None])
    true = np.array([truth["points"][n] for n in names])
    s, R, t = fit_similarity(est, true)
    err = np.linalg.norm((s * est @ R.T + t) - true, axis=1)
    size = np.linalg.norm(true.max(0) - true.min(0))
    print(f"points vs ground truth after similarity alignment: RMS {np.sqrt(np.mean(err**2)):.4f} m, "
          f"max {err.max():.4f} m ({100 * err.max() / size:.2f} % of the scene size); scale factor {s:.4f}")
    for photo in result["photos"]:
        if not photo["solved"]:
            continue
        Rt, tt = np.array(truth["photos"][photo["name"]]["R"]), np.array(truth["photos"][photo["name"]]["t"])
        c_est = -np.array(photo["R"]).T @ np.array(photo["t"])
        c_true = -Rt.T @ tt
        c_err = np.linalg.norm(s * R @ c_est + t - c_true)
        print(f"  photo {photo['name']}: camera centre error {c_err:.4f} m")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
