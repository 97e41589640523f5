"""The sidebar (N key) of the 3D view, RayComplex tab: the main panel and its sub-panels."""

import math
import textwrap

import bpy



def named(r) -> str:
    """A result row's algorithm with the backend that answered (numba: compiled kernels)."""
    return f"{r.algorithm} · {r.backend}" if r.backend else r.algorithm


SHOT_COLUMNS = (("N_I", 0.245), ("steps", 0.245), ("hit", 0.285), ("ms", 0.225))  # shares of the width


def columns(layout, cells, shares):
    """One line of labels, the k-th given ``shares[k]`` of the width (nested splits: a row shares
    its width equally, which cuts a six-digit N_I beside a short ms in the sidebar's default width)."""
    rest = 1.0
    for cell, share in zip(cells[:-1], shares):
        layout = layout.split(factor=share / rest, align=True)
        layout.label(text=cell)
        rest -= share
    layout.label(text=cells[-1])


def whole(x, digits=5) -> str:
    """A count for a narrow column: in full below 10^digits, in thousands from there ("123k")."""
    return f"{x:.0f}" if x < 10 ** digits else f"{x / 1e3:.0f}k"


def shot_rows(layout, results):
    """The shot ray's answers: per algorithm its name (and backend) on a line of its own, then its
    N_I, steps, hit sphere and ms under one heading, so names are never cut and columns compare."""
    col = layout.column(align=True)
    shares = [share for _, share in SHOT_COLUMNS]
    columns(col.row(align=True), [head for head, _ in SHOT_COLUMNS], shares)
    for r in results:
        col.label(text=named(r), icon="DOT")
        columns(col.row(align=True), [whole(r.n_i), whole(r.steps), str(r.hit) if r.hit >= 0 else "miss",
                                      f"{r.ms:.2f}" if r.ms < 100 else whole(r.ms, 4)], shares)


class _Panel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "RayComplex"


class RAYCOMPLEX_PT_main(_Panel, bpy.types.Panel):
    """The tab's parent panel: what the scene is; the sub-panels below (lesson first)."""

    bl_idname = "RAYCOMPLEX_PT_main"
    bl_label = "RayComplex"

    def draw(self, context):
        s = context.scene.raycomplex
        obj = next((o for o in context.scene.objects if o.get("raycomplex_role") == "spheres"), None)
        self.layout.label(text=f"{len(obj.data.vertices)} spheres ({s.source.lower()})" if obj else "No scene yet",
                          icon="SPHERE")


class RAYCOMPLEX_PT_scene(_Panel, bpy.types.Panel):
    """Scene model: Poisson spheres (section 5) or a collection's bounding spheres."""

    bl_idname = "RAYCOMPLEX_PT_scene"
    bl_label = "Scene"
    bl_parent_id = "RAYCOMPLEX_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        s = context.scene.raycomplex
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        col = layout.column(align=True)
        col.label(text="Scene model")
        col.prop(s, "density")
        col.prop(s, "c" if s.density == "OCCUPANCY" else "rho")
        col.prop(s, "n")
        col.prop(s, "radius_mode")
        if s.radius_mode == "SINGLE":
            col.prop(s, "radius")
        else:
            col.prop(s, "radii")
            col.prop(s, "proportions")
        col.prop(s, "count")
        col.prop(s, "seed")
        col.prop(s, "origin")
        layout.operator("raycomplex.scatter", icon="POINTCLOUD_DATA")
        box = layout.box()
        box.prop(s, "collection")
        box.prop(s, "exact_rays")
        box.operator("raycomplex.use_collection", icon="OUTLINER_COLLECTION")
        if s.exact_hit_fraction >= 0:
            box.label(text=f"Real hits: {100 * s.exact_hit_fraction:.1f} % of bounding-sphere hits")


def fmt(x, spec=".2f") -> str:
    return format(x, spec) if math.isfinite(x) else "-"


def short(x, spec=".2f") -> str:
    """A number for a narrow column: from 1,000 on, whole and with thousands separators."""
    return fmt(x, ",.0f") if math.isfinite(x) and abs(x) >= 1000 else fmt(x, spec)


def result_cells(r) -> list[tuple[str, ...]]:
    """A result row's numbers as lines of at most two cells, each a name and its value, so every
    number is readable in the sidebar's default width (six columns on one line cut them to "26....")."""
    n_i = f"{short(r.n_i)} ± {short(r.n_i_ci)}" if r.rays > 1 else short(r.n_i, ".0f")
    hit = fmt(r.hit_rate) if r.rays > 1 else (str(r.hit) if r.hit >= 0 else "miss")
    return [(f"N_I {n_i}",), (f"theory {short(r.theory)}", f"steps {short(r.steps, '.1f')}"),
            (f"hit {hit}", f"{short(r.ms)} ms")]


def result_rows(layout, rows, limit=40):
    """Labelled rows: per row the algorithm (and backend) with its label (scene, options, origins),
    then N_I with its 95 % half-width and the theory's E[N_I] where one exists, then steps, hit
    rate and ms (:func:`result_cells`)."""
    box = layout.box()
    for r in list(rows)[:limit]:
        col = box.column(align=True)
        col.label(text=f"{named(r)}  —  {r.label}" if r.label else named(r), icon="DOT")
        for cells in result_cells(r):
            line = col.row(align=True)
            for cell in cells:
                line.label(text=cell)
    if len(rows) > limit:
        layout.label(text=f"... {len(rows) - limit} more rows (export for all)")


def paragraph(layout, context, text):
    width = max(int(context.region.width / 7), 20) if context.region else 40
    col = layout.column(align=True)
    for line in textwrap.wrap(text, width):
        col.label(text=line)


