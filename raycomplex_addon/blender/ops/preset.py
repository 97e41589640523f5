"""raycomplex.preset: a teaching preset (a scene, a ray, a view and a table making one point)."""

from bpy.props import EnumProperty

from .. import presets
from ..props import PRESETS
from ._base import RayComplexOperator


class RAYCOMPLEX_OT_preset(RayComplexOperator):
    """Set up a scene and view that shows one point of the paper"""

    bl_idname = "raycomplex.preset"
    bl_label = "Apply Preset"

    preset: EnumProperty(name="Preset", items=PRESETS)

    def invoke(self, context, event):
        self.preset = context.scene.raycomplex.preset
        return self.execute(context)

    def run(self, context):
        res = presets.apply(context, self.preset)
        return f"{self.preset}: {res['rows']} rows"


classes = (RAYCOMPLEX_OT_preset,)
