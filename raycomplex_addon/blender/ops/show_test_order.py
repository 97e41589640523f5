"""raycomplex.show_test_order: renderable geometry in the "RayComplex Visuals" collection."""

from .. import actions
from ._base import RayComplexOperator


class RAYCOMPLEX_OT_show_test_order(RayComplexOperator):
    """Show the provocative algorithm's test order for the current ray (one test per frame)"""

    bl_idname = "raycomplex.show_test_order"
    bl_label = "Test Order"

    def run(self, context):
        res = actions.show_test_order(context)
        return f"{res['tests']} tests, first hit at rank {res['hit_rank']}"


classes = (RAYCOMPLEX_OT_show_test_order,)
