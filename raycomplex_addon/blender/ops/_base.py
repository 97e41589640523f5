"""Shared base of the operators: run an action, report a :class:`..actions.UserError` and cancel."""

import bpy

from ..actions import UserError


class RayComplexOperator(bpy.types.Operator):
    bl_options = {"REGISTER", "UNDO"}

    def run(self, context):  # returns a short report line
        raise RuntimeError("subclasses define run()")

    def execute(self, context):
        if not hasattr(context.scene, "raycomplex"):
            self.report({"ERROR"}, "RayComplex settings are missing (extension not registered)")
            return {"CANCELLED"}
        try:
            line = self.run(context)
        except (UserError, ValueError, ImportError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        if line:
            self.report({"INFO"}, line)
        return {"FINISHED"}
