"""An object's effect list (Object properties > Motion Effects) read into EffectInstances: each
entry's parameters validated by its declaration, errors naming the object and the entry."""
from __future__ import annotations

from ..effects.api import EffectParamError, get_effect
from ..effects.scene import EffectInstance
from ..ui import properties as props
from .errors import SceneReadError


def read_effects(ob) -> list:
    """The object's effect entries as EffectInstances with validated params (errors name the object)."""
    out = []
    for i, entry in enumerate(ob.motion_effects.effects):
        try:
            decl = get_effect(entry.type)
            params = decl.resolve(props.entry_params(entry))
        except (KeyError, ValueError, EffectParamError) as e:
            raise SceneReadError(f"object '{ob.name}', effect {i + 1} ('{entry.name or entry.type}'): {e}") from None
        out.append(EffectInstance(type_id=entry.type, window_past=float(entry.window_past),
                                  window_future=float(entry.window_future), params=params,
                                  enabled=bool(entry.enabled), name=entry.name or decl.label,
                                  relative_to=str(entry.relative_to)))
    return out
