"""``python -m solver``: the solver's command line.

Every command exits 0 on success and 1 with the solver's message on a :class:`SolverError`
(bad input the user can fix), so batch scripts can tell them apart from crashes.
"""

import argparse
import sys

from .errors import SolverError


def _two_view(args):
    from .two_view import solve_two_view

    result = solve_two_view(args.project, photos=args.photos)
    if args.output:
        result.save(args.output)
    print(result.summary_text())
    if args.output:
        print(f"result written to {args.output}")


def _reconstruct(args):
    from .reconstruct import reconstruct

    progress = None
    if args.progress:
        def progress(fraction, message):
            print(f"[{100 * fraction:5.1f} %] {message}", file=sys.stderr)

    result = reconstruct(args.project, progress=progress)
    if args.output:
        result.save(args.output)
    print(result.summary_text())
    if args.output:
        print(f"result written to {args.output}")


def _check(args):
    from .project import load_project

    project = load_project(args.project)
    print(
        f"{args.project}: {len(project.photos)} photos, {len(project.point_names)} points, "
        f"{len(project.marks_xy)} marks, {len(project.constraints)} constraints: OK"
    )


def build_parser():
    parser = argparse.ArgumentParser(
        prog="python -m solver",
        description="Epipole's solver: calibrated cameras and 3D points from marked photos.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser("two-view", help="solve two photos of a project (essential matrix, pose, triangulation)")
    p.add_argument("project", help="project file (JSON, format epipole-project)")
    p.add_argument("-o", "--output", help="write the result document (JSON) here")
    p.add_argument("--photos", nargs=2, metavar=("A", "B"), help="the two photos to use (default: the first two)")
    p.set_defaults(run=_two_view)
    p = sub.add_parser(
        "reconstruct", help="solve all photos of a project: cameras, lens, 3D points, outlier marks"
    )
    p.add_argument("project", help="project file (JSON, format epipole-project)")
    p.add_argument("-o", "--output", help="write the result document (JSON, format epipole-result) here")
    p.add_argument("--progress", action="store_true", help="print progress messages on stderr")
    p.set_defaults(run=_reconstruct)
    p = sub.add_parser("check", help="read a project file and report what is wrong with it, if anything")
    p.add_argument("project")
    p.set_defaults(run=_check)
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "run", None):
        parser.print_help()
        return 2
    try:
        args.run(args)
    except SolverError as exc:
        print(f"error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
