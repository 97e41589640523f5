"""Operators that measure and sweep, filling the panel's results table, and export that table.

raycomplex.measure: each selected algorithm on the current scene with many random rays (the record
of ``scripts/sweep.py -- measure``), one row per algorithm in the results table.
raycomplex.run_sweep: a sweep spec run as a modal operator (worker thread, TIMER polling). Spec: the
panel's text datablock if set, else the spec file, else the core's built-in default. ESC (or right
click) cancels and keeps the finished cells. In background mode (no event loop) the operator runs the
sweep inline and finishes when it is done.
raycomplex.export_results: the result table as CSV and JSON (and the plot as PNG) in a folder.
"""

import bpy
from bpy.props import BoolProperty, FloatProperty, IntProperty, StringProperty

from .. import actions, kernels, plots, sweep_job
from ._base import RayComplexOperator

JOBS = {}  # the running job of this session (no Blender data inside); read by the panel and tests


def spec_source(settings, override: str = ""):
    from pathlib import Path

    if override:
        return Path(override).read_text(encoding="utf-8"), override
    if settings.spec_text is not None:
        return settings.spec_text.as_string(), settings.spec_text.name
    if settings.spec_path:
        path = bpy.path.abspath(settings.spec_path)
        try:
            return Path(path).read_text(encoding="utf-8"), path
        except OSError as exc:
            raise actions.UserError(f"cannot read spec {path!r}: {exc.strerror}") from None
    from ..core.sweep import builtin_spec

    p = builtin_spec("default")
    return p.read_text(encoding="utf-8"), str(p)


class RAYCOMPLEX_OT_run_sweep(RayComplexOperator):
    """Run a sweep spec; ESC cancels and keeps the finished cells"""

    bl_idname = "raycomplex.run_sweep"
    bl_label = "Run Sweep"
    bl_options = {"REGISTER"}  # results go to the panel's table, not into the undo history

    spec_file: StringProperty(name="Spec file", subtype="FILE_PATH", description="Overrides the panel's spec")
    interval: FloatProperty(name="Poll interval", default=0.05, min=0.005, max=1.0)

    _timer = None

    def _job(self, context):
        s = context.scene.raycomplex
        text, name = spec_source(s, self.spec_file)
        try:
            spec = sweep_job.load_spec(text, name)
        except ValueError as exc:
            raise actions.UserError(str(exc)) from None
        s.rows.clear()
        s.sweep_progress = 0.0
        return sweep_job.SweepJob(spec)

    def execute(self, context):  # background / scripting: run inline
        return super().execute(context)

    def run(self, context):
        job = self._job(context)
        JOBS["last"] = job
        job.run_blocking()
        finish(context, job)
        return f"sweep done: {len(job.rows)} cells"

    def invoke(self, context, event):
        if context.window is None or bpy.app.background:
            return self.execute(context)
        try:
            job = self._job(context)
        except (actions.UserError, ValueError, OSError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        JOBS["last"] = job.start()
        wm = context.window_manager
        self._timer = wm.event_timer_add(self.interval, window=context.window)
        wm.modal_handler_add(self)
        wm.progress_begin(0, 100)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        job = JOBS.get("last")
        if event.type in {"ESC", "RIGHTMOUSE"} and job is not None:
            job.cancel()
            context.scene.raycomplex.sweep_status = "cancelling: keeping finished cells"
            return {"RUNNING_MODAL"}
        if event.type != "TIMER" or job is None:
            return {"PASS_THROUGH"}
        s = context.scene.raycomplex
        for row in job.poll():
            actions.add_row(s, row, row.get("origins", ""))
        if job.progress is not None:
            s.sweep_progress = 100.0 * job.progress.fraction
            context.window_manager.progress_update(int(s.sweep_progress))
        s.sweep_status = job.status()
        compiling = kernels.current()  # a first compile in the worker shows here too
        context.workspace.status_text_set(f"RayComplex sweep: {s.sweep_status}  (Esc: cancel)"
                                          + (f"  |  {compiling}" if compiling else ""))
        for area in context.screen.areas:
            if area.type == "VIEW_3D":
                area.tag_redraw()
        if job.error is not None or job._done:
            self._stop(context)
            finish(context, job)
            if job.error is not None:
                self.report({"ERROR"}, f"sweep failed: {job.error}")
                return {"CANCELLED"}
            return {"FINISHED"}
        return {"RUNNING_MODAL"}

    def _stop(self, context):
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        context.workspace.status_text_set(None)

    def cancel(self, context):
        job = JOBS.get("last")
        if job is not None:
            job.cancel()
        self._stop(context)


def finish(context, job):
    """Put the rows in the panel's table (what the poll has not put yet) and draw the plot."""
    s = context.scene.raycomplex
    have = len(s.rows)
    for row in job.rows[have:]:
        actions.add_row(s, row, row.get("origins", ""))
    state = "cancelled" if job.cancelled else "done"
    s.sweep_status = f"{state}: {len(job.rows)} of {job.total} cells"
    s.sweep_progress = 100.0 * len(job.rows) / max(job.total, 1)
    plots.update_plot(s)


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
        recs = actions.measure(context, self.rays or s.measure_rays, s.seed, target_ci=round(s.target_ci, 6) or None)  # float32 property
        plots.update_plot(s)
        return "; ".join(f"{r['algorithm']}: N_I {r['N_I_mean']:.2f} ({r['rays']} rays, {r['wall_s']:.2f} s)" for r in recs)


class RAYCOMPLEX_OT_export_results(RayComplexOperator):
    """Export the results table to CSV and JSON (and the plot to PNG) in a chosen folder"""

    bl_idname = "raycomplex.export_results"
    bl_label = "Export Results"
    bl_options = {"REGISTER"}

    directory: StringProperty(name="Folder", subtype="DIR_PATH", description="Where the files go")

    def invoke(self, context, event):
        if not self.directory and context.scene.raycomplex.export_dir:
            self.directory = context.scene.raycomplex.export_dir
        if self.directory:
            return self.execute(context)
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def run(self, context):
        folder = self.directory or context.scene.raycomplex.export_dir
        paths = plots.export(context.scene.raycomplex, folder)
        self.paths = paths
        return "wrote " + ", ".join(paths)


classes = (RAYCOMPLEX_OT_measure, RAYCOMPLEX_OT_run_sweep, RAYCOMPLEX_OT_export_results)
