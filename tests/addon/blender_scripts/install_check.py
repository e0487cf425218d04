"""Install a built extension zip into a fresh Blender user folder, enable it, use SciPy, disable it.

Usage: ``python install_check.py ZIP`` with BLENDER_USER_RESOURCES set to a throwaway folder
(tests/addon/test_extension_zip.py does both). Prints one line ``RESULT: {json}``.

Blender's own Python has no SciPy: the extension must bring it as a wheel. The venv running
this script does have SciPy (the solver tests need it), and Blender appends the extensions'
site-packages to ``sys.path`` *after* the venv's, so a plain ``import scipy`` would find the
venv's copy and prove nothing. So before bpy is imported, a finder placed first on
``sys.meta_path`` hides every ``scipy`` outside Blender's user folder; the script checks the
hiding works (``import scipy`` fails before the install) and reports where SciPy came from.
"""

import importlib
import importlib.machinery
import json
import os
import sys
import time
from pathlib import Path

ZIP = Path(sys.argv[1]).resolve()
USER = Path(os.environ["BLENDER_USER_RESOURCES"]).resolve()
ADDON = "bl_ext.user_default.epipole"


class OnlyBlenderUserSciPy:
    """Find ``scipy`` only in ``sys.path`` entries under the Blender user folder."""

    def find_spec(self, name, path=None, target=None):
        if name != "scipy":
            return None
        allowed = [p for p in sys.path if Path(p or ".").resolve().is_relative_to(USER)]
        spec = importlib.machinery.PathFinder.find_spec(name, allowed)
        if spec is None:
            raise ModuleNotFoundError(f"No module named 'scipy' under {USER} (others hidden)", name=name)
        return spec


sys.meta_path.insert(0, OnlyBlenderUserSciPy())

import bpy  # noqa: E402

# isort: split
import addon_utils  # noqa: E402  (importable only once bpy has set up sys.path)

try:
    import scipy  # noqa: F401
    hidden_before_install = False
except ModuleNotFoundError:
    hidden_before_install = True

t0 = time.perf_counter()
bpy.ops.extensions.package_install_files(filepath=str(ZIP), repo="user_default", enable_on_install=True)
install_s = time.perf_counter() - t0

enabled = ADDON in bpy.context.preferences.addons
scipy_after_enable = "scipy" in sys.modules
panel_registered = hasattr(bpy.types, "EPIPOLE_PT_main")

root = sys.modules[ADDON]
dependencies = importlib.import_module(f"{ADDON}.addon.dependencies")
importlib.invalidate_caches()
t0 = time.perf_counter()
scipy_version = dependencies.scipy_version()
import_scipy_s = time.perf_counter() - t0
scipy_file = dependencies.scipy_location()
solver = dependencies.solver_module()
import scipy.linalg  # noqa: E402  (a compiled submodule of the bundled wheel loads too)

result = {
    "hidden_before_install": hidden_before_install,
    "install_s": install_s,
    "enabled": enabled,
    "scipy_after_enable": scipy_after_enable,
    "panel_registered": panel_registered,
    "root_file": root.__file__,
    "scipy_version": scipy_version,
    "import_scipy_s": import_scipy_s,
    "scipy_file": scipy_file,
    "scipy_linalg_file": scipy.linalg.__file__,
    "solver_name": solver.__name__,
    "solver_file": solver.__file__,
    "solver_has_camera": hasattr(solver, "Camera"),
    "numpy_version": sys.modules["numpy"].__version__,
}

errors = []
addon_utils.disable(ADDON, default_set=True, handle_error=errors.append)
result["disabled"] = ADDON not in bpy.context.preferences.addons
result["panel_after_disable"] = hasattr(bpy.types, "EPIPOLE_PT_main")
result["disable_errors"] = [repr(e) for e in errors]
print("RESULT: " + json.dumps(result))
