"""The extension's own metadata, read from ``blender_manifest.toml`` (the single source)."""

import functools
import tomllib
from pathlib import Path

# The manifest sits at the extension root, one level above this package, in the checkout
# and in an installed extension alike.
MANIFEST_PATH = Path(__file__).resolve().parent.parent / "blender_manifest.toml"


@functools.cache
def manifest() -> dict:
    """The parsed manifest (read once per session)."""
    with open(MANIFEST_PATH, "rb") as fh:
        return tomllib.load(fh)


def version() -> str:
    """The extension version, e.g. ``"0.1.0"``."""
    return manifest()["version"]
