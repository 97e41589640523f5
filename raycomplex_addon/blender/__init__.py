"""RayComplex inside Blender: scene settings and the sidebar panel.

Everything here needs bpy; the core (``..core``) does not. Classes are registered in the order of
``classes`` and unregistered in reverse. No handlers or timers are added yet; whatever is added later
must be removed in ``unregister()``.
"""

import bpy
from bpy.props import FloatProperty, IntProperty, PointerProperty


class RAYCOMPLEX_PG_settings(bpy.types.PropertyGroup):
    """Scene model parameters (section 5 of Szirmay-Kalos and Marton), stored per scene."""

    c: FloatProperty(
        name="Occupancy c (%)",
        description=(
            "Expected percentage of the volume covered by spheres (Poisson model); "
            "sets the intensity rho from the radius"
        ),
        default=10.0,
        min=0.01,
        max=99.99,
        soft_max=60.0,
        precision=2,
    )
    n: IntProperty(
        name="Spheres n",
        description="Number of spheres in the cube",
        default=1000,
        min=1,
        soft_max=1_000_000,
    )
    radius: FloatProperty(
        name="Radius r",
        description="Radius of every sphere",
        default=1.0,
        min=1e-6,
        soft_min=0.01,
        soft_max=10.0,
        precision=3,
    )
    seed: IntProperty(
        name="Seed",
        description="Seed of the random scene and rays: the same seed gives the same scene",
        default=0,
        min=0,
    )


class RAYCOMPLEX_PT_main(bpy.types.Panel):
    """Sidebar panel (N key) of the 3D view, in the RayComplex tab."""

    bl_idname = "RAYCOMPLEX_PT_main"
    bl_label = "RayComplex"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "RayComplex"

    def draw(self, context):
        settings = context.scene.raycomplex
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        col = layout.column(align=True)
        col.label(text="Scene model")
        col.prop(settings, "c")
        col.prop(settings, "n")
        col.prop(settings, "radius")
        col.prop(settings, "seed")


classes = (
    RAYCOMPLEX_PG_settings,
    RAYCOMPLEX_PT_main,
)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    bpy.types.Scene.raycomplex = PointerProperty(type=RAYCOMPLEX_PG_settings)


def unregister():
    del bpy.types.Scene.raycomplex
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
