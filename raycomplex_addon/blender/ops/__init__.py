"""The operators, grouped by what they do; ``classes`` lists them in registration order.

:mod:`.scene` makes the scene (scatter, use_collection), :mod:`.lesson` runs the lessons (lesson_start,
lesson_next, preset), :mod:`.ray` shoots rays (shoot_ray),
:mod:`.visuals` draws and clears what a structure did (show_grid_cells, show_voronoi_regions,
show_test_order, clear_visuals), :mod:`.sweep` measures and exports (measure, run_sweep, export_results).
Each operator is a thin call into one action of :mod:`..actions`.

Stable scripting interface (``bpy.ops.raycomplex.*``): scatter, use_collection, shoot_ray,
show_grid_cells, show_voronoi_regions, show_test_order, clear_visuals, run_sweep, export_results,
and measure, preset, lesson_start, lesson_next.
"""

from . import lesson, ray, scene, sweep, visuals

classes = (  # the registration order of the one-file-per-operator layout, kept
    scene.RAYCOMPLEX_OT_scatter,
    scene.RAYCOMPLEX_OT_use_collection,
    ray.RAYCOMPLEX_OT_shoot_ray,
    visuals.RAYCOMPLEX_OT_show_grid_cells,
    visuals.RAYCOMPLEX_OT_show_voronoi_regions,
    visuals.RAYCOMPLEX_OT_show_test_order,
    visuals.RAYCOMPLEX_OT_clear_visuals,
    sweep.RAYCOMPLEX_OT_measure,
    lesson.RAYCOMPLEX_OT_preset,
    lesson.RAYCOMPLEX_OT_lesson_start,
    lesson.RAYCOMPLEX_OT_lesson_next,
    sweep.RAYCOMPLEX_OT_run_sweep,
    sweep.RAYCOMPLEX_OT_export_results,
)
