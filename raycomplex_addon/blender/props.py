"""Scene settings of the extension: one property group at ``bpy.types.Scene.raycomplex``.

Everything a result depends on is a property here (stored in the .blend, undoable), so the cache
(:mod:`.cache`) can key results by the settings alone. Results shown in the panel are rows of the
``results`` (one shot ray, per algorithm) and ``rows`` (measurements and sweeps) collections.
Units: lengths in the scene's unit (the paper's r = 1), occupancy c in per cent, intensity rho in
spheres per unit^3 (section 5).
"""

import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty, FloatVectorProperty,
                       IntProperty, PointerProperty, StringProperty)

RAY_SOURCES = (
    ("CURSOR", "3D Cursor", "From the 3D cursor along its -Z axis (the way a camera looks)"),
    ("CAMERA", "Camera", "From the active camera through the centre of its view (its -Z axis)"),
    ("RANDOM", "Random", "A random ray of the origin model below, drawn from the ray seed"),
    ("GIVEN", "Given", "The origin and direction typed below"),
)
# the lessons (:mod:`.lessons`; the former presets, same ids): (id, name, description)
PRESETS = (
    ("AVERAGE_VS_WORST", "Average vs worst case", "The same n, Poisson against packed: N_I constant against N_I = n (section 2)"),
    ("PROVOCATIVE_CAMERA", "Provocative from the camera", "Spheres tested in order of distance from the eye, one per frame (section 5.1, eq. 18)"),
    ("SAWTOOTH", "Power-of-two sawtooth", "Grid N_I against n with the paper's power-of-two resolution (Table 3)"),
    ("FINITE_SCENE", "Finite-scene effect", "Low occupancy: rays leave a finite scene before hitting (section 5)"),
    ("WEAK_MAILBOX", "Weak criterion and mailbox", "What the grid's weak cell test and its mailbox change in N_I"),
    ("VORONOI_WALK", "Voronoi cells walked", "The Voronoi cells a ray walks through, and the spheres each lists"),
)


class RAYCOMPLEX_PG_result(bpy.types.PropertyGroup):
    """One row of a result table: a shot ray for one algorithm, or one measurement / sweep cell."""

    algorithm: StringProperty(name="Algorithm")
    backend: StringProperty(name="Backend", description="Traversal code that answered: numba (compiled) or numpy")
    label: StringProperty(name="Label", description="What the row measured (scene, options)")
    n: IntProperty(name="n")
    c: FloatProperty(name="c (%)")
    rays: IntProperty(name="Rays")
    n_i: FloatProperty(name="N_I", description="Ray-sphere intersection tests (mean over the rays)")
    n_i_ci: FloatProperty(name="N_I 95 %", description="Half-width of the 95 % interval of N_I")
    steps: FloatProperty(name="Steps", description="Traversal steps (cells, nodes; mean over the rays)")
    hit: IntProperty(name="Hit sphere", description="Index of the first sphere hit (-1: miss)", default=-1)
    t: FloatProperty(name="t", description="Distance to the first hit (scene units; inf for a miss)")
    hit_rate: FloatProperty(name="Hit rate")
    ms: FloatProperty(name="Time (ms)", description="Query time in milliseconds")
    theory: FloatProperty(name="Theory", default=float("nan"),
                          description="The Poisson model's E[N_I] for this row (core/theory; NaN: no formula applies)")
    target: FloatProperty(name="Target", default=0.0, description="The target relative half-width the rays were drawn for (0: none)")
    extra: StringProperty(name="Extra", description="JSON of the record's other fields")


