"""RayComplex: see and measure why ray-shooting heuristics beat worst-case-optimal algorithms.

This package is both the Blender extension and the library:

- ``raycomplex_addon.core`` is the pure-NumPy engine (scenes, rays, algorithms). It never imports
  bpy, so ``import raycomplex_addon.core`` works in any Python with numpy.
- ``raycomplex_addon.blender`` is the user interface inside Blender. It is imported only by
  ``register()`` / ``unregister()`` below, which Blender calls when the extension is enabled or
  disabled.
"""


def register():
    from . import blender

    blender.register()


def unregister():
    from . import blender

    blender.unregister()
