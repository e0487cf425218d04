"""Constants and helpers for the add-on tests (imported by conftest.py and the test modules)."""

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = Path(__file__).resolve().parent / "blender_scripts"

DEV_REPO_MODULE = "dev"
DEV_ADDON = f"bl_ext.{DEV_REPO_MODULE}.epipole"

# A subprocess that does not end in this time has hung (e.g. a class left registered).
SUBPROCESS_TIMEOUT_S = 600


def link_checkout(repo_folder):
    """Make ``repo_folder/epipole`` a view of the checkout: symlinks to its top-level entries.

    ``wheels/`` is left out on purpose: with it, every enable unpacks SciPy (~100 MB) into the
    extensions' site-packages and every disable removes it again (seconds each). The wheels
    are tested on the built zip (test_extension_zip.py); here the venv's SciPy serves.
    """
    target = Path(repo_folder) / "epipole"
    target.mkdir()
    for entry in REPO_ROOT.iterdir():
        if entry.name not in {"wheels", ".git", ".venv", "dist", "out"}:
            (target / entry.name).symlink_to(entry, target_is_directory=entry.is_dir())
    return target


def enable_addon(module_name):
    """``addon_utils.enable`` that fails the test on any error instead of printing it."""
    import addon_utils

    errors = []
    module = addon_utils.enable(module_name, default_set=True, handle_error=errors.append)
    if module is None or errors:
        pytest.fail(f"enabling {module_name} failed: {errors!r}", pytrace=False)
    return module


def disable_addon(module_name):
    import addon_utils

    errors = []
    addon_utils.disable(module_name, default_set=True, handle_error=errors.append)
    if errors:
        pytest.fail(f"disabling {module_name} failed: {errors!r}", pytrace=False)


def run_sample_script(script, tmp_path, *args):
    """Run ``samples/<script>`` with this venv's Python, a Blender user folder of its own under
    ``tmp_path`` and ``tmp_path`` as the working directory; returns the CompletedProcess."""
    import os
    import subprocess
    import sys

    user = tmp_path / "blender-user"
    user.mkdir(exist_ok=True)
    env = {**os.environ, "BLENDER_USER_RESOURCES": str(user), "PYTHONDONTWRITEBYTECODE": "1"}
    return subprocess.run([sys.executable, str(REPO_ROOT / "samples" / script), *map(str, args)],
                          capture_output=True, text=True, env=env, cwd=tmp_path, timeout=SUBPROCESS_TIMEOUT_S)
