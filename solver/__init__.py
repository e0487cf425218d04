"""Epipole's solver: multi-view geometry in NumPy and SciPy, no Blender needed.

Conventions and the public names are fixed by ``docs/contract.md`` of the project; equation
numbers in docstrings refer to the lecture notes "Geometric Computing in Image Analysis and
Visualization".
"""

from .camera import Camera, intrinsic_matrix
from .errors import Cancelled, CheiralityError, DegenerateInput, InvalidInput, NotEnoughData, SolverError

__all__ = [
    "Camera",
    "intrinsic_matrix",
    "SolverError",
    "InvalidInput",
    "NotEnoughData",
    "DegenerateInput",
    "CheiralityError",
    "Cancelled",
]
