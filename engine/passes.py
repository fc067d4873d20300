"""Render passes: one list (effects.passes.list_passes) feeds registration and the result."""
from __future__ import annotations

import numpy as np

from ..effects.passes import list_passes
from ..ui.properties import pass_attr


def enabled_passes(view_layer):
    """The passes this view layer writes: Combined always, the others by their view-layer toggle
    (view_layer.motion_effects.use_pass_<layer>)."""
    settings = getattr(view_layer, "motion_effects", None) if view_layer is not None else None
    for spec in list_passes():
        if spec.name == "Combined" or settings is None or getattr(settings, pass_attr(spec.name), True):
            yield spec


def register_passes(engine, scene, view_layer):
    """update_render_passes: declare every enabled pass (compositor Render Layers sockets)."""
    for spec in enabled_passes(view_layer):
        engine.register_pass(scene, view_layer, spec.name, spec.channels, spec.chan_id, spec.kind)


def add_passes(engine, view_layer):
    """Before begin_result: make the result hold every enabled non-Combined pass."""
    for spec in enabled_passes(view_layer):
        if spec.name != "Combined":
            engine.add_pass(spec.name, spec.channels, spec.chan_id, layer=view_layer.name)


def write_result(engine, view_layer, layers: dict, width: int, height: int):
    """Copy the renderer's (H, W, C) float32 layers (row 0 bottom, Blender's order) into the result.
    A layer the renderer did not produce is written as zeros (an effect type no object uses)."""
    result = engine.begin_result(0, 0, width, height, layer=view_layer.name)
    try:
        rl = result.layers[0]
        for spec in enabled_passes(view_layer):
            rp = rl.passes.find_by_name(spec.name, "")
            if rp is None:
                continue
            arr = layers.get(spec.name)
            if arr is None:
                arr = np.zeros((height, width, spec.channels), dtype=np.float32)
            arr = np.ascontiguousarray(np.asarray(arr, dtype=np.float32).reshape(height * width, spec.channels))
            rp.rect.foreach_set(arr.ravel()) if hasattr(rp.rect, "foreach_set") else setattr(rp, "rect", arr)
    finally:
        engine.end_result(result)
