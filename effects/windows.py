"""Time ranges: each effect's own window, and what the engine must sample for an object.

Each effect has its own time range (DESIGN.md §5: there is no scene-wide shutter).  For an
EffectInstance at frame c the window is [c - window_past, c + window_future]; INSTANT's is the
instant c + time_offset itself, padded by one trace sampling distance dt on both sides so that the
fragment containing that instant (whose time is the midpoint of its part of a bin, at most dt away)
lies inside it.

A Time Shift maps real fragment times t to shifted times t + s with |s| <= S (DESIGN.md §5, paper
§5.1), and the effects after it see shifted times.  To give them their window [lo, hi] of shifted
time the engine must sample real times [lo - S, hi] when the shift is a lag (s >= 0, negative
magnitude) or [lo, hi + S] when it is a lead.  S = min(max_shift, |magnitude| * max_speed) when the
object's largest speed is known, else max_shift.
"""
from __future__ import annotations

import math

from ..tao.sampling import merge_windows
from .api import get_effect   # the registry; the built-ins register when the effects package loads


def effect_window(inst, frame: float, dt: float = 0.0) -> tuple:
    """(lo, hi) absolute window of one effect instance at `frame` (frames), in its own time."""
    decl = get_effect(inst.type_id)
    past, future = float(inst.window_past), float(inst.window_future)
    if not (0.0 <= past < math.inf and 0.0 <= future < math.inf):   # NaN fails both comparisons
        raise ValueError(f"effect '{inst.name or inst.type_id}': window_past and window_future must be "
                         f"finite numbers of frames >= 0, got {past} and {future}")
    frame = float(frame)
    if decl.type_id == "INSTANT":
        q = frame + decl.resolve(inst.params)["time_offset"]
        return (q - dt, q + dt)
    return (frame - past, frame + future)


def time_shift_extent(inst, max_speed=None) -> tuple:
    """(lag, lead): how far back / forward in real time a TIME_SHIFT reaches for its followers."""
    p = get_effect("TIME_SHIFT").resolve(inst.params)
    bound = p["max_shift"]
    if max_speed is not None:
        bound = min(bound, abs(p["magnitude"]) * float(max_speed))
    # Shifted time = t - magnitude * |v|: negative magnitude moves fragments later (a lag), so the
    # followers need older real times.
    if p["magnitude"] < 0:
        return (bound, 0.0)
    if p["magnitude"] > 0:
        return (0.0, bound)
    return (0.0, 0.0)


def merge_ranges(ranges) -> list:
    """Union of closed ranges (lo, hi), sorted and merged where they touch or overlap
    (tao.sampling.merge_windows)."""
    return merge_windows(ranges, what="effect windows")


def required_windows(effects, frame: float, max_speed=None, dt: float = 0.0) -> list:
    """The union of absolute time ranges the object's (enabled) effects need, as merged (lo, hi).

    Time shifts widen the ranges of the effects after them (cumulatively for several shifts).  An
    object whose effects all are disabled needs nothing (the engine renders it instantly instead).
    INSTANT contributes its instant (q, q), not the dt-padded window its program reads; dt is
    accepted for callers that pass it and does not change the result.
    """
    ranges = []
    lag = lead = 0.0
    for inst in effects:
        if not getattr(inst, "enabled", True):
            continue
        decl = get_effect(inst.type_id)
        if decl.modifies_time:
            if decl.type_id == "TIME_SHIFT":
                a, b = time_shift_extent(inst, max_speed)
            else:
                # A custom time modifier declares its reach through a 'max_shift' parameter.
                vals = decl.resolve(inst.params)
                a = b = float(vals.get("max_shift", 0.0))
            lag += a
            lead += b
            continue
        # Unpadded: INSTANT needs only its instant sampled (the kernel cuts segments there, and the
        # fragment holding it then lies inside the padded ctx window); padding here would cost extra
        # TAO samples, i.e. extra depsgraph evaluations.
        lo, hi = effect_window(inst, frame, 0.0)
        ranges.append((lo - lag, hi + lead))
    return merge_ranges(ranges)
