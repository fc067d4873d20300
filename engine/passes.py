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


def border_rect(render, width: int, height: int):
    """(x0, y0, x1, y1) pixel rectangle of the render result: the border region when Render Region
    is on (Blender truncates border * size to int), else the whole frame."""
    if not render.use_border:
        return 0, 0, width, height
    x0, x1 = int(render.border_min_x * width), int(render.border_max_x * width)
    y0, y1 = int(render.border_min_y * height), int(render.border_max_y * height)
    return x0, y0, max(x1, x0 + 1), max(y1, y0 + 1)


class WriteCancelled(Exception):
    """The user cancelled while the result was being written (the partial result is discarded)."""


class BandWriter:
    """Writes the renderer's bands of output rows (effects.render.render(on_band=)) into Blender's
    result as they are done, each as a partial result (begin_result over the band's rows of rect,
    end_result merges it), so the renderer keeps no full-size images.  should_cancel() is polled
    before each pass; a cancel raises WriteCancelled (that band's part is discarded)."""

    def __init__(self, engine, view_layer, width: int, height: int, rect=None, should_cancel=None):
        self.engine, self.view_layer = engine, view_layer
        self.width, self.height = int(width), int(height)
        self.rect = rect if rect is not None else (0, 0, width, height)
        self.should_cancel = should_cancel
        self.rows = 0

    def write(self, o0: int, o1: int, layers: dict):
        x0, y0, x1, y1 = self.rect
        a, b = max(o0, y0), min(o1, y1)
        if b <= a:
            return
        result = self.engine.begin_result(0, a - y0, x1 - x0, b - a, layer=self.view_layer.name)
        cancelled = False
        try:
            rl = result.layers[0]
            for spec in enabled_passes(self.view_layer):
                if self.should_cancel is not None and self.should_cancel():
                    cancelled = True
                    raise WriteCancelled()
                rp = rl.passes.find_by_name(spec.name, "")
                if rp is None:
                    continue
                arr = layers.get(spec.name)
                if arr is None:
                    arr = np.zeros((o1 - o0, self.width, spec.channels), dtype=np.float32)
                arr = np.asarray(arr, dtype=np.float32).reshape(o1 - o0, self.width, spec.channels)
                rp.rect.foreach_set(np.ascontiguousarray(arr[a - o0:b - o0, x0:x1]).ravel())
        finally:
            self.engine.end_result(result, cancel=cancelled)
        self.rows += b - a
