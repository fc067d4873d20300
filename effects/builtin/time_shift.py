"""TIME_SHIFT: the effects after it see fragment times shifted by speed (paper §5.1, Fig. 8)."""
from __future__ import annotations

import numpy as np

from ...tao.soa import Fragments
from ..api import EffectContext, EffectDecl, Param, register_effect
from .common import _tol, _ends, _resolved

TIME_SHIFT_PARAMS = (
    Param("magnitude", "FLOAT", -1.0,
          "Frames of shift per unit of speed (world units per frame); negative: fast parts lag behind",
          min=-1.0e4, max=1.0e4, label="Magnitude", per_fragment=False),
    Param("max_shift", "FLOAT", 10.0,
          "Largest shift in frames: clamps the shift and widens the time range that is sampled",
          min=0.0, max=1.0e5, unit="FRAMES", label="Max Shift", per_fragment=False),
)


def _shift_at_ends(frags: Fragments, shift: np.ndarray, bound: float):
    """(s at each fragment's real start, s at its real end) from the per-fragment shifts (at the
    midpoints), |s| <= bound.  Along one connected surface (same pixel sample, object and trace; a
    segment with trace -1 is its own trace) s is taken piecewise linear in time through the
    midpoints (second-order accurate in dt, like the midpoint values themselves): two abutting
    fragments get one value at their shared end, and a surface's first and last ends get the line
    through its two nearest midpoints, extended.  A surface of one fragment keeps its shift."""
    n = len(frags)
    sa, sb = shift.copy(), shift.copy()
    if n < 2:
        return sa, sb
    a, b = _ends(frags)
    t = frags.time
    from ..sorting import surface_links, surface_order   # here, not at import: numba stays out of add-on start-up
    surf = np.where(frags.trace >= 0, frags.trace, -1 - frags.segment)
    order = surface_order(frags.sample, frags.obj, surf, t)     # np.lexsort((t, surf, obj, sample))
    # links between abutting fragments of one surface, their shared ends and the free ends (compiled)
    has_next = np.zeros(n, bool)
    has_prev = np.zeros(n, bool)
    c = np.ascontiguousarray
    surface_links(order, c(frags.sample, np.int64), c(frags.obj, np.int64), c(surf, np.int64), c(t, np.float64),
                  c(a, np.float64), c(b, np.float64), c(shift, np.float64), float(_tol(b)), sa, sb, has_next, has_prev)
    # A front and a back trace that end (or begin) at the same instant on one pixel sample meet at a
    # silhouette: the ray grazes the edge between them there, so both ends are one surface point and
    # have one shift; both get the mean of their two estimates.  Without it the back face's shifted
    # part sticks out past the front's by their difference at every silhouette (a sliver of back
    # face along the rod's outline).
    _join_silhouette_ends(frags, np.flatnonzero(~has_next), b, sb, shift)
    _join_silhouette_ends(frags, np.flatnonzero(~has_prev), a, sa, shift)
    np.clip(sa, -bound, bound, out=sa)
    np.clip(sb, -bound, bound, out=sb)
    return sa, sb


def _join_silhouette_ends(frags: Fragments, ends: np.ndarray, t_end: np.ndarray, s_end: np.ndarray,
                          s_mid: np.ndarray):
    """s_end[i] = s_end[j] = their mean for each pair (i, j) of free ends with the same pixel sample
    and object, equal end times (within _tol), opposite facing and end estimates that agree within
    their own error; nothing else changes.

    The last condition tells a silhouette from a window cut, which also ends a front and a back
    trace at one instant but at two surface points of different speeds.  Each end's estimate is off
    by about its extrapolation |s_end - s_mid|; estimates of one point differ by at most the sum of
    the two (at one silhouette of the demo rod: 2e-5 frames apart, against a sum of 7e-4), two points of a cut
    by the speed difference across the object (a cut of the demo rod: 0.045 frames).  So a cut is joined
    only where joining moves each end by less than its own estimate's error."""
    if ends.shape[0] < 2:
        return
    from ..sorting import surface_order
    # np.lexsort((t_end[ends], obj[ends], sample[ends]))
    e = ends[surface_order(frags.sample[ends], frags.obj[ends], np.zeros(ends.shape[0], np.int64), t_end[ends])]
    i, j = e[:-1], e[1:]
    err = np.abs(s_end[i] - s_mid[i]) + np.abs(s_end[j] - s_mid[j])
    pair = (frags.sample[i] == frags.sample[j]) & (frags.obj[i] == frags.obj[j]) \
        & (np.abs(t_end[i] - t_end[j]) <= _tol(t_end)) & (frags.facing[i] != frags.facing[j]) \
        & (np.abs(s_end[i] - s_end[j]) <= err + _tol(s_end))
    # Only disjoint pairs: an end already paired with its predecessor is not paired again.
    pos = np.arange(pair.shape[0])
    run_start = np.maximum.accumulate(np.where(pair & ~np.concatenate(([False], pair[:-1])), pos, 0))
    pair &= (pos - run_start) % 2 == 0
    i, j = i[pair], j[pair]
    mean = 0.5 * (s_end[i] + s_end[j])
    s_end[i] = mean
    s_end[j] = mean


