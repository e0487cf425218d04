"""Importing the solver must not load SciPy: the add-on imports it while Blender starts."""

import pkgutil
import subprocess
import sys

import solver


def test_no_solver_module_imports_scipy_at_import_time(repo_root):
    names = [f"solver.{m.name}" for m in pkgutil.iter_modules(solver.__path__) if m.name != "__main__"]
    code = (
        "import importlib, sys\n"
        f"for name in {names!r}:\n"
        "    importlib.import_module(name)\n"
        "    assert 'scipy' not in sys.modules, name + ' imported scipy at module level'\n"
    )
    run = subprocess.run([sys.executable, "-c", code], cwd=repo_root, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert len(names) > 20  # the loop really ran over the package
