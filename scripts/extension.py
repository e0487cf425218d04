"""Download the bundled wheels, build the Blender extension zips and check them.

Run with a Python that has the ``bpy`` wheel installed (``bl_pkg``, Blender's extension
builder, ships inside it); ``make extension`` uses ``.venv/bpy45``::

    python scripts/extension.py fetch                    # every wheel the manifest lists
    python scripts/extension.py build --output-dir dist  # fetch, build one zip per platform, validate
    python scripts/extension.py build --platform linux-x64 --python 3.11 --output-dir /tmp/x

The manifest is the single source of truth: the pip arguments for a wheel are derived from
its file name, and a download whose name differs from the listed one is an error (pip may
otherwise silently pick another build of the same release).

``--platform``/``--python`` build from a temporary copy of the source tree whose manifest
lists only the matching wheels: bl_pkg fails on any listed wheel that is missing, so this is
how a test builds the linux zip without downloading all eight SciPy wheels (~300 MB).
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
import tomllib
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
MANIFEST = "blender_manifest.toml"

# Files every add-on zip must carry, and top-level paths none may carry (developer files).
REQUIRED_IN_ZIP = ("blender_manifest.toml", "__init__.py", "addon/__init__.py", "solver/__init__.py")
FORBIDDEN_IN_ZIP = ("tests/", "samples/", "bench/", "scripts/", "requirements/", ".ci/", ".git",
                    ".venv/", "Makefile", "pyproject.toml", "conftest.py", "dist/", "out/")

# Top-level entries never copied into a temporary build tree (large or generated).
_COPY_SKIP = {".git", ".venv", "wheels", "dist", "out", "build", ".pytest_cache", ".hypothesis"}


class ExtensionError(RuntimeError):
    """A download, build or check of the extension failed; the message says which and why."""


# ---------------------------------------------------------------------------------------------
# Manifest and wheel names

def read_manifest(source_dir: Path = REPO) -> dict:
    with open(source_dir / MANIFEST, "rb") as fh:
        return tomllib.load(fh)


def parse_wheel_name(wheel: str) -> dict:
    """Split ``dist-version(-build)?-pytag-abitag-plattag.whl`` (PEP 427) into its fields.

    ``platforms`` is the list of the dotted platform tags (a manylinux wheel has two);
    ``python_versions`` the ``X.Y`` strings of its ``cpXY``/``pyXY`` tags.
    """
    name = Path(wheel).name
    if not name.endswith(".whl"):
        raise ExtensionError(f"parse_wheel_name: {name!r} is not a wheel file name")
    parts = name[:-4].split("-")
    if len(parts) not in (5, 6):
        raise ExtensionError(f"parse_wheel_name: {name!r} does not follow dist-version-py-abi-platform.whl")
    dist, version, python_tag, abi_tag, platform_tag = parts[0], parts[1], *parts[-3:]
    versions = []
    for tag in python_tag.split("."):
        m = re.fullmatch(r"(?:cp|py)(\d)(\d+)", tag)
        if not m:
            raise ExtensionError(f"parse_wheel_name: cannot read a CPython version from {tag!r} in {name!r}")
        versions.append(f"{m[1]}.{m[2]}")
    return {"file": name, "dist": dist, "version": version, "python_versions": versions,
            "abi": abi_tag, "platforms": platform_tag.split(".")}


def blender_platform(wheel: str) -> str:
    """The Blender platform name (``linux-x64``, ``windows-x64``, ``macos-x64``, ``macos-arm64``)."""
    tag = parse_wheel_name(wheel)["platforms"][0]
    if tag.startswith("manylinux") and tag.endswith("x86_64"):
        return "linux-x64"
    if tag == "win_amd64":
        return "windows-x64"
    if tag.startswith("macosx_") and tag.endswith("_x86_64"):
        return "macos-x64"
    if tag.startswith("macosx_") and tag.endswith("_arm64"):
        return "macos-arm64"
    raise ExtensionError(f"blender_platform: no Blender platform known for wheel tag {tag!r} ({wheel})")


def select_wheels(wheels: list[str], platforms: list[str] | None, pythons: list[str] | None) -> list[str]:
    """The manifest entries for the given Blender platforms and ``X.Y`` Python versions (None: all)."""
    chosen = []
    for wheel in wheels:
        info = parse_wheel_name(wheel)
        if platforms and blender_platform(wheel) not in platforms:
            continue
        if pythons and not set(info["python_versions"]) & set(pythons):
            continue
        chosen.append(wheel)
    return chosen


# ---------------------------------------------------------------------------------------------
# Download

def pip_download_args(wheel: str) -> list[str]:
    """``pip download`` arguments that fetch exactly this wheel file (no dependencies)."""
    info = parse_wheel_name(wheel)
    args = ["--only-binary=:all:", "--no-deps", "--implementation", "cp", "--abi", info["abi"],
            "--python-version", info["python_versions"][0]]
    for platform in info["platforms"]:
        args += ["--platform", platform]
    return args + [f"{info['dist']}=={info['version']}"]


def fetch_wheels(wheels: list[str], source_dir: Path = REPO) -> list[Path]:
    """Download the listed wheels (paths relative to ``source_dir``) unless already present."""
    paths = []
    for wheel in wheels:
        target = (source_dir / wheel).resolve()
        paths.append(target)
        if target.is_file() and zipfile.is_zipfile(target):
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=target.parent, prefix=".download-") as tmp:
            cmd = [sys.executable, "-m", "pip", "download", "--quiet", "--disable-pip-version-check",
                   "--dest", tmp, *pip_download_args(wheel)]
            print(f"fetch: {target.name}", flush=True)
            result = subprocess.run(cmd, capture_output=True, text=True)
            got = sorted(p.name for p in Path(tmp).iterdir())
            if result.returncode != 0:
                raise ExtensionError(f"fetch_wheels: pip download failed for {target.name}:\n{result.stderr}")
            if got != [target.name]:
                raise ExtensionError(
                    f"fetch_wheels: asked pip for {target.name} but got {got}; "
                    "correct the wheel name in blender_manifest.toml")
            shutil.move(str(Path(tmp) / target.name), target)
    return paths


# ---------------------------------------------------------------------------------------------
# Build and checks (need bpy for bl_pkg)

def _bl_pkg(args: list[str]) -> None:
    import bpy  # noqa: F401  (puts Blender's bundled add-ons, bl_pkg among them, on sys.path)

    # isort: split
    import bl_pkg

    status = bl_pkg.cli_extension(args)
    if status:
        raise ExtensionError(f"bl_pkg {' '.join(args)} failed (exit status {status})")


def _restricted_source(tmp: Path, wheels: list[str], platforms: list[str]) -> Path:
    """A copy of the source tree whose manifest lists only ``wheels`` and ``platforms``."""
    src = tmp / "src"
    shutil.copytree(REPO, src, ignore=lambda d, names: [n for n in names if Path(d) == REPO and
                                                         (n in _COPY_SKIP or n.endswith(".zip"))])
    for wheel in wheels:
        (src / wheel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / wheel, src / wheel)
    text = (REPO / MANIFEST).read_text()
    listed = "".join(f'  "{w}",\n' for w in wheels)
    text, n_wheels = re.subn(r"(?ms)^wheels\s*=\s*\[.*?\]", f"wheels = [\n{listed}]", text)
    text, n_platforms = re.subn(r"(?m)^platforms\s*=\s*\[.*?\]",
                                "platforms = [" + ", ".join(f'"{p}"' for p in platforms) + "]", text)
    if (n_wheels, n_platforms) != (1, 1):
        raise ExtensionError("build: could not find one 'wheels = [...]' and one 'platforms = [...]' "
                             f"in {MANIFEST} to restrict")
    (src / MANIFEST).write_text(text)
    manifest = tomllib.loads(text)
    if manifest["wheels"] != wheels or manifest["platforms"] != platforms:
        raise ExtensionError("build: the restricted manifest does not list what was asked")
    return src


def check_zip(zip_path: Path, expected_wheels: list[str]) -> dict:
    """Check one built zip holds the add-on, exactly ``expected_wheels`` and no developer files."""
    with zipfile.ZipFile(zip_path) as zf:
        names = zf.namelist()
    missing = [n for n in REQUIRED_IN_ZIP if n not in names]
    forbidden = [n for n in names if n.startswith(FORBIDDEN_IN_ZIP) or "__pycache__" in n]
    wheels_in = sorted(n for n in names if n.endswith(".whl"))
    wheels_expected = sorted(w.removeprefix("./") for w in expected_wheels)
    problems = []
    if missing:
        problems.append(f"missing {missing}")
    if forbidden:
        problems.append(f"developer files {forbidden[:10]}")
    if wheels_in != wheels_expected:
        problems.append(f"wheels {wheels_in}, expected {wheels_expected}")
    if problems:
        raise ExtensionError(f"check_zip: {zip_path.name}: " + "; ".join(problems))
    return {"zip": zip_path.name, "bytes": zip_path.stat().st_size, "files": len(names), "wheels": wheels_in}


def build(output_dir: Path, platforms: list[str] | None = None,
          pythons: list[str] | None = None) -> list[dict]:
    """Fetch the wheels, build one zip per platform into ``output_dir``, validate and check each.

    With ``platforms``/``pythons`` the build runs on a temporary copy restricted to those.
    Returns one ``check_zip`` record per zip.
    """
    manifest = read_manifest()
    all_platforms = manifest["platforms"]
    platforms = platforms or all_platforms
    unknown = sorted(set(platforms) - set(all_platforms))
    if unknown:
        raise ExtensionError(f"build: platforms {unknown} are not in the manifest's {all_platforms}")
    wheels = select_wheels(manifest["wheels"], platforms, pythons)
    fetch_wheels(wheels)
    output_dir = Path(output_dir).resolve()
    output_dir.mkdir(parents=True, exist_ok=True)
    prefix = f"{manifest['id']}-{manifest['version']}-"
    for old in output_dir.glob(prefix + "*.zip"):
        old.unlink()

    restricted = platforms != all_platforms or wheels != manifest["wheels"]
    with tempfile.TemporaryDirectory(prefix="epipole-build-") as tmp:
        source = _restricted_source(Path(tmp), wheels, platforms) if restricted else REPO
        _bl_pkg(["validate", str(source)])
        _bl_pkg(["build", "--source-dir", str(source), "--output-dir", str(output_dir), "--split-platforms"])

    records = []
    for platform in platforms:
        zip_path = output_dir / f"{prefix}{platform.replace('-', '_')}.zip"
        if not zip_path.is_file():
            raise ExtensionError(f"build: bl_pkg did not write {zip_path}")
        _bl_pkg(["validate", str(zip_path)])
        records.append(check_zip(zip_path, select_wheels(wheels, [platform], None)))
    return records


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name in ("fetch", "build"):
        p = sub.add_parser(name)
        p.add_argument("--platform", action="append", help="Blender platform, e.g. linux-x64 (repeatable)")
        p.add_argument("--python", action="append", help="Python version X.Y of the wheels (repeatable)")
        if name == "build":
            p.add_argument("--output-dir", default="dist", type=Path)
    args = parser.parse_args(argv)
    try:
        if args.command == "fetch":
            wheels = select_wheels(read_manifest()["wheels"], args.platform, args.python)
            for path in fetch_wheels(wheels):
                print(f"{path.stat().st_size / 1e6:8.1f} MB  {path.relative_to(REPO)}")
        else:
            for rec in build(args.output_dir, args.platform, args.python):
                print(f"{rec['bytes'] / 1e6:8.1f} MB  {rec['zip']}  ({rec['files']} files; "
                      f"wheels: {', '.join(Path(w).name for w in rec['wheels'])})")
    except ExtensionError as ex:
        print(f"error: {ex}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
