"""The one pass list: registration and the render result both read it (docs/DESIGN.md §7).

Every place that names a render pass (RenderEngine.update_render_passes, the render result, the
EXR writer, tests) iterates this list; effect layers come from the effect declarations.
"""
from __future__ import annotations

from dataclasses import dataclass

from .api import effect_types


@dataclass(frozen=True)
class PassSpec:
    name: str        # Blender pass / EXR layer name
    channels: int    # 4 = RGBA, 1 = value
    chan_id: str     # Blender's channel id string ('RGBA', 'Z', 'X')
    kind: str        # 'COLOR' or 'VALUE' (Blender register_pass type)


COMBINED = PassSpec("Combined", 4, "RGBA", "COLOR")
DEPTH = PassSpec("Depth", 1, "Z", "VALUE")


def list_passes():
    """Combined, Depth, then one RGBA layer per registered effect type, in declaration order."""
    yield COMBINED
    yield DEPTH
    seen = set()
    for decl in effect_types():
        if decl.layer and decl.layer not in seen:
            seen.add(decl.layer)
            yield PassSpec(decl.layer, 4, "RGBA", "COLOR")
