"""The RenderEngine class: thin, each callback calls one function (Cycles add-on style)."""
import bpy

from . import final, trust, view_render, warmup


class MotionEffectsRenderEngine(bpy.types.RenderEngine):
    bl_idname = "MOTION_EFFECTS"
    bl_label = "Motion Effects"
    bl_use_preview = False          # material previews would need a preview scene; not supported
    bl_use_postprocess = True       # compositor and sequencer run on our passes
    bl_use_shading_nodes_custom = False   # materials are Blender's shader nodes (Principled BSDF read)
    bl_use_image_save = True
    bl_use_eevee_viewport = True    # Material Preview uses EEVEE; Rendered shading is view_update/view_draw

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._motion_view = None    # engine/view_render.ViewState of a Rendered viewport

    def __del__(self):
        view_render.free(self)
        parent = getattr(super(), "__del__", None)
        if parent is not None:
            parent()

    def render(self, depsgraph):
        final.render(self, depsgraph)

    def update_render_passes(self, scene=None, renderlayer=None):
        final.register_passes(self, scene, renderlayer)

    def view_update(self, context, depsgraph):
        view_render.view_update(self, context, depsgraph)

    def view_draw(self, context, depsgraph):
        view_render.view_draw(self, context, depsgraph)


def register_handlers():
    final.register_handlers()
    trust.register_handlers()
    warmup.register_handlers()


def unregister_handlers():
    warmup.unregister_handlers()
    trust.unregister_handlers()
    final.unregister_handlers()
    view_render.close_all()
