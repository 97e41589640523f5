"""Live updates in an interactive session: a timer that re-shoots when the ray's inputs change.

Every 0.1 s (``bpy.app.timers``; they do not run in background mode) it computes the key of what
the shot depends on (the cursor's or camera's matrix, the ray settings, the algorithm options, the
scene spec); when it differs from the last one, it re-shoots through :func:`.actions.shoot`, which
asks the cache, so only what changed is recomputed. register() adds the timer, unregister()
removes it. The timer keeps no Blender data between calls.
"""

import bpy

INTERVAL = 0.1
_last = {"key": None}


def state_key(context):
    from . import actions

    scene = context.scene
    s = getattr(scene, "raycomplex", None)
    if s is None or not s.live or not s.has_ray:
        return None
    if s.ray_source == "CURSOR":
        ray = tuple(round(v, 6) for row in scene.cursor.matrix for v in row)
    elif s.ray_source == "CAMERA" and actions.ray_camera(scene) is not None:
        ray = tuple(round(v, 6) for row in actions.ray_camera(scene).matrix_world for v in row)
    else:
        ray = (tuple(s.ray_origin), tuple(s.ray_direction), s.ray_model, s.ray_seed)
    opts = (s.ray_source, s.algorithms, s.coherent, s.grid_resolution, s.grid_k, s.grid_cells, s.grid_cell_test, s.grid_mailbox)
    return (scene.name, ray, opts)


def tick():
    from . import actions

    context = bpy.context
    try:
        k = state_key(context)
        if k is not None and k != _last["key"]:
            if _last["key"] is not None and _last["key"][0] == k[0]:
                actions.shoot(context)
            _last["key"] = k
    except Exception as exc:  # keep the timer alive; show the problem once
        print(f"RayComplex live update: {exc}")
        _last["key"] = state_key(context)
    return INTERVAL


def register():
    _last["key"] = None
    if not bpy.app.timers.is_registered(tick):
        bpy.app.timers.register(tick, first_interval=INTERVAL, persistent=True)


def unregister():
    if bpy.app.timers.is_registered(tick):
        bpy.app.timers.unregister(tick)
