"""Solve a set of photos and their marks without a UI, and save the scene.

    blender -b --python samples/solve_photos.py -- --photos DIR --project marks.json --out scene.blend
    python samples/solve_photos.py --photos DIR --project marks.json --out scene.blend   (a venv with bpy)

``--project``: an Epipole project file (the contract's JSON: photos, points, marks,
constraints); its photos are looked up in ``--photos`` (by name, then by the file name of their
path) and imported, the marks become tracking markers, the solve runs
(``solver.reconstruct`` where present, else the two-view solve), cameras and point empties are
placed and the .blend is written. Without ``--project``, every JPEG/PNG/TIFF in ``--photos`` is
imported and the scene saved unsolved (mark the points in Blender). ``--result FILE`` also
writes the solver's result document.

Uses an installed and enabled Epipole extension if there is one, else loads this checkout as
the extension ``bl_ext.epipole_batch.epipole``. Exit status 1 with a one-line error on bad input.
"""

import argparse
import contextlib
import importlib
import json
import os
import sys
import tempfile

import bpy

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BATCH_REPO = "epipole_batch"
# Not linked into the temporary extension folder: wheels/ would make Blender unpack SciPy on
# every enable (the solver uses the SciPy it finds: Blender's or the venv's).
_SKIP = {"wheels", ".git", ".venv", "dist", "out"}


def parse_args(argv):
    if "--" in argv:  # blender -b --python solve_photos.py -- ARGS
        argv = argv[argv.index("--") + 1 :]
    elif argv and argv[0].endswith(".py"):  # python solve_photos.py ARGS
        argv = argv[1:]
    else:  # blender without "--": no arguments for the script
        argv = []
    parser = argparse.ArgumentParser(prog="solve_photos.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("--photos", required=True, help="folder holding the photos")
    parser.add_argument("--project", help="Epipole project file (JSON) with the marks")
    parser.add_argument("--out", required=True, help="the .blend to write")
    parser.add_argument("--result", help="also write the solver's result document (JSON) here")
    return parser.parse_args(argv)


def enable_epipole():
    """``(module name, enabled by us)`` of an Epipole extension ready to use."""
    import addon_utils

    for name in bpy.context.preferences.addons.keys():
        if name.startswith("bl_ext.") and name.endswith(".epipole"):
            return name, False
    folder = tempfile.mkdtemp(prefix="epipole-batch-")
    target = os.path.join(folder, "epipole")
    os.mkdir(target)
    for entry in os.listdir(REPO_ROOT):
        if entry not in _SKIP:
            os.symlink(os.path.join(REPO_ROOT, entry), os.path.join(target, entry))
    bpy.context.preferences.extensions.repos.new(
        name=BATCH_REPO, module=BATCH_REPO, custom_directory=folder, source="USER"
    )
    name = f"bl_ext.{BATCH_REPO}.epipole"
    errors = []
    if addon_utils.enable(name, default_set=True, handle_error=errors.append) is None or errors:
        raise RuntimeError(f"cannot enable the Epipole checkout at {REPO_ROOT}: {errors!r}")
    return name, True


@contextlib.contextmanager
def epipole_extension():
    """The module name of a ready Epipole extension; one this script enabled is disabled after
    (a class left registered makes the bpy module hang at exit)."""
    module, ours = enable_epipole()
    try:
        yield module
    finally:
        if ours:
            import addon_utils

            addon_utils.disable(module, default_set=True)


def progress(fraction, message=""):
    print(f"solve_photos: {100 * fraction:5.1f} % {message}", flush=True)


def run(args):
    with epipole_extension() as module:
        bridge = importlib.import_module(f"{module}.addon.bridge")
        photos = importlib.import_module(f"{module}.addon.photos")
        solver = importlib.import_module(f"{module}.solver")
        context = bpy.context
        try:
            if args.project:
                result = bridge.solve_photos(context, args.project, photo_dir=args.photos, progress=progress)
            else:
                names = [f for f in os.listdir(args.photos) if f.lower().endswith(photos.EXTENSIONS)]
                paths = sorted(os.path.join(args.photos, f) for f in names)
                photos.import_photos(context, paths)
                result = None
        except (bridge.EpipoleError, solver.SolverError) as exc:
            print(f"solve_photos: error: {exc}", file=sys.stderr)
            return 1
        if result is not None:
            s = result["summary"]
            rms = "n/a" if s["rms"] is None else f"{s['rms']:.3f} px"
            print(f"solve_photos: solved {s['photos_solved']}/{len(result['photos'])} photos, "
                  f"{s['points_solved']}/{len(result['points'])} points, RMS {rms}")
            for w in context.scene.epipole.warnings:
                print(f"solve_photos: warning: {w.name}")
            if args.result:
                with open(args.result, "w", encoding="utf-8") as fh:
                    json.dump(result, fh, indent=1)
        bpy.ops.wm.save_as_mainfile(filepath=os.path.abspath(args.out))
        print(f"solve_photos: wrote {os.path.abspath(args.out)}")
        return 0


if __name__ == "__main__":
    status = run(parse_args(sys.argv))
    if status:
        sys.exit(status)
