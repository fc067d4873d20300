"""The Blender side: the RenderEngine and the depsgraph reader.  The only package that reads Blender data.

May import bpy, effects, tao (and ui for the property helpers); nothing imports engine/ except the
add-on's register().
"""
import bpy

from . import render_engine

# Built-in panels that work unchanged for this engine (they show Blender settings the engine reads:
# output, format/dimensions, frame range, color management, camera, lights, materials, world).
COMPAT_PANELS = (
    "RENDER_PT_format", "RENDER_PT_frame_range", "RENDER_PT_time_stretching", "RENDER_PT_output",
    "RENDER_PT_output_views", "RENDER_PT_output_color_management", "RENDER_PT_output_pixel_density",
    "RENDER_PT_encoding", "RENDER_PT_encoding_video", "RENDER_PT_encoding_audio",
    "RENDER_PT_color_management", "RENDER_PT_color_management_curves",
    "RENDER_PT_color_management_white_balance", "RENDER_PT_color_management_working_space",
    "RENDER_PT_color_management_advanced", "RENDER_PT_post_processing", "RENDER_PT_stamp",
    "RENDER_PT_stamp_note", "RENDER_PT_stamp_burn",
    "DATA_PT_context_camera", "DATA_PT_lens", "DATA_PT_camera", "DATA_PT_camera_display",
    "DATA_PT_camera_safe_areas", "DATA_PT_camera_background_image",
    "DATA_PT_context_light", "DATA_PT_EEVEE_light", "DATA_PT_spot",
    "EEVEE_MATERIAL_PT_context_material", "EEVEE_MATERIAL_PT_surface",
    "EEVEE_WORLD_PT_surface", "VIEWLAYER_PT_layer",
)

_added = []   # (panel class, ) whose COMPAT_ENGINES we extended, so unregister removes exactly those


def register():
    bpy.utils.register_class(render_engine.MotionEffectsRenderEngine)
    idname = render_engine.MotionEffectsRenderEngine.bl_idname
    for name in COMPAT_PANELS:
        panel = getattr(bpy.types, name, None)
        if panel is None or not hasattr(panel, "COMPAT_ENGINES"):
            continue   # panel renamed or removed in this Blender version
        if idname not in panel.COMPAT_ENGINES:
            panel.COMPAT_ENGINES.add(idname)
            _added.append(panel)
    render_engine.register_handlers()


def unregister():
    render_engine.unregister_handlers()
    idname = render_engine.MotionEffectsRenderEngine.bl_idname
    while _added:
        _added.pop().COMPAT_ENGINES.discard(idname)
    bpy.utils.unregister_class(render_engine.MotionEffectsRenderEngine)