def time_shift_program(frags: Fragments, ctx: EffectContext) -> Fragments:
    """Time shift (paper §5.1, Fig. 8): the effects after it see each fragment at time

        t' = t - magnitude * |v|,   |magnitude * |v|| clamped to max_shift,

    with v the fragment's world velocity (units per frame), applied to the ends of each fragment's
    part (_shift_at_ends): time becomes the midpoint of the shifted part and duration its length, so
    the shifted parts of one connected surface tile without gaps.  A NEGATIVE magnitude moves fast
    parts to later times, so at the current frame they show where they were earlier: they lag
    behind (Fig. 8b); a positive one makes them lead.  Rows stay one-to-one with the input (same order), so the
    followers' Emitted.index still addresses the original fragments.  bin is recomputed on the dt
    grid and visible is re-marked per pixel sample and new bin among this object's fragments
    (tao.fragments.mark_visible; occlusion by other objects is left to compositing, which sorts by
    depth).  The result also carries `source_time`, the fragments' real times, for programs that
    compare positions in time (speed lines evaluate their seeds there).
    """
    p = _resolved(TIME_SHIFT, ctx, len(frags))
    # rows one-to-one with the input: the same arrays (views; a lazy input's rows stay lazy), time,
    # duration, bin and visible replaced here by new ones, so the input's own stay as they were
    out = frags.take_lazy(slice(None))
    if len(frags) == 0:
        return out
    speed = np.linalg.norm(frags.velocity, axis=1)
    shift = np.clip(-p["magnitude"] * speed, -p["max_shift"], p["max_shift"])
    # The shift is a function of time along each surface, so it maps a fragment's part [a, b] to
    # [a + s(a), b + s(b)].  Shifting the whole part by its midpoint's s instead leaves, between two
    # abutting fragments whose speeds differ, a gap (or an overlap) of their shift difference: an
    # instant in a gap finds no front surface, and INSTANT shows the back face or nothing (the dark
    # notches along a bent rod).  s at a shared end is one value for both fragments, so the shifted
    # parts of a connected surface tile its shifted time without gaps.
    sa, sb = _shift_at_ends(frags, shift, p["max_shift"])
    out.time = frags.time + 0.5 * (sa + sb)
    # Where s falls faster than time passes (ds/dt < -1) the map folds and the part comes out
    # reversed; its length in shifted time is still |b + s(b) - a - s(a)|.
    out.duration = np.abs(frags.duration + (sb - sa))
    # Real times ride along (not a Fragments field, so take() drops it): geometric programs such as
    # speed lines compare positions at the time the surface was really there.  Stacked shifts keep
    # the first source.
    out.source_time = getattr(frags, "source_time", frags.time).copy()
    if ctx.dt and ctx.dt > 0:
        out.bin = np.floor(out.time / float(ctx.dt)).astype(np.int64)
    # The same rule as the resampler's: the nearest surface per (sample, new bin) with its whole
    # connected trace, so a trace split inside a bin keeps all its time.
    from ...tao.fragments import mark_visible   # here, not at import: numba stays out of add-on start-up
    mark_visible(out)
    return out


# Time Shift emits nothing itself: its layer is what the effects after it emit from the shifted
# fragments (those fragments also stay in their own effects' layers).
TIME_SHIFT = register_effect(EffectDecl(
    "TIME_SHIFT", "Time Shift", "Shift fragment times by speed x magnitude for the effects after it",
    TIME_SHIFT_PARAMS, time_shift_program, "TimeShift", modifies_time=True, reads=("velocity",)))
