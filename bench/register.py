"""How long enabling the add-on and ``register()`` take, against the issue's 100 ms budget.

Runs ``tests/addon/blender_scripts/register_check.py`` (a fresh interpreter with a throwaway
Blender user folder, the checkout loaded as extension ``bl_ext.dev.epipole``) a few times with
this Python, which must have ``bpy``: ``make bench-register`` runs it under the bpy 4.5 and 5.0
venvs. Prints the best and worst of the runs.
"""

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "tests" / "addon" / "blender_scripts" / "register_check.py"
BUDGET_S = 0.100


def run_once():
    with tempfile.TemporaryDirectory(prefix="epipole-bench-user-") as user:
        env = {**os.environ, "BLENDER_USER_RESOURCES": user}
        out = subprocess.run([sys.executable, str(SCRIPT)], capture_output=True, text=True, env=env, cwd=ROOT,
                             check=True).stdout
    line = next(line for line in out.splitlines() if line.startswith("RESULT: "))
    return json.loads(line[len("RESULT: "):])


def main(runs=5):
    import bpy

    results = [run_once() for _ in range(runs)]
    enable = sorted(r["enable_s"] for r in results)
    register = sorted(min(r["register_s"]) for r in results)
    print(f"bpy {bpy.app.version_string}: {runs} fresh interpreters")
    print(f"  enable (import modules + register): best {enable[0] * 1e3:.1f} ms, worst {enable[-1] * 1e3:.1f} ms"
          f"  (budget {BUDGET_S * 1e3:.0f} ms: {'met' if enable[-1] < BUDGET_S else 'NOT met'})")
    print(f"  register() alone: best {register[0] * 1e6:.0f} us, worst {register[-1] * 1e6:.0f} us")
    print(f"  SciPy imported by enabling: {any(r['scipy_after_enable'] for r in results)}")


if __name__ == "__main__":
    main()
