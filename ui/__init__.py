"""Properties, panels, operators and the node tree (Blender UI).

Owns every bpy property the add-on adds (scene/object/view_layer .motion_effects), the panels and
operators.  May import bpy, effects (declarations, pass list); never engine/.

Submodules register in _MODULES order and unregister in reverse; properties come first because panels,
operators and nodes refer to them.  The node editor (ui/nodes.py) joins the list when it exists.
"""
import importlib
import importlib.util

_MODULES = ("properties", "operators", "panels", "nodes")
_loaded = []


def _modules():
    out = []
    for name in _MODULES:
        if importlib.util.find_spec(f"{__package__}.{name}") is None:
            continue  # optional submodule not written yet (ui/nodes.py belongs to the node editor)
        out.append(importlib.import_module(f".{name}", __package__))
    return out


def register():
    for mod in _modules():
        mod.register()
        _loaded.append(mod)


def unregister():
    while _loaded:
        _loaded.pop().unregister()
