"""The paper's built-in effect programs (Schmid et al. 2010, §5.1), declared once.

Importing this module registers, in this order: INSTANT, MOTION_BLUR, SPEED_LINES, STROBOSCOPIC,
TIME_SHIFT.  Each declaration (effects.api.EffectDecl) is the single source for the Blender
properties, panels and node sockets (ui/ generates them) and for parameter validation.

Every program is `program(frags, ctx) -> Emitted` (TIME_SHIFT: `-> Fragments`), vectorised over
fragments, and emits only fragments whose time lies inside ctx.window.  Windows (window_past,
window_future, in frames) live on effects.scene.EffectInstance, not in the parameters.

Per-fragment parameters: every FLOAT / COLOR parameter declared per_fragment (the default) may come
in ctx.params as one value per input fragment ((n,) or (n, 3), what a linked node socket delivers);
each program indexes it by the fragments it selects, so an array equal to a constant gives exactly
the constant's result.  Declared per_fragment=False: INSTANT time_offset (it is the instant, and sets
the window), STROBOSCOPIC spacing (the copy times), TIME_SHIFT magnitude and max_shift (they set the
real-time range the renderer samples, effects.windows.time_shift_extent).
"""
from __future__ import annotations

import zlib

import numpy as np

from ..tao.soa import Fragments
from . import curves, noise
from .api import EffectContext, EffectDecl, EffectParamError, Emitted, Param, get_effect, register_effect
from .seeds import make_seed_fn
from .windows import effect_window

# ---------------------------------------------------------------------------------------------
# Shared parameter pieces.  Enum identifiers are stable: they are stored in .blend files.

_COLOR_MODE_ITEMS = (
    ("SHADE", "Shade", "Color from the object's material and lights (SHADE)"),
    ("COLOR", "Color", "A flat color"),
)


def _opacity(doc="Overall opacity multiplied into every emitted fragment's coverage"):
    return Param("opacity", "FLOAT", 1.0, doc, min=0.0, max=1.0, unit="FACTOR")


def _color_params():
    return (
        Param("color_mode", "ENUM", "SHADE", "Where the emitted color comes from", items=_COLOR_MODE_ITEMS,
              label="Color Mode"),
        Param("color", "COLOR", (1.0, 1.0, 1.0), "Flat scene-linear color used when Color Mode is Color",
              min=0.0, max=1.0e6),
    )


