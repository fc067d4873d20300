"""Hard limits and cost estimates, checked before anything is allocated.

A user value that sizes an allocation or a loop is bounded here, early, with a message that names
the object, the effect, the parameter and what to change:

  window_past / window_future   finite, >= 0 and at most MAX_WINDOW_FRAMES (check_windows)
  TAO samples                   the sample times the windows need (uniform: length x Samples per
                                Frame; adaptive: Max Samples) at most MAX_TAO_SAMPLES per object,
                                and times x vertices within the memory budget (check_tao_samples)
  fragments                     time bins (window / Trace Spacing) x the pixel samples the object
                                covers, within the memory budget (estimate_fragments, check_object)
  Stroboscopic instants         window / Spacing instants, and the (fragment, instant) pairs its
                                program tests when Spacing is below Trace Spacing
  Speed Lines seeds             seeds x TAO samples (the seed paths), within the memory budget

The memory budget is RenderSettings.memory_budget (bytes, None = unbounded: only the hard limits
apply), from scene.motion_effects.memory_budget (MiB).  The estimates are of the renderer's own
arrays; they are estimates (from screen boxes of the motion), not bounds.  The renderer works in
bands of pixel rows sized from row_estimates (effects/render.py), so what must fit for one object
is its costliest single row (check_object); the renderer measures what each band holds and splits a
band that holds more, and tao.fragments.make_fragments checks the exact count before it allocates.

The engine (engine/depsgraph.py) and the pure renderer (effects/render.py) call these; a LimitError
there is a warning and the object renders without effects (one bad object never fails the frame).
"""
from __future__ import annotations

import math
import warnings

import numpy as np

from .api import get_effect
from .windows import merge_ranges

# A window longer than this (frames; ~69 minutes at 24 fps) is a typo or an overflow, not a shot.
MAX_WINDOW_FRAMES = 1.0e5
# TAO samples of one object: the same cap as the adaptive Max Samples property (ui/properties.py).
MAX_TAO_SAMPLES = 100_000

# Bytes per fragment with every optional attribute (tao.soa.Fragments: 16 int/float fields, 178 B).
FRAGMENT_BYTES = 180
# Per TAO sample and vertex: world positions and normals (float64 x 3 each), and the camera-space
# copy the kernel and the fragments make of the positions.
TAO_VERTEX_BYTES = 72
# Per TAO sample of an object: its matrix, cache entry and time.
TAO_SAMPLE_BYTES = 256
# Per (fragment, strobe instant) pair the Stroboscopic program tests: its test arrays, and the copy it
# emits (the fragment taken for shading, its colour, its emitted row and the compositing copies);
# measured: 4.3 M pairs (Spacing 0.001 at Trace Spacing 0.1) peaked at 1.8 GiB.
STROBE_PAIR_BYTES = 400
# Per strobe instant (its number, time and membership test).
STROBE_INSTANT_BYTES = 32
# Per seed and TAO sample: seed positions at the samples and their face corners (12 float64).
SEED_SAMPLE_BYTES = 96


class LimitError(ValueError):
    """A user value whose cost is out of bounds; the message names object, effect, parameter and fix
    (also kept as .obj, .effect, .param)."""

    def __init__(self, message: str, obj: str = "", effect: str = "", param: str = ""):
        super().__init__(message)
        self.obj, self.effect, self.param = obj, effect, param


def _mib(nbytes) -> str:
    return f"{nbytes / (1 << 20):,.0f} MiB"


def _effect_name(inst) -> str:
    name = getattr(inst, "name", "") or ""
    if name:
        return name
    try:
        return get_effect(inst.type_id).label
    except KeyError:
        return str(inst.type_id)


_BUDGET_FIX = "or raise Render Properties > Motion Effects > Memory Budget"


