"""Build the linux zip, install it into a throwaway Blender user folder, use SciPy from it.

The build runs ``scripts/extension.py build --platform linux-x64 --python 3.11``: a
temporary copy of the checkout whose manifest lists only the linux CPython 3.11 SciPy wheel
(bl_pkg fails on any listed wheel that is missing, and all eight are ~300 MB). It downloads
that one wheel into ``wheels/`` on first use (~38 MB).
"""

import os
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest
from addon_helpers import REPO_ROOT, SUBPROCESS_TIMEOUT_S

LINUX_WHEEL = "wheels/scipy-1.15.3-cp311-cp311-manylinux_2_17_x86_64.manylinux2014_x86_64.whl"
MANIFEST = tomllib.loads((REPO_ROOT / "blender_manifest.toml").read_text())


@pytest.fixture(scope="module")
def linux_zip(tmp_path_factory):
    out = tmp_path_factory.mktemp("dist")
    user = tmp_path_factory.mktemp("blender-user-build")
    proc = subprocess.run(
        [sys.executable, "scripts/extension.py", "build", "--platform", "linux-x64", "--python", "3.11",
         "--output-dir", str(out)],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=SUBPROCESS_TIMEOUT_S,
        env={**os.environ, "BLENDER_USER_RESOURCES": str(user)})
    if proc.returncode != 0:
        pytest.fail(f"build failed ({proc.returncode})\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}",
                    pytrace=False)
    zips = sorted(out.glob("*.zip"))
    assert [z.name for z in zips] == [f"epipole-{MANIFEST['version']}-linux_x64.zip"], proc.stdout
    return zips[0]


def test_linux_zip_holds_the_addon_and_only_the_linux_wheel(linux_zip):
    names = zipfile.ZipFile(linux_zip).namelist()
    for required in ("blender_manifest.toml", "__init__.py", "addon/__init__.py", "addon/panels.py",
                     "addon/dependencies.py", "solver/__init__.py", "solver/camera.py", LINUX_WHEEL):
        assert required in names
    for package in ("addon", "solver"):
        sources = sorted(p.relative_to(REPO_ROOT).as_posix() for p in (REPO_ROOT / package).glob("*.py"))
        assert [s for s in sources if s not in names] == []
    assert [n for n in names if n.endswith(".whl")] == [LINUX_WHEEL]
    developer_files = [n for n in names if n.split("/")[0] in {
        "tests", "samples", "bench", "scripts", "requirements", ".ci", ".git", ".venv", "dist", "out",
        "Makefile", "pyproject.toml", "README.md"} or "__pycache__" in n]
    assert developer_files == []
    assert zipfile.ZipFile(linux_zip).read("__init__.py").decode().strip() == \
        "from .addon import register, unregister"


def test_installed_zip_enables_and_imports_the_bundled_scipy(linux_zip, run_blender_script):
    r = run_blender_script("install_check.py", linux_zip)
    user = Path(r["user_folder"]).resolve()
    python = f"python{sys.version_info[0]}.{sys.version_info[1]}"
    site_packages = user / "extensions" / ".local" / "lib" / python / "site-packages"

    # The venv's own SciPy was hidden, so only a wheel that Blender unpacked can satisfy the import.
    assert r["hidden_before_install"] is True
    assert r["enabled"] is True and r["panel_registered"] is True
    assert Path(r["root_file"]).resolve() == user / "extensions" / "user_default" / "epipole" / "__init__.py"
    assert r["scipy_after_enable"] is False, "enabling imported scipy: import it lazily"
    assert r["scipy_version"] == "1.15.3"
    print(f"scipy {r['scipy_version']} from {r['scipy_file']} (numpy {r['numpy_version']}); "
          f"install {r['install_s']:.1f} s, import {r['import_scipy_s']:.2f} s")
    assert Path(r["scipy_file"]).resolve() == site_packages / "scipy" / "__init__.py"
    assert Path(r["scipy_linalg_file"]).resolve().is_relative_to(site_packages / "scipy")
    assert r["solver_name"] == "bl_ext.user_default.epipole.solver" and r["solver_has_camera"]
    assert Path(r["solver_file"]).resolve().is_relative_to(user / "extensions" / "user_default" / "epipole")
    assert r["disabled"] is True and r["panel_after_disable"] is False and r["disable_errors"] == []
