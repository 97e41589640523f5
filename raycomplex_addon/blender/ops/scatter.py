"""raycomplex.scatter: Poisson spheres (section 5) as one points object with a Geometry Nodes instancer."""

from .. import actions
from ._base import RayComplexOperator


class RAYCOMPLEX_OT_scatter(RayComplexOperator):
    """Scatter Poisson spheres from the panel's scene model (replaces the previous set)"""

    bl_idname = "raycomplex.scatter"
    bl_label = "Scatter Poisson Spheres"

    def run(self, context):
        s = context.scene.raycomplex
        if s.source != "WORST":
            s.source = "POISSON"
        spec = actions.scatter(context.scene)
        return f"scattered {actions.core_scene(context.scene)[1].n} spheres ({spec['kind']})"


classes = (RAYCOMPLEX_OT_scatter,)