def check_windows(obj_name: str, effects) -> None:
    """Every enabled effect's window_past / window_future is a finite number of frames in
    [0, MAX_WINDOW_FRAMES] (a NaN, an inf or Blender's float32 maximum would size the sampling loops)."""
    for inst in effects:
        if not getattr(inst, "enabled", True):
            continue
        for attr, label in (("window_past", "Past"), ("window_future", "Future")):
            raw = getattr(inst, attr, 0.0)
            try:
                v = float(raw)
            except (TypeError, ValueError):
                v = math.nan
            if math.isfinite(v) and 0.0 <= v <= MAX_WINDOW_FRAMES:
                continue
            what = "a finite number of frames" if not math.isfinite(v) else \
                "at least 0 frames" if v < 0 else f"at most {MAX_WINDOW_FRAMES:g} frames"
            raise LimitError(f"object '{obj_name}', effect '{_effect_name(inst)}', parameter '{label}' "
                             f"({attr}): must be {what}, got {raw!r}; set the effect's window "
                             f"(Object Properties > Motion Effects > {label}) to the frames it should see",
                             obj_name, _effect_name(inst), attr)


def _longest(effects):
    """The enabled effect with the longest window (past + future), for messages."""
    best, length = None, -1.0
    for inst in effects:
        if getattr(inst, "enabled", True):
            n = float(getattr(inst, "window_past", 0.0)) + float(getattr(inst, "window_future", 0.0))
            if n > length:
                best, length = inst, n
    return best


def windows_length(windows) -> float:
    """Frames covered by the union of (lo, hi) windows."""
    return float(sum(hi - lo for lo, hi in merge_ranges(windows)))


def tao_sample_count(windows, per_frame: int) -> int:
    """An upper bound of the uniform TAO sample times grid_times makes for windows (every grid time
    inside plus both ends of each merged window), computed without making them."""
    k = int(per_frame)
    return int(sum(math.floor((hi - lo) * k) + 3 for lo, hi in merge_ranges(windows)))


def check_tao_samples(obj_name: str, effects, windows, n_vertices: int, budget, *, per_frame: int = None,
                      max_samples: int = None) -> int:
    """The TAO of one object: at most MAX_TAO_SAMPLES sample times, and times x vertices within the
    budget (bytes, None: unbounded).  Uniform sampling gives per_frame (Samples per Frame), adaptive
    max_samples (its Max Samples, an upper bound).  Returns the sample count estimate."""
    if not windows:
        return 0
    if max_samples is not None:
        n = min(int(max_samples), tao_sample_count(windows, per_frame or 1))
        knob = "Render Properties > Motion Effects > Time Sampling > Max Samples"
    else:
        n = tao_sample_count(windows, per_frame)
        knob = "Render Properties > Motion Effects > Time Sampling > Samples per Frame"
    inst = _longest(effects)
    name = _effect_name(inst) if inst is not None else "?"
    where = (f"object '{obj_name}', effect '{name}', parameters 'Past'/'Future' (window_past "
             f"{float(inst.window_past):g}, window_future {float(inst.window_future):g} frames)"
             if inst is not None else f"object '{obj_name}'")
    length = windows_length(windows)
    if n > MAX_TAO_SAMPLES:
        raise LimitError(f"{where}: its windows ({length:g} frames) need {n:,} TAO samples, more than "
                         f"{MAX_TAO_SAMPLES:,}; shorten the window or lower {knob}",
                         obj_name, name, "window_past")
    cost = n * (int(n_vertices) * TAO_VERTEX_BYTES + TAO_SAMPLE_BYTES)
    if budget is not None and cost > budget:
        raise LimitError(f"{where}: {n:,} TAO samples x {int(n_vertices):,} vertices need about {_mib(cost)}, "
                         f"more than the memory budget of {_mib(budget)}; shorten the window, lower "
                         f"{knob}, {_BUDGET_FIX}", obj_name, name, "window_past")
    return n


# -- fragments ---------------------------------------------------------------------------------

def _boxes(motion, camera) -> np.ndarray:
    """(N_t, 4) pixel box (x0, y0, x1, y1) of the object at each TAO sample, clipped to the image;
    a sample with a vertex at or behind the eye (perspective) gets the whole image."""
    return _screen_motion(motion, camera)[0]


