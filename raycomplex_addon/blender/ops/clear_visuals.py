"""raycomplex.clear_visuals: renderable geometry in the "RayComplex Visuals" collection."""

from .. import scene_build
from ._base import RayComplexOperator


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


classes = (RAYCOMPLEX_OT_clear_visuals,)
