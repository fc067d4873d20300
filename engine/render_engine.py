"""The RenderEngine class: thin, each callback calls one function (Cycles add-on style)."""
import bpy

from . import final, trust


class MotionEffectsRenderEngine(bpy.types.RenderEngine):
    bl_idname = "MOTION_EFFECTS"
    bl_label = "Motion Effects"
    bl_use_preview = False          # material previews would need a preview scene; not supported
    bl_use_postprocess = True       # compositor and sequencer run on our passes
    bl_use_shading_nodes_custom = False   # materials are Blender's shader nodes (Principled BSDF read)
    bl_use_image_save = True
    bl_use_eevee_viewport = True    # no viewport renderer of its own: Material Preview / Rendered use EEVEE

    def render(self, depsgraph):
        final.render(self, depsgraph)

    def update_render_passes(self, scene=None, renderlayer=None):
        final.register_passes(self, scene, renderlayer)


def register_handlers():
    final.register_handlers()
    trust.register_handlers()


def unregister_handlers():
    trust.unregister_handlers()
    final.unregister_handlers()