def crossing_factors(motion, camera, cull_back: bool = False, screen=None):
    """(crossings, layers): per TAO interval (N_t - 1,) about how many trace segments a pixel sample
    inside the object's screen box gets over the interval, per segment row_estimates counts (one per
    box sample and interval), and the object's surface layers.  The kernel ends a segment where the
    ray leaves a face, so a sample gets one segment per face edge that passes it, and one more, on
    each layer of the surface.  The layers: the faces' summed screen area over their screen box's
    area (a closed surface about 2 x its fill of the box; 1/8 to 64).  The edges passing: a line of
    length d crosses on average over its directions (d / pi) x perimeter / area edges of a mesh of
    faces (Cauchy-Crofton; each edge shared by two faces), and the faces of area A moving d pass
    d x A of sample travel, spread here over the interval's box (the boxes of its two ends): per box
    sample d x perimeter / (pi x box area), with d the median screen displacement of the vertices
    over the interval (moving, turning or deforming), perimeter the faces' summed perimeters at the
    middle TAO sample.  cull_back: the kernel culls the faces pointing away (a closed mesh,
    tao.kernel.prepare_object): they are half its faces' screen area (a closed surface covers every
    point it covers once facing each way), so half the layers and half the edges.  screen: this
    motion's and camera's screen_motion(), when the caller has it (one projection of the TAO for
    both).  One sample, or no visible faces: ones and one layer."""
    n = motion.n_samples
    if n < 2 or motion.faces.shape[0] == 0:
        return np.ones(max(n - 1, 0)), 1.0
    _, disp, raw = screen_motion(motion, camera) if screen is None else screen
    px = camera.project(camera.to_camera(motion.positions[n // 2]))
    p = px[motion.faces]                                       # (F, k, 2)
    q = np.roll(p, -1, axis=1)
    with np.errstate(invalid="ignore", over="ignore"):
        area = 0.5 * np.abs(np.sum(p[..., 0] * q[..., 1] - q[..., 0] * p[..., 1], axis=1))
        perim = np.sum(np.hypot(q[..., 0] - p[..., 0], q[..., 1] - p[..., 1]), axis=1)
    ok = np.isfinite(area) & np.isfinite(perim)
    total, edges = float(area[ok].sum()), float(perim[ok].sum())
    if cull_back:
        total, edges = 0.5 * total, 0.5 * edges
    fin = np.all(np.isfinite(px), axis=1)
    box_area = float(np.prod(px[fin].max(axis=0) - px[fin].min(axis=0))) if fin.any() else 0.0
    if not (total > 0.0 and box_area > 0.0):
        return np.ones(n - 1), 1.0
    layers = min(max(total / box_area, 0.125), 64.0)
    lo, hi = np.minimum(raw[:-1, :2], raw[1:, :2]), np.maximum(raw[:-1, 2:], raw[1:, 2:])
    union = np.prod(np.maximum(hi - lo, 0.0), axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        passing = np.where(np.isfinite(disp) & (union > 0.0), disp * edges / (np.pi * union), 0.0)
    return layers + passing, layers


def screen_motion(motion, camera):
    """(_boxes' boxes, per TAO interval the median pixel displacement of the vertices, the boxes
    before clipping to the image): what row_estimates (boxes=) and crossing_factors (screen=) read,
    from one projection of every vertex at every sample."""
    return _screen_motion(motion, camera, displacement=True)


def _screen_motion(motion, camera, displacement: bool = False):
    """(_boxes' boxes, per interval the median pixel displacement of the vertices, the boxes before
    clipping to the image; both None unless displacement): one projection of every vertex at every
    sample.  A vertex at or behind the eye has no displacement
    (the median of those that have one; none: inf)."""
    W, H = float(camera.width), float(camera.height)
    out = np.empty((motion.n_samples, 4))
    pos = motion.positions
    disp = np.empty(max(motion.n_samples - 1, 0)) if displacement else None
    prev = None
    step = max(1, (1 << 22) // max(motion.n_vertices * 3, 1))      # bounded temporaries
    for s in range(0, motion.n_samples, step):
        cam = camera.to_camera(pos[s:s + step])
        px = camera.project(cam)
        if displacement and px.shape[1]:
            both = px if prev is None else np.concatenate([prev, px], axis=0)
            with np.errstate(invalid="ignore", over="ignore"):
                d = np.hypot(*(both[1:] - both[:-1]).transpose(2, 0, 1))
            if not d.shape[0]:
                med = np.zeros(0)
            elif np.isfinite(d).all():
                med = np.median(d, axis=1)       # (np.nanmedian is slower: NaN handling per row)
            else:
                d = np.where(np.isfinite(d), d, np.nan)
                with np.errstate(invalid="ignore"), warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)      # (all-NaN rows: inf below)
                    med = np.nanmedian(d, axis=1)
            start = s - (0 if prev is None else 1)
            disp[start:start + med.shape[0]] = np.where(np.isfinite(med), med, np.inf)
            prev = px[-1:]
        elif displacement:
            disp[:] = 0.0
        bad = ~np.all(np.isfinite(px), axis=(1, 2))
        if not camera.is_ortho:
            bad |= np.any(cam[..., 2] > -float(camera.clip_start), axis=1)
        with np.errstate(invalid="ignore"):
            lo = np.nanmin(np.where(np.isfinite(px), px, np.nan), axis=1) if px.shape[1] else np.zeros((len(px), 2))
            hi = np.nanmax(np.where(np.isfinite(px), px, np.nan), axis=1) if px.shape[1] else np.zeros((len(px), 2))
        box = np.concatenate([lo, hi], axis=1)
        box[bad] = (0.0, 0.0, W, H)
        out[s:s + step] = box
    raw = out.copy() if displacement else None
    out[:, [0, 2]] = np.clip(out[:, [0, 2]], 0.0, W)
    out[:, [1, 3]] = np.clip(out[:, [1, 3]], 0.0, H)
    return out, disp, raw


def _new_share(b: np.ndarray, touch: np.ndarray) -> np.ndarray:
    """Per TAO interval of boxes b (N, 4) touching a window (touch), the share of its box that the
    interval before it (when it touches too) did not cover: the pixel samples it newly reaches.  A
    lean object (one fragment per piece of a segment in a window, however long; the kernel merges a
    segment across intervals while it stays on a face) makes about one fragment per sample reached,
    and per layer of its surface, over a window."""
    area = np.maximum(b[:, 2] - b[:, 0], 0.0) * np.maximum(b[:, 3] - b[:, 1], 0.0)
    share = np.ones(b.shape[0])
    if b.shape[0] > 1:
        ox = np.maximum(np.minimum(b[1:, 2], b[:-1, 2]) - np.maximum(b[1:, 0], b[:-1, 0]), 0.0)
        oy = np.maximum(np.minimum(b[1:, 3], b[:-1, 3]) - np.maximum(b[1:, 1], b[:-1, 1]), 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            old = np.where(area[1:] > 0, ox * oy / np.where(area[1:] > 0, area[1:], 1.0), 0.0)
        share[1:] = np.where(touch[:-1], 1.0 - np.minimum(old, 1.0), 1.0)
    return np.where(touch, share, 0.0)


def estimate_fragments(motion, camera, windows, dt: float, segments: bool = False, lean: bool = False):
    """About how many fragments the object makes: per TAO interval, the pixel samples in the screen
    box of the object at its two ends times the interval's time inside the windows in bins of dt
    (at least one bin where it touches a window); a static object: its box times the windows.
    segments=True returns (fragments, segments), the segments estimated as one per box sample and
    interval touching a window (more than the kernel makes where it merges across intervals).
    lean=True: the object gets lean fragments (make_fragments(spans=), effects.render._lean_objects),
    one per piece of a segment in a window however long: per interval, the pixel samples its box newly
    reaches (_new_share) instead of its bins."""
    merged = merge_ranges(windows)
    if not merged:
        return (0.0, 0.0) if segments else 0.0
    boxes = _boxes(motion, camera)
    spp = float(camera.samples)
    if motion.n_samples == 1:
        area = (boxes[0, 2] - boxes[0, 0]) * (boxes[0, 3] - boxes[0, 1]) * spp
        frags = float(sum(area * (1.0 if lean else max((hi - lo) / dt, 1.0)) for lo, hi in merged))
        return (frags, float(area * len(merged))) if segments else frags
    t = motion.times
    b = np.concatenate([np.minimum(boxes[:-1, :2], boxes[1:, :2]), np.maximum(boxes[:-1, 2:], boxes[1:, 2:])], axis=1)
    area = np.maximum(b[:, 2] - b[:, 0], 0.0) * np.maximum(b[:, 3] - b[:, 1], 0.0) * spp
    total = n_seg = 0.0
    for lo, hi in merged:
        overlap = np.minimum(t[1:], hi) - np.maximum(t[:-1], lo)
        touch = overlap >= 0.0
        bins = _new_share(b, touch) if lean else np.maximum(overlap / dt, 1.0)
        total += float(np.sum(np.where(touch, area * bins, 0.0)))
        n_seg += float(np.sum(np.where(touch, area, 0.0)))
    return (total, n_seg) if segments else total


def row_estimates(motion, camera, windows, dt: float, regions=None, lean: bool = False, mask=None, crossings=None,
                  boxes=None):
    """(fragments, segments): (H,) float arrays, about how many of each the object makes in each
    pixel row, the per-row form of estimate_fragments (the same per-interval screen boxes and time
    bins, a box spreading its width x samples over each row it reaches).  regions: the object's
    kernel regions (effects.need.trace_plan: a list of (windows_r, rects_r), rects_r None for the
    whole image) to count only what a need-driven trace makes; None: traced everywhere over
    windows.  lean: the object gets lean fragments (as estimate_fragments).  mask: the object's tile
    mask (effects.need.interval_mask: (M, tile), traced with it instead of regions): per interval
    only the rows of the needed tiles in its box, each needed tile as wide as the tile (at most the
    box).  crossings: per TAO interval the segments per box sample and interval (crossing_factors;
    None: one).  boxes: _boxes(motion, camera) when the caller has them (screen_motion)."""
    H, W = camera.height, camera.width
    frags = np.zeros(H + 1)
    segs = np.zeros(H + 1)
    merged = merge_ranges(windows)
    if not merged:
        return frags[:H], segs[:H]
    boxes = _boxes(motion, camera) if boxes is None else boxes
    spp = float(camera.samples)
    if regions is None:
        regions = [(merged, None)]
    if motion.n_samples == 1:
        b = boxes[:1]
        t_lo = t_hi = None
    else:
        t = motion.times
        b = np.concatenate([np.minimum(boxes[:-1, :2], boxes[1:, :2]), np.maximum(boxes[:-1, 2:], boxes[1:, 2:])],
                           axis=1)
        t_lo, t_hi = t[:-1], t[1:]
    cross = None if crossings is None or t_lo is None else np.asarray(crossings, dtype=np.float64)
    if mask is not None and t_lo is not None:
        regions = []
        tf, ns = _window_counts(b, t_lo, t_hi, merged, dt, lean)
        _mask_rows(frags, segs, b, tf, ns if cross is None else ns * cross, mask, W, H, spp)
    for w_r, rects in regions:
        tf = np.zeros(b.shape[0])
        ns = np.zeros(b.shape[0])
        for lo, hi in merge_ranges(w_r):
            if t_lo is None:
                tf += 1.0 if lean else max((hi - lo) / dt, 1.0)
                ns += 1.0
                continue
            overlap = np.minimum(t_hi, hi) - np.maximum(t_lo, lo)
            touch = overlap >= 0.0
            tf += np.where(touch, _new_share(b, touch) if lean else np.maximum(overlap / dt, 1.0), 0.0)
            ns += touch
        used = np.flatnonzero(ns > 0)
        if used.shape[0] == 0:
            continue
        r = np.array([(0, 0, W, H)] if rects is None else rects, dtype=np.float64).reshape(-1, 4)
        bu = b[used]
        x0 = np.maximum(bu[:, None, 0], r[None, :, 0])
        x1 = np.minimum(bu[:, None, 2], r[None, :, 2])
        y0 = np.floor(np.maximum(bu[:, None, 1], r[None, :, 1]))
        y1 = np.ceil(np.minimum(bu[:, None, 3], r[None, :, 3]))
        width = np.maximum(x1 - x0, 0.0) * spp
        ok = (width > 0) & (y1 > y0)
        i, j = np.nonzero(ok)
        lo_row = np.clip(y0[i, j], 0, H).astype(np.int64)
        hi_row = np.clip(y1[i, j], 0, H).astype(np.int64)
        wv = width[i, j]
        np.add.at(frags, lo_row, wv * tf[used][i])
        np.add.at(frags, hi_row, -wv * tf[used][i])
        nsw = ns[used] if cross is None else ns[used] * cross[used]
        np.add.at(segs, lo_row, wv * nsw[i])
        np.add.at(segs, hi_row, -wv * nsw[i])
    return _counts(frags, H), _counts(segs, H)


def _counts(diff, H):
    """The per-row counts of a difference array: its running sum, with what rounding leaves of
    additions and subtractions that cancel (a few ulp of the largest partial sum, either sign) made
    the zero it stands for."""
    out = np.cumsum(diff)[:H]
    tol = 1e-9 * float(np.abs(diff).sum()) if diff.size else 0.0
    out[out <= tol] = 0.0
    return out


def _window_counts(b, t_lo, t_hi, windows, dt, lean):
    """Per interval (its box b, times t_lo..t_hi) the fragments per covered sample (time bins of the
    windows' overlap, or a lean object's new share) and the segments (windows touching it)."""
    tf = np.zeros(b.shape[0])
    ns = np.zeros(b.shape[0])
    for lo, hi in windows:
        overlap = np.minimum(t_hi, hi) - np.maximum(t_lo, lo)
        touch = overlap >= 0.0
        tf += np.where(touch, _new_share(b, touch) if lean else np.maximum(overlap / dt, 1.0), 0.0)
        ns += touch
    return tf, ns


def _mask_rows(frags, segs, b, tf, ns, mask, W, H, spp):
    """row_estimates' difference arrays frags, segs (H + 1) for a trace with a tile mask: interval g's
    box b[g] over the tile rows it reaches, per tile row as many samples as its needed tiles in the
    box cover (each a whole tile, at most the box's width)."""
    M, tile = mask
    tile = int(tile)
    tx, ty = -(-W // tile), -(-H // tile)
    Mg = np.asarray(M).reshape(ty, tx, -1)
    for g in np.flatnonzero((ns > 0) & (b[:, 2] > b[:, 0]) & (b[:, 3] > b[:, 1])).tolist():
        x0, y0, x1, y1 = float(max(b[g, 0], 0.0)), float(max(b[g, 1], 0.0)), float(min(b[g, 2], W)), float(min(b[g, 3], H))
        if not (x1 > x0 and y1 > y0):
            continue
        c0, c1 = int(x0) // tile, min(int(np.ceil(x1)) - 1, W - 1) // tile
        r0, r1 = int(y0) // tile, min(int(np.ceil(y1)) - 1, H - 1) // tile
        need = Mg[r0:r1 + 1, c0:c1 + 1, g].sum(axis=1).astype(np.float64)     # needed tiles per tile row
        rows = np.flatnonzero(need)
        if rows.shape[0] == 0:
            continue
        width = np.minimum(need[rows] * tile, x1 - x0) * spp
        lo_row = np.clip((rows + r0) * tile, int(np.floor(y0)), H)
        hi_row = np.clip((rows + r0 + 1) * tile, 0, int(np.ceil(y1)))
        ok = hi_row > lo_row
        lo_row, hi_row, width = lo_row[ok], hi_row[ok], width[ok]
        np.add.at(frags, lo_row, width * tf[g])
        np.add.at(frags, hi_row, -width * tf[g])
        np.add.at(segs, lo_row, width * ns[g])
        np.add.at(segs, hi_row, -width * ns[g])


# Per segment a band holds (effects/render.py): its 63 bytes of fields (traced without end
# attributes) and the kernel's output buffers around them.
SEGMENT_BYTES = 80
# Per emitted fragment: the EmittedSet row (64 B), the compositor's sorted copies and its sort keys.
EMITTED_BYTES = 160
# Per pixel sample of a band: the kernel's directions (24 B), the sample positions (16 B), the
# composite's running sums and nearest depth (48 B), per layer plane 32 B more and as much again for
# the pixel filter's side-by-side copy of the planes, and the filter's splat (band_sample_bytes).
SAMPLE_BYTES = 88
PLANE_BYTES = 32


def band_sample_bytes(n_planes: int, reach: int = 0) -> int:
    """Bytes per pixel sample of a band whatever it holds: SAMPLE_BYTES, each of the n_planes layer
    planes (the combined image included) and the filter's copy of it, and the Blackman-Harris splat
    of a filter reaching `reach` rows (effects.filter.splat_bytes; none for a box, reach 0)."""
    from .filter import splat_bytes
    return SAMPLE_BYTES + 2 * int(n_planes) * PLANE_BYTES + (splat_bytes(reach) if reach else 0)


def pairs_per_fragment(effects, dt: float) -> float:
    """(fragment, strobe instant) pairs the object's Stroboscopic programs test per fragment
    (each of their temporaries STROBE_PAIR_BYTES)."""
    out = 0.0
    for inst in effects:
        if not getattr(inst, "enabled", True) or getattr(inst, "program", None) is not None:
            continue
        if inst.type_id != "STROBOSCOPIC":
            continue
        try:
            sp = float(get_effect(inst.type_id).resolve(inst.params)["spacing"])
        except (KeyError, ValueError):
            continue
        out += float(dt) / sp + 1.0
    return out


def held_fragments(frags: float, segs: float, chunk_segments) -> float:
    """Fragments held at once when fragments are made per range of about chunk_segments segments
    (None: all at once)."""
    if chunk_segments and segs > chunk_segments:
        return frags * float(chunk_segments) / segs
    return frags


def check_object(obj_name: str, effects, windows, motion, camera, settings, chunk_segments=None) -> float:
    """Everything an object with effects costs in the renderer, before it is traced: its TAO (hard
    limit), its fragments, its Stroboscopic pairs and its Speed Lines seed paths against the memory
    budget.  `effects` are the enabled EffectInstances with resolved params (or raw: resolved here).

    The renderer works in bands of pixel rows (effects/render.py) and makes fragments and runs the
    effects per range of pixel samples of about chunk_segments segments (effects.render.CHUNK_SEGMENTS;
    None: all of a band at once, as for node and scripted programs), so what must fit is the
    object's costliest single pixel row (row_estimates, traced everywhere: an upper estimate of a
    need-driven trace): its segments and the fragments and strobe copies held at once.  Returns the
    estimated peak bytes of that row."""
    check_windows(obj_name, effects)
    budget = getattr(settings, "memory_budget", None)
    dt = float(settings.dt)
    if motion.n_samples > MAX_TAO_SAMPLES:
        raise LimitError(f"object '{obj_name}': {motion.n_samples:,} TAO samples, more than "
                         f"{MAX_TAO_SAMPLES:,}; shorten its effects' windows or lower Samples per Frame",
                         obj_name)
    f_row, s_row = row_estimates(motion, camera, windows, dt)
    held = np.array([held_fragments(f, s_, chunk_segments) for f, s_ in zip(f_row, s_row)]) if f_row.size else f_row
    row_cost = held * FRAGMENT_BYTES + s_row * SEGMENT_BYTES
    j = int(np.argmax(row_cost)) if row_cost.size else 0
    frags = float(held[j]) if row_cost.size else 0.0
    n_seg = float(s_row[j]) if row_cost.size else 0.0
    cost = float(row_cost[j]) if row_cost.size else 0.0
    inst = _longest(effects)
    name = _effect_name(inst) if inst is not None else "?"
    if budget is not None and cost > budget:
        raise LimitError(f"object '{obj_name}', effect '{name}': its windows ({windows_length(windows):g} frames) "
                         f"in time bins of Trace Spacing {dt:g} frames make about {frags:,.0f} fragments at once "
                         f"and {n_seg:,.0f} trace segments in one row of pixel samples ({_mib(cost)}; the image "
                         f"is rendered in bands of rows, one row at least), more than the memory budget of "
                         f"{_mib(budget)}; shorten the effect's window (Past/Future), raise Render Properties "
                         f"> Motion Effects > Trace Spacing, lower the pixel samples, {_BUDGET_FIX}",
                         obj_name, name, "window_past")
    for inst in effects:
        if not getattr(inst, "enabled", True):
            continue
        if getattr(inst, "program", None) is not None:
            continue        # a node or scripted program: its own parameters, no built-in costs
        decl = get_effect(inst.type_id)
        try:
            params = decl.resolve(inst.params)
        except ValueError:
            continue        # reported with its object by the effect run itself
        name = _effect_name(inst)
        if decl.type_id == "STROBOSCOPIC":
            sp = float(params["spacing"])
            length = float(inst.window_past) + float(inst.window_future)
            n_inst = length / sp + 1.0
            if params["max_copies"] > 0:
                n_inst = min(n_inst, params["max_copies"] + 1.0)
            pairs = frags * (dt / sp + 1.0)
            extra = pairs * STROBE_PAIR_BYTES + (length / sp + 1.0) * STROBE_INSTANT_BYTES
            if budget is not None and extra > budget:
                raise LimitError(f"object '{obj_name}', effect '{name}', parameter 'Spacing' (spacing): "
                                 f"{sp:g} frames over its {length:g}-frame window gives {n_inst:,.0f} copies "
                                 f"and about {pairs:,.0f} fragment-instant tests in one row of pixel samples "
                                 f"({_mib(extra)}), more than "
                                 f"the memory budget of {_mib(budget)}; raise Spacing (at least Trace "
                                 f"Spacing, {dt:g}), shorten the window, {_BUDGET_FIX}",
                                 obj_name, name, "spacing")
        if "seed_mode" in params:
            k = len(params["seed_vertices"]) if params["seed_mode"] == "VERTICES" else int(params["seed_count"])
            extra = float(k) * motion.n_samples * SEED_SAMPLE_BYTES
            if budget is not None and extra > budget:
                param = "seed_vertices" if params["seed_mode"] == "VERTICES" else "seed_count"
                raise LimitError(f"object '{obj_name}', effect '{name}', parameter '{param}': {k:,} seeds "
                                 f"followed over {motion.n_samples:,} TAO samples need about {_mib(extra)}, "
                                 f"more than the memory budget of {_mib(budget)}; use fewer seeds, shorten the "
                                 f"window, {_BUDGET_FIX}", obj_name, name, param)
    return cost


_TRIM = None        # glibc's malloc_trim, False where there is none (resolved on first use)
_INFO = None        # glibc's mallinfo2 (2.33 and later), False where there is none

# the heap's free bytes below which a trim is skipped: giving back a few tens of MiB costs more than it
# saves (the trim walks the heap, ~5 ms, and the next band faults the pages in again), and at most
# this much stays mapped beyond the renderer's arrays
TRIM_MIN_FREE = 96 << 20


def _resolve_libc():
    """Look up malloc_trim and mallinfo2 once; assigned together at the end (two bands' threads may
    race here: both find the same functions)."""
    global _TRIM, _INFO
    trim = info = False
    try:
        import ctypes
        import ctypes.util
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        trim = libc.malloc_trim
        trim.argtypes = [ctypes.c_size_t]
        trim.restype = ctypes.c_int
    except (OSError, AttributeError):
        trim = False
    if trim:
        try:
            class _MallInfo2(ctypes.Structure):
                _fields_ = [(name, ctypes.c_size_t) for name in ("arena", "ordblks", "smblks", "hblks", "hblkhd",
                                                                  "usmblks", "fsmblks", "uordblks", "fordblks",
                                                                  "keepcost")]
            info = libc.mallinfo2
            info.argtypes = []
            info.restype = _MallInfo2
        except AttributeError:
            info = False
    _INFO, _TRIM = info, trim


def heap_free_bytes() -> int | None:
    """The bytes the C allocator holds free in its heaps (glibc mallinfo2's fordblks, all arenas), or
    None where that cannot be asked (another C library, glibc before 2.33)."""
    if _TRIM is None:
        _resolve_libc()
    if not _INFO:
        return None
    return int(_INFO().fordblks)


def release_freed_memory(min_free: int = TRIM_MIN_FREE) -> bool:
    """Give the memory the C allocator holds free back to the system (glibc malloc_trim(0)); True
    when that was done, False on a C library without it (macOS, Windows: nothing to do there) or when
    the heaps hold less than min_free bytes free (heap_free_bytes; unknown: trimmed).

    glibc raises its mmap threshold to the size of each large block freed (up to 32 MiB), so after
    the first band most of a band's temporaries come from the heap, and what a band frees stays
    mapped: without a trim between bands the process kept about 0.7 GiB more than the renderer's
    arrays on the issue-18 ball at 1920x1080, 4 spp (docs/PERFORMANCE.md).  A small render frees
    less than TRIM_MIN_FREE (about 50 MiB on the accuracy report's square at 16 spp): its two trims
    took 8 ms of a 0.3 s render, and it keeps those pages for the next render instead."""
    if _TRIM is None:
        _resolve_libc()
    if not _TRIM:
        return False
    if min_free > 0:
        free = heap_free_bytes()
        if free is not None and free < min_free:
            return False
    _TRIM(0)
    return True
