"""Render each visualisation of a small scene to PNG, in background mode (bpy wheel or blender -b).

    .venv/blender/bin/python tests/blender/render/render_visuals.py -- [--out DIR] [--samples N]
    blender -b --python-exit-code 1 -P tests/blender/render/render_visuals.py -- --out DIR

Cycles on the CPU, a few samples, the 'Standard' view transform (so emission colours land in the
image as given); writes scatter.png, shoot.png, grid_cells.png, grid_heat_all.png, voronoi.png,
test_order.png, one still per lesson (lesson_<ID>.png: the lesson's first step from its own framed
view camera; ``--lessons all`` every step, lesson_<ID>_<k>.png) and render.json (the colours to look for
and what each image should show). Default DIR: docs/images; the README's 1280 x 720 images:
``--out docs/img --size 1280 720 --samples 16``.
Instanced spheres (Geometry Nodes) render in Cycles, and their per-point ``rc_color`` reaches the
shader through the Attribute node in instancer mode.
"""

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]


def args():
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    p = argparse.ArgumentParser()
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "images")
    p.add_argument("--samples", type=int, default=8)
    p.add_argument("--size", type=int, nargs=2, default=(400, 300))
    p.add_argument("--lessons", choices=("first", "all", "none"), default="first",
                   help="render each lesson's first step, every step, or none")
    return p.parse_args(argv)


def main():
    a = args()
    import bpy
    from mathutils import Vector

    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    import raycomplex_addon

    registered = hasattr(bpy.types.Scene, "raycomplex")
    if not registered:
        raycomplex_addon.register()
    from raycomplex_addon.blender import geometry

    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    s = scene.raycomplex
    s.n, s.c, s.seed = 150, 4.0, 2
    bpy.ops.raycomplex.scatter()
    from raycomplex_addon.blender import actions

    _, sc = actions.core_scene(scene)
    centre, side = Vector(sc.centre), float(sc.side)
    s.ray_source = "GIVEN"
    s.ray_origin = tuple(Vector(sc.box_lo) + Vector((0.15, 0.2, 0.25)) * side)
    s.ray_direction = tuple((centre + Vector((0.1, 0.0, 0.05)) * side - Vector(s.ray_origin)).normalized())
    s.algorithms = "naive,grid,provocative,voronoi"

    cam = bpy.data.objects.new("Render Camera", bpy.data.cameras.new("Render Camera"))
    scene.collection.objects.link(cam)
    cam.location = centre + Vector((1.3, -1.6, 1.0)) * side
    cam.rotation_euler = (centre - cam.location).to_track_quat("-Z", "Y").to_euler()
    cam.data.lens = 35
    scene.camera = cam
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.rotation_euler = (0.6, 0.2, 0.8)
    scene.collection.objects.link(sun)
    world = bpy.data.worlds.new("World")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.02, 0.02, 0.02, 1.0)
    scene.world = world

    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = a.samples
    scene.cycles.use_denoising = False
    scene.render.resolution_x, scene.render.resolution_y = a.size
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    a.out.mkdir(parents=True, exist_ok=True)

    shots = {}

    def render(name, show):
        t = time.perf_counter()
        scene.render.filepath = str(a.out / f"{name}.png")
        bpy.ops.render.render(write_still=True)
        shots[name] = {"show": show, "seconds": round(time.perf_counter() - t, 2)}

    render("scatter", ["spheres"])
    bpy.ops.raycomplex.shoot_ray()
    render("shoot", ["spheres", "ray", "hit_sphere"])
    bpy.ops.raycomplex.show_grid_cells()
    render("grid_cells", ["spheres", "ray", "hit_sphere", "cells"])
    bpy.ops.raycomplex.clear_visuals()
    bpy.ops.raycomplex.shoot_ray()
    bpy.ops.raycomplex.show_voronoi_regions()
    render("voronoi", ["spheres", "ray", "hit_sphere", "voronoi"])
    bpy.ops.raycomplex.clear_visuals()
    bpy.ops.raycomplex.shoot_ray()
    bpy.ops.raycomplex.show_test_order()
    spheres = actions.sb.spheres_of_scene(scene)
    spheres.hide_render = True  # the tested spheres alone, coloured by order
    render("test_order", ["test_order", "ray", "hit_sphere", "miss"])
    shot = {"hit": int(s.results[0].hit),
            "tests_provocative": int(next(r.n_i for r in s.results if r.algorithm == "provocative"))}
    spheres.hide_render = False
    bpy.ops.raycomplex.clear_visuals()
    s.heat_all = True
    bpy.ops.raycomplex.shoot_ray()
    bpy.ops.raycomplex.show_grid_cells()
    spheres.hide_render = True  # the whole grid's heat alone (with the ray's cells)
    render("grid_heat_all", ["grid_heat_all", "ray", "cells"])
    s.heat_all = False
    lessons = {}
    if a.lessons != "none":
        from raycomplex_addon.blender import lessons as lesson_table

        for name, table in lesson_table.LESSONS.items():
            for k in range(len(table) if a.lessons == "all" else 1):
                t = time.perf_counter()
                lesson_table.run_step(bpy.context, name, k)
                still = f"lesson_{name}" + (f"_{k + 1}" if a.lessons == "all" else "")
                lessons[still] = {"lesson": name, "step": k, "setup_s": round(time.perf_counter() - t, 2),
                                  "title": s.lesson_title, "camera": list(scene.camera.location),
                                  "roles": sorted({o.get("raycomplex_role") for o in scene.objects
                                                   if o.get("raycomplex_role") and not o.hide_render})}
                render(still, lessons[still]["roles"])
    info = {"colours": geometry.COLOURS, "images": shots, "n": sc.n, "lessons": lessons, **shot}
    (a.out / "render.json").write_text(json.dumps(info, indent=1))
    print(json.dumps({k: v["seconds"] for k, v in shots.items()}))
    if not registered:
        raycomplex_addon.unregister()


if __name__ == "__main__":
    main()
    if "bpy" in sys.modules and not sys.modules["bpy"].app.binary_path:
        # the bpy wheel can hang at process exit (a delayed-close thread waits on a condition
        # variable its global destructor destroys): leave without the C exit handlers
        import os

        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)
