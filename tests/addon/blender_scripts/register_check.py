"""Enable the checkout's add-on in a fresh Blender and report what registering cost and imported.

Run by tests/addon/test_register.py in a subprocess (so ``sys.modules`` starts clean whatever
other tests imported) with BLENDER_USER_RESOURCES set to a throwaway folder. Prints one line
``RESULT: {json}``.
"""

import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from addon_helpers import link_checkout  # noqa: E402

ADDON = "bl_ext.dev.epipole"

t0 = time.perf_counter()
import bpy  # noqa: E402

# isort: split
import addon_utils  # noqa: E402  (importable only once bpy has set up sys.path)

import_bpy_s = time.perf_counter() - t0
scipy_before = "scipy" in sys.modules

folder = Path(tempfile.mkdtemp(prefix="epipole-dev-repo-"))
link_checkout(folder)
bpy.context.preferences.extensions.repos.new(name="dev", module="dev", custom_directory=str(folder),
                                             source="USER")

errors = []
t0 = time.perf_counter()
module = addon_utils.enable(ADDON, default_set=True, handle_error=errors.append)
enable_s = time.perf_counter() - t0
if module is None or errors:
    raise SystemExit(f"enable failed: {errors!r}")
scipy_after_enable = "scipy" in sys.modules
solver_after_enable = f"{ADDON}.solver" in sys.modules

# Time register() alone, several times: the first enable also imported the modules.
register_s = []
for _ in range(5):
    module.unregister()
    t0 = time.perf_counter()
    module.register()
    register_s.append(time.perf_counter() - t0)

panel_registered = hasattr(bpy.types, "EPIPOLE_PT_main")
addon_utils.disable(ADDON, default_set=True, handle_error=errors.append)
panel_after_disable = hasattr(bpy.types, "EPIPOLE_PT_main")

print("RESULT: " + json.dumps({
    "import_bpy_s": import_bpy_s,
    "enable_s": enable_s,
    "register_s": register_s,
    "scipy_before": scipy_before,
    "scipy_after_enable": scipy_after_enable,
    "solver_after_enable": solver_after_enable,
    "panel_registered": panel_registered,
    "panel_after_disable": panel_after_disable,
    "errors": [repr(e) for e in errors],
}))
