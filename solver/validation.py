"""Input checks shared by the public functions.

They turn whatever the caller passed into float64 arrays of the documented shape and raise a
:class:`~.errors.SolverError` that names the argument (and the offending row) otherwise.
"""

import numpy as np

from .errors import InvalidInput, NotEnoughData


def as_points(values, dim, name, *, func=None, min_count=0, allow_nan=False):
    """Return ``values`` as a float64 ``(N, dim)`` array, checked.

    ``func`` names the calling function in messages. ``min_count`` raises
    :class:`NotEnoughData`. NaN or infinite entries raise :class:`InvalidInput` naming the
    first bad row, unless ``allow_nan`` (NaN then marks a missing value; inf is still refused).
    """
    where = f"{func}: " if func else ""
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{where}{name} must be numbers, got {type(values).__name__}") from exc
    if arr.ndim == 1 and arr.size == dim:
        arr = arr.reshape(1, dim)
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise InvalidInput(f"{where}{name} must have shape (N, {dim}), got {arr.shape}")
    bad = ~np.isfinite(arr) if not allow_nan else np.isinf(arr)
    if bad.any():
        row = int(np.argmax(bad.any(axis=1)))
        raise InvalidInput(
            f"{where}{name} row {row} is {arr[row].tolist()}; "
            "remove or fix points with NaN or infinite coordinates"
        )
    if arr.shape[0] < min_count:
        raise NotEnoughData(f"{where}needs {min_count} points in {name}, got {arr.shape[0]}")
    return arr


def as_matrix(values, shape, name, *, func=None):
    """Return ``values`` as a finite float64 array of exactly ``shape``."""
    where = f"{func}: " if func else ""
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{where}{name} must be numbers, got {type(values).__name__}") from exc
    if arr.shape != tuple(shape):
        raise InvalidInput(f"{where}{name} must have shape {tuple(shape)}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise InvalidInput(f"{where}{name} contains NaN or infinite values")
    return arr


def as_point_pairs(a, b, dim_a, dim_b, names, *, func, min_count):
    """Check two matched point arrays: same length, finite, at least ``min_count`` rows.

    ``min_count`` counts pairs, so the message reads e.g. ``fit_homography needs 4 point
    pairs, got 3``.
    """
    a = as_points(a, dim_a, names[0], func=func)
    b = as_points(b, dim_b, names[1], func=func)
    if a.shape[0] != b.shape[0]:
        raise InvalidInput(
            f"{func}: {names[0]} has {a.shape[0]} points but {names[1]} has {b.shape[0]}; "
            "give one row per correspondence"
        )
    if a.shape[0] < min_count:
        raise NotEnoughData(f"{func} needs {min_count} point pairs, got {a.shape[0]}")
    return a, b
