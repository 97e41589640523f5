"""raycomplex.show_grid_cells: renderable geometry in the "RayComplex Visuals" collection."""

from .. import actions
from ._base import RayComplexOperator


class RAYCOMPLEX_OT_show_grid_cells(RayComplexOperator):
    """Show the grid cells the current ray visits (wireframe) and spheres per cell (heat)"""

    bl_idname = "raycomplex.show_grid_cells"
    bl_label = "Grid Cells"

    def run(self, context):
        res = actions.show_grid_cells(context)
        return f"{len(res['cells'])} cells, {res['tests']} tests"


classes = (RAYCOMPLEX_OT_show_grid_cells,)
