"""raycomplex.export_results: the result table as CSV and JSON (and the plot as PNG) in a folder."""

from bpy.props import StringProperty

from .. import plots
from ._base import RayComplexOperator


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


classes = (RAYCOMPLEX_OT_export_results,)
