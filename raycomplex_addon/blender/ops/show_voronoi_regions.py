"""raycomplex.show_voronoi_regions: renderable geometry in the "RayComplex Visuals" collection."""

from .. import actions
from ._base import RayComplexOperator


class RAYCOMPLEX_OT_show_voronoi_regions(RayComplexOperator):
    """Show the Voronoi regions the current ray walks through (translucent convex cells)"""

    bl_idname = "raycomplex.show_voronoi_regions"
    bl_label = "Voronoi Regions"

    def run(self, context):
        return f"{len(actions.show_voronoi_regions(context)['cells'])} Voronoi cells"


classes = (RAYCOMPLEX_OT_show_voronoi_regions,)
