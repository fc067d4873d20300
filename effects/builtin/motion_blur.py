"""MOTION_BLUR: weighted motion blur over the effect window (paper §5.1, Fig. 7)."""
from __future__ import annotations

import numpy as np

from ...tao.soa import Fragments
from .. import curves
from ..api import EffectContext, EffectDecl, EffectParamError, Emitted, Param, register_effect
from .common import (
    _opacity, _tol, _ends, _in_window, _first_per_group, fragments_at, _at, _any_pos, _colors, _emit,
    _resolved, _colors_reads, _window_emits, _visible_faces
)

MOTION_BLUR_PARAMS = (
    Param("weight", "ENUM", "BOX", "Shape of the weight curve w(t) over the window",
          items=(("BOX", "Box", "Constant weight: a camera shutter open over the whole window"),
                 ("RAMP", "Ramp", "Weight rising linearly from 0 at the past end to 2 at the future end"),
                 ("SPIKE", "Spike", "A spike at the current time on a flat floor (crisp copy in a faint blur)"),
                 ("CUSTOM", "Custom", "The control points of Curve")),
          label="Weight"),
    Param("curve", "CURVE", ((0.0, 1.0), (1.0, 1.0)),
          "Custom weight: control points (x, w), x from 0 at the window's past end to 1 at its future end",
          min=0.0, max=1.0e3,
          label="Curve"),
    Param("spike_weight", "FLOAT", 1.0, "Coverage the spike gives the surface seen at the current time",
          min=0.0, max=1.0, unit="FACTOR", label="Spike Weight"),
    Param("spike_floor", "FLOAT", 0.0, "Flat weight beside the spike (0: the spike alone, an instant render)",
          min=0.0, max=1.0e3, label="Spike Floor"),
    Param("normalize", "BOOL", False, "Scale the weight so it integrates to 1 over the window",
          label="Normalize"),
    Param("reference", "ENUM", "CURRENT", "Time the weight curve is measured from",
          items=(("CURRENT", "Current Frame", "The window around the current frame (ordinary motion blur)"),
                 ("TRACE_END", "Trace End",
                  "Per trace, from its latest time: the blur length grows with the trace's age (paper Fig. 7)"),
                 ("TRACE_START", "Trace Start",
                  "Per trace, from its earliest time: the blur length grows with the trace's age")),
          label="Reference"),
    Param("blur_length", "FLOAT", 1.0,
          "With a trace reference: length of the weight curve, in frames, for a trace of age 0",
          min=1.0e-6, max=1.0e5, unit="FRAMES", label="Blur Length"),
    Param("blur_growth", "FLOAT", 1.0,
          "With a trace reference: frames of blur length added per frame of the trace's age",
          min=0.0, max=1.0e3, unit="FACTOR", label="Blur Growth"),
    _opacity(),
)


def weight_points(p: dict) -> np.ndarray:
    """The continuous part of the weight curve (SPIKE: its flat floor; the spike is added apart)."""
    w = p["weight"]
    if w == "CUSTOM":
        return curves.as_points(p["curve"])
    if w == "SPIKE":
        return curves.as_points(((0.0, p["spike_floor"]), (1.0, p["spike_floor"])))
    return curves.preset(w)


