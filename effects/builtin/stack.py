"""Running one object's effect list in order, and the EffectContext each effect gets."""
from __future__ import annotations

import zlib

from ...tao.soa import Fragments
from ..api import EffectContext, Emitted, get_effect
from ..seeds import make_seed_fn
from ..windows import effect_window

def run_object_effects(frags: Fragments, effects, ctx_factory) -> list:
    """Run one object's effect list in order: [(EffectInstance, Emitted)] for every emitting effect.

    ctx_factory(effect_instance) -> EffectContext.  A modifier (modifies_time, e.g. TIME_SHIFT)
    replaces the fragments the effects AFTER it see (so 'time shift + strobe' strobes the shifted
    object, and a blur before the shift is unaffected).  Emitted.index always addresses rows of the
    input `frags`, because modifiers keep rows one-to-one.  Disabled effects are skipped.  An entry
    with a `program` (effects.nodegraph.ProgramInstance: a node effect with linked fields, a scripted
    effect) runs that program instead of its declaration's.
    """
    current = frags
    out = []
    for inst in effects:
        if not getattr(inst, "enabled", True):
            continue
        decl = get_effect(inst.type_id)
        # A compiled node effect or a scripted one (ProgramInstance) carries its own program; the
        # declaration still gives its window, parameters and layer.
        prog = getattr(inst, "program", None) or decl.program
        ctx = ctx_factory(inst)
        if decl.modifies_time:
            shifted = prog(current, ctx)
            if not isinstance(shifted, Fragments) or len(shifted) != len(current):
                raise ValueError(f"effect '{inst.name or inst.type_id}': a time modifier must return Fragments "
                                 f"with one row per input fragment ({len(current)}), got "
                                 f"{type(shifted).__name__} of length {len(shifted) if hasattr(shifted, '__len__') else '?'}")
            current = shifted
        else:
            em = prog(current, ctx)
            if not isinstance(em, Emitted):
                raise ValueError(f"effect '{inst.name or inst.type_id}': its program must return Emitted, got "
                                 f"{type(em).__name__}")
            out.append((inst, em))
    return out


def rng_seed(obj_name: str, position: int, type_id: str) -> int:
    """The deterministic random seed of the effect at `position` in an object's list: a CRC of the
    object's name, the position and the effect type (not Python's salted str hash)."""
    return zlib.crc32(f"{obj_name}\0{int(position)}\0{type_id}".encode())


def effect_context(inst, frame: float, shade, dt: float, params: dict, seeds=None, camera=None, textures=None,
                   obj_index: int = 0, obj_name: str = "", position: int = 0, extra=None) -> EffectContext:
    """The EffectContext of one effect instance (the renderer's and make_context's): its resolved
    `params`, its window (effects.windows.effect_window), the seed rule (rng_seed)."""
    return EffectContext(current_time=float(frame), window=effect_window(inst, frame, dt), params=params,
                         shade=shade, camera=camera, seeds=seeds, textures=textures, dt=float(dt),
                         obj_index=int(obj_index), rng_seed=rng_seed(obj_name, position, inst.type_id),
                         extra=dict(extra or {}))


def make_context(inst, frame: float, shade, dt: float = 0.1, camera=None, motion=None, seed_vertices=None,
                 textures=None, obj_index: int = 0, extra=None, obj_name: str = "", position: int = 0) -> EffectContext:
    """A ready EffectContext for one effect instance, as the renderer makes it (effect_context):
    resolved parameters, its window and, for SPEED_LINES given the object's motion, its seeds."""
    decl = get_effect(inst.type_id)
    params = decl.resolve(inst.params)
    seeds = None
    if "seed_mode" in params and motion is not None:
        seeds = make_seed_fn(motion, params, seed_vertices)
    return effect_context(inst, frame, shade, dt, params, seeds=seeds, camera=camera, textures=textures,
                          obj_index=obj_index, obj_name=obj_name, position=position, extra=extra)
