"""Operators of the lessons (:mod:`..lessons`: the steps are data there).

raycomplex.lesson_start: step 1 of a lesson (the table emptied).
raycomplex.lesson_next: the lesson's next step.
raycomplex.preset: a whole lesson, every step in order (the scripting interface of the former presets).
"""

from bpy.props import EnumProperty

from .. import lessons
from ..props import PRESETS
from ._base import RayComplexOperator


def _line(context, res) -> str:
    s = context.scene.raycomplex
    return f"{s.preset} step {s.lesson_title}: {res['rows']} rows, {res['seconds']:.2f} s"


class RAYCOMPLEX_OT_lesson_start(RayComplexOperator):
    """Start a lesson: its first step's scene, ray, table, view and text"""

    bl_idname = "raycomplex.lesson_start"
    bl_label = "Start Lesson"

    lesson: EnumProperty(name="Lesson", items=PRESETS)

    def invoke(self, context, event):
        self.lesson = context.scene.raycomplex.preset
        return self.execute(context)

    def run(self, context):
        return _line(context, lessons.run_step(context, self.lesson, 0))


class RAYCOMPLEX_OT_lesson_next(RayComplexOperator):
    """The lesson's next step"""

    bl_idname = "raycomplex.lesson_next"
    bl_label = "Next Step"

    @classmethod
    def poll(cls, context):
        s = getattr(context.scene, "raycomplex", None)
        return s is not None and 0 <= s.lesson_step < len(lessons.LESSONS.get(s.preset, ())) - 1

    def run(self, context):
        return _line(context, lessons.next_step(context))


class RAYCOMPLEX_OT_preset(RayComplexOperator):
    """Run a whole lesson (every step): its scenes, rows, ray, view and text"""

    bl_idname = "raycomplex.preset"
    bl_label = "Run Whole Lesson"

    preset: EnumProperty(name="Lesson", items=PRESETS)

    def invoke(self, context, event):
        self.preset = context.scene.raycomplex.preset
        return self.execute(context)

    def run(self, context):
        res = lessons.apply(context, self.preset)
        return f"{self.preset}: {res['rows']} rows"


classes = (RAYCOMPLEX_OT_lesson_start, RAYCOMPLEX_OT_lesson_next, RAYCOMPLEX_OT_preset)