INSTANT_PARAMS = (
    Param("time_offset", "FLOAT", 0.0,
          "Show the object as it is this many frames after the current frame (negative: before)",
          min=-1.0e5, max=1.0e5, unit="FRAMES", label="Time Offset", per_fragment=False),
    _opacity(),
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

SPEED_LINES_PARAMS = (
    Param("seed_mode", "ENUM", "AUTO", "Where the lines start on the surface",
          items=(("AUTO", "Automatic", "Seed Count well-spread surface points (deterministic)"),
                 ("VERTICES", "Vertices", "The vertices listed in Seed Vertices")),
          label="Seeds"),
    Param("seed_count", "INT", 12, "Number of automatically distributed seed points", min=1, max=4096,
          label="Seed Count"),
    Param("seed_vertices", "INT_LIST", (), "Vertex indices used as seeds when Seeds is Vertices", min=0,
          max=2**31 - 1, label="Seed Vertices"),
    Param("seed_random", "INT", 0, "Random seed of the automatic distribution", min=0, max=2**31 - 1,
          label="Seed Random"),
    Param("width", "FLOAT", 0.02,
          "Line radius at its head: a fragment within this world distance of the seed lies on the line",
          min=0.0, max=1.0e6, unit="LENGTH", label="Width"),
    Param("width_tail", "FLOAT", 1.0, "Width at the tail as a factor of Width (linear along the line)",
          min=0.0, max=100.0, unit="FACTOR", label="Tail Width"),
    Param("length", "FLOAT", 10.0, "How far back in time the line reaches from its head",
          min=0.0, max=1.0e5, unit="FRAMES", label="Length"),
    Param("gap", "FLOAT", 0.0, "Time between the current frame and the line's head",
          min=0.0, max=1.0e5, unit="FRAMES", label="Gap"),
    Param("fade_head", "FLOAT", 0.1, "Fraction of the length over which the line fades in at its head",
          min=0.0, max=1.0, unit="FACTOR", label="Fade Head"),
    Param("fade_tail", "FLOAT", 0.5, "Fraction of the length over which the line fades out at its tail",
          min=0.0, max=1.0, unit="FACTOR", label="Fade Tail"),
    Param("edge_softness", "FLOAT", 0.0, "Fraction of the width over which coverage falls to 0 at the sides",
          min=0.0, max=1.0, unit="FACTOR", label="Edge Softness"),
    Param("tubular", "BOOL", False, "Bend the shading normal across the line for a tubular look (Fig. 6)",
          label="Tubular"),
    Param("tube_strength", "FLOAT", 1.0, "How far the tubular normal bends at the line's sides",
          min=0.0, max=1.0, unit="FACTOR", label="Tube Strength"),
    Param("noise_amount", "FLOAT", 0.0,
          "Attenuation by noise sampled at each seed's UV and time (the paper's UFO); 0: off",
          min=0.0, max=1.0, unit="FACTOR", label="Noise"),
    Param("noise_scale", "FLOAT", 4.0, "Spatial frequency of the noise in UV space", min=1.0e-6, max=1.0e6,
          label="Noise Scale"),
    Param("noise_speed", "FLOAT", 0.2, "Noise variation along the line, per frame", min=0.0, max=1.0e6,
          label="Noise Speed"),
    Param("use_hidden", "BOOL", False,
          "Also draw the line where another surface of the object is nearer in that time bin",
          label="Use Hidden"),
    _opacity(),
) + _color_params()

STROBOSCOPIC_PARAMS = (
    Param("spacing", "FLOAT", 2.0, "Time between copies; copies sit at the current frame plus multiples of it",
          min=1.0e-3, max=1.0e5, unit="FRAMES", label="Spacing", per_fragment=False),
    Param("include_current", "BOOL", True, "Also draw the copy at the current frame", label="Include Current"),
    Param("max_copies", "INT", 0, "At most this many copies besides the current one, nearest first (0: all)",
          min=0, max=100000, label="Max Copies"),
    Param("time_falloff", "FLOAT", 0.8, "Opacity the oldest copy loses (linear in age over the window)",
          min=0.0, max=1.0, unit="FACTOR", label="Time Falloff"),
    Param("angle_falloff", "FLOAT", 0.0,
          "Fade by the angle between motion and normal: surfaces facing away from the motion fade out",
          min=0.0, max=1.0, unit="FACTOR", label="Angle Falloff"),
    Param("angle_invert", "BOOL", False, "Fade the surfaces facing the motion instead", label="Invert Angle"),
    Param("texture", "IMAGE", "", "Optional image whose luminance (by UV) attenuates the copies",
          label="Texture"),
    Param("texture_falloff", "FLOAT", 1.0, "How strongly the texture attenuates", min=0.0, max=1.0,
          unit="FACTOR", label="Texture Falloff"),
    _opacity(),
) + _color_params()

TIME_SHIFT_PARAMS = (
    Param("magnitude", "FLOAT", -1.0,
          "Frames of shift per unit of speed (world units per frame); negative: fast parts lag behind",
          min=-1.0e4, max=1.0e4, label="Magnitude", per_fragment=False),
    Param("max_shift", "FLOAT", 10.0,
          "Largest shift in frames: clamps the shift and widens the time range that is sampled",
          min=0.0, max=1.0e5, unit="FRAMES", label="Max Shift", per_fragment=False),
)


# ---------------------------------------------------------------------------------------------
# Helpers shared by the programs.

# Fragment ends are recomputed as time -+ duration/2 from the stored midpoint and length; that
# differs from the generator's exact ends by a few ulp of the time, so containment of an instant q
# is tested with a tolerance far above that rounding (1e-12 relative is ~4500 ulp) and far below
# any meaningful time (a 1e-12 frame).  A q on the boundary of two abutting fragments then finds
# both, and the nearest-per-sample rule picks one: never neither.
_TIME_TOL = 1.0e-12


def _tol(q) -> float:
    return _TIME_TOL * max(1.0, float(np.max(np.abs(q))) if np.size(q) else 1.0)


def _ends(frags: Fragments):
    half = 0.5 * frags.duration
    return frags.time - half, frags.time + half


def _in_window(frags: Fragments, window) -> np.ndarray:
    lo, hi = float(window[0]), float(window[1])
    return (frags.time >= lo) & (frags.time <= hi)


def _first_per_group(keys: np.ndarray, order_keys: tuple) -> np.ndarray:
    """Positions (into keys) of the first element of each key group under lexsort(order_keys...)."""
    if keys.shape[0] == 0:
        return np.zeros(0, np.int64)
    order = np.lexsort(order_keys + (keys,))
    k = keys[order]
    first = np.ones(k.shape[0], bool)
    first[1:] = k[1:] != k[:-1]
    return order[first]


def fragments_at(frags: Fragments, q: float, candidates=None) -> np.ndarray:
    """Indices of the surface seen at instant q: per pixel sample, the nearest fragment whose part
    [time - duration/2, time + duration/2] contains q.  This is exact at q whatever dt is: a fragment
    is a piece of a trace segment, and segments have exact end times (DESIGN.md §3)."""
    a, b = _ends(frags)
    tol = _tol(q)
    mask = (a <= q + tol) & (b >= q - tol)
    if candidates is not None:
        mask &= candidates
    idx = np.nonzero(mask)[0]
    pick = _first_per_group(frags.sample[idx], (idx, frags.depth[idx]))
    return np.sort(idx[pick])


def _at(v, idx):
    """A parameter value for the selected fragments idx: a per-fragment array indexed by them, a
    single value unchanged (it broadcasts)."""
    return v[idx] if isinstance(v, np.ndarray) and v.ndim >= 1 else v


def _full(v, idx) -> np.ndarray:
    """(len(idx),) float64 of a FLOAT parameter over the selected fragments."""
    return np.array(v[idx], dtype=np.float64) if isinstance(v, np.ndarray) and v.ndim >= 1 \
        else np.full(idx.shape[0], float(v))


def _col(v):
    """A FLOAT parameter as a column, to scale (m, k) rows: (m, 1) for an array, unchanged for a scalar."""
    return v[:, None] if np.ndim(v) == 1 else v


def _fade(num, k):
    """clip(num / k, 0, 1) where k > 0, else 1 (no fade), for a scalar or per-fragment k.  Multiplying
    by the 1 is exact, so a fragment with k = 0 keeps the coverage it would have had with the fade off."""
    k = np.asarray(k, dtype=np.float64)
    f = np.clip(num / np.where(k > 0, k, 1.0), 0.0, 1.0)
    return np.where(k > 0, f, 1.0)


def _any_pos(v) -> bool:
    return bool(np.any(np.asarray(v) > 0))


def _colors(frags: Fragments, idx: np.ndarray, p: dict, ctx: EffectContext, sub: Fragments = None):
    n = idx.shape[0]
    if p.get("color_mode", "SHADE") == "COLOR":
        col = p["color"]
        if isinstance(col, np.ndarray) and col.ndim == 2:
            return np.array(col[idx], dtype=np.float64)
        return np.tile(np.asarray(col, dtype=np.float64), (n, 1))
    if n == 0:
        return np.zeros((0, 3))
    sub = frags.take(idx) if sub is None else sub
    c = np.asarray(ctx.shade(sub), dtype=np.float64)
    if c.shape != (n, 3):
        raise ValueError(f"SHADE returned shape {c.shape} for {n} fragments; it must return (n, 3) RGB")
    return c


def _emit(frags, idx, color, coverage) -> Emitted:
    idx = np.asarray(idx, dtype=np.int64)
    coverage = np.clip(np.asarray(coverage, dtype=np.float64), 0.0, 1.0)
    keep = coverage > 0.0
    idx, color, coverage = idx[keep], np.asarray(color, dtype=np.float64)[keep], coverage[keep]
    order = np.argsort(idx, kind="stable")
    idx = idx[order]
    return Emitted(index=idx, color=color[order], coverage=coverage[order], depth=frags.depth[idx].copy())


def _resolved(decl: EffectDecl, ctx: EffectContext, n: int) -> dict:
    # Resolving is idempotent, so a factory may pass raw or already-resolved values; per-fragment
    # arrays must have one row per input fragment (n).
    return decl.resolve(ctx.params, n)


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


# ---------------------------------------------------------------------------------------------
# What the programs read of the optional fragment attributes (EffectDecl.reads), so the renderer
# computes no others.  Each is read off the program's code below; a read that is left out raises
# tao.fragments.SkippedAttributeError, and tests render every built-in with these sets and with all
# attributes and compare the bits.


def shade_reads(material) -> frozenset:
    """The optional fragment attributes effects.shade.shade reads for `material`: none when it is
    emission-only (the emission alone); else position (lights, view direction) and normal, and uv
    for a base-colour texture (its footprint comes from face and time, always there)."""
    if material.emission_only:
        return frozenset()
    return frozenset(("position", "normal", "uv") if material.base_color_texture else ("position", "normal"))


def _colors_reads(p: dict, shade: frozenset) -> frozenset:
    # _colors: SHADE unless a flat colour is asked for (INSTANT and MOTION_BLUR always shade)
    return frozenset() if p.get("color_mode", "SHADE") == "COLOR" else shade


def _speed_lines_reads(p: dict, shade: frozenset) -> frozenset:
    r = {"position"} | _colors_reads(p, shade)
    if p["tubular"] and p["color_mode"] == "SHADE":
        r |= {"normal", "velocity"}     # the tubular normal is bent across the motion
    return frozenset(r)


def _stroboscopic_reads(p: dict, shade: frozenset) -> frozenset:
    r = set(_colors_reads(p, shade))
    if _any_pos(p["angle_falloff"]):
        r |= {"normal", "velocity"}
    if p["texture"]:
        r.add("uv")
    return frozenset(r)


# ---------------------------------------------------------------------------------------------
# Where the programs can emit (EffectDecl.emits, effects.need), read off the programs below like
# `reads`: INSTANT and MOTION_BLUR anywhere over their window (the fragments they emit have their
# times in it), STROBOSCOPIC only at its strobe instants, SPEED_LINES only near its seeds' screen
# paths.  tests/test_need.py checks each against what a full render emits.


def _window_emits(p: dict, inp) -> list:
    lo, hi = inp.window
    return [(float(lo), float(hi), None)]


def _stroboscopic_emits(p: dict, inp) -> list:
    # copy k is the fragment holding T_k (to _TIME_TOL); effects.need pads each instant to whole
    # bins, so the fragments holding it and the visibility of their bins are traced
    c = float(inp.current_time)
    ks = strobe_numbers(c, inp.window, p["spacing"], p["include_current"], p["max_copies"])
    out = []
    for k in ks.tolist():
        t = c + k * p["spacing"]
        tq = 4.0 * _TIME_TOL * max(1.0, abs(t))
        out.append((t - tq, t + tq, None))
    return out


# length of the pieces of a speed line's time range for its screen region (effects.need), in frames
# (rounded to whole bins): shorter pieces give thinner boxes along a curved seed path
_LINE_PIECE_FRAMES = 0.1


def _speed_lines_emits(p: dict, inp) -> list:
    """Per piece [u_i, u_i+1] of the line's time range (whole bins of the dt grid, cut to the range):
    that time and one pixel rectangle per seed.  A fragment the program emits lies within the line's
    largest width width * max(1, width_tail) of the chord from the seed at a to the seed at b,
    [a, b] its part of the line's time range, which lies in its bin and so in one piece; so its
    surface point -- on its pixel sample's ray -- is inside the box around the seed's path over that
    piece (a chord of a piecewise-linear path lies in the hull of the path's points there: the ends
    and the TAO sample times between), grown by that width.  The rectangle bounds the projection of
    the box's corners (convex in front of the camera) plus a pixel, which also covers the few ulp by
    which a fragment's recomputed ends leave its bin.  A box reaching to the near plane or behind
    gives the whole image.  Noise and fades only lower coverage; tubular only bends normals."""
    seeds = inp.seeds
    if seeds is None or not hasattr(seeds, "times"):
        return None
    c = float(inp.current_time)
    lo, hi = float(inp.window[0]), float(inp.window[1])
    head = c - p["gap"]
    length = p["length"]
    t_lo, t_hi = max(lo, head - length), min(hi, head)
    if not (length > 0 and p["width"] > 0 and t_lo <= t_hi):
        return []
    dt = float(inp.dt)
    reach = p["width"] * max(1.0, p["width_tail"])
    m = max(1, int(round(_LINE_PIECE_FRAMES / dt)))
    k0, k1 = int(np.floor(t_lo / dt)) + 1, int(np.ceil(t_hi / dt)) - 1
    inner = np.arange(k0, k1 + 1, m, dtype=np.float64) * dt     # bin edges strictly inside, every m-th
    u = np.unique(np.concatenate([[t_lo], inner[(inner > t_lo) & (inner < t_hi)], [t_hi]]))
    n = u.shape[0] - 1
    if n < 1:                                                    # an instant: one piece of no length
        u = np.array([t_lo, t_hi])
        n = 1
    ts = np.asarray(seeds.times, dtype=np.float64)
    times = np.unique(np.concatenate([u, ts[(ts > t_lo) & (ts < t_hi)]]))
    P = np.asarray(seeds(times), dtype=np.float64)               # (m, k, 3)
    pos = np.searchsorted(times, u)                               # u_i = times[pos[i]]
    # box of piece i: the points with times in [u_i, u_i+1] (both ends)
    lo3 = np.minimum(np.minimum.reduceat(P, pos[:-1], axis=0), P[pos[1:]]) - reach
    hi3 = np.maximum(np.maximum.reduceat(P, pos[:-1], axis=0), P[pos[1:]]) + reach
    cam = inp.camera
    corners = np.stack([np.stack([np.where(m & 1, hi3[..., 0], lo3[..., 0]),
                                  np.where(m & 2, hi3[..., 1], lo3[..., 1]),
                                  np.where(m & 4, hi3[..., 2], lo3[..., 2])], axis=-1)
                        for m in range(8)], axis=-2)             # (n, k, 8, 3)
    cc = cam.to_camera(corners)
    px = cam.project(cc)
    with np.errstate(invalid="ignore"):
        xmin, xmax = px[..., 0].min(axis=-1), px[..., 0].max(axis=-1)
        ymin, ymax = px[..., 1].min(axis=-1), px[..., 1].max(axis=-1)
    whole = ~(np.isfinite(xmin) & np.isfinite(xmax) & np.isfinite(ymin) & np.isfinite(ymax))
    if not cam.is_ortho:
        whole |= (-cc[..., 2]).min(axis=-1) <= max(float(cam.clip_start), 0.0)
    W, H = cam.width, cam.height
    big = float(max(W, H)) * 4.0 + 8.0
    with np.errstate(invalid="ignore"):
        x0 = np.clip(np.floor(np.nan_to_num(xmin, nan=0.0)) - 1, -1, big)
        x1 = np.clip(np.floor(np.nan_to_num(xmax, nan=0.0)) + 2, -1, big)
        y0 = np.clip(np.floor(np.nan_to_num(ymin, nan=0.0)) - 1, -1, big)
        y1 = np.clip(np.floor(np.nan_to_num(ymax, nan=0.0)) + 2, -1, big)
    rects = np.stack([np.clip(x0, 0, W), np.clip(y0, 0, H), np.clip(x1, 0, W), np.clip(y1, 0, H)],
                     axis=-1).astype(np.int64)                   # (n, k, 4)
    rects[whole] = (0, 0, W, H)
    out = []
    for i in range(n):
        r = rects[i]
        r = r[(r[:, 2] > r[:, 0]) & (r[:, 3] > r[:, 1])]
        if r.shape[0]:
            out.append((float(u[i]), float(u[i + 1]), r))
    return out


# ---------------------------------------------------------------------------------------------
# INSTANT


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


# ---------------------------------------------------------------------------------------------
# MOTION_BLUR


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


# ---------------------------------------------------------------------------------------------
# SPEED_LINES

# Gradient noise has a standard deviation of about 0.11 around 0.5 (effects/noise.py); stretching
# it by 4 about 0.5 spreads typical values over [0, 1] so that noise_amount = 1 can blank a line.
_NOISE_CONTRAST = 4.0
# (fragment, seed) pairs handled at once: bounds the temporaries to ~2^21 * 3 float64 (~50 MB) each,
# whatever the seed count.
_PAIR_BUDGET = 1 << 21


def _pair_chunk(k: int) -> int:
    return max(1, _PAIR_BUDGET // max(int(k), 1))


def _closest_on_chord(pos, Sa, Sb):
    """Per row: parameter lam in [0, 1] of the point of chord Sa -> Sb nearest pos, and its squared
    distance.  Shapes broadcast over leading axes; the last axis is xyz."""
    d = pos - Sa
    step = Sb - Sa
    ee = np.einsum("...d,...d->...", step, step)
    with np.errstate(invalid="ignore", divide="ignore"):
        lam = np.where(ee > 0, np.einsum("...d,...d->...", d, step) / np.where(ee > 0, ee, 1.0), 0.0)
    lam = np.clip(lam, 0.0, 1.0)
    closest = Sa + lam[..., None] * step
    diff = pos - closest
    return lam, np.einsum("...d,...d->...", diff, diff), closest


def _nearest_seed_brute(seeds, a, b, pos):
    n = a.shape[0]
    j = np.zeros(n, np.int64)
    d2 = np.zeros(n)
    lam = np.zeros(n)
    spos = np.zeros((n, 3))
    if n == 0:
        return j, d2, lam, spos
    chunk = _pair_chunk(np.asarray(seeds(a[:1])).shape[1])
    for s in range(0, n, chunk):
        e = min(n, s + chunk)
        Sa = np.asarray(seeds(a[s:e]), dtype=np.float64)
        Sb = np.asarray(seeds(b[s:e]), dtype=np.float64)
        if Sa.ndim != 3 or Sa.shape[0] != e - s or Sa.shape[2] != 3 or Sb.shape != Sa.shape:
            raise ValueError(f"effect 'SPEED_LINES': ctx.seeds returned shape {Sa.shape}; it must be (m, k, 3)")
        lam_k, d2_k, c_k = _closest_on_chord(pos[s:e, None, :], Sa, Sb)
        jj = np.argmin(d2_k, axis=1)
        r = np.arange(e - s)
        j[s:e], d2[s:e], lam[s:e], spos[s:e] = jj, d2_k[r, jj], lam_k[r, jj], c_k[r, jj]
    return j, d2, lam, spos


def _stable_order(keys, bound):
    """np.argsort(keys, kind="stable") of integer keys in [0, bound): as 16-bit keys when they fit,
    which numpy sorts by radix (about 6x faster on millions of fragments); the same order."""
    if bound <= 1 << 15:
        keys = keys.astype(np.int16)
    return np.argsort(keys, kind="stable")


def _nearest_seed_culled(seeds, a, b, pos, margin):
    """The same answer as the brute force for every fragment with a seed closer than margin, from
    (fragment, seed) pairs that survive a per-TAO-interval box test (seeds.SeedFn.interval_boxes);
    fragments with no seed within margin get j = -1.  Cost: broadcast comparisons per interval
    instead of n * k interpolations."""
    n = a.shape[0]
    j = np.full(n, -1, np.int64)
    d2 = np.full(n, np.inf)
    lam = np.zeros(n)
    spos = np.zeros((n, 3))
    ia = seeds.interval_of(0.5 * (a + b))
    ts = seeds.times
    if ts.shape[0] > 1:
        # A part reaching past its interval's ends (beyond rounding) crosses a sample time, where the
        # seed path bends; outside [t_0, t_n] positions are held, so the end intervals' boxes hold them.
        tol = _tol(ts)
        last = ts.shape[0] - 2
        crosses = ((a < ts[ia] - tol) & (ia > 0)) | ((b > ts[ia + 1] + tol) & (ia < last))
    else:
        crosses = np.zeros(n, bool)
    from .seedpairs import box_pairs as _pairs   # here, not at import: numba stays out of add-on start-up

    lo, hi = seeds.interval_boxes(margin)
    pf, pj = [], []
    pos_c = np.ascontiguousarray(pos, dtype=np.float64)

    def box_pairs(rows, box_lo, box_hi):
        # (fragment, seed) pairs with the fragment inside the seed's box (k, 3), fragment by fragment
        fr, sj = _pairs(np.ascontiguousarray(rows, dtype=np.int64), pos_c,
                        np.ascontiguousarray(box_lo, dtype=np.float64), np.ascontiguousarray(box_hi, dtype=np.float64))
        pf.append(fr)
        pj.append(sj)

    order = _stable_order(ia, lo.shape[0])
    bounds = np.searchsorted(ia[order], np.arange(lo.shape[0] + 1))
    for i in range(lo.shape[0]):
        rows = order[bounds[i]:bounds[i + 1]]
        rows = rows[~crosses[rows]]
        if rows.size:
            box_pairs(rows, lo[i], hi[i])
    # A fragment spanning TAO sample times (a segment may run over several intervals): its chord from
    # the seed at a to the seed at b lies in the box of the spanned intervals' boxes.
    span = np.nonzero(crosses)[0]
    if span.size:
        ja = seeds.interval_of(a[span])
        jb = seeds.interval_of(b[span])
        key = ja * lo.shape[0] + jb
        k_order = _stable_order(key, lo.shape[0] ** 2)
        k_sorted = key[k_order]
        starts = np.flatnonzero(np.r_[True, k_sorted[1:] != k_sorted[:-1]])
        for g, st in enumerate(starts):
            en = starts[g + 1] if g + 1 < starts.size else k_sorted.size
            rows = span[k_order[st:en]]
            i0 = int(ja[k_order[st]])
            i1 = int(jb[k_order[st]])
            box_pairs(rows, lo[i0:i1 + 1].min(axis=0), hi[i0:i1 + 1].max(axis=0))
    if not pf:
        return j, d2, lam, spos
    pf, pj = np.concatenate(pf), np.concatenate(pj)
    if pf.size == 0:
        return j, d2, lam, spos
    Sa = seeds.positions_of(a[pf], pj)
    Sb = seeds.positions_of(b[pf], pj)
    lam_p, d2_p, c_p = _closest_on_chord(pos[pf], Sa, Sb)
    best = _first_per_group(pf, (pj, d2_p))
    f = pf[best]
    j[f], d2[f], lam[f], spos[f] = pj[best], d2_p[best], lam_p[best], c_p[best]
    return j, d2, lam, spos


def _nearest_seed(seeds, a, b, pos, margin=None):
    """Closest approach of each fragment's surface point to the seeds during its part [a, b].

    The seed moves linearly between the two ends (the TAO's motion inside an interval, exact when
    [a, b] lies in one interval, as a fragment of one bin nearly always does), and the ray's surface
    point is taken as fixed over the part, so the closest approach is a point-segment distance.  This
    is what makes a line's width independent of dt: sampling only the fragment times would find a
    seed passing between two of them up to v*dt/2 away and break thin lines into dots.

    Returns (seed index (n,), distance (n,), time of closest approach (n,), the nearest point of the
    seed's chord (n, 3)); with margin given and a seeds.SeedFn, fragments without a seed within margin get seed
    index -1 and distance inf.
    """
    if margin is not None and hasattr(seeds, "interval_boxes"):
        j, d2, lam, spos = _nearest_seed_culled(seeds, a, b, pos, float(margin))
    else:
        j, d2, lam, spos = _nearest_seed_brute(seeds, a, b, pos)
    return j, np.sqrt(d2), a + lam * (b - a), spos


def _normalized(v):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(n > 0, v / np.where(n > 0, n, 1.0), 0.0)


def speed_lines_program(frags: Fragments, ctx: EffectContext) -> Emitted:
    """Speed lines (paper §5.1): a fragment lies on seed j's line when its surface point is within
    the width of seed j's position at the fragment's own time.

    The distance is the closest approach during the fragment's part of the line's time range (see
    _nearest_seed), at time t*.  The line runs from its head at h = current - gap back to h - length
    (cut to the window); along it u = (h - t*) / length goes 0 -> 1, the width is width * (1 + (width_tail - 1) u), and coverage
    fades in over fade_head and out over fade_tail (fractions of the length), falls off over the
    outer edge_softness of the width, and is attenuated by noise at the seed's UV and time.  Per
    pixel sample and seed only the strongest fragment is emitted, so the result does not depend on
    the trace sampling distance dt.  `tubular` bends the shading normal across the line (Fig. 6).
    """
    n = len(frags)
    p = _resolved(SPEED_LINES, ctx, n)
    if ctx.seeds is None:
        raise ValueError("effect 'SPEED_LINES' needs seed points, but ctx.seeds is None; the renderer "
                         "builds them with effects.seeds.make_seed_fn(motion, params)")
    c = float(ctx.current_time)
    lo, hi = float(ctx.window[0]), float(ctx.window[1])
    # head, length and width are single values or per-fragment arrays over all n input fragments.
    head = c - p["gap"]
    length = p["length"]
    t_lo, t_hi = np.maximum(lo, head - length), np.minimum(hi, head)
    live = (length > 0) & (t_lo <= t_hi) & (p["width"] > 0)
    if not np.any(live) or n == 0:
        return Emitted.empty()
    fa, fb = _ends(frags)
    # The part of each fragment on the line's time range; its own time must be in the window.
    a, b = np.maximum(fa, t_lo), np.minimum(fb, t_hi)
    sel = (a <= b) & _in_window(frags, (lo, hi)) & live
    if not p["use_hidden"]:
        sel &= frags.visible
    ii = np.nonzero(sel)[0]
    if ii.size == 0:
        return Emitted.empty()
    pos = frags.position[ii]
    w_max = float(np.max(_at(p["width"], ii) * np.maximum(1.0, _at(p["width_tail"], ii))))
    # After a TIME_SHIFT the fragment shows the surface as it was at its source (real) time; the seed
    # must be compared with it at that time, while the line's extent and age use the shifted time.
    src = getattr(frags, "source_time", None)
    offset = (frags.time[ii] - np.asarray(src)[ii]) if src is not None else 0.0
    j, dist, t, spos = _nearest_seed(ctx.seeds, a[ii] - offset, b[ii] - offset, pos, margin=w_max)
    t = t + offset
    u = np.clip((_at(head, ii) - t) / _at(length, ii), 0.0, 1.0)
    w = _at(p["width"], ii) * (1.0 + (_at(p["width_tail"], ii) - 1.0) * u)
    on = dist < w
    ii, t, pos, j, dist, spos, u, w = (x[on] for x in (ii, t, pos, j, dist, spos, u, w))
    if ii.size == 0:
        return Emitted.empty()
    s = dist / w
    cov = _full(p["opacity"], ii)
    for k, num in (("edge_softness", 1.0 - s), ("fade_head", u), ("fade_tail", 1.0 - u)):
        if _any_pos(p[k]):
            cov *= _fade(num, _at(p[k], ii))
    amount = _at(p["noise_amount"], ii)
    if _any_pos(amount):
        uv = getattr(ctx.seeds, "uv", None)
        seed_uv = np.asarray(uv, dtype=np.float64)[j] if uv is not None else np.zeros((ii.shape[0], 2))
        # The seed index offsets the third coordinate so seeds sharing a UV still differ.
        q = np.column_stack([seed_uv * _col(_at(p["noise_scale"], ii)), j * 17.0 + t * _at(p["noise_speed"], ii)])
        nz = noise.noise3(q, 1.0, ctx.rng_seed)
        nz = np.clip(0.5 + (nz - 0.5) * _NOISE_CONTRAST, 0.0, 1.0)
        # amount 0 gives a factor of exactly 1 (nz is finite), so mixed arrays match the scalar.
        cov *= (1.0 - amount) + amount * nz
    # One fragment per (pixel sample, seed): the strongest, ties to the one nearest the seed.
    nseeds = int(j.max()) + 1
    key = frags.sample[ii].astype(np.int64) * nseeds + j
    pick = _first_per_group(key, (s, -cov))
    ii, pos, spos, cov, s, w = ii[pick], pos[pick], spos[pick], cov[pick], s[pick], w[pick]
    sub = None
    if p["tubular"] and p["color_mode"] == "SHADE":
        sub = frags.take(ii)
        nrm = sub.normal
        side = pos - spos
        vhat = _normalized(sub.velocity)
        side = side - np.einsum("nd,nd->n", side, vhat)[:, None] * vhat
        side = side - np.einsum("nd,nd->n", side, nrm)[:, None] * nrm
        side = _normalized(side)
        k = np.clip(s, 0.0, 1.0) * _at(p["tube_strength"], ii)
        sub.normal = _normalized(np.sqrt(1.0 - k * k)[:, None] * nrm + k[:, None] * side)
    return _emit(frags, ii, _colors(frags, ii, p, ctx, sub), cov)


# ---------------------------------------------------------------------------------------------
# STROBOSCOPIC


def strobe_numbers(current: float, window, spacing: float, include_current: bool = True,
                   max_copies: int = 0) -> np.ndarray:
    """The integers k with strobe time current + k * spacing inside the window: 0 first (if
    included), then the others nearest first, past before future at equal distance, at most
    max_copies of them when max_copies > 0."""
    lo, hi = float(window[0]), float(window[1])
    tol = _tol(np.array([lo, hi, current]))
    k0 = int(np.ceil((lo - current - tol) / spacing))
    k1 = int(np.floor((hi - current + tol) / spacing))
    ks = np.arange(k0, k1 + 1, dtype=np.int64)
    if not include_current:
        ks = ks[ks != 0]
    others = ks[ks != 0]
    others = others[np.lexsort((others, np.abs(others)))]
    if max_copies > 0:
        others = others[:max_copies]
    ks = np.concatenate([ks[ks == 0], others])
    return ks


def stroboscopic_program(frags: Fragments, ctx: EffectContext) -> Emitted:
    """Stroboscopic images (paper §5.1): copies of the object at T_k = current + k * spacing inside
    the window.  Copy k is the surface seen at T_k (per pixel sample, the nearest fragment holding
    T_k: the INSTANT selection at T_k).  Its coverage is opacity times

      time:    1 - time_falloff * |T_k - current| / (largest window extent)
      angle:   1 - angle_falloff * (1 - (1 + n.v^) / 2): surfaces whose normal n points along the
               motion v^ keep full opacity, those facing backwards (the trailing side) fade out
               (angle_invert swaps the sides); a fragment at rest is not attenuated
      texture: 1 - texture_falloff * (1 - luminance of ctx.textures(texture, uv))
    """
    p = _resolved(STROBOSCOPIC, ctx, len(frags))
    c = float(ctx.current_time)
    lo, hi = float(ctx.window[0]), float(ctx.window[1])
    sp = p["spacing"]
    ks = strobe_numbers(c, (lo, hi), sp, p["include_current"], p["max_copies"])
    if ks.size == 0 or len(frags) == 0:
        return Emitted.empty()
    if p["texture"] and ctx.textures is None:
        raise EffectParamError(f"effect 'STROBOSCOPIC', parameter 'texture': image {p['texture']!r} is set but "
                               f"no texture lookup is available; clear the texture or load the image")
    a, b = _ends(frags)
    tol = _tol(np.array([lo, hi, c]))
    # Strobe numbers each fragment may hold, then the exact containment test per (fragment, k).
    klo = np.maximum(np.ceil((a - c - tol) / sp), ks.min()).astype(np.int64)
    khi = np.minimum(np.floor((b - c + tol) / sp), ks.max()).astype(np.int64)
    count = np.maximum(khi - klo + 1, 0)
    fi = np.repeat(np.arange(len(frags)), count)
    kk = np.repeat(klo, count) + (np.arange(fi.shape[0]) - np.repeat(np.cumsum(count) - count, count))
    T = c + kk * sp
    tq = _TIME_TOL * np.maximum(1.0, np.abs(T))
    ok = (a[fi] <= T + tq) & (b[fi] >= T - tq) & np.isin(kk, ks) & _in_window(frags, (lo, hi))[fi]
    fi, kk = fi[ok], kk[ok]
    # Per (pixel sample, strobe), the nearest surface.
    kmin = int(ks.min())
    key = frags.sample[fi].astype(np.int64) * (int(ks.max()) - kmin + 1) + (kk - kmin)
    pick = _first_per_group(key, (fi, frags.depth[fi]))
    fi, kk = fi[pick], kk[pick]
    order = np.lexsort((kk, fi))
    fi, kk = fi[order], kk[order]

    extent = max(c - lo, hi - c)
    age = np.abs(kk * sp) / extent if extent > 0 else np.zeros(fi.shape[0])
    # Per-fragment parameters are indexed by the copy's fragment (a fragment holding two strobe times
    # gets its own value in both copies).
    cov = _at(p["opacity"], fi) * (1.0 - _at(p["time_falloff"], fi) * np.clip(age, 0.0, 1.0))
    if _any_pos(p["angle_falloff"]):
        vhat = _normalized(frags.velocity[fi])
        cosang = np.einsum("nd,nd->n", frags.normal[fi], vhat)
        if p["angle_invert"]:
            cosang = -cosang
        moving = np.linalg.norm(frags.velocity[fi], axis=1) > 0
        f = np.where(moving, 0.5 * (1.0 + cosang), 1.0)
        # A fragment with angle_falloff 0 gets a factor of exactly 1.
        cov *= 1.0 - _at(p["angle_falloff"], fi) * (1.0 - f)
    if p["texture"]:
        tex = np.asarray(ctx.textures(p["texture"], frags.uv[fi]), dtype=np.float64)
        if tex.ndim != 2 or tex.shape[0] != fi.shape[0] or tex.shape[1] not in (3, 4):
            raise ValueError(f"texture lookup returned shape {tex.shape}; it must be (n, 3) or (n, 4)")
        lum = tex[:, :3] @ np.array([0.2126, 0.7152, 0.0722])
        if tex.shape[1] == 4:
            lum = lum * tex[:, 3]
        cov *= 1.0 - _at(p["texture_falloff"], fi) * (1.0 - np.clip(lum, 0.0, 1.0))
    colors = _colors(frags, fi, p, ctx)
    cov = np.clip(cov, 0.0, 1.0)
    keep = cov > 0
    fi, colors, cov = fi[keep], colors[keep], cov[keep]
    # Already ordered by fragment index (then strobe); a fragment holding two strobe times (longer
    # than the spacing) is emitted once per copy.
    return Emitted(index=fi.astype(np.int64), color=colors, coverage=cov, depth=frags.depth[fi].copy())


# ---------------------------------------------------------------------------------------------
# TIME_SHIFT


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
    surf = np.where(frags.trace >= 0, frags.trace, -1 - frags.segment)
    order = np.lexsort((t, surf, frags.obj, frags.sample))
    k0, k1 = order[:-1], order[1:]
    link = (frags.sample[k0] == frags.sample[k1]) & (frags.obj[k0] == frags.obj[k1]) & (surf[k0] == surf[k1]) \
        & (np.abs(b[k0] - a[k1]) <= _tol(b))
    k0, k1 = k0[link], k1[link]
    gap = t[k1] - t[k0]
    ok = gap > 0
    slope = np.divide(shift[k1] - shift[k0], gap, out=np.zeros(gap.shape), where=ok)
    s_mid = np.where(ok, shift[k0] + slope * (b[k0] - t[k0]), 0.5 * (shift[k0] + shift[k1]))
    sb[k0] = s_mid
    sa[k1] = s_mid
    # free ends: continue the line of the link next to them
    has_next = np.zeros(n, bool)
    has_prev = np.zeros(n, bool)
    has_next[k0] = True
    has_prev[k1] = True
    last = has_prev & ~has_next
    first = has_next & ~has_prev
    prev_slope = np.zeros(n)
    next_slope = np.zeros(n)
    prev_slope[k1] = slope
    next_slope[k0] = slope
    sb[last] = shift[last] + prev_slope[last] * (b[last] - t[last])
    sa[first] = shift[first] - next_slope[first] * (t[first] - a[first])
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
    e = ends[np.lexsort((t_end[ends], frags.obj[ends], frags.sample[ends]))]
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
    out = frags.take(np.arange(len(frags)))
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
    from ..tao.fragments import mark_visible   # here, not at import: numba stays out of add-on start-up
    mark_visible(out)
    return out


# ---------------------------------------------------------------------------------------------
# Stacking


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

INSTANT = register_effect(EffectDecl(
    "INSTANT", "Instant", "The object as it is at the current frame plus an offset", INSTANT_PARAMS,
    instant_program, "Instant", reads=_colors_reads, emits=_window_emits, spans=True))
MOTION_BLUR = register_effect(EffectDecl(
    "MOTION_BLUR", "Motion Blur", "Weighted motion blur: coverage = w(t) x time inside / window",
    MOTION_BLUR_PARAMS, motion_blur_program, "MotionBlur", reads=_colors_reads, motion_relative_to="CAMERA",
    emits=_window_emits, spans=True))
SPEED_LINES = register_effect(EffectDecl(
    "SPEED_LINES", "Speed Lines", "Lines traced by surface seed points back in time", SPEED_LINES_PARAMS,
    speed_lines_program, "SpeedLines", reads=_speed_lines_reads, emits=_speed_lines_emits))
STROBOSCOPIC = register_effect(EffectDecl(
    "STROBOSCOPIC", "Stroboscopic", "Copies of the object at regular times, fading with age",
    STROBOSCOPIC_PARAMS, stroboscopic_program, "Stroboscopic", reads=_stroboscopic_reads,
    emits=_stroboscopic_emits))
# Time Shift emits nothing itself: its layer is what the effects after it emit from the shifted
# fragments (those fragments also stay in their own effects' layers).
TIME_SHIFT = register_effect(EffectDecl(
    "TIME_SHIFT", "Time Shift", "Shift fragment times by speed x magnitude for the effects after it",
    TIME_SHIFT_PARAMS, time_shift_program, "TimeShift", modifies_time=True, reads=("velocity",)))

BUILTIN_TYPE_IDS = ("INSTANT", "MOTION_BLUR", "SPEED_LINES", "STROBOSCOPIC", "TIME_SHIFT")
