"""The checkout loaded as an extension (``bl_ext.dev.epipole``): register, panel, unregister."""

import tomllib
from types import SimpleNamespace

from addon_helpers import DEV_ADDON, REPO_ROOT, disable_addon, enable_addon

def manifest_version():
    with open(REPO_ROOT / "blender_manifest.toml", "rb") as fh:
        return tomllib.load(fh)["version"]


def test_panel_is_registered_in_the_viewport_sidebar(bpy, dev_addon):
    panel = bpy.types.EPIPOLE_PT_main
    assert (panel.bl_space_type, panel.bl_region_type, panel.bl_category) == ("VIEW_3D", "UI", "Epipole")
    assert DEV_ADDON in bpy.context.preferences.addons
    # the sections under it and the Movie Clip Editor panels (their attributes come from mixins)
    for name in ("photos", "project_files", "solve", "panorama", "surfaces"):
        sub = getattr(bpy.types, f"EPIPOLE_PT_{name}")
        assert (sub.bl_space_type, sub.bl_region_type, sub.bl_category, sub.bl_parent_id) == (
            "VIEW_3D", "UI", "Epipole", "EPIPOLE_PT_main"), name
    for name in ("clip_points", "clip_solve"):
        sub = getattr(bpy.types, f"EPIPOLE_PT_{name}")
        assert (sub.bl_space_type, sub.bl_region_type, sub.bl_category) == ("CLIP_EDITOR", "UI", "Epipole"), name


def test_panel_draws_version_from_manifest(bpy, dev_addon):
    labels = []
    layout = SimpleNamespace(label=lambda text="", **_: labels.append(text))
    bpy.types.EPIPOLE_PT_main.draw(SimpleNamespace(layout=layout), bpy.context)
    assert labels == [f"Epipole {manifest_version()}", "No project yet"]


def test_solver_is_the_sibling_package(dev_addon):
    import importlib

    dependencies = importlib.import_module(f"{DEV_ADDON}.addon.dependencies")
    solver = dependencies.solver_module()
    assert solver.__name__ == f"{DEV_ADDON}.solver"
    assert hasattr(solver, "Camera") and hasattr(solver, "SolverError")


def test_disable_unregisters_and_enable_registers_again(bpy, dev_addon):
    for _ in range(2):
        disable_addon(DEV_ADDON)
        assert not hasattr(bpy.types, "EPIPOLE_PT_main")
        assert DEV_ADDON not in bpy.context.preferences.addons
        enable_addon(DEV_ADDON)
        assert hasattr(bpy.types, "EPIPOLE_PT_main")
        assert DEV_ADDON in bpy.context.preferences.addons


def test_registering_does_not_import_scipy(run_blender_script):
    """In a fresh interpreter: enabling must not import SciPy (what keeps registering cheap).

    The time it takes (the issue's budget: 100 ms) is measured by ``bench/register.py``, not
    asserted here: a timed test fails on a loaded machine for reasons that are not the code's.
    """
    result = run_blender_script("register_check.py")
    assert result["errors"] == []
    assert result["scipy_before"] is False
    assert result["scipy_after_enable"] is False, "registering imported scipy: import it lazily"
    assert result["panel_registered"] is True and result["panel_after_disable"] is False
