"""Lazy access to the add-on's heavy dependencies: SciPy (a bundled wheel) and the solver.

Nothing is imported at module level: enabling the add-on must not pay for SciPy. Blender
extracts the wheels listed in ``blender_manifest.toml`` into the extensions'
``site-packages`` when the extension is enabled, so by the time an operator runs, ``import
scipy`` resolves there (or in Blender's own Python, if a user installed one).
"""


def scipy_version() -> str:
    """Import SciPy (first call only) and return its version string, e.g. ``"1.15.3"``."""
    import scipy

    return scipy.__version__


def scipy_location() -> str:
    """The file SciPy was imported from (tells a bundled wheel from another install)."""
    import scipy

    return scipy.__file__


def solver_module():
    """The ``solver`` package that ships beside ``addon`` (``bl_ext.<repo>.epipole.solver``)."""
    from .. import solver

    return solver
