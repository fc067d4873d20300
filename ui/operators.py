"""Operators of the Object > Motion Effects list: add, remove, move, and curve-widget setup."""
import bpy
from bpy.props import EnumProperty, StringProperty

from ..effects.api import get_effect
from . import properties as props


def _settings(context):
    ob = context.object
    return ob.motion_effects if ob is not None else None


class _ListOp:
    @classmethod
    def poll(cls, context):
        return context.object is not None and hasattr(context.object, "motion_effects")


_TYPE_ITEMS = []


def _type_items(self, context):
    # Blender keeps only pointers to dynamic enum strings: hold the list so they stay alive
    _TYPE_ITEMS[:] = props.type_items()
    return _TYPE_ITEMS


class MOTIONEFFECTS_OT_effect_add(_ListOp, bpy.types.Operator):
    bl_idname = "motion_effects.effect_add"
    bl_label = "Add Effect"
    bl_description = "Add a motion effect to the active object"
    bl_options = {"REGISTER", "UNDO"}

    type: EnumProperty(name="Effect", items=_type_items)

    def execute(self, context):
        s = _settings(context)
        e = s.effects.add()
        e.type = self.type
        e.name = get_effect(self.type).label
        # Curve widgets need their helper node now: panels may not create data while drawing.
        for p in get_effect(self.type).params:
            if p.kind == "CURVE":
                props.curve_node(e, self.type, p.name, create=True)
        s.active_index = len(s.effects) - 1
        return {"FINISHED"}


class MOTIONEFFECTS_OT_effect_remove(_ListOp, bpy.types.Operator):
    bl_idname = "motion_effects.effect_remove"
    bl_label = "Remove Effect"
    bl_description = "Remove the active motion effect"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        s = _settings(context)
        return s is not None and 0 <= s.active_index < len(s.effects)

    def execute(self, context):
        s = _settings(context)
        props.remove_entry_curves(s.effects[s.active_index])
        s.effects.remove(s.active_index)
        s.active_index = max(0, min(s.active_index, len(s.effects) - 1))
        return {"FINISHED"}


class MOTIONEFFECTS_OT_effect_move(_ListOp, bpy.types.Operator):
    bl_idname = "motion_effects.effect_move"
    bl_label = "Move Effect"
    bl_description = "Move the active effect up or down (effects run in list order: Time Shift first)"
    bl_options = {"REGISTER", "UNDO"}

    direction: EnumProperty(items=[("UP", "Up", "", 0), ("DOWN", "Down", "", 1)])

    @classmethod
    def poll(cls, context):
        s = _settings(context)
        return s is not None and len(s.effects) > 1

    def execute(self, context):
        s = _settings(context)
        i = s.active_index
        j = i - 1 if self.direction == "UP" else i + 1
        if 0 <= j < len(s.effects):
            s.effects.move(i, j)
            s.active_index = j
        return {"FINISHED"}


class MOTIONEFFECTS_OT_curve_edit(_ListOp, bpy.types.Operator):
    bl_idname = "motion_effects.curve_edit"
    bl_label = "Edit Curve"
    bl_description = "Create the curve widget for this parameter (initialised to its default)"
    bl_options = {"REGISTER", "UNDO"}

    param: StringProperty()

    def execute(self, context):
        s = _settings(context)
        e = s.effects[s.active_index]
        props.curve_node(e, e.type, self.param, create=True)
        return {"FINISHED"}


classes = (MOTIONEFFECTS_OT_effect_add, MOTIONEFFECTS_OT_effect_remove, MOTIONEFFECTS_OT_effect_move,
           MOTIONEFFECTS_OT_curve_edit)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
