"""Operators that shoot rays.

raycomplex.shoot_ray: one ray (cursor, camera, random or given) through every selected algorithm.
"""

from .. import actions
from ._base import RayComplexOperator


class RAYCOMPLEX_OT_shoot_ray(RayComplexOperator):
    """Shoot a ray: per algorithm N_I, steps, hit sphere and time; the ray and its hit as geometry"""

    bl_idname = "raycomplex.shoot_ray"
    bl_label = "Shoot a Ray"

    def run(self, context):
        res = actions.shoot(context)
        hit = res[0]["hit"] if res else -1
        return f"hit sphere {hit}" if hit >= 0 else "miss"


classes = (RAYCOMPLEX_OT_shoot_ray,)