class RAYCOMPLEX_PG_settings(bpy.types.PropertyGroup):
    """Scene model, ray, algorithm options, visualisation and sweep settings of one scene."""

    # -- the scene model (section 5) -------------------------------------------------------------
    density: EnumProperty(
        name="Density", default="OCCUPANCY",
        items=(("OCCUPANCY", "Occupancy c", "Give the percentage of space covered by spheres"),
               ("INTENSITY", "Intensity rho", "Give the spheres per unit volume")))
    c: FloatProperty(
        name="Occupancy c (%)",
        description=("Expected percentage of the volume covered by spheres (Poisson model); "
                     "sets the intensity rho from the radius"),
        default=10.0, min=0.01, max=99.99, soft_max=60.0, precision=2)
    rho: FloatProperty(name="Intensity rho", description="Sphere centres per unit^3 (Poisson intensity)",
                       default=0.02, min=1e-9, soft_max=1.0, precision=4)
    n: IntProperty(name="Spheres n", description="Number of spheres in the cube", default=1000, min=1,
                   soft_max=1_000_000)
    radius_mode: EnumProperty(
        name="Radii", default="SINGLE",
        items=(("SINGLE", "One radius", "Every sphere has the radius r"),
               ("MIX", "Radius mix", "Radii drawn from a finite set with proportions (section 5.4)")))
    radius: FloatProperty(name="Radius r", description="Radius of every sphere", default=1.0, min=1e-6,
                          soft_min=0.01, soft_max=10.0, precision=3)
    radii: StringProperty(name="Radii", description="Radius mix, comma separated (e.g. 1,2)", default="1,2")
    proportions: StringProperty(name="Proportions", description="Proportions of the radius mix (e.g. 0.8,0.2)",
                                default="0.8,0.2")
    count: EnumProperty(
        name="Count", default="FIXED",
        items=(("FIXED", "Fixed", "Exactly n spheres (the paper's tables)"),
               ("POISSON", "Poisson", "Poisson(n) spheres in the same cube")))
    seed: IntProperty(name="Seed", description="Seed of the random scene and rays: the same seed gives the same scene",
                      default=0, min=0)
    origin: FloatVectorProperty(name="Origin", description="Lower corner of the scene's cube", size=3,
                                default=(0.0, 0.0, 0.0), subtype="TRANSLATION")
    source: EnumProperty(
        name="Scene", default="NONE",
        items=(("NONE", "None", "No scene yet"),
               ("POISSON", "Poisson spheres", "The scattered Poisson scene"),
               ("WORST", "Worst case", "A worst-case scene of section 2 (set by a preset)"),
               ("COLLECTION", "My collection", "Bounding spheres of a collection's objects (section 5.4)")))
    worst_case: StringProperty(name="Worst case", default="packed",
                               description="Worst-case scene of section 2 (common_point, packed, line, embedded_cluster)")
    collection: PointerProperty(name="Collection", type=bpy.types.Collection,
                                description="Objects approximated by their bounding spheres")

    # -- the ray ---------------------------------------------------------------------------------
    ray_source: EnumProperty(name="Ray from", items=RAY_SOURCES, default="CURSOR")
    ray_model: EnumProperty(name="Origin model", default="volume",
                            items=[(m, m, f"random rays of the '{m}' origin model") for m in
                                   ("volume", "outside", "surface", "boundary", "eye")])
    ray_camera: PointerProperty(name="Ray camera", type=bpy.types.Object,
                                description="The camera the 'Camera' rays come from (empty: the active camera)")
    ray_seed: IntProperty(name="Ray seed", description="Seed of the random ray", default=0, min=0)
    ray_origin: FloatVectorProperty(name="Ray origin", size=3, subtype="TRANSLATION")
    ray_direction: FloatVectorProperty(name="Ray direction", size=3, default=(0.0, 0.0, 1.0), subtype="DIRECTION")
    has_ray: BoolProperty(name="Has ray", default=False, description="A ray has been shot")
    live: BoolProperty(name="Live", default=True,
                       description="Re-shoot when the cursor, camera or an option changes (interactive sessions)")
    algorithms: StringProperty(name="Algorithms", default="",
                               description="Algorithms to shoot with, comma separated (empty: every registered one)")

    # -- algorithm options (the grid's; others keep their defaults) ------------------------------
    grid_resolution: EnumProperty(name="Grid resolution", default="pow2",
                                  items=(("pow2", "Power of two", "The paper's rule (Table 3)"),
                                         ("proportional", "Proportional", "k n cells"),
                                         ("explicit", "Explicit", "The cells given")))
    grid_k: FloatProperty(name="Cells per sphere k", default=1.0, min=1e-3, soft_max=8.0)
    grid_cells: IntProperty(name="Cells per axis", default=16, min=1, soft_max=256)
    grid_cell_test: EnumProperty(name="Cell test", default="exact",
                                 items=(("exact", "Exact", "The sphere meets the cell"),
                                        ("weak", "Weak", "Bounding boxes overlap (the paper's)")))
    grid_mailbox: BoolProperty(name="Mailbox", default=True, description="Test a sphere at most once per ray")

    # -- measurement, sweep, export --------------------------------------------------------------
    measure_rays: IntProperty(name="Rays", description="Rays per measurement (the cap when a target is set)", default=1000,
                              min=1, soft_max=1_000_000)
    target_ci: FloatProperty(name="Target half-width", default=0.0, min=0.0, max=0.5, precision=3,
                             description=("Relative 95 % half-width of N_I to stop at (0: exactly 'Rays' rays; "
                                          "else at most 'Rays' rays, the core's target_ci)"))
    last_measure: StringProperty(name="Last measure", default="", description="Rays and seconds the last measure took")
    exact_rays: IntProperty(name="Rays (mesh stage)", default=200, min=1, soft_max=100_000,
                            description="Rays of the exact mesh stage of 'Use my scene'")
    exact_hit_fraction: FloatProperty(name="Real hits", default=-1.0,
                                      description="Fraction of bounding-sphere first hits that hit the real mesh")
    spec_path: StringProperty(name="Spec file", subtype="FILE_PATH", description="A sweep spec (TOML)")
    spec_text: PointerProperty(name="Spec text", type=bpy.types.Text,
                               description="A sweep spec edited in Blender's text editor (used before the file)")
    sweep_progress: FloatProperty(name="Progress", subtype="PERCENTAGE", min=0.0, max=100.0, default=0.0)
    sweep_status: StringProperty(name="Status", default="")
    export_dir: StringProperty(name="Export folder", subtype="DIR_PATH", default="")
    preset: EnumProperty(name="Lesson", items=PRESETS, default="AVERAGE_VS_WORST")
    lesson_step: IntProperty(name="Step", default=-1, min=-1, description="The lesson's current step (-1: not started)")
    lesson_title: StringProperty(name="Step title", default="")
    explanation: StringProperty(name="Explanation", default="")
    heat_all: BoolProperty(name="Whole-grid heat", default=False,
                           description="Show every grid cell's sphere count as a point cloud (with the grid cells)")
    coherent: BoolProperty(name="Ray coherence and classification", default=True,
                           description="Shoot ray coherence and ray classification too (structures built once, on the first shot)")

    results: CollectionProperty(type=RAYCOMPLEX_PG_result)
    rows: CollectionProperty(type=RAYCOMPLEX_PG_result)


classes = (RAYCOMPLEX_PG_result, RAYCOMPLEX_PG_settings)


def register():
    bpy.types.Scene.raycomplex = PointerProperty(type=RAYCOMPLEX_PG_settings)


def unregister():
    del bpy.types.Scene.raycomplex
