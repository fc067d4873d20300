"""Panels: render settings, film, passes (view layer) and the Object > Motion Effects list.

Parameter layouts are generated from the effect declarations (draw_params); a node editor can reuse
draw_params/param_attr for its node sockets' panels.
"""
import bpy

from ..effects.api import get_effect
from ..effects.passes import list_passes
from . import properties as props

ENGINE = "MOTION_EFFECTS"


class _EnginePanel:
    COMPAT_ENGINES = {ENGINE}

    @classmethod
    def poll(cls, context):
        return context.engine in cls.COMPAT_ENGINES


class MOTIONEFFECTS_PT_render(_EnginePanel, bpy.types.Panel):
    bl_idname = "MOTIONEFFECTS_PT_render"
    bl_label = "Motion Effects"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "render"

    def draw(self, context):
        st = context.scene.motion_effects
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        col = layout.column()
        col.prop(st, "pixel_samples")
        col.prop(st, "seed")
        col.prop(st, "trace_spacing")
        col.prop(st, "memory_budget")
        col.prop(st, "shadows")
        sub = col.column()
        sub.active = st.shadows
        sub.prop(st, "shadow_samples")
        col.prop(st, "emission_only")


class MOTIONEFFECTS_PT_tao(_EnginePanel, bpy.types.Panel):
    bl_label = "Time Sampling"
    bl_parent_id = "MOTIONEFFECTS_PT_render"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "render"

    def draw(self, context):
        st = context.scene.motion_effects
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        col = layout.column()
        col.prop(st, "tao_sampling")
        col.prop(st, "tao_samples_per_frame")
        sub = col.column()
        sub.active = st.tao_sampling == "ADAPTIVE"
        sub.prop(st, "tao_coarsen_angle")
        sub.prop(st, "tao_refine_angle")
        sub.prop(st, "tao_max_samples")


class MOTIONEFFECTS_PT_film(_EnginePanel, bpy.types.Panel):
    bl_label = "Film"
    bl_parent_id = "MOTIONEFFECTS_PT_render"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "render"

    def draw(self, context):
        st = context.scene.motion_effects
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        col = layout.column()
        col.prop(st, "filter_type")
        col.prop(st, "filter_width")
        col.prop(context.scene.render, "film_transparent")


class MOTIONEFFECTS_PT_passes(_EnginePanel, bpy.types.Panel):
    bl_label = "Passes"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "view_layer"

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        vl = context.view_layer.motion_effects
        col = layout.column(heading="Include")
        for spec in list_passes():
            if spec.name != "Combined":
                col.prop(vl, props.pass_attr(spec.name), text=spec.name)
        layout.prop(context.scene.motion_effects, "layer_holdout")


class MOTIONEFFECTS_UL_effects(bpy.types.UIList):
    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row(align=True)
        row.prop(item, "enabled", text="")
        row.prop(item, "name", text="", emboss=False)
        try:
            label = get_effect(item.type).label
        except KeyError:
            label = item.type
        row.label(text=label)
        row.label(text=f"-{item.window_past:g} / +{item.window_future:g}")


def draw_params(layout, entry):
    """The active entry's declared params, in declaration order (one row each)."""
    decl = get_effect(entry.type)
    group = getattr(entry, props.group_attr(decl.type_id))
    for p in decl.params:
        if p.kind == "CURVE":
            node = props.curve_node(entry, decl.type_id, p.name)
            box = layout.box()
            box.label(text=p.label or p.name)
            if node is None:
                op = box.operator("motion_effects.curve_edit", text="Edit Curve (default in use)")
                op.param = p.name
            else:
                box.template_curve_mapping(node, "mapping")
        elif p.kind == "IMAGE":
            layout.template_ID(group, p.name, open="image.open")
        else:
            layout.prop(group, p.name)


# effects that draw the object's own surface (at the frame, over a window or at strobe instants);
# a scripted one may or may not
_DRAW_OBJECT = frozenset(("INSTANT", "MOTION_BLUR", "STROBOSCOPIC", "SCRIPTED"))


def effects_hide_object(effects) -> bool:
    """An object with effects is drawn only as its effects draw it (the paper's model): true when
    some effect is enabled and none of them draws the object itself (Speed Lines or a Time Shift
    alone), which a user adding speed lines to an object may not expect."""
    enabled = [e for e in effects if getattr(e, "enabled", True)]
    return bool(enabled) and not any(e.type in _DRAW_OBJECT for e in enabled)


class MOTIONEFFECTS_PT_object(_EnginePanel, bpy.types.Panel):
    bl_label = "Motion Effects"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "object"

    @classmethod
    def poll(cls, context):
        return super().poll(context) and context.object is not None

    def draw(self, context):
        layout = self.layout
        s = context.object.motion_effects
        row = layout.row()
        row.template_list("MOTIONEFFECTS_UL_effects", "", s, "effects", s, "active_index", rows=3)
        col = row.column(align=True)
        col.operator_menu_enum("motion_effects.effect_add", "type", icon="ADD", text="")
        col.operator("motion_effects.effect_remove", icon="REMOVE", text="")
        col.separator()
        col.operator("motion_effects.effect_move", icon="TRIA_UP", text="").direction = "UP"
        col.operator("motion_effects.effect_move", icon="TRIA_DOWN", text="").direction = "DOWN"
        if getattr(s, "node_tree", None) is not None:
            layout.label(text="A node tree is set: it replaces this list", icon="NODETREE")
        elif effects_hide_object(s.effects):
            layout.label(text="Only the effects are drawn: add Instant to show the object itself", icon="INFO")
        if not (0 <= s.active_index < len(s.effects)):
            return
        e = s.effects[s.active_index]
        layout.use_property_split = True
        layout.use_property_decorate = False
        col = layout.column()
        col.prop(e, "type")
        sub = col.column(align=True)
        sub.prop(e, "window_past")
        sub.prop(e, "window_future")
        try:
            if not get_effect(e.type).modifies_time:   # a Time Shift follows the effects after it
                col.prop(e, "relative_to")
        except KeyError:
            pass
        col.separator()
        try:
            draw_params(col, e)
        except KeyError:
            col.label(text=f"Unknown effect type '{e.type}'", icon="ERROR")


classes = (MOTIONEFFECTS_PT_render, MOTIONEFFECTS_PT_tao, MOTIONEFFECTS_PT_film, MOTIONEFFECTS_PT_passes,
           MOTIONEFFECTS_UL_effects, MOTIONEFFECTS_PT_object)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
