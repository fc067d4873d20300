"""INSTANT: the object as it is at the current frame plus an offset."""
from __future__ import annotations

from ...tao.soa import Fragments
from ..api import EffectContext, EffectDecl, Emitted, Param, register_effect
from .common import (
    _opacity, _tol, _in_window, fragments_at, _full, _colors, _emit, _resolved, _colors_reads,
    _window_emits
)

INSTANT_PARAMS = (
    Param("time_offset", "FLOAT", 0.0,
          "Show the object as it is this many frames after the current frame (negative: before)",
          min=-1.0e5, max=1.0e5, unit="FRAMES", label="Time Offset", per_fragment=False),
    _opacity(),
)


def instant_program(frags: Fragments, ctx: EffectContext) -> Emitted:
    """The surface at q = current + time_offset, coverage = opacity (1 hides what is behind).

    ctx.window must contain q (effects.windows.effect_window gives (q - dt, q + dt), which also
    contains the emitted fragments' times)."""
    p = _resolved(INSTANT, ctx, len(frags))
    q = float(ctx.current_time) + p["time_offset"]
    lo, hi = ctx.window
    tol = _tol(q)
    if not (lo - tol <= q <= hi + tol) or len(frags) == 0:
        return Emitted.empty()
    idx = fragments_at(frags, q, _in_window(frags, (lo, hi)))
    return _emit(frags, idx, _colors(frags, idx, p, ctx), _full(p["opacity"], idx))


def _instant_faces(p: dict, inp) -> tuple:
    """EffectDecl.faces: any face, hidden fragments too, only those holding q."""
    return None, False, [float(inp.current_time) + float(p["time_offset"])]


INSTANT = register_effect(EffectDecl(
    "INSTANT", "Instant", "The object as it is at the current frame plus an offset", INSTANT_PARAMS,
    instant_program, "Instant", reads=_colors_reads, emits=_window_emits, spans=True, faces=_instant_faces))
