"""Epipole's Blender side: panels, operators and properties around the ``solver`` package.

The extension's root package (``bl_ext.<repo>.epipole``) re-exports ``register`` and
``unregister`` from here. Each concern lives in its own module ending in
``register, unregister = bpy.utils.register_classes_factory(classes)``; this module only
registers them in order and unregisters them in reverse.

Registering must stay cheap (well under 100 ms): nothing here or in the modules below
imports SciPy or the solver at module level; ``dependencies`` imports them on first use.
"""

from . import frame_ops, operators, overlays, panels, panorama, properties, solve, surfaces

# Registration order (properties first: operators and panels use ``scene.epipole``);
# unregistered in reverse. ``overlays`` adds the Clip Editor draw handler.
_modules = (properties, operators, solve, frame_ops, panorama, surfaces, overlays, panels)


def register():
    for module in _modules:
        module.register()


def unregister():
    for module in reversed(_modules):
        module.unregister()
