"""Fixtures for the add-on tests (run in a venv with the ``bpy`` wheel: .venv/bpy45, .venv/bpy50).

Blender's user folder (preferences, extension repositories, their site-packages) is sent to a
throwaway folder *before* anything imports bpy, so tests never read or write the developer's
``~/.config/blender``. Tests that need a pristine interpreter (is SciPy imported? an installed
zip) run a script from ``blender_scripts/`` in a subprocess with a user folder of its own.
"""

import json
import os
import shutil
import subprocess
import sys
import tempfile

import pytest
from addon_helpers import (
    DEV_ADDON,
    DEV_REPO_MODULE,
    REPO_ROOT,
    SCRIPTS,
    SUBPROCESS_TIMEOUT_S,
    disable_addon,
    enable_addon,
    link_checkout,
)

if "bpy" in sys.modules:
    raise RuntimeError("bpy was imported before tests/addon/conftest.py could set BLENDER_USER_RESOURCES")

_USER_RESOURCES = tempfile.mkdtemp(prefix="epipole-blender-user-")
os.environ["BLENDER_USER_RESOURCES"] = _USER_RESOURCES

def pytest_unconfigure(config):
    shutil.rmtree(_USER_RESOURCES, ignore_errors=True)


@pytest.fixture(scope="session")
def bpy():
    import bpy

    return bpy


@pytest.fixture(scope="session")
def dev_repo(bpy, tmp_path_factory):
    """An extensions repository ``dev`` whose folder holds ``epipole``, a view of the checkout."""
    folder = tmp_path_factory.mktemp("dev-repo")
    link_checkout(folder)
    repos = bpy.context.preferences.extensions.repos
    # Not removed at the end: removing a repository disables its add-ons again (the add-on is
    # already disabled by then, and Blender prints a warning); the user folder is thrown away.
    return repos.new(name="dev", module=DEV_REPO_MODULE, custom_directory=str(folder), source="USER")


@pytest.fixture(scope="module")
def dev_addon(dev_repo):
    """The checkout's add-on enabled as ``bl_ext.dev.epipole`` (the root package module).

    Disabled in teardown: a class left registered makes Blender hang at interpreter exit.
    """
    module = enable_addon(DEV_ADDON)
    yield module
    disable_addon(DEV_ADDON)


@pytest.fixture
def run_blender_script(tmp_path):
    """Run ``blender_scripts/NAME`` with this venv's Python and a fresh Blender user folder.

    The script prints its findings as one ``RESULT: {json}`` line; returns that dict. Fails
    the test with the script's output when it exits non-zero or prints no result.
    """

    def run(name, *args, env=None):
        user = tmp_path / f"blender-user-{name.removesuffix('.py')}"
        user.mkdir()
        environ = {**os.environ, "BLENDER_USER_RESOURCES": str(user), "PYTHONDONTWRITEBYTECODE": "1"}
        environ.update(env or {})
        proc = subprocess.run([sys.executable, str(SCRIPTS / name), *map(str, args)],
                              capture_output=True, text=True, env=environ, cwd=REPO_ROOT,
                              timeout=SUBPROCESS_TIMEOUT_S)
        results = [line[len("RESULT: "):] for line in proc.stdout.splitlines() if line.startswith("RESULT: ")]
        if proc.returncode != 0 or len(results) != 1:
            pytest.fail(f"{name} exited {proc.returncode}\n--- stdout\n{proc.stdout[-6000:]}\n"
                        f"--- stderr\n{proc.stderr[-6000:]}", pytrace=False)
        return {**json.loads(results[0]), "user_folder": str(user)}

    return run


@pytest.fixture
def fresh(bpy, dev_addon):
    """The add-on enabled and an empty scene, emptied again afterwards."""
    bpy.ops.wm.read_homefile(use_empty=True)
    yield bpy
    bpy.ops.wm.read_homefile(use_empty=True)