class RAYCOMPLEX_PT_lesson(_Panel, bpy.types.Panel):
    bl_idname = "RAYCOMPLEX_PT_lesson"
    bl_label = "Lesson"
    bl_parent_id = "RAYCOMPLEX_PT_main"

    def draw(self, context):
        s = context.scene.raycomplex
        layout = self.layout
        col = layout.column(align=True)  # one above the other: side by side cut the lesson's name
        col.prop(s, "preset", text="")
        col.operator("raycomplex.lesson_start", text="Start", icon="PLAY")
        if s.lesson_step >= 0 and s.explanation:
            layout.label(text=f"Step {s.lesson_title}", icon="INFO")
            paragraph(layout, context, s.explanation)
            layout.operator("raycomplex.lesson_next", icon="FORWARD")


class RAYCOMPLEX_PT_ray(_Panel, bpy.types.Panel):
    bl_idname = "RAYCOMPLEX_PT_ray"
    bl_label = "Shoot a Ray"
    bl_parent_id = "RAYCOMPLEX_PT_main"

    def draw(self, context):
        s = context.scene.raycomplex
        layout = self.layout
        layout.prop(s, "ray_source", expand=True)
        if s.ray_source == "RANDOM":
            row = layout.row(align=True)
            row.prop(s, "ray_model", text="")
            row.prop(s, "ray_seed")
        elif s.ray_source == "GIVEN":
            layout.prop(s, "ray_origin")
            layout.prop(s, "ray_direction")
        elif s.ray_source == "CAMERA":
            layout.prop(s, "ray_camera")
        col = layout.column(align=True)  # the label above its field: beside it, it was cut to "Algorith..."
        col.label(text="Algorithms (empty: every one)")
        col.prop(s, "algorithms", text="")
        layout.prop(s, "coherent")
        row = layout.row(align=True)
        row.operator("raycomplex.shoot_ray", icon="LIGHT_SUN")
        row.prop(s, "live", toggle=True)


class RAYCOMPLEX_PT_shot(_Panel, bpy.types.Panel):
    bl_idname = "RAYCOMPLEX_PT_shot"
    bl_label = "Shot Results"
    bl_parent_id = "RAYCOMPLEX_PT_main"

    @classmethod
    def poll(cls, context):
        return bool(context.scene.raycomplex.results)

    def draw(self, context):
        s = context.scene.raycomplex
        shot_rows(self.layout.box(), s.results)


# Deliberately parallel: every panel here has Blender's skeleton (ids, label, parent, a draw of its own
# rows); what they share is in _Panel, the rows differ.
class RAYCOMPLEX_PT_visualise(_Panel, bpy.types.Panel):
    bl_idname = "RAYCOMPLEX_PT_visualise"
    bl_label = "Visualise"
    bl_parent_id = "RAYCOMPLEX_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        s = context.scene.raycomplex
        layout = self.layout
        col = layout.column(align=True)
        col.prop(s, "grid_resolution")
        if s.grid_resolution == "proportional":
            col.prop(s, "grid_k")
        elif s.grid_resolution == "explicit":
            col.prop(s, "grid_cells")
        col.prop(s, "grid_cell_test")
        col.prop(s, "grid_mailbox")
        col.prop(s, "heat_all")
        col = layout.column(align=True)
        col.operator("raycomplex.show_grid_cells", icon="MESH_GRID")
        col.operator("raycomplex.show_voronoi_regions", icon="MOD_EXPLODE")
        col.operator("raycomplex.show_test_order", icon="SORTSIZE")
        col.operator("raycomplex.clear_visuals", icon="TRASH")


class RAYCOMPLEX_PT_measure(_Panel, bpy.types.Panel):
    bl_idname = "RAYCOMPLEX_PT_measure"
    bl_label = "Measure"
    bl_parent_id = "RAYCOMPLEX_PT_main"

    def draw(self, context):
        s = context.scene.raycomplex
        layout = self.layout
        col = layout.column(align=True)  # one above the other: side by side cut "Target half-width"
        col.prop(s, "measure_rays")
        col.prop(s, "target_ci")
        layout.operator("raycomplex.measure", icon="SORTTIME")
        if s.last_measure:
            paragraph(layout, context, s.last_measure)
        if s.rows:
            result_rows(layout, s.rows)


class RAYCOMPLEX_PT_sweep(_Panel, bpy.types.Panel):
    bl_idname = "RAYCOMPLEX_PT_sweep"
    bl_label = "Sweep and Export"
    bl_parent_id = "RAYCOMPLEX_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        s = context.scene.raycomplex
        layout = self.layout
        layout.prop(s, "spec_text")
        layout.prop(s, "spec_path")
        layout.operator("raycomplex.run_sweep", icon="PLAY")
        if s.sweep_status:
            layout.prop(s, "sweep_progress", slider=True)
            layout.label(text=s.sweep_status)
        img = bpy.data.images.get("RayComplex Plot")
        if img is not None:  # its preview holds the plot (plots.update_plot); ensured for a loaded file
            layout.template_icon(icon_value=(img.preview or img.preview_ensure()).icon_id, scale=8)
        layout.prop(s, "export_dir")
        layout.operator("raycomplex.export_results", icon="EXPORT")


classes = (RAYCOMPLEX_PT_main, RAYCOMPLEX_PT_lesson, RAYCOMPLEX_PT_scene, RAYCOMPLEX_PT_ray, RAYCOMPLEX_PT_shot, RAYCOMPLEX_PT_visualise,
           RAYCOMPLEX_PT_measure, RAYCOMPLEX_PT_sweep)
