"""Operators that draw what a structure did for the current ray, as renderable geometry in the
"RayComplex Visuals" collection, and remove it again.

raycomplex.show_grid_cells: the grid cells the ray visits and the spheres per cell.
raycomplex.show_voronoi_regions: the Voronoi regions the ray walks through.
raycomplex.show_test_order: the provocative algorithm's test order.
raycomplex.clear_visuals: every visualisation (the ray included).
"""

from .. import actions, scene_build
from ._base import RayComplexOperator


# Deliberately parallel: show_grid_cells, show_voronoi_regions and show_test_order share one skeleton
# (Blender registers a class per operator: tooltip, id, label); the work each does is in actions.
class RAYCOMPLEX_OT_show_grid_cells(RayComplexOperator):
    """Show the grid cells the current ray visits (wireframe) and spheres per cell (heat)"""

    bl_idname = "raycomplex.show_grid_cells"
    bl_label = "Grid Cells"

    def run(self, context):
        res = actions.show_grid_cells(context)
        return f"{len(res['cells'])} cells, {res['tests']} tests"


# parallel to show_grid_cells above (one class per Blender operator)
class RAYCOMPLEX_OT_show_voronoi_regions(RayComplexOperator):
    """Show the Voronoi regions the current ray walks through (translucent convex cells)"""

    bl_idname = "raycomplex.show_voronoi_regions"
    bl_label = "Voronoi Regions"

    def run(self, context):
        return f"{len(actions.show_voronoi_regions(context)['cells'])} Voronoi cells"


class RAYCOMPLEX_OT_show_test_order(RayComplexOperator):
    """Show the provocative algorithm's test order for the current ray (one test per frame)"""

    bl_idname = "raycomplex.show_test_order"
    bl_label = "Test Order"

    def run(self, context):
        res = actions.show_test_order(context)
        return f"{res['tests']} tests, first hit at rank {res['hit_rank']}"


class RAYCOMPLEX_OT_clear_visuals(RayComplexOperator):
    """Remove every RayComplex visualisation (the ray included)"""

    bl_idname = "raycomplex.clear_visuals"
    bl_label = "Clear Visuals"

    def run(self, context):
        removed = scene_build.clear_visuals(context.scene)
        spheres = scene_build.spheres_of_scene(context.scene)
        if spheres is not None and "test_order" in spheres.data.attributes:
            spheres.data.attributes.remove(spheres.data.attributes["test_order"])
        return f"removed {removed} objects"


classes = (RAYCOMPLEX_OT_show_grid_cells, RAYCOMPLEX_OT_show_voronoi_regions, RAYCOMPLEX_OT_show_test_order,
           RAYCOMPLEX_OT_clear_visuals)
