"""raycomplex.measure: each selected algorithm on the current scene with many random rays (the
record of ``scripts/sweep.py -- measure``), one row per algorithm in the results table."""

from bpy.props import BoolProperty, IntProperty

from .. import actions, plots
from ._base import RayComplexOperator


class RAYCOMPLEX_OT_measure(RayComplexOperator):
    """Measure N_I, steps and hit rate of each algorithm on the current scene"""

    bl_idname = "raycomplex.measure"
    bl_label = "Measure"
    bl_options = {"REGISTER"}

    rays: IntProperty(name="Rays", default=0, min=0, description="Rays (0: the panel's setting)")
    keep: BoolProperty(name="Keep rows", default=False, description="Add to the table instead of replacing it")

    def run(self, context):
        s = context.scene.raycomplex
        if not self.keep:
            s.rows.clear()
        recs = actions.measure(context, self.rays or s.measure_rays, s.seed)
        plots.update_plot(s)
        return "; ".join(f"{r['algorithm']}: N_I {r['N_I_mean']:.2f}" for r in recs)


classes = (RAYCOMPLEX_OT_measure,)
