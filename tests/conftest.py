"""Fixtures shared by all test folders (no Blender here: tests/solver runs without bpy)."""

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The checkout's root folder (holds blender_manifest.toml)."""
    return REPO_ROOT


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """The project's shared folder: ``$EPIPOLE_SHARED`` or ``<repo>/../shared`` (as CI lays it out).

    Fails, never skips, when it is missing: a test that needs the real data must not pass
    silently on a machine that lacks it.
    """
    path = Path(os.environ.get("EPIPOLE_SHARED", REPO_ROOT.parent / "shared")).resolve()
    if not path.is_dir():
        pytest.fail(f"shared folder not found at {path}: set EPIPOLE_SHARED or put shared/ beside the "
                    "repository", pytrace=False)
    return path


@pytest.fixture(scope="session")
def shared_data(shared_dir) -> Path:
    """``<shared>/data`` (real data sets: zhang1998, homography-pairs, bal, ...); fails if missing."""
    path = shared_dir / "data"
    if not path.is_dir():
        pytest.fail(f"shared data not found at {path}: set EPIPOLE_SHARED or put shared/ beside the "
                    "repository", pytrace=False)
    return path
