"""The Cycles peers of ``bench/bake.py`` (issue 5, section 2) checked against the true texture.

The benchmark times ours against two Cycles bakes (``bench/bake_cycles.py``); a ratio means
something only if the peers do what they claim. On the benchmark's scene at a small size (the
textured cube with a red box between photo 0 and the cube; 6 photos of 320 x 240, 256^2):

* ``cycles_visibility_blend_bake`` (a point light per photo and a material projecting the
  photo: visibility by shadow rays, weights, blend) reproduces the true texture (measured
  35.8 dB; ours 41.6 dB) and puts none of the box's red on the cube;
* the plain projection bake, every face from photo 0, paints the box's red on the cube
  (measured 8173 texels): the visibility test of the first is real, not a property of the scene.

The bakes reset Blender to factory settings, so they run in a subprocess
(``blender_scripts/bake_cycles_peer.py``). Blender 4.5 only: the benchmark runs on 4.5
(``make bench-bake``). In 5.0 the same bakes come out at 33.8 dB: its bakes light faces from
behind (a plane lit from behind: 0.04 in 5.0, 0 in 4.5; the materials now mask faces turned away
from the camera, which took 5.0 from 33.0 dB) and, in photo 0's bake, light the part of the cube the
box hides (3903 lit texels on that face, against 1669 in 4.5): a shadow ray through a face from its
back seems not to count there; not investigated further.
"""

import json
import os
import subprocess
import sys

import pytest
from addon_helpers import REPO_ROOT, SCRIPTS, SUBPROCESS_TIMEOUT_S


@pytest.fixture(scope="module")
def peer(bpy, tmp_path_factory):
    if bpy.app.version >= (5, 0, 0):
        pytest.skip("the Cycles same-job peer is checked on Blender 4.5, the benchmark's version")
    user = tmp_path_factory.mktemp("blender-user")
    env = {**os.environ, "BLENDER_USER_RESOURCES": str(user), "PYTHONDONTWRITEBYTECODE": "1"}
    proc = subprocess.run([sys.executable, str(SCRIPTS / "bake_cycles_peer.py")], capture_output=True, text=True,
                          env=env, cwd=REPO_ROOT, timeout=SUBPROCESS_TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT "))
    return json.loads(line[len("RESULT "):])


def test_cycles_same_job_bake_matches_the_true_texture(peer):
    same = peer["same"]
    assert peer["bake_calls"] == 12  # two per photo
    assert same["covered"] >= 0.99 * peer["texels"]
    assert same["psnr"] >= 33.0, same
    assert same["red_on_cube"] == 0, "the shadow rays did not hide the red box from the cube"
    # ours is at least as good on the same texels (the benchmark's quality condition)
    assert peer["ours"]["psnr"] >= same["psnr"]
    assert peer["ours"]["red_on_cube"] == 0


def test_projection_without_visibility_paints_the_occluder(peer):
    assert peer["photo0"]["red_on_cube"] > 1000, peer["photo0"]