def motion_blur_program(frags: Fragments, ctx: EffectContext) -> Emitted:
    """Weighted motion blur (paper §5.1).

    Reference CURRENT: with the window [lo, hi] of length L and x = (t - lo) / L, a visible fragment
    standing for times [a, b] gets coverage ∫_a^b w(x(t)) dt / L = ∫_{x(a)}^{x(b)} w(x) dx, exact for a
    piecewise-linear w (effects.curves.integrate).  So a box blur of a pixel is (time inside) / L,
    and the weight is not normalised unless `normalize` is set.  The part of a fragment outside the
    window is cut off; fragments whose time lies outside the window are not emitted.

    SPIKE adds spike_weight to the surface seen at the current time (the INSTANT selection), so a
    spike on a zero floor is exactly an instant render.

    Reference TRACE_END / TRACE_START (paper Fig. 7): per (pixel sample, trace), the curve is laid
    over [r - Lr, r] (TRACE_END, r = the trace's latest time in the window, x = 1 at r) or
    [r, r + Lr] (TRACE_START, r = its earliest time, x = 0 at r), with Lr = blur_length +
    blur_growth * |current - r|: the longer ago the object passed a pixel, the longer (and fainter)
    the blur there, so the trail's blur grows with its age.  A SPIKE then sits at r.

    A zero-length window (past = future = 0) is the blur's limit, the instant itself: the surface
    seen at that time with coverage the curve's integral over [0, 1] (1 for BOX) plus the spike.
    """
    n = len(frags)
    p = _resolved(MOTION_BLUR, ctx, n)
    c = float(ctx.current_time)
    lo, hi = float(ctx.window[0]), float(ctx.window[1])
    spiked = p["weight"] == "SPIKE"
    spike = p["spike_weight"] if spiked else 0.0
    # A per-fragment spike floor scales the unit floor: its antiderivative is exactly x, so
    # floor * x here equals the flat curve's own antiderivative x * floor (effects.curves) bit for bit.
    floor = p["spike_floor"] if spiked and isinstance(p["spike_floor"], np.ndarray) else None
    pts = curves.as_points(((0.0, 1.0), (1.0, 1.0))) if floor is not None else weight_points(p)

    def integral(ii, x0, x1):
        if floor is None:
            return curves.integrate(pts, x0, x1)
        f = floor[ii]
        return curves.antiderivative(pts, x1) * f - curves.antiderivative(pts, x0) * f

    scale = 1.0
    if p["normalize"]:
        base = float(curves.integrate(pts, 0.0, 1.0))
        total = (base * floor if floor is not None else base) + spike
        if np.ndim(total):
            if not np.all(total > 0):
                i = int(np.argmin(total > 0))
                raise EffectParamError("effect 'MOTION_BLUR', parameter 'normalize': the weight curve integrates "
                                       f"to 0 at fragment {i} (spike floor and spike weight both 0 there), so it "
                                       "cannot be normalised; raise them or turn normalize off",
                                       "MOTION_BLUR", "normalize")
            scale = 1.0 / total
        else:
            if not total > 0:
                raise EffectParamError("effect 'MOTION_BLUR', parameter 'normalize': the weight curve integrates "
                                       "to 0, so it cannot be normalised; raise the curve or turn normalize off",
                                       "MOTION_BLUR", "normalize")
            scale = 1.0 / float(total)
    if n == 0:
        return Emitted.empty()
    cov = np.zeros(n)
    a, b = _ends(frags)
    sel = frags.visible & _in_window(frags, (lo, hi))

    if hi - lo == 0.0:
        # A zero-length window is the instant lo itself, the limit of the blur as the window shrinks
        # (any reference): the surface seen at lo, with the whole curve's weight (1 for BOX), plus the
        # spike.  The fragments holding lo lie within dt of it (as for INSTANT).
        at = fragments_at(frags, lo, _in_window(frags, (lo - ctx.dt, hi + ctx.dt)))
        whole = integral(at, np.zeros(at.size), np.ones(at.size))
        cov[at] = (np.maximum(whole, 0.0) + _at(spike, at)) * _at(scale, at)
    elif p["reference"] == "CURRENT":
        L = hi - lo
        if L > 0:
            ii = np.nonzero(sel)[0]
            x0 = (np.maximum(a[ii], lo) - lo) / L
            x1 = (np.minimum(b[ii], hi) - lo) / L
            cov[ii] += np.maximum(integral(ii, x0, x1), 0.0) * _at(scale, ii)
        if _any_pos(spike) and lo - _tol(c) <= c <= hi + _tol(c):
            at = fragments_at(frags, c, _in_window(frags, (lo, hi)))
            cov[at] += _at(spike, at) * _at(scale, at)
    else:
        ii = np.nonzero(sel)[0]
        if ii.size:
            g = _trace_groups(frags, ii)
            ng = int(g.max()) + 1
            aa, bb = np.maximum(a[ii], lo), np.minimum(b[ii], hi)
            if p["reference"] == "TRACE_END":
                r = _group_reduce(np.maximum, bb, g, ng)
            else:
                r = _group_reduce(np.minimum, aa, g, ng)
            rg = r[g]
            Lr = _at(p["blur_length"], ii) + _at(p["blur_growth"], ii) * np.abs(c - rg)
            if p["reference"] == "TRACE_END":
                x0 = 1.0 - (rg - aa) / Lr
                x1 = 1.0 - (rg - bb) / Lr
            else:
                x0 = (aa - rg) / Lr
                x1 = (bb - rg) / Lr
            x0, x1 = np.clip(x0, 0.0, 1.0), np.clip(x1, 0.0, 1.0)
            cov[ii] += np.maximum(integral(ii, x0, x1), 0.0) * _at(scale, ii)
            if _any_pos(spike):
                # The fragment holding r: latest end (TRACE_END) or earliest start per group.
                end = bb if p["reference"] == "TRACE_END" else -aa
                at = ii[_first_per_group(g, (frags.depth[ii], -end))]
                cov[at] += _at(spike, at) * _at(scale, at)
    cov *= p["opacity"]
    idx = np.nonzero(cov > 0)[0]
    return _emit(frags, idx, _colors(frags, idx, p, ctx), cov[idx])


def _trace_groups(frags: Fragments, idx: np.ndarray) -> np.ndarray:
    """Group number per selected fragment: one group per (pixel sample, connected trace).  A
    fragment without a trace id (-1) is its own group."""
    tr = frags.trace[idx].astype(np.int64)
    unset = tr < 0
    if np.any(unset):
        tr = tr.copy()
        tr[unset] = -1 - np.arange(int(unset.sum()), dtype=np.int64)
    sm = frags.sample[idx].astype(np.int64)
    order = np.lexsort((tr, sm))
    new = np.ones(idx.shape[0], bool)
    new[1:] = (sm[order][1:] != sm[order][:-1]) | (tr[order][1:] != tr[order][:-1])
    g = np.empty(idx.shape[0], np.int64)
    g[order] = np.cumsum(new) - 1
    return g


def _group_reduce(ufunc, values, g, ng):
    """ufunc.reduceat of values over groups 0..ng-1 (every group non-empty)."""
    order = np.argsort(g, kind="stable")
    starts = np.searchsorted(g[order], np.arange(ng))
    return ufunc.reduceat(values[order], starts)


MOTION_BLUR = register_effect(EffectDecl(
    "MOTION_BLUR", "Motion Blur", "Weighted motion blur: coverage = w(t) x time inside / window",
    MOTION_BLUR_PARAMS, motion_blur_program, "MotionBlur", reads=_colors_reads, motion_relative_to="CAMERA",
    emits=_window_emits, spans=True, faces=_visible_faces))
