"""The operators, one per file; ``classes`` lists them in registration order.

Stable scripting interface (``bpy.ops.raycomplex.*``): scatter, use_collection, shoot_ray,
show_grid_cells, show_voronoi_regions, show_test_order, clear_visuals, run_sweep, export_results,
and measure, preset.
"""

from . import (clear_visuals, export_results, measure, preset, run_sweep, scatter, shoot_ray, show_grid_cells,
               show_test_order, show_voronoi_regions, use_collection)

classes = (
    *scatter.classes,
    *use_collection.classes,
    *shoot_ray.classes,
    *show_grid_cells.classes,
    *show_voronoi_regions.classes,
    *show_test_order.classes,
    *clear_visuals.classes,
    *measure.classes,
    *preset.classes,
    *run_sweep.classes,
    *export_results.classes,
)
