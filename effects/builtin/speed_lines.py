"""SPEED_LINES: lines traced by surface seed points back in time (paper §5.1, Fig. 6)."""
from __future__ import annotations

import numpy as np

from ...tao.soa import Fragments
from .. import noise
from ..api import EffectContext, EffectDecl, Emitted, Param, register_effect
from .common import (
    _opacity, _color_params, _tol, _ends, _in_window, _first_per_group, _at, _full, _col, _fade,
    _any_pos, _colors, _emit, _resolved, _colors_reads, _normalized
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


def _speed_lines_reads(p: dict, shade: frozenset) -> frozenset:
    r = {"position"} | _colors_reads(p, shade)
    if p["tubular"] and p["color_mode"] == "SHADE":
        r |= {"normal", "velocity"}     # the tubular normal is bent across the motion
    return frozenset(r)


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


# face x seed x time-step box tests _speed_lines_faces makes at most (else: every face)
_FACE_TESTS = 1 << 27


def _speed_lines_faces(p: dict, inp):
    """(faces, visible_only) for EffectDecl.faces: the faces that come within the line's largest
    width of a seed during its time range, and whether hidden fragments are read (use_hidden).

    A fragment the program emits has its surface point, on face f at a time t of its part [a, b]
    (at most a time bin, inside the line's range), within the width of the chord from the seed at a
    to the seed at b.  Between consecutive times of the object's and the seeds' samples both move
    linearly, so over any stretch of those times the face lies in the box of its corners at them and
    the chord in the box of the seed's positions at them; a face is kept when for some stretch (one
    step of those times widened by a bin on either side) its box comes within the width of some
    seed's.  Every face when the seeds have no sample times or the tests would be too many."""
    seeds, motion = inp.seeds, inp.motion
    visible_only = not bool(p["use_hidden"])
    if seeds is None or not hasattr(seeds, "times") or motion is None or not np.isscalar(p["width"]) \
            or not np.isscalar(p["width_tail"]) or not np.isscalar(p["length"]) or not np.isscalar(p["gap"]):
        return None, visible_only
    n_faces = int(motion.n_faces)
    c = float(inp.current_time)
    lo, hi = float(inp.window[0]), float(inp.window[1])
    head = c - float(p["gap"])
    length = float(p["length"])
    t_lo, t_hi = max(lo, head - length), min(hi, head)
    if not (length > 0 and float(p["width"]) > 0 and t_lo <= t_hi):
        return np.zeros(n_faces, bool), visible_only       # it emits nothing
    dt = float(inp.dt)
    reach = float(p["width"]) * max(1.0, float(p["width_tail"]))
    a0, a1 = t_lo - dt, t_hi + dt
    ts = np.unique(np.concatenate([np.asarray(motion.times, np.float64), np.asarray(seeds.times, np.float64)]))
    times = np.unique(np.concatenate([[a0, a1], ts[(ts > a0) & (ts < a1)]]))
    k = int(np.asarray(seeds(times[:1])).shape[1])
    if k == 0:
        return np.zeros(n_faces, bool), visible_only
    if n_faces * k * times.shape[0] > _FACE_TESTS:
        return None, visible_only
    from ...tao.fragments import interpolate_positions
    S = np.asarray(seeds(times), np.float64)                     # (m, k, 3)
    P = np.asarray(interpolate_positions(motion, times), np.float64)[:, motion.faces]  # (m, F, 3, 3)
    f_lo, f_hi = P.min(axis=2), P.max(axis=2)                    # (m, F, 3)
    del P
    # the stretches: each step and a bin on either side, from the sample times around them
    j0 = np.maximum(np.searchsorted(times, times[:-1] - dt, side="right") - 1, 0).astype(np.int64)
    j1 = np.minimum(np.searchsorted(times, times[1:] + dt, side="left") + 1, times.shape[0]).astype(np.int64)
    from ..seedpairs import faces_near_seeds   # here, not at import: numba stays out of add-on start-up
    near = faces_near_seeds(np.ascontiguousarray(f_lo), np.ascontiguousarray(f_hi), np.ascontiguousarray(S), j0, j1,
                            reach * reach * (1.0 + 1e-9) + 1e-300)
    return near, visible_only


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


def _nearest_seed_culled(seeds, a, b, pos, margin):
    """The same answer as the brute force for every fragment with a seed closer than margin, from
    the (fragment, seed) pairs whose per-TAO-interval box of the seed's path (grown by margin) holds
    the fragment's point (seeds.SeedFn.interval_boxes; effects.seedpairs.nearest_seeds, compiled:
    one pass over the fragments, the box tests and chords of the pairs that pass); fragments with
    no seed within margin get j = -1.  A part reaching past its interval's ends (beyond rounding)
    crosses a sample time, where the seed path bends: it is tested against the box of the intervals
    it spans (outside [t_0, t_n] positions are held, so the end intervals' boxes hold them)."""
    from ..seedpairs import nearest_seeds   # here, not at import: numba stays out of add-on start-up
    ts = np.ascontiguousarray(seeds.times, dtype=np.float64)
    tol = _tol(ts) if ts.shape[0] > 1 else 0.0
    return nearest_seeds(np.ascontiguousarray(a, dtype=np.float64), np.ascontiguousarray(b, dtype=np.float64),
                         np.ascontiguousarray(pos, dtype=np.float64),
                         np.ascontiguousarray(seeds.at_samples, dtype=np.float64), ts, float(margin), float(tol))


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
    if margin is not None and hasattr(seeds, "at_samples") and hasattr(seeds, "times"):
        j, d2, lam, spos = _nearest_seed_culled(seeds, a, b, pos, float(margin))
    else:
        j, d2, lam, spos = _nearest_seed_brute(seeds, a, b, pos)
    return j, np.sqrt(d2), a + lam * (b - a), spos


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


SPEED_LINES = register_effect(EffectDecl(
    "SPEED_LINES", "Speed Lines", "Lines traced by surface seed points back in time", SPEED_LINES_PARAMS,
    speed_lines_program, "SpeedLines", reads=_speed_lines_reads, emits=_speed_lines_emits,
    faces=_speed_lines_faces))
