"""Inside real Blender with its UI (Xvfb, llvmpipe): enable the extension, open the sidebar, select
the RayComplex tab by simulated clicks down the tab column, run scatter and shoot from the panel's
context, and save the X framebuffer (Blender's own screenshot is black under Xvfb).

Writes OUT/gui.json (what could be checked) and OUT/window_*.xwd (converted to PNG by inner.sh).
"""
import json
import shutil
import sys

import addon_utils
import bpy

OUT = sys.argv[sys.argv.index("--") + 1]
FB = "/tmp/fb/Xvfb_screen0"
state = {"step": 0, "clicks": 0, "log": [], "tab": None}


def view3d():
    win = bpy.context.window_manager.windows[0]
    for area in win.screen.areas:
        if area.type == "VIEW_3D":
            region = next(r for r in area.regions if r.type == "UI")
            return win, area, region
    raise RuntimeError("no 3D view")


def click(win, x, y):
    win.event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=y)
    win.event_simulate(type="LEFTMOUSE", value="PRESS", x=x, y=y)
    win.event_simulate(type="LEFTMOUSE", value="RELEASE", x=x, y=y)


def grab(name):
    shutil.copyfile(FB, f"{OUT}/{name}.xwd")
    state["log"].append(f"grabbed {name}")


def finish(ok):
    state["ok"] = ok
    with open(f"{OUT}/gui.json", "w") as f:
        json.dump(state, f, indent=1)
    bpy.ops.wm.quit_blender()


def tick():
    try:
        return _tick()
    except Exception as exc:  # record and stop
        state["error"] = repr(exc)
        finish(False)
        return None


def _tick():
    step = state["step"]
    win, area, region = view3d()
    if step == 0:
        mod = addon_utils.enable("bl_ext.user_default.raycomplex", default_set=True)
        state["enabled"] = mod is not None and hasattr(bpy.context.scene, "raycomplex")
        area.spaces.active.show_region_ui = True
        click(win, win.width // 2, 40)  # closes the splash screen
        state["step"] = 1
        return 1.0
    if step == 1:  # click down the tab column at the sidebar's right edge until RayComplex is active
        state["tab"] = region.active_panel_category
        if state["tab"] == "RayComplex":
            state["step"] = 2
            return 0.5
        if state["clicks"] > 40:
            state["log"].append("RayComplex tab not found")
            state["step"] = 2
            return 0.5
        x = region.x + region.width - 10
        y = region.y + region.height - 30 - 25 * state["clicks"]
        click(win, x, y)
        state["clicks"] += 1
        return 0.3
    if step == 2:
        s = bpy.context.scene.raycomplex
        s.n, s.c, s.seed = 3000, 10.0, 1
        with bpy.context.temp_override(window=win, area=area, region=region):
            state["scatter"] = sorted(bpy.ops.raycomplex.scatter())
            bpy.context.scene.cursor.location = (2.0, 3.0, 4.0)
            bpy.context.scene.cursor.rotation_euler = (2.5, 0.3, 0.6)
            state["shoot"] = sorted(bpy.ops.raycomplex.shoot_ray())
            state["show_grid_cells"] = sorted(bpy.ops.raycomplex.show_grid_cells())
            state["measure"] = sorted(bpy.ops.raycomplex.measure(rays=300))  # the table and plot panels draw too
        state["results"] = {r.algorithm: [int(r.n_i), int(r.steps), r.hit] for r in s.results}
        r3d = area.spaces.active.region_3d
        r3d.view_distance = 60.0
        area.tag_redraw()
        region.tag_redraw()
        state["step"] = 3
        return 4.0  # let the panels settle (they animate to their new heights)
    if step == 3:
        state["tab_final"] = region.active_panel_category
        state["live_timer"] = bpy.app.timers.is_registered(
            sys.modules["bl_ext.user_default.raycomplex.blender.live"].tick)
        grab("window_scatter_shoot")
        state["step"] = 4
        return 0.5
    finish(True)
    return None


bpy.app.timers.register(tick, first_interval=3.0)
