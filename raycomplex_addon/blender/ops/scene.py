"""Operators that make the current scene: Poisson spheres (section 5), a collection's objects as
bounding spheres (section 5.4) with the exact mesh stage.

raycomplex.scatter: Poisson spheres as one points object with a Geometry Nodes instancer.
raycomplex.use_collection: a collection's objects as bounding spheres, plus the exact mesh stage
(BVH tree of the real mesh after a bounding-sphere hit).
"""

import bpy
from bpy.props import BoolProperty, StringProperty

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


class RAYCOMPLEX_OT_use_collection(RayComplexOperator):
    """Approximate each object of a collection by its bounding sphere and make it the current scene"""

    bl_idname = "raycomplex.use_collection"
    bl_label = "Use My Scene"

    collection: StringProperty(name="Collection", description="Collection name (empty: the panel's collection)")
    exact: BoolProperty(name="Exact mesh stage", default=True,
                        description="Shoot rays and check bounding-sphere hits against the real meshes")

    def run(self, context):
        s = context.scene.raycomplex
        coll = bpy.data.collections.get(self.collection) if self.collection else s.collection
        if coll is None:
            raise actions.UserError(f"no collection {self.collection!r}" if self.collection else "pick a collection")
        spec = actions.use_collection(context, coll)
        line = f"{spec['n']} bounding spheres from {coll.name}"
        if self.exact:
            res = actions.exact_stage(context, int(s.exact_rays), int(s.seed))
            s.exact_hit_fraction = res["fraction"] if res["sphere_hits"] else -1.0
            line += f"; {res['real_hits']} of {res['sphere_hits']} bounding-sphere hits are real hits"
            self.last = res
        return line


classes = (RAYCOMPLEX_OT_scatter, RAYCOMPLEX_OT_use_collection)
