"""RayComplex inside Blender: settings, operators, panels and scene building (thin over the core).

Layout (one concern per module): :mod:`.props` the settings at ``Scene.raycomplex``; :mod:`.ops`
one operator per file; :mod:`.ui` the sidebar panels; :mod:`.actions` what the operators do;
:mod:`.scene_build` the points object, Geometry Nodes instancer, materials and visual objects;
:mod:`.engine` and :mod:`.cache` the bridge to the core with demand-driven caching;
:mod:`.geometry` NumPy helpers; :mod:`.sweep_job` sweeps off the UI thread; :mod:`.live` the timer
re-shooting on change; :mod:`.kernels` the compiled kernels' cache directory and the first compile in
the status bar. Classes are registered in the order of ``classes`` and unregistered in
reverse; unregister() removes the timer and any running sweep.
"""

import bpy

from . import kernels, live, ops, props, ui

classes = (*props.classes, *ops.classes, *ui.classes)


def register():
    kernels.register()  # first: the kernels' cache directory is set before anything is built
    for cls in classes:
        bpy.utils.register_class(cls)
    props.register()
    live.register()


def unregister():
    from .ops.sweep import JOBS

    for job in JOBS.values():
        job.cancel()
    JOBS.clear()
    live.unregister()
    props.unregister()
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
    kernels.unregister()
