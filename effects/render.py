"""The one pure render entry point (DESIGN.md §1, §10): SceneSnapshot -> layers.

The frame is rendered in bands of pixel rows (DESIGN.md §10) sized so that the renderer's own arrays
fit RenderSettings.memory_budget; per frame are made once: limits, windows, seeds, need plans, each
traced object's TAO in camera space (tao.kernel.prepare_object) and the instant objects' Embree
scene; per band, from its sample rows (the output rows and the pixel filter's reach on either side):

Pipeline, per band:
  objects with enabled effects, in each frame of reference their effects use (_by_reference: the
  motion as it is, World, or relative to the moving camera, Camera; one trace per object when its
  effects agree or the camera is still): required windows -> where and when
  the effects can emit (effects.need: kernel regions) -> trace kernel -> segments -> fragments
  (all objects of that frame of reference together, so visibility is marked across them; only the
  optional attributes the effects and their SHADE read, _fragment_attributes) -> effect programs
  (run_object_effects) -> emitted fragments;
  objects without effects: the instant render at the current time (effects.instant, Embree);
  all emitted fragments -> compositing (effects.composite) -> pixel filter (effects.filter) -> layers.

Layers: every name of effects.passes.list_passes(), float32 (H, W, C), row 0 = bottom (Blender's
order).  Combined is premultiplied RGBA over the world colour (or transparent).  Depth is, per pixel,
the nearest depth over its samples of the nearest emitted fragment with coverage (unfiltered: a
filtered depth mixes surfaces), 1e10 where there is none, as Blender writes it.  An effect layer is
the composite of that effect type's fragments alone (all objects), on a transparent background;
with holdout, every other emitted fragment in front takes up coverage without adding colour.  The
instant render of objects without effects also goes to the Instant layer: it is the same effect.

One bad object does not stop the frame: an object whose MotionData is invalid is left out, and one
whose effect programs fail on its data (_OBJECT_ERRORS: no seeds on a zero-area mesh, a per-fragment
parameter out of range, a scripted program's error) is rendered without effects; each gives a
sentence in stats['warnings'] naming the object.

The RenderEngine (engine/) and the tests both call render().
"""
from __future__ import annotations

import copy
import dataclasses
import time as _time

import numpy as np

from ..tao.camera import Camera
from ..tao.fragments import ATTRIBUTES, FragmentBudgetError, make_fragments
from ..tao.kernel import TraceCancelled, kernels_ready, prepare_object, trace_object
from ..tao.motion import (MotionData, MotionDataError, camera_relative_matrices, camera_relative_positions,
                          normals_to_world)
from ..tao.soa import Segments, take_rows
from .api import EffectParamError, get_effect, relative_to
from .bandpool import BandPool, threadsafe_numba
from .builtin import BUILTIN_TYPE_IDS, effect_context, run_object_effects, shade_reads
from .composite import Compositor, EmittedSet, over_background, rgba
from .filter import filter_planes, filter_reach, splat_bytes
from .instant import InstantScene
from .limits import (EMITTED_BYTES, FRAGMENT_BYTES, SEGMENT_BYTES, STROBE_PAIR_BYTES, LimitError, band_sample_bytes,
                     TRIM_MIN_FREE, release_freed_memory,
                     check_object, check_windows, crossing_factors, pairs_per_fragment, row_estimates,
                     screen_motion)
from .passes import COMBINED, DEPTH, list_passes
from .scripted import ScriptError
from .scene import SceneSnapshot
from .seeds import SeedError
from .shade import coverage_alpha, has_alpha, shade
from .shadows import ShadowScene
from .textures import TextureCache
from .windows import effect_window, required_windows


NO_DEPTH = 1.0e10   # Blender's depth for pixels where nothing was hit

# Segments per range of pixel samples whose fragments are made and run through the effects at once:
# bounds the fragments (~180 bytes each, about 1.2 per segment) and the programs' temporaries to a
# few hundred MB instead of all of a frame's at once (15.8 M fragments, 2.8 GB, on the bench ball).
CHUNK_SEGMENTS = 1_000_000
# With several band workers a band's estimated work (_work_weight) is at most 1 / (BALANCE_BANDS x
# workers) of the frame's, so that where the work gathers (a fast object's strip) it is shared
# between the workers, and the last band alone is short.  On the demo's full viewport step 3 gave 8
# bands, 6 gave 13-14 (x0.87 wall, x0.90 CPU), 12 gave 26 (x1.13 of 6; docs/PERFORMANCE.md)
BALANCE_BANDS = 6
# The traced objects' candidate boxes, made once per frame for every band (tao.kernel.prepare_object
# .share: 16 bytes per TVE, about 35 MB for the 37k-triangle wave over 59 intervals), at most this
# and a sixteenth of the memory budget; an object whose boxes would take more makes them band by band.
SHARED_KERNEL_BYTES = 512 << 20


class RenderError(ValueError):
    """A scene that cannot be rendered; the message names the object or setting and the fix."""


class _Clock:
    """Accumulates seconds per stage into a stats dict."""

    def __init__(self, stats: dict):
        self.stats = stats

    def add(self, key: str, seconds: float):
        self.stats[key] = self.stats.get(key, 0.0) + seconds

    def merge(self, other: "_Clock"):
        for key, seconds in other.stats.items():
            self.add(key, seconds)


def _cancelled(should_cancel):
    if should_cancel is not None and should_cancel():
        raise TraceCancelled("render cancelled")


def _enabled_effects(obj) -> list:
    effects = [e for e in (obj.effects or []) if getattr(e, "enabled", True)]
    for e in effects:
        try:
            get_effect(e.type_id)
        except KeyError as err:
            raise RenderError(f"object '{obj.name}': {err.args[0]}") from None
    return effects


def _max_speed(motion: MotionData) -> float:
    """Largest vertex speed (world units per frame) over the sampled motion; bounds time shifts."""
    if motion.n_samples < 2:
        return 0.0
    step = np.linalg.norm(np.diff(motion.positions, axis=0), axis=2)
    return float((step / np.diff(motion.times)[:, None]).max())


def _check_scene(scene: SceneSnapshot, warnings: list) -> SceneSnapshot:
    """The scene without the objects whose MotionData is invalid (a warning each)."""
    if not isinstance(scene, SceneSnapshot):
        raise RenderError(f"render: expected a SceneSnapshot, got {type(scene).__name__}")
    s = scene.settings
    if not (np.isfinite(s.frame)):
        raise RenderError(f"render settings: frame must be finite, got {s.frame}")
    if not (np.isfinite(s.dt) and s.dt > 0):
        raise RenderError(f"render settings: trace sampling distance dt must be > 0 frames, got {s.dt}")
    if s.filter not in ("BOX", "BLACKMAN_HARRIS"):
        raise RenderError(f"render settings: pixel filter must be 'BOX' or 'BLACKMAN_HARRIS', got {s.filter!r}")
    if s.filter == "BLACKMAN_HARRIS" and not (np.isfinite(s.filter_width) and s.filter_width > 0):
        raise RenderError(f"render settings: filter width must be > 0 pixels, got {s.filter_width}")
    kept = []
    for obj in scene.objects:
        if not isinstance(obj.motion, MotionData):
            raise RenderError(f"object '{obj.name}': has no valid motion data (got {type(obj.motion).__name__}); "
                              f"the engine must build a MotionData for it or leave it out")
        try:
            obj.motion.validate()
        except MotionDataError as err:   # one bad object does not stop the frame
            warnings.append(f"{err}; it is not rendered")
            continue
        kept.append(obj)
    if len(kept) < len(scene.objects):
        scene = dataclasses.replace(scene, objects=kept)   # a shallow copy: the caller's scene is unchanged
    return scene


def render(scene: SceneSnapshot, progress=None, should_cancel=None, stats: dict | None = None,
           layer_holdout: bool | None = None, dtype=np.float32, chunk_segments: int | None = None,
           need_driven: bool = True, on_band=None, reuse: dict | None = None, keep_free: int = 0) -> dict | None:
    """Render one frame of `scene` into {pass name: float32 (H, W, C)} for every pass in list_passes().

    progress(fraction, message) is called with the overall fraction done and the stage; should_cancel() is polled between
    stages and inside the kernel (TraceCancelled is raised).  stats, when given, receives seconds
    per stage ('kernel', 'fragments', 'effect:<TYPE>' without its shading, 'shading', 'instant',
    'compositing', 'filter', 'total'; 'shadow_rays': the part of SHADE spent building occluder
    scenes and casting shadow rays), counts ('n_objects_traced', 'n_objects_instant',
    'n_traces' (one per object and frame of reference), 'n_segments', 'n_fragments',
    'n_emitted:<TYPE>', 'n_instant_hits', 'n_emitted', 'n_shadow_rays', 'n_shadow_scenes'), 'bands' (bands of pixel rows rendered) and
    'peak_bytes' (the most bytes of the renderer's own arrays one band held: output layers, the
    kernel's candidate boxes shared by the bands ('shared_bytes'), directions, segments, fragments,
    emitted fragments, compositing; what memory_budget bounds), stage
    seconds and counts summed over the bands, the kernel's
    own 'kernel_stats', 'fragment_attributes' (the optional fragment attributes computed: what the
    traced objects' effects and their SHADE read, _fragment_attributes) and 'warnings' (a list of
    sentences).  layer_holdout: effect layers held out
    by the rest (default: settings.layer_holdout when present, else False).  dtype: of the returned
    arrays (float32 for Blender; float64 keeps the full precision of compositing for tests).
    chunk_segments: segments per range of pixel samples inside a band whose fragments are made and
    run through the effects at once (default CHUNK_SEGMENTS); with only built-in effect programs the
    result does not depend on it (compositing is order independent), nor on the bands, it bounds
    memory; stats['n_chunks'] is the number of ranges.
    need_driven: trace each object only where some effect can emit (effects.need; the same image);
    False traces every object everywhere over its windows.  stats['n_trace_regions'] counts the
    kernel regions (one per object traced everywhere).
    on_band(o0, o1, layers): when given, each band's output rows o0..o1-1 are handed to it as
    {pass name: (o1 - o0, W, C) array} as soon as they are done (the engine writes them into
    Blender's result), no full-size images are kept, and render returns None.  A band may be given
    again (an object whose effects failed in a later band starts the bands again); the last call for
    a row is the image's.
    reuse: a dict the caller keeps across renders of one snapshot (the same objects list and frame;
    the camera's resolution and pixel samples and the shadow samples may differ, as in the viewport's
    coarse-to-fine steps or a preview before a final render): the images read for textures and the
    shadow occluder scenes are kept in it and used again (the same image; the shadow counts and
    seconds in stats are this render's own).
    keep_free: bytes of freed memory the C allocator may keep between bands (the trims of
    effects.limits.release_freed_memory skip a heap holding less free; at least TRIM_MIN_FREE).
    The viewport, rendering step after step and frame after frame, keeps up to twice its memory
    budget: the next band reuses those pages instead of faulting fresh ones in (docs/PERFORMANCE.md)."""
    t_start = _time.perf_counter()
    min_free = max(int(keep_free), TRIM_MIN_FREE)
    source_objects = scene.objects
    stats = {} if stats is None else stats
    clock = _Clock(stats)
    warnings = stats.setdefault("warnings", [])
    scene = _check_scene(scene, warnings)
    # a rigid TAO computes its world positions on each read: read them once for this render (a
    # shallow copy; the caller's scene is not changed)
    if any(o.motion.is_rigid for o in scene.objects):
        scene = dataclasses.replace(scene, objects=[dataclasses.replace(o, motion=o.motion.per_vertex())
                                                    for o in scene.objects])
    settings = scene.settings
    camera = scene.camera
    frame, dt = float(settings.frame), float(settings.dt)
    world = tuple(float(x) for x in settings.world_color)
    if layer_holdout is None:
        layer_holdout = bool(getattr(settings, "layer_holdout", False))
    report = progress if progress is not None else (lambda f, message='': None)
    textures = TextureCache() if reuse is None else reuse.setdefault("textures", TextureCache())

    # effect layers: the pass list is the one source of names and order
    layer_names = [p.name for p in list_passes() if p.name not in (COMBINED.name, DEPTH.name)]
    layer_index = {name: i for i, name in enumerate(layer_names)}

    # Each traced object is traced once per frame of reference its effects use (_by_reference):
    # once in the common case, twice when its effects mix Camera and World and the camera moves.
    # Fragments (and so the visibility among traced objects) are made per frame of reference.
    traced, instant = [], []     # traced: (scene index, object in that frame, its effects there, frame)
    windows = {}                 # frame of reference -> per scene index, the trace windows (or None)
    for i, obj in enumerate(scene.objects):
        effects = _enabled_effects(obj)
        try:
            # hard limits and cost estimates before anything is traced (effects/limits.py)
            check_windows(obj.name, effects)
            w = required_windows(effects, frame, max_speed=_max_speed(obj.motion), dt=dt) if effects else []
            if effects and w:
                chunked = (chunk_segments if chunk_segments is not None else CHUNK_SEGMENTS) \
                    if _sample_local(effects) else None
                check_object(obj.name, effects, w, obj.motion, camera, settings, chunk_segments=chunked)
        except LimitError as err:
            warnings.append(f"{err}; rendering it without effects at frame {frame:g}")
            effects = []
        n_before = len(traced)
        for ref, o, effs in (_by_reference(obj, effects, camera, scene.camera_motion, warnings)
                             if effects else []):
            w = required_windows(effs, frame, max_speed=_max_speed(o.motion), dt=dt)
            if w:
                traced.append((i, o, effs, ref))
                windows.setdefault(ref, [None] * len(scene.objects))[i] = w
        if len(traced) == n_before:
            instant.append((i, obj))
    stats["n_objects_traced"] = len({i for i, *_ in traced})
    stats["n_objects_instant"] = len(instant)
    stats["n_traces"] = len(traced)

    # -- per frame: need plans, the objects' TAOs in camera space, the instant scene --------------
    # (made once; each band of pixel rows below traces, makes fragments, runs the effects,
    # composites and filters its own rows only)
    seed_cache: dict = {}   # speed-line seeds per (object, effect): made once, for the need plan and the programs
    t0 = _time.perf_counter()
    plans = {}              # frame of reference -> {object index: kernel regions or None}
    needs = {}              # frame of reference -> its objects' needs together (effects.need.scene_needs)
    if need_driven:
        for ref in windows:
            plans[ref], needs[ref] = _need_plans([t for t in traced if t[3] == ref], windows[ref], camera, frame,
                                                 dt, seed_cache, warnings)
    prepared = [prepare_object(o.motion, camera, i, windows[ref][i], end_attributes=False,
                               cull_back=CULL_BACK_FACES and _reads_no_hidden(o, effects))
                for i, o, effects, ref in traced]
    # each preparation's candidate boxes, made once for every band (counted like the output images)
    budget = getattr(settings, "memory_budget", None)
    share_cap = (SHARED_KERNEL_BYTES if budget is None else min(budget // 16, SHARED_KERNEL_BYTES)) // max(len(prepared), 1)
    shared_bytes = sum(p.share(share_cap) for p in prepared)
    # the needs rasterised once (effects.need.NeedGrid) and, per need-driven object, the kernel's
    # tile mask of its TAO intervals: one trace per band instead of one per region of the plan
    grids, masks = _need_masks(traced, plans, needs, prepared, camera, dt) if need_driven else ({}, {})
    mask_bytes = sum(g.nbytes for g in grids.values()) + sum(m[0].nbytes for m in masks.values())
    shared_bytes += mask_bytes
    clock.add("kernel", _time.perf_counter() - t0)
    if traced:
        stats["fragment_attributes"] = _fragment_attributes(traced)
    attributes = stats.get("fragment_attributes", ())
    chunk = chunk_segments if chunk_segments is not None else CHUNK_SEGMENTS
    if chunk is not None and chunk < 1:
        raise RenderError(f"render: chunk_segments must be >= 1, got {chunk}")
    frag_chunk = chunk if all(_sample_local(effects) for _, _, effects, _ in traced) else None

    # -- the output: full-size images, filled band by band -----------------------------------------
    H, W = camera.height, camera.width
    plane_names = [COMBINED.name] + layer_names
    row_out = W * (4 * len(plane_names) + 1) * np.dtype(dtype).itemsize    # output bytes per pixel row
    out = None
    if on_band is None:
        out = {COMBINED.name: np.empty((H, W, 4), dtype), DEPTH.name: np.empty((H, W, 1), dtype)}
        for name in layer_names:
            out[name] = np.empty((H, W, 4), dtype)
    out_bytes = (H * row_out if on_band is None else 0) + shared_bytes
    reach = filter_reach(settings.filter, settings.filter_width)
    row_f, row_s, row_p, row_w = np.zeros(H), np.zeros(H), np.zeros(H), np.zeros(H)
    lean = {ref: _lean_objects([t for t in traced if t[3] == ref], len(scene.objects), frame, dt) for ref in windows}
    # what each traced object's effects read: the pieces none reads make no fragments
    readers = {ref: _piece_readers([t for t in traced if t[3] == ref], frame, dt, camera, seed_cache)
               for ref in windows}
    # (segments: per face passing a sample, effects.limits.crossing_factors)
    for k, (i, o, effs, ref) in enumerate(traced):
        screen = screen_motion(o.motion, camera)
        f, s_ = row_estimates(o.motion, camera, windows[ref][i], dt, regions=plans.get(ref, {}).get(i),
                              lean=lean[ref][i], mask=masks.get(k), boxes=screen[0],
                              crossings=crossing_factors(o.motion, camera, bool(prepared[k].cull), screen)[0])
        # every segment some effect reads makes one fragment at least (a short one, in one time bin)
        row_f += np.maximum(f, s_)
        row_w += s_ + np.maximum(f, s_) * _work_weight(effs)
        row_s += s_
        row_p += f * pairs_per_fragment(effs, dt)
    # two bands at once in threads where that pays (_band_workers), each under its share of the
    # budget (the output images, when kept whole, are held once)
    workers = _band_workers(H * W * camera.samples, traced)
    band_budget = budget if budget is None or workers == 1 else out_bytes + max(budget - out_bytes, 0) // workers
    planner = _BandPlanner(row_f, row_s, row_p, W * camera.samples, band_sample_bytes(len(plane_names), reach), reach,
                           frag_chunk, out_bytes, band_budget, 0 if on_band is None else row_out,
                           max_rows=H if workers == 1 else max(1, -(-H // (2 * workers))),
                           max_share=None if workers == 1 else 1.0 / (BALANCE_BANDS * workers), row_w=row_w)

    failed: dict = {}     # scene index of a traced object whose effects failed -> the warning given
    while True:
        # an object whose effect programs fail is rendered instantly, in every band: when that
        # happens in a band, the bands start again (its warning is given once)
        n_failed = len(failed)
        instant_all = sorted(instant + [(i, scene.objects[i]) for i in failed], key=lambda io: io[0])
        inst_scene = InstantScene([(i, o.motion) for i, o in instant_all], camera, frame) if instant_all else None
        shadows = _shadow_scene(scene, camera, frame, reuse, source_objects)
        shadow_base = (0, 0, 0.0) if shadows is None else (shadows.n_rays, shadows.n_scenes, shadows.seconds)
        # adaptive fragments (effects.adapt): per frame of reference, per object Adapt or None, and
        # the needs of its effects that keep the grid
        adapt = {ref: _adapt_objects([t for t in traced if t[3] == ref], len(scene.objects), frame, dt, camera,
                                     textures, shadows, lean[ref], seed_cache, warnings) for ref in windows}
        counts: dict = {}     # this pass's counts (a restart starts them again)
        kstats: dict = {}     # the kernel's counts, summed over objects and bands
        done = []             # (start, end, peak bytes) of each band, for the bytes held at once
        n_bands = 0
        pending = [(0, H, H)]  # output rows no band has been given yet: (first, end, most rows in one band)
        pool = BandPool(workers, should_cancel, report)
        alone = False         # a band running by itself, under the whole budget

        def job(o0, o1, n_band, whole=False):
            """One band in a worker: (o0, o1, _Held or _Overflow, its output, counts, kernel counts,
            seconds per stage, start and end)."""
            band_counts: dict = {}
            band_k: dict = {}
            band_clock = _Clock({})
            band_out = out
            if on_band is not None:
                band_out = {COMBINED.name: np.empty((o1 - o0, W, 4), dtype),
                            DEPTH.name: np.empty((o1 - o0, W, 1), dtype)}
                for name in layer_names:
                    band_out[name] = np.empty((o1 - o0, W, 4), dtype)
            t_0 = _time.perf_counter()
            try:
                _cancelled(pool.cancelled)
                held = _band(o0, o1, reach, camera, scene, traced, plans, needs, windows, prepared, attributes,
                             frag_chunk, inst_scene, instant_all, world, frame, dt, textures, warnings,
                             layer_index, layer_names, layer_holdout, settings, band_out,
                             out_bytes if on_band is None else out_bytes + (o1 - o0) * row_out,
                             budget if whole else band_budget, band_clock,
                             band_counts, band_k, seed_cache, pool.cancelled, failed, pool.progress, n_band,
                             shadows=shadows, adapt=adapt, readers=readers, grids=grids, masks=masks,
                             min_free=min_free)
            except _Overflow as err:
                # a new one, without the traceback that holds the band's frame and so its arrays
                return _Overflow(err.held), None, None, None, band_clock, t_0, _time.perf_counter()
            # what the band freed goes back to the system before the next one allocates
            release_freed_memory(min_free)
            return held, band_out, band_counts, band_k, band_clock, t_0, _time.perf_counter()

        try:
            while True:
                while pending and not pool.full() and not alone:
                    if workers > 1:
                        _cancelled(should_cancel)   # (one worker: the band polls it itself)
                    a, b, most = pending[0]
                    c = min(planner.next(a), b, a + most)
                    whole = workers > 1 and c - a == 1 and band_budget != budget
                    if whole:
                        # not even one row fits a share of the budget: this band runs by itself,
                        # under all of it, once the bands before it are done
                        if len(pool):
                            break
                        c = min(planner.next(a, budget), b, a + most)
                        alone = True
                    pending.pop(0)
                    if c < b:
                        # the rest of the range, without the cap of a split band; it joins the range
                        # after it when no band has taken that yet
                        if pending and pending[0][0] == b:
                            pending[0] = (c, pending[0][1], H)
                        else:
                            pending.insert(0, (c, b, H))
                    pool.submit((a, c), lambda a=a, c=c, n=n_bands + len(pool), w=whole: job(a, c, n, w))
                if not len(pool):
                    break
                (o0, o1), (held, band_out, band_counts, band_k, band_clock, t_0, t_1) = pool.next()
                alone = False
                clock.merge(band_clock)
                if isinstance(held, _Overflow):
                    # the band holds more than its budget: larger estimates, and the rows that fit by
                    # them, at most three quarters of the rows (what was held when the budget ran out
                    # is only part of what the band holds; halving cut bands to a fifth of the budget);
                    # its rows are planned again, first
                    planner.observe(o0, o1, held.held)
                    pending.insert(0, (o0, o1, max(1, 3 * (o1 - o0) // 4)))
                    continue
                if len(failed) > n_failed:
                    break
                if on_band is not None:
                    _cancelled(should_cancel)
                    on_band(o0, o1, band_out)
                del band_out
                release_freed_memory(min_free)      # the band's rows, handed over, and the writer's copies
                planner.observe(o0, o1, held.peak)
                if budget is not None and held.peak > budget and not any(
                        w.startswith("render: ") and " of renderer arrays, more than" in w for w in warnings):
                    rows_text = f"one pixel row (row {o0})" if o1 - o0 == 1 else f"the band of pixel rows {o0}..{o1 - 1}"
                    warnings.append(f"render: {rows_text} held {held.peak / (1 << 20):,.0f} MiB of "
                                    f"renderer arrays, more than the memory budget of {budget / (1 << 20):,.0f} MiB; "
                                    f"shorten the effects' windows, raise Trace Spacing, lower the pixel samples or "
                                    f"raise Memory Budget")
                done.append((t_0, t_1, held.peak))
                for key, value in band_counts.items():
                    # every band makes the same objects lean or adaptive: a count of objects, not of work
                    counts[key] = max(counts.get(key, 0), value) if key in _OBJECT_COUNTS else counts.get(key, 0) + value
                for key, value in band_k.items():
                    kstats[key] = kstats.get(key, 0) + value
                n_bands += 1
        finally:
            pool.close()
        if len(failed) == n_failed:
            break
    peak = max([out_bytes] + [_held_at_once(done, k, out_bytes) for k in range(len(done))])
    for key in ("n_segments", "n_fragments", "n_chunks", "n_trace_regions"):
        counts.setdefault(key, 0)
    if not traced:
        for key in ("n_segments", "n_fragments", "n_chunks"):
            counts.pop(key)
    stats.update(counts)
    stats["kernel_stats"] = kstats
    if shadows is not None:
        stats["n_shadow_rays"] = shadows.n_rays - shadow_base[0]
        stats["n_shadow_scenes"] = shadows.n_scenes - shadow_base[1]
        clock.add("shadow_rays", shadows.seconds - shadow_base[2])
    stats["bands"] = n_bands
    stats["shared_bytes"] = shared_bytes
    stats["mask_bytes"] = mask_bytes
    stats["peak_bytes"] = int(peak)
    if failed:
        stats["n_objects_traced"] -= len(failed)
        stats["n_objects_instant"] += len(failed)
    stats["n_emitted"] = counts.get("n_emitted", 0)
    # a sentence given by several bands (an unreadable texture, met by each band's SHADE) once
    warnings[:] = list(dict.fromkeys(warnings))
    clock.add("total", _time.perf_counter() - t_start)
    report(1.0, "done")
    return out


class _BandCamera(Camera):
    """A band's camera (Camera.in_rows) whose sample positions are made once for the band: the kernel's
    directions take the band's rows, and make_fragments asks for all of them in every range of pixel
    samples (its directions come from the positions of the samples hit); with several samples per
    pixel each ask drew the band's jitter again.  The same arrays every time (the whole-image one
    with its rows outside the band never touched, Camera.sparse_rows)."""

    @classmethod
    def of(cls, cam: Camera) -> "_BandCamera":
        out = copy.copy(cam)
        out.__class__ = cls
        out.forget()
        return out

    def forget(self, keep_positions: bool = False):
        """Drop what was made; keep_positions: all but the band's own sample positions."""
        if not keep_positions:
            self._band_positions = None
        self._positions = None
        self._band_dirs = None

    def kept_positions(self):
        """The band's sample positions if made (and not forgotten), else None."""
        return self._band_positions

    def band_directions(self) -> tuple:
        """(the kernel directions of the band's pixel samples, the first one's index), made once
        (tao.fragments takes its directions from them: the same floats, row by row)."""
        if self._band_dirs is None:
            self._band_dirs = (Camera.sample_directions(self, rows=self.band), self.sample_range(self.band)[0])
        return self._band_dirs

    def sample_positions(self, rows=None) -> np.ndarray:
        if self.samples == 1:
            return super().sample_positions(rows)
        if rows is None:
            if self._positions is None:
                self._positions = super().sample_positions()
            return self._positions
        if self._rows(rows) != self.band:
            return super().sample_positions(rows)
        if self._band_positions is None:
            self._band_positions = super().sample_positions(rows)
        return self._band_positions


class _Overflow(Exception):
    """A band of more than one row held more than the memory budget (held: the bytes it reached)."""

    def __init__(self, held: int):
        super().__init__(held)
        self.held = int(held)


class _Held:
    """Bytes of the renderer's own arrays held at once in one band (what the memory budget bounds):
    the output images, the kernel's directions, segments, fragments, emitted fragments, the
    compositor's sorted copies and per-sample sums, the layer planes; and their peak."""

    def __init__(self, base: int):
        self.now = int(base)
        self.peak = int(base)
        self.items: dict = {}

    def add(self, key: str, nbytes: int):
        self.items[key] = self.items.get(key, 0) + int(nbytes)
        self.now += int(nbytes)
        self.peak = max(self.peak, self.now)

    def drop(self, key: str):
        self.now -= self.items.pop(key, 0)


class _BandPlanner:
    """Bands of output pixel rows whose estimated arrays fit the memory budget.

    The estimate of a band (its sample rows: the output rows and `reach` rows on either side, for the
    pixel filter) is the output images plus, scaled, its segments and the fragments held at once
    (effects.limits.row_estimates summed over the traced objects), a tenth of its fragments emitted,
    its pixel samples' fixed costs, and the temporaries of the Stroboscopic programs' (fragment,
    instant) tests (row_p: pairs per row, held like the fragments).  After each band the scale is
    1.25 times the largest ratio so far of what a band held to the estimate of what is counted in
    it (all but the strobe temporaries; starting at FIRST_SCALE), so estimates that count too much (box areas,
    segments not merged across TAO samples) give larger bands after the first, and a band that held
    more than the budget (the renderer splits it) gives smaller ones.  Unbounded budget: one band.
    max_rows caps a band's rows, max_share its estimated work (row_w per row: segments and weighted
    fragments, _work_weight; default segments and fragments) as a share of the frame's (several band
    workers: the work shared to the end)."""

    EMIT_SHARE = 0.1
    # the scale before any band was observed: the estimates counted 0.5 to 0.8 of what bands of the
    # Table 1 ball held (docs/PERFORMANCE.md), and a first band planned to fill the budget exactly
    # was traced twice (it overflowed, and was split)
    FIRST_SCALE = 1.5

    def __init__(self, row_f, row_s, row_p, samples_per_row, sample_bytes, reach, chunk, base, budget, row_out=0,
                 max_rows=None, max_share=None, row_w=None):
        self.cf = np.concatenate([[0.0], np.cumsum(row_f)])
        self.cs = np.concatenate([[0.0], np.cumsum(row_s)])
        self.cp = np.concatenate([[0.0], np.cumsum(row_p)])
        self.H = int(row_f.shape[0])
        self.per_row = float(samples_per_row) * float(sample_bytes)
        self.reach = int(reach)
        self.chunk = chunk
        self.base = int(base)
        self.budget = budget
        self.scale = self.FIRST_SCALE
        self.ratio = 0.0
        self.row_out = int(row_out)     # output bytes per row held by the band itself (on_band)
        self.max_rows = self.H if max_rows is None else max(1, int(max_rows))   # rows per band at most
        # the estimated work of a band (its rows' segments and fragments) at most, a share of all
        self.cw = self.cf + self.cs if row_w is None else np.concatenate([[0.0], np.cumsum(row_w)])
        self.max_work = None if max_share is None else float(max_share) * float(self.cw[-1])

    def _var(self, o0, o1, counted_only=False):
        """Estimated bytes (unscaled, without the base) of the bands [o0, o1) (arrays of o1)."""
        s0 = max(0, o0 - self.reach)
        s1 = np.minimum(self.H, np.asarray(o1) + self.reach)
        f = self.cf[s1] - self.cf[s0]
        s = self.cs[s1] - self.cs[s0]
        share = 1.0 if not self.chunk else np.where(s > self.chunk, float(self.chunk) / np.maximum(s, 1.0), 1.0)
        out = (s * SEGMENT_BYTES + share * f * FRAGMENT_BYTES + self.EMIT_SHARE * f * EMITTED_BYTES
               + (s1 - s0) * self.per_row)
        if not counted_only:
            out = out + share * (self.cp[s1] - self.cp[s0]) * STROBE_PAIR_BYTES
        return out

    def next(self, o0: int, budget: int | None = None) -> int:
        """The end of the band that starts at row o0 (under `budget`, default the planner's)."""
        budget = self.budget if budget is None else budget
        last = min(self.H, o0 + self.max_rows)
        if self.max_work is not None and self.max_work > 0.0:
            work = self.cw[o0 + 1:last + 1] - self.cw[o0]
            last = o0 + max(1, int(np.searchsorted(work, self.max_work, side="right")))
        if budget is None:
            return last
        o1 = np.arange(o0 + 1, last + 1)
        fits = self.base + (o1 - o0) * self.row_out + self.scale * self._var(o0, o1) <= budget
        k = last - o0 if fits.all() else int(np.argmin(fits))
        return o0 + max(k, 1)

    def observe(self, o0: int, o1: int, held: int):
        est = float(self._var(o0, o1, counted_only=True))
        if self.budget is None or est < 0.05 * max(self.budget - self.base, 1):
            return      # too small to tell
        self.ratio = max(self.ratio, (held - self.base - (o1 - o0) * self.row_out) / est)
        self.scale = min(16.0, max(0.05, 1.25 * self.ratio))


def _band(o0, o1, reach, camera, scene, traced, plans, needs, windows, prepared, attributes, frag_chunk, inst_scene,
          instant_all, world, frame, dt, textures, warnings, layer_index, layer_names, layer_holdout, settings,
          out, out_bytes, budget, clock, counts, kstats, seed_cache, should_cancel, failed, report, band_no,
          shadows=None, adapt=None, readers=None, grids=None, masks=None, min_free=TRIM_MIN_FREE):
    """Render the output pixel rows o0 <= row < o1 into `out`, from the sample rows s0..s1 (reach rows
    more on either side, for the pixel filter): trace, fragments, effects, instant render,
    compositing, depth and filter (min_free: render's trims).  Counts into `counts` and `kstats`,
    seconds into clock.  Returns
    the _Held of the band; raises _Overflow when a band of more than one row holds more than the
    budget (before anything is written)."""
    world_light = settings.world if getattr(settings, "world", None) is not None else world   # for SHADE
    H, W, spp = camera.height, camera.width, camera.samples
    s0, s1 = max(0, o0 - reach), min(H, o1 + reach)
    rows = (s0, s1)
    p0, p1 = camera.sample_range(rows)
    n_band = p1 - p0
    split = budget is not None and o1 - o0 > 1
    held = _Held(out_bytes)

    def progress(f, message):
        report((o0 + f * (o1 - o0)) / H, f"{message}, band {band_no + 1} (rows {o0}..{o1 - 1} of {H})")

    # the band's camera: its sample positions are made once (_BandCamera), for the kernel's directions
    # and the fragments
    cam_rows = _BandCamera.of(camera.in_rows(rows))
    if traced:
        # the band's rows' positions (several samples per pixel) and their whole-image sparse copy,
        # and their directions (_BandCamera.band_directions)
        held.add("band positions", n_band * ((32 if spp > 1 else 0) + 24))

    # -- trace kernel --------------------------------------------------------------------------
    t0 = _time.perf_counter()
    segs = {}               # frame of reference -> [Segments per traced object]
    for k, (i, obj, _, ref) in enumerate(traced):
        _cancelled(should_cancel)

        def obj_progress(f, *_, k=k):
            # the first trace in a process loads the kernel, or compiles it after an install (shown
            # until the next message)
            note = "" if kernels_ready() else " (loading, or after installing compiling the trace kernel: " \
                                              "up to a minute)"
            progress(0.6 * (k + float(f)) / max(len(traced), 1), f"tracing object {k + 1} of {len(traced)}{note}")

        obj_progress(0.0)
        one: dict = {}
        regions = plans.get(ref, {}).get(i)
        held.add("directions", n_band * 24)
        mask = (masks or {}).get(k)
        seg = trace_object(obj.motion, cam_rows, obj_index=i, windows=windows[ref][i],
                           regions=None if mask is not None else regions, mask=mask,
                           should_cancel=should_cancel, progress=obj_progress, stats=one, end_attributes=False,
                           prepared=prepared[k], rows=rows)
        held.drop("directions")
        held.add("segments", seg.nbytes())
        segs.setdefault(ref, []).append(seg)
        counts["n_trace_regions"] = counts.get("n_trace_regions", 0) + (1 if regions is None or mask is not None
                                                                        else len(regions))
        counts["n_masked_traces"] = counts.get("n_masked_traces", 0) + (mask is not None)
        for key, value in one.items():
            if isinstance(value, (int, float)):
                kstats[key] = kstats.get(key, 0) + value
        if split and held.now > budget:
            raise _Overflow(held.now)
    clock.add("kernel", _time.perf_counter() - t0)
    progress(0.6, "fragments and effects")

    # -- fragments and effect programs, per frame of reference and range of pixel samples -----
    parts = []            # EmittedSet per effect run
    shifted_parts = []    # per part: (m,) bool, emitted by an effect after a time shift
    if traced:
        counts.setdefault("n_segments", 0)
        counts.setdefault("n_fragments", 0)
        counts.setdefault("n_chunks", 0)
    for ref in list(segs):
        group = [t for t in traced if t[3] == ref]
        ref_segs = segs.pop(ref)
        segments = ref_segs[0] if len(ref_segs) == 1 else Segments.concat(ref_segs)
        if len(ref_segs) > 1:
            held.add("segments", segments.nbytes())
            held.drop("segments")
            held.add("segments", sum(s.nbytes() for seg_list in segs.values() for s in seg_list)
                     + segments.nbytes())
        del ref_segs
        counts["n_segments"] += len(segments)
        # of what was traced, the segments some effect can read (effects.need.needed_segments): only
        # those become fragments
        t0 = _time.perf_counter()
        kept = None
        if ref in needs and len(segments):
            from .need import needed_segments
            mask = needed_segments(needs[ref], camera, dt, rows, segments.sample, segments.t0, segments.t1,
                                   grid=(grids or {}).get(ref))
            if mask is not None:
                kept = np.flatnonzero(mask)
                del mask
                held.add("segments", kept.nbytes)
        counts["n_segments_read"] = counts.get("n_segments_read", 0) + (len(segments) if kept is None else len(kept))
        clock.add("fragments", _time.perf_counter() - t0)
        motions = [None] * len(scene.objects)
        for i, o, _, _ in group:
            motions[i] = o.motion
        spans = _lean_objects(group, len(scene.objects), frame, dt)
        counts["n_lean_objects"] = counts.get("n_lean_objects", 0) + sum(spans)
        ref_adapt, grid_needs = (adapt or {}).get(ref, (None, {}))
        grid = None
        if ref_adapt is not None:
            counts["n_adaptive_objects"] = counts.get("n_adaptive_objects", 0) + sum(a is not None for a in ref_adapt)
            grid = _grid_parts(grid_needs, camera, dt, rows)
            if grid is not None and "need grids" not in held.items:
                # (made once for every band; counted in each band that reads them)
                held.add("need grids", sum(r.nbytes for _, r in grid_needs.values()))
        t0 = _time.perf_counter()
        seg_sample = segments.sample if kept is None else segments.sample[kept]
        chunks = _sample_chunks(seg_sample, p0, p1, frag_chunk)
        counts["n_chunks"] += len(chunks)
        if len(chunks) > 1:
            # segment rows grouped by range, increasing within each: a stable sort of small range
            # numbers (radix sort for int16, O(n))
            of_sample = np.repeat(np.arange(len(chunks), dtype=np.int16 if len(chunks) < 2 ** 15 else np.int64),
                                  [b - a for a, b in chunks])
            cid = of_sample[seg_sample - p0]
            del of_sample
            order = np.argsort(cid, kind="stable")
            if kept is not None:
                order = kept[order]
            ends = np.cumsum(np.bincount(cid, minlength=len(chunks)))
            del cid
        del seg_sample
        clock.add("fragments", _time.perf_counter() - t0)
        queue = [(a, b, kept if len(chunks) == 1 else order[(ends[c - 1] if c else 0):ends[c]])
                 for c, (a, b) in enumerate(chunks)]
        if len(chunks) > 1:
            del order
        n_done = 0
        while queue:
            _cancelled(should_cancel)
            t0 = _time.perf_counter()
            a, b, sel = queue.pop(0)
            # a range of pixel samples whose fragments need more than the budget leaves is split into
            # ranges that fit by the exact count (built-in programs work per sample), while a quarter
            # of the budget at least is left; else a band of several rows is split (_Overflow: its
            # rows are planned again, traced again), and in one of one row the fragments get a
            # quarter of the budget at least.  In a band of several rows the fragments get half of
            # what is left: the effects' temporaries and what they emit take about as much again
            room = None if budget is None else budget - held.now
            max_bytes = None if budget is None else max(room, 0) // 2 if split else max(room, budget // 4)
            try:
                frags = make_fragments(segments, motions, cam_rows, dt, windows=windows[ref], rows=sel,
                                       attributes=attributes, max_bytes=max_bytes, spans=spans, adapt=ref_adapt,
                                       grid=grid, keep=(readers or {}).get(ref),
                                       by_object=GROUP_BY_OBJECT and len(group) > 1)
            except FragmentBudgetError as err:
                parts_ = None
                if frag_chunk is not None and b - a > 1 and room >= budget // 4:
                    idx = np.arange(len(segments)) if sel is None else sel
                    parts_ = _split_range(segments.sample, idx, a, b, err.nbytes, max_bytes)
                    del idx
                if parts_ is not None and len(parts_) > 1:
                    queue[:0] = parts_
                    counts["n_chunks"] += len(parts_) - 1
                    continue
                del parts_
                if split:
                    raise _Overflow(held.now + err.nbytes) from None
                names = ", ".join(f"'{o.name}'" for _, o, _, _ in group)
                raise RenderError(f"objects {names}: their effects' windows in time bins of Trace Spacing "
                                  f"{dt:g} frames make {err.n_fragments:,} fragments ({err.nbytes >> 20:,} MiB) in "
                                  f"{'one pixel sample' if b - a == 1 else 'one row of pixel samples'}, more than "
                                  f"the memory budget of {budget >> 20:,} MiB leaves; shorten the effects' windows "
                                  f"(Past/Future), raise Render Properties > Motion Effects > Trace Spacing, or "
                                  f"raise Memory Budget") from None
            del sel
            held.add("fragments", frags.nbytes())
            clock.add("fragments", _time.perf_counter() - t0)
            counts["n_fragments"] += len(frags)
            n_done += 1
            progress(0.6 + 0.25 * min(n_done / len(chunks), 1.0), "effects")
            for part, after_shift in _run_effects(frags, group, scene, camera, world_light, frame, dt, textures,
                                                  warnings, layer_index, clock, counts, seed_cache,
                                                  should_cancel, failed, shadows=shadows):
                parts.append(part)
                shifted_parts.append(np.full(len(part), after_shift))
                held.add("emitted", _emitted_bytes(part))
            held.drop("fragments")
            del frags
        held.drop("segments")
        held.add("segments", sum(s.nbytes() for seg_list in segs.values() for s in seg_list))
        del segments
    # the band's sample positions stay for the pixel filter (the same array: its jitter drawn once)
    keep_positions = bool(traced) and spp > 1 and settings.filter != "BOX"
    cam_rows.forget(keep_positions=keep_positions)
    held.drop("band positions")
    if keep_positions:
        held.add("band positions", n_band * 16)
    if failed:
        # what this band emitted for an object whose effects failed goes (the caller starts the bands
        # again when that is new): it renders instantly, as the scene gave it
        keep = [k for k, part in enumerate(parts) if int(part.obj[0]) not in failed]
        parts = [parts[k] for k in keep]
        shifted_parts = [shifted_parts[k] for k in keep]
    progress(0.85, "instant render")
    release_freed_memory(min_free)      # the fragments' and effects' temporaries, before compositing allocates

    # -- instant render of objects without effects -------------------------------------------
    _cancelled(should_cancel)
    if inst_scene is not None:
        t0 = _time.perf_counter()
        fi = inst_scene.fragments(rows, see_through={i for i, o in instant_all if has_alpha(o.material)})
        clock.add("instant", _time.perf_counter() - t0)
        held.add("instant", fi.nbytes())
        counts["n_instant_hits"] = counts.get("n_instant_hits", 0) + len(fi)
        inst_layer = layer_index.get(get_effect("INSTANT").layer, -1)
        t0 = _time.perf_counter()
        for i, obj in instant_all:
            _cancelled(should_cancel)
            sel = np.flatnonzero(fi.obj == i)
            if sel.size == 0:
                continue
            fo = fi.take(sel)
            col = shade(fo, obj.material, scene.lights, world_light, camera, textures=textures, warnings=warnings,
                        motion=obj.motion, shadows=shadows)
            alpha = coverage_alpha(fo, obj.material, textures, obj.motion, camera)
            part = EmittedSet(sample=fo.sample, depth=fo.depth,
                              coverage=np.ones(sel.size) if alpha is None else alpha, color=col,
                              layer=np.full(sel.size, inst_layer, np.int32), obj=np.full(sel.size, i, np.int32),
                              time=fo.time)
            parts.append(part)
            shifted_parts.append(np.zeros(sel.size, bool))
            held.add("emitted", _emitted_bytes(part))
        held.drop("instant")
        del fi
        clock.add("shading", _time.perf_counter() - t0)

    # -- compositing ---------------------------------------------------------------------------
    _cancelled(should_cancel)
    progress(0.9, "compositing")
    t0 = _time.perf_counter()
    # one part (one object's effects) is the set as it is: no copy of every fragment's fields
    busy = [p for p in parts if len(p)]
    emitted = busy[0] if len(busy) == 1 else EmittedSet.concat(parts)
    held.add("emitted", _emitted_bytes(emitted))
    del parts, busy
    held.drop("emitted")
    held.add("emitted", _emitted_bytes(emitted))
    emitted.sample = emitted.sample - p0          # the band's own sample numbers, from 0
    # EmittedSet.concat drops empty parts; so does this
    shifted = np.concatenate([f for f in shifted_parts if len(f)] or [np.zeros(0, bool)])
    counts["n_emitted"] = counts.get("n_emitted", 0) + len(emitted)
    try:
        comp = Compositor(emitted, n_band)
    except ValueError as err:
        raise RenderError(f"compositing: {err}") from None
    held.add("compositor", len(emitted) * 60)
    held.add("scan", n_band * 48)
    rgb, alpha, nearest = comp.composite()
    planes = [over_background(rgb, alpha, world, settings.transparent)]
    del rgb, alpha
    held.add("planes", n_band * 32)
    shift_layer = layer_index.get(get_effect("TIME_SHIFT").layer, -1)
    for li in range(len(layer_names)):
        _cancelled(should_cancel)     # one layer composite between polls
        if li == shift_layer:   # what the effects after a time shift emitted (see effects/builtin/time_shift.py)
            lr, la, _ = comp.subset_composite(shifted, holdout=layer_holdout)
        else:
            lr, la, _ = comp.layer_composite(li, holdout=layer_holdout)
        planes.append(rgba(lr, la))
        held.add("planes", n_band * 32)
    del comp, emitted, shifted
    held.drop("compositor")
    held.drop("emitted")
    held.drop("scan")
    if split and held.peak > budget:
        raise _Overflow(held.peak)
    depth = nearest.reshape(s1 - s0, W, spp)[o0 - s0:o1 - s0].min(axis=2)
    depth[~np.isfinite(depth)] = NO_DEPTH
    base = 0 if out[DEPTH.name].shape[0] == H else o0    # full-size images or the band's own rows
    out[DEPTH.name][o0 - base:o1 - base, :, 0] = depth
    del nearest, depth
    clock.add("compositing", _time.perf_counter() - t0)
    progress(0.95, "pixel filter")

    # -- pixel filter --------------------------------------------------------------------------
    # all layers in one pass (effects.filter.filter_planes: the layers holding something side by
    # side, empty ones as zeros; the filter works per channel: the same bits as one layer at a
    # time), the band's output rows from its sample rows
    _cancelled(should_cancel)
    t0 = _time.perf_counter()
    made = cam_rows.kept_positions() is None
    positions = cam_rows.sample_positions(rows=rows) if settings.filter != "BOX" else None
    if positions is not None and made:
        held.add("positions", positions.nbytes)
    held.add("planes", sum(p.nbytes for p in planes if p.any()))     # their side-by-side copy
    if positions is not None:
        held.add("positions", n_band * splat_bytes(reach))
    filtered = filter_planes(planes, camera, settings.filter, settings.filter_width, positions=positions,
                             sample_rows=rows, out_rows=(o0, o1))
    del positions, planes
    names = [COMBINED.name] + list(layer_names)
    for name, img in zip(names, filtered):
        out[name][o0 - base:o1 - base] = img
    del filtered
    clock.add("filter", _time.perf_counter() - t0)
    return held


# counts of objects, not of work: a band gives all of them (the largest over the bands is kept)
_OBJECT_COUNTS = ("n_lean_objects", "n_adaptive_objects")

# bands rendered at once (effects.bandpool) by a render of at least PARALLEL_MIN_SAMPLES pixel samples
BAND_WORKERS = 2
PARALLEL_MIN_SAMPLES = 200_000


def _band_workers(n_samples: int, traced) -> int:
    """Bands to render at once: BAND_WORKERS for a large enough frame whose effect programs are all
    built in (a scripted or node program runs one band at a time, as it always did) on a machine of
    two cores or more whose numba threading layer is threadsafe; else 1."""
    if n_samples < PARALLEL_MIN_SAMPLES or BAND_WORKERS < 2:
        return 1
    if not all(_sample_local(effects) for _, _, effects, _ in traced):
        return 1
    from ..tao._numba import thread_count
    if thread_count() < 2 or not threadsafe_numba():
        return 1
    return BAND_WORKERS


def _held_at_once(done: list, k: int, base: int) -> int:
    """Bytes held while band k ran: its peak and the peaks of the bands that ran beside it (the
    largest BAND_WORKERS - 1 of those overlapping it in time), each without the shared base (the
    whole output images).  An upper bound: their peaks need not have coincided."""
    t0, t1, p = done[k]
    beside = sorted((q - base for j, (s0, s1, q) in enumerate(done) if j != k and s0 < t1 and t0 < s1), reverse=True)
    return int(p + sum(beside[:max(BAND_WORKERS - 1, 0)]))


def _emitted_bytes(em) -> int:
    return int(sum(getattr(em, f).nbytes for f in ("sample", "depth", "coverage", "color", "layer", "obj", "time")))


class _NoCameraFrame(ValueError):
    """The object's motion cannot be expressed relative to the camera (the message says why)."""


def _by_reference(obj, effects, camera, camera_motion, warnings) -> list:
    """[(frame of reference, the object with its motion in that frame, its effects there)] for one
    object with enabled effects: one entry per frame of reference ('CAMERA', 'WORLD') its effects use
    (effects.api.relative_to), in the order they first appear.  A time modifier (Time Shift) changes
    the fragments the effects after it see, so it joins every frame of reference of an effect after
    it; one followed by none is left out.  When the camera does not move over the object's sample
    times (or camera_motion is None) both frames are the same: one entry, 'WORLD', the object as it
    is with all its effects.  The object keeps its full effect list (obj.effects: seeds and random
    streams are keyed by an entry's position in it).  A camera motion that cannot be used (singular
    or non-finite matrix, a sample time it lacks) gives a warning and the World frame for all."""
    try:
        refs = [None if get_effect(e.type_id).modifies_time else relative_to(e) for e in effects]
    except EffectParamError as err:
        raise RenderError(f"object '{obj.name}': {err}") from None
    order = list(dict.fromkeys(r for r in refs if r is not None))
    if not order:
        return []
    try:
        rel = _camera_relative(obj, camera, camera_motion) if "CAMERA" in order else None
    except _NoCameraFrame as err:
        warnings.append(f"object '{obj.name}': {err}; its effects use Motion Relative to World in this frame")
        rel = None
    if rel is None:
        return [("WORLD", obj, effects)]
    out = []
    for ref in order:
        effs = [e for n, e in enumerate(effects) if refs[n] == ref or (refs[n] is None and ref in refs[n + 1:])]
        effs = effects if len(effs) == len(effects) else effs
        out.append((ref, dataclasses.replace(obj, motion=rel) if ref == "CAMERA" else obj, effs))
    return out


def _camera_relative(obj, camera, camera_motion):
    """obj's motion seen from the moving camera, placed for the current camera: each sample p(t)
    becomes C(f) C(t)^-1 p(t) (C(t): the camera's world matrix at t, from camera_motion; C(f):
    camera_motion.reference, else camera.matrix_world), normals likewise.  None when the camera is
    the current one at every sample time (nothing to change)."""
    if camera_motion is None:
        return None
    m = obj.motion
    ct = np.asarray(camera_motion.times, dtype=np.float64).reshape(-1)
    cm = np.asarray(camera_motion.matrices, dtype=np.float64).reshape(-1, 4, 4)
    if ct.shape[0] != cm.shape[0] or ct.shape[0] == 0:
        raise _NoCameraFrame(f"the camera motion needs one (4, 4) matrix per time, got {ct.shape[0]} times "
                             f"and {cm.shape[0]} matrices")
    idx = np.clip(np.searchsorted(ct, m.times - 1e-9), 0, ct.shape[0] - 1)
    missing = np.abs(ct[idx] - m.times) > 1e-9
    if missing.any():
        raise _NoCameraFrame(f"an effect with Motion Relative to Camera needs the camera at every sample time "
                             f"of the object; the camera motion has none at frame {float(m.times[missing][0]):g}")
    c_t = cm[idx]
    ref = camera_motion.reference
    current = np.asarray(camera.matrix_world if ref is None else ref, dtype=np.float64).reshape(4, 4)
    if np.array_equal(c_t, np.broadcast_to(current, c_t.shape)):
        return None
    if not np.all(np.isfinite(c_t)):
        raise _NoCameraFrame("the camera's world matrix is not finite at some sample time (check the camera's "
                             "animation)")
    try:
        rel = camera_relative_matrices(current, c_t)
    except np.linalg.LinAlgError:
        raise _NoCameraFrame("the camera's world matrix is singular (scale 0) at some sample time (fix the "
                             "camera's scale)") from None
    pos = camera_relative_positions(rel, m.positions)
    normals = None
    if m.normals is not None:
        normals = np.stack([normals_to_world(m.normals[s], rel[s]) for s in range(rel.shape[0])])
    matrices = None if m.matrices is None else rel @ m.matrices
    try:
        return MotionData(m.name, m.faces, m.times, pos, uvs=m.uvs, normals=normals, attributes=m.attributes,
                          matrices=matrices)
    except MotionDataError as err:
        raise _NoCameraFrame(f"relative to the camera: {str(err).split(': ', 1)[-1]}") from None


def _fragment_attributes(traced) -> tuple:
    """The optional fragment attributes (tao.fragments.ATTRIBUTES, in that order) the traced objects'
    effects read: the union of each effect's EffectDecl.fragment_reads, given what SHADE reads for
    its object's material.  A ProgramInstance (a node effect with linked fields, a scripted effect)
    may read anything, so it asks for all.  One set for all objects: make_fragments takes one."""
    need = set()
    for _, obj, effects, _ in traced:
        shading = shade_reads(obj.material)
        for inst in effects:
            if getattr(inst, "program", None) is not None:
                return tuple(ATTRIBUTES)
            decl = get_effect(inst.type_id)
            params = decl.resolve(inst.params)   # an EffectParamError here is the one ctx_factory gives
            try:
                need |= decl.fragment_reads(params, shading)
            except ValueError as err:
                raise RenderError(f"object '{obj.name}', effect '{inst.name or inst.type_id}': {err}") from None
    return tuple(a for a in ATTRIBUTES if a in need)


def _lean_objects(group, n_objects: int, frame: float, dt: float) -> list:
    """Per scene index, whether the object gets lean fragments (make_fragments(spans=)): every effect
    is a built-in whose EffectDecl.spans is true, they all have the same window (so the object's
    pieces are clipped to exactly that window and a whole piece's time lies in it), and neither they
    nor SHADE read an attribute that changes along a fragment (fragment_reads empty: e.g. an
    emission-only material without texture).  Everything else keeps fragments of one time bin."""
    out = [False] * n_objects
    for i, obj, effects, _ in group:
        if not effects:
            continue
        shading = shade_reads(obj.material)
        ok = True
        wins = set()
        for inst in effects:
            if getattr(inst, "program", None) is not None:
                ok = False
                break
            decl = get_effect(inst.type_id)
            if not decl.spans or decl.modifies_time:
                ok = False
                break
            params = decl.resolve(inst.params)
            if decl.fragment_reads(params, shading):
                ok = False
                break
            lo, hi = effect_window(inst, frame, 0.0)
            wins.add((lo, hi))
        out[i] = ok and len(wins) == 1
    return out


# adaptive fragments on (effects.adapt); off: every object keeps the grid of dt (benchmarks compare)
ADAPTIVE_FRAGMENTS = True
# built-in spanning effects that read only visible fragments (Motion Blur's selection is visible,
# Instant's the nearest fragment holding its instant, which is the visible one): an adapted object
# with only these leaves its hidden parts out (a Speed Lines' grid parts keep theirs)
VISIBLE_ONLY = frozenset(("MOTION_BLUR", "INSTANT"))

# make no fragments of the parts of traces no effect of the object reads (EffectDecl.faces)
PIECE_READERS = True
# a band's fragments of several objects grouped by object (make_fragments(by_object=)): each
# object's programs read a slice of views; False: a lazy take per object (benchmarks compare)
GROUP_BY_OBJECT = True


# fragments per SHADE call at most (effects call ctx.shade with all they emit): a band's shading
# temporaries are those of this many fragments
SHADE_ROWS = 1 << 17
# an opaque object whose effects read no hidden fragment is traced without the TVEs of its closed mesh
# that face away from the eye (tao.kernel.prepare_object(cull_back=)); False traces them (tests and
# benchmarks compare the two)
CULL_BACK_FACES = True
# built-in effects that read the nearest fragment of the object holding an instant, hidden or not:
# of a closed mesh seen from outside that is one facing the eye
_NEAREST_AT_INSTANTS = ("INSTANT", "STROBOSCOPIC")


def _reads_no_hidden(obj, effects) -> bool:
    """True when nothing the renderer does with the object can show a piece of it hidden behind
    itself: an opaque material, and only built-in effects that read visible fragments (their
    EffectDecl.faces says visible_only: Motion Blur, Speed Lines without Use Hidden) or the nearest
    one at an instant (Instant, Stroboscopic).  A time modifier, a node or scripted program, a
    failing declaration: False."""
    if has_alpha(obj.material):
        return False
    any_effect = False
    for inst in effects:
        if not getattr(inst, "enabled", True):
            continue
        decl = get_effect(inst.type_id)
        if getattr(inst, "program", None) is not None or decl.modifies_time or inst.type_id not in BUILTIN_TYPE_IDS:
            return False
        any_effect = True
        if inst.type_id in _NEAREST_AT_INSTANTS:
            continue
        if decl.faces is None:
            return False
        try:
            params = decl.resolve(inst.params)
            if inst.type_id == "SPEED_LINES":
                visible_only = not bool(params["use_hidden"])
            else:
                visible_only = bool(decl.faces(params, None)[1])
        except Exception:      # noqa: BLE001 - its program meets the error and reports it
            return False
        if not visible_only:
            return False
    return any_effect


def _piece_readers(group, frame: float, dt: float, camera, seed_cache):
    """make_fragments(keep=) for one frame of reference, or None: per traced object of `group`, what
    its effects read -- for each, its window, the faces it can emit from (EffectDecl.faces; None:
    any), whether only visible fragments and the instants they hold -- so that the pieces none of
    them reads make no
    fragments.  An object with a time-changing effect or a program that is not built in reads all
    of its fragments, and so does one whose declaration fails."""
    from .api import EmitInputs
    if not PIECE_READERS:
        return None
    per = {}
    for i, obj, effects, _ in group:
        entries = []
        for inst in effects:
            if not getattr(inst, "enabled", True):
                continue
            decl = get_effect(inst.type_id)
            if getattr(inst, "program", None) is not None or decl.modifies_time or inst.type_id not in BUILTIN_TYPE_IDS:
                entries = None
                break
            lo, hi = effect_window(inst, frame, dt)
            faces, visible_only, instants = None, False, None
            if decl.faces is not None:
                try:
                    params = decl.resolve(inst.params)
                    seeds = _seeds(seed_cache, i, obj, inst, params) if "seed_mode" in params else None
                    inp = EmitInputs(current_time=float(frame), window=(lo, hi), camera=camera, dt=float(dt),
                                     motion=obj.motion, seeds=seeds)
                    got = tuple(decl.faces(params, inp))
                    faces, visible_only = got[0], bool(got[1])
                    instants = got[2] if len(got) > 2 else None
                    if faces is not None:
                        faces = np.asarray(faces, bool)
                        if faces.shape != (obj.motion.n_faces,):
                            faces = None
                    if instants is not None:
                        instants = np.unique(np.asarray(instants, np.float64).ravel())
                        if not np.all(np.isfinite(instants)):
                            instants = None
                except Exception:    # noqa: BLE001 - its program meets the error and reports it
                    faces, visible_only, instants = None, False, None
            entries.append((float(lo), float(hi), faces, visible_only, instants))
        if entries is not None:
            per[i] = entries
    if not per:
        return None

    def keep(o, face, sample, a, b, visible):
        entries = per.get(o)
        if entries is None:
            return None
        mask = np.zeros(face.shape[0], bool)
        for lo, hi, faces, visible_only, instants in entries:
            tol = 1e-9 * max(1.0, abs(lo), abs(hi))
            sel = (a <= hi + tol) & (b >= lo - tol)
            if instants is not None:
                # a piece holding one of the instants (to far more than the programs' tolerance)
                if instants.shape[0] == 0:
                    continue
                tq = 1e-9 * max(1.0, float(np.abs(instants).max()))
                j = np.minimum(np.searchsorted(instants, a - tq), instants.shape[0] - 1)
                sel &= instants[j] <= b + tq
            if faces is not None:
                sel &= faces[face]
            if visible_only:
                sel &= visible
            mask |= sel
        return mask

    return keep


def _adapt_objects(group, n_objects: int, frame: float, dt: float, camera, textures, shadows, lean, seed_cache,
                   warnings) -> tuple:
    """(per scene index a tao.fragments.Adapt or None, {scene index: the needs (effects.need) of its
    effects that keep the grid}) for the objects of one frame of reference, or (None, {}) when none
    adapts.  An object adapts (effects.adapt) when it is not lean, every enabled effect is a
    built-in without a time modifier, some span (EffectDecl.spans) and read nothing but position,
    normal and uv, and the others declare where they emit (EffectDecl.emits): their fragments there
    keep the grid.  Its fragments are cut at its effects' window edges and, when shadows are cast
    and something moves, are no longer than the occluders' time sampling (effects/shadows.py poses
    them at snapped sample times) or a bin, whichever is longer."""
    from ..tao.fragments import Adapt
    from .adapt import NORMAL_TOLERANCE, texel_uvs
    from .need import NeedGrid, object_needs
    if not ADAPTIVE_FRAGMENTS:
        return None, {}
    out = [None] * n_objects
    grid_needs = {}
    shadow_step = np.inf
    if shadows is not None and shadows.times.size > 1:
        # shadows come from occluders posed at snapped sample times: a fragment no longer than
        # their typical spacing (at least a bin) keeps its shadow's time as near as a bin's
        shadow_step = max(float(dt), float(np.median(np.diff(shadows.times))))
    for i, obj, effects, _ in group:
        if lean[i] or not effects:
            continue
        shading = shade_reads(obj.material)
        on = [inst for inst in effects if getattr(inst, "enabled", True)]
        spanning, gridded, reads, ok = [], [], set(), True
        for inst in on:
            decl = get_effect(inst.type_id)
            if getattr(inst, "program", None) is not None or decl.modifies_time:
                ok = False
                break
            if decl.spans:
                spanning.append(inst)
                reads |= decl.fragment_reads(decl.resolve(inst.params), shading)
            elif decl.emits is None:
                ok = False
                break
            else:
                gridded.append(inst)
        if not ok or not spanning or not reads <= {"position", "normal", "uv"}:
            continue
        maps = texel_uvs(obj.material, obj.motion, textures)
        if maps is False:
            continue
        if gridded:
            need = object_needs(obj.name, gridded, frame, dt, camera, obj.motion,
                                lambda inst, params, i=i, obj=obj: _seeds(seed_cache, i, obj, inst, params), warnings)
            if need is None:
                continue
            # with its NeedGrid, made once for every band (at most FINE_CELLS cells)
            grid_needs[i] = (need, NeedGrid(need, camera, dt))
        out[i] = Adapt(texel_uvs=maps if maps.shape[0] else None, angle=NORMAL_TOLERANCE if "normal" in reads else 0.0,
                       max_length=np.inf if obj.material.emission_only else shadow_step,
                       cuts=[x for inst in on for x in effect_window(inst, frame, dt)],
                       keep_hidden=not all(inst.type_id in VISIBLE_ONLY for inst in spanning))
    if not any(a is not None for a in out):
        return None, {}
    return out, grid_needs


def _grid_parts(grid_needs: dict, camera, dt: float, rows):
    """make_fragments(grid=): of object o's parts (pixel samples, ends a, b), those an effect that
    keeps the grid may read (effects.need.needed_segments of its grid needs: the same answer for a
    part whatever segment it came from, so a full trace and a need-driven one cut alike); None when
    no object has such effects."""
    if not grid_needs:
        return None
    from .need import needed_segments

    def grid(o, sample, a, b):
        need = grid_needs.get(int(o))
        if need is None or not sample.shape[0]:
            return np.zeros(sample.shape[0], bool)
        need, raster = need
        m = needed_segments(need, camera, dt, rows, sample, a, b, grid=raster)
        return np.ones(sample.shape[0], bool) if m is None else m
    return grid


def _work_weight(effects) -> float:
    """The band planner's work per fragment of an object beside one per segment: 1 + its enabled
    effects (each reads its fragments; most shade them)."""
    return 1.0 + sum(1 for inst in effects if getattr(inst, "enabled", True))


def _sample_local(effects) -> bool:
    """True when every program of the list is a built-in one: each reads and emits per pixel sample
    (visibility, fragments_at, trace groups, strongest per seed are all keyed by the sample), so
    rendering disjoint ranges of pixel samples apart gives the same emitted fragments.  Node and
    scripted programs may reduce over all fragments, so they get one range."""
    for inst in effects:
        if getattr(inst, "program", None) is not None:
            return False
        if inst.type_id not in BUILTIN_TYPE_IDS:
            return False
    return True


def _split_range(sample: np.ndarray, idx: np.ndarray, a: int, b: int, need: int, room: int) -> list:
    """The range [a, b) of pixel samples whose segments idx make fragments of `need` bytes, where
    `room` bytes are left, as queue entries (c, d, the segments of c..d-1) of ranges at least two,
    each about 0.8 room of fragments (by their share of the segments), ranges without segments
    left out; one range when its segments cannot be parted (all in one pixel sample)."""
    k = min(max(2, -(-int(need) // max(int(0.8 * room), 1))), b - a)
    s = sample[idx]
    out = []
    for c, d in _sample_chunks(s, a, b, -(-idx.shape[0] // k)):
        sel = idx[(s >= c) & (s < d)]
        if sel.shape[0]:
            out.append((c, d, sel))
    return out


def _sample_chunks(sample: np.ndarray, p0: int, p1: int, budget: int | None) -> list:
    """Ranges [a, b) of the pixel samples p0..p1-1 (a band's) holding about `budget` segments each,
    covering them all (one range when budget is None or everything fits)."""
    n = int(sample.shape[0])
    if budget is None or n <= budget:
        return [(p0, p1)]
    cum = np.cumsum(np.bincount(sample - p0, minlength=p1 - p0))
    k = -(-n // int(budget))
    cuts = np.searchsorted(cum, np.arange(1, k) * (n / k), side="left") + 1
    edges = np.unique(np.concatenate([[0], np.clip(cuts, 0, p1 - p0), [p1 - p0]])) + p0
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]


# Per-object errors of an effect run that depend on the object's data (no seeds on a zero-area mesh,
# a per-fragment parameter out of range, a scripted program's own error): the object is rendered
# without effects, with a warning, and the frame goes on.
_OBJECT_ERRORS = (SeedError, MotionDataError, EffectParamError, ScriptError)


def _shadow_scene(scene: SceneSnapshot, camera, frame: float, reuse=None, source_objects=None):
    """The scene's occluders for SHADE (effects/shadows.py), or None: shadows off, no lights, or
    nothing lit (every material emission-only).  Every object occludes, in world coordinates.
    reuse (render's): the occluders of an earlier render of the same objects list (source_objects,
    by identity), frame and camera position are used again with this render's shadow samples."""
    settings = scene.settings
    if not getattr(settings, "shadows", True) or not scene.lights or not scene.objects:
        return None
    if all(o.material.emission_only for o in scene.objects):
        return None
    samples = int(getattr(settings, "shadow_samples", 16))
    origin = tuple(float(x) for x in camera.origin)
    if reuse is not None:
        held = reuse.get("shadows")
        if held is not None and held[0] is source_objects and held[1] == (float(frame), origin):
            held[2].samples = max(1, samples)
            return held[2]
    shadows = ShadowScene([(i, o.motion) for i, o in enumerate(scene.objects)], camera.origin, frame,
                          samples=samples)
    if reuse is not None:
        reuse["shadows"] = (source_objects, (float(frame), origin), shadows)
    return shadows


def _run_effects(frags, traced, scene, camera, world, frame, dt, textures, warnings, layer_index, clock,
                 stats, seed_cache, should_cancel, failed=None, shadows=None) -> list:
    """The effect programs of every traced object on `frags` -> [(EmittedSet, after a time shift)];
    times into clock.  An object whose programs raise one of _OBJECT_ERRORS emits nothing: it is
    added to `failed` (index -> warning; the warning is appended to warnings once) and skipped in
    later calls, and the caller renders it instantly."""
    parts = []
    failed = {} if failed is None else failed
    for k, (i, obj, effects, _) in enumerate(traced):
        _cancelled(should_cancel)
        if i in failed:
            continue
        try:
            parts.extend(_object_effects(frags, traced, i, obj, effects, scene, camera, world, frame, dt,
                                         textures, warnings, layer_index, clock, stats, seed_cache,
                                         should_cancel, shadows))
        except _OBJECT_ERRORS as err:
            msg = str(err)
            if f"'{obj.name}'" not in msg:
                msg = f"object '{obj.name}': {msg}"
            failed[i] = f"{msg}; rendering it without effects at frame {frame:g}"
            warnings.append(failed[i])
    return parts


def _object_rows(frags, i: int):
    """Object i's fragments of frags: a slice (views) when they are grouped by object, as
    make_fragments(by_object=True) gives them; else a lazy take of obj == i."""
    obj = frags.obj
    lo = int(np.searchsorted(obj, i, side="left"))
    hi = int(np.searchsorted(obj, i, side="right"))
    if hi - lo == int(np.count_nonzero(obj == i)) and bool(np.all(obj[lo:hi] == i)):
        return frags.take(slice(lo, hi))
    return frags.take_lazy(obj == i)


def _object_effects(frags, traced, i, obj, effects, scene, camera, world, frame, dt, textures, warnings,
                    layer_index, clock, stats, seed_cache, should_cancel, shadows=None) -> list:
    """_run_effects for one traced object (index i)."""
    parts = []
    # one traced object (the common case) needs no copy of its fragments; several come grouped by
    # object (make_fragments(by_object=)), each object's a slice of views
    fo = frags if len(traced) == 1 else _object_rows(frags, i)
    shade_time = [0.0]

    def shade_fn(fr, obj=obj, shade_time=shade_time):
        _cancelled(should_cancel)      # one SHADE call between polls
        ts = _time.perf_counter()
        runs = _shade_runs(fr)
        if runs is None:
            out = shade(fr, obj.material, scene.lights, world, camera, textures=textures, warnings=warnings,
                        motion=obj.motion, shadows=shadows)
        else:
            # in runs of whole pixel samples: SHADE's temporaries, tens of arrays of the fragments'
            # length, stay the size of one run whatever the band's size; a pixel sample's fragments
            # stay in one call, in their order (they share a soft light's strata), so the colours
            # are the same
            out = np.empty((len(fr), 3))
            for rows in runs:
                _cancelled(should_cancel)
                out[rows] = shade(take_rows(fr, rows), obj.material, scene.lights, world, camera,
                                  textures=textures, warnings=warnings, motion=obj.motion, shadows=shadows)
        shade_time[0] += _time.perf_counter() - ts
        return out

    marks = []  # (type_id, start time, shading seconds so far) per effect context made

    def ctx_factory(inst, obj=obj, i=i, marks=marks, shade_fn=shade_fn):
        _cancelled(should_cancel)      # one effect program between polls
        marks.append((inst.type_id, _time.perf_counter(), shade_time[0]))
        decl = get_effect(inst.type_id)
        params = decl.resolve(inst.params)
        pos = _position(obj.effects, inst)
        seeds = _seeds(seed_cache, i, obj, inst, params) if "seed_mode" in params else None
        return effect_context(inst, frame, shade_fn, dt, params, seeds=seeds, camera=camera, textures=textures,
                              obj_index=i, obj_name=obj.name, position=pos,
                              extra={"object_name": obj.name, "material": obj.material})

    results = run_object_effects(fo, effects, ctx_factory)
    first_shift = next((n for n, e in enumerate(effects)
                        if getattr(e, "enabled", True) and get_effect(e.type_id).modifies_time), len(effects))
    t_end = _time.perf_counter()
    ends = [m[1] for m in marks[1:]] + [t_end]
    shade_ends = [m[2] for m in marks[1:]] + [shade_time[0]]
    for (tid, ts, sh0), te, sh1 in zip(marks, ends, shade_ends):
        clock.add(f"effect:{tid}", (te - ts) - (sh1 - sh0))
    clock.add("shading", shade_time[0])

    for inst, em in results:
        m = int(np.asarray(em.index).shape[0])
        if m == 0:
            continue
        idx = np.asarray(em.index, dtype=np.int64)
        if idx.min() < 0 or idx.max() >= len(fo):
            raise RenderError(f"object '{obj.name}', effect '{inst.name or inst.type_id}': emitted "
                              f"indices must point into its {len(fo)} fragments")
        layer = layer_index.get(get_effect(inst.type_id).layer, -1)
        coverage = np.asarray(em.coverage, dtype=np.float64)
        if has_alpha(obj.material):      # the surface's alpha scales what the effect emitted
            coverage = coverage * coverage_alpha(fo.take(idx), obj.material, textures, obj.motion, camera)
        parts.append((EmittedSet(
            sample=fo.sample[idx], depth=np.asarray(em.depth, dtype=np.float64),
            coverage=coverage,
            color=np.asarray(em.color, dtype=np.float64).reshape(m, 3),
            layer=np.full(m, layer, np.int32), obj=np.full(m, i, np.int32), time=fo.time[idx]),
            _position(effects, inst) > first_shift))
        stats[f"n_emitted:{inst.type_id}"] = stats.get(f"n_emitted:{inst.type_id}", 0) + m
    del fo, results
    return parts


def _shade_runs(fr):
    """The rows of `fr` in runs of about SHADE_ROWS fragments of whole pixel samples (slices when
    its samples are in order, else increasing index arrays: each run keeps its fragments' order), or
    None (one SHADE call) for a small one or one without take."""
    if len(fr) <= SHADE_ROWS or not hasattr(fr, "take"):
        return None
    smp = np.asarray(fr.sample)
    if smp.ndim != 1:
        return None
    ordered = not np.any(smp[1:] < smp[:-1])
    order = None if ordered else np.argsort(smp, kind="stable")
    key = smp if ordered else smp[order]
    n = key.shape[0]
    cuts = [0]
    while n - cuts[-1] > SHADE_ROWS:
        c = int(np.searchsorted(key, key[cuts[-1] + SHADE_ROWS], side="left"))
        if c <= cuts[-1]:       # one pixel sample of more than SHADE_ROWS fragments: whole
            c = int(np.searchsorted(key, key[cuts[-1] + SHADE_ROWS], side="right"))
        if c >= n:
            break
        cuts.append(c)
    cuts.append(n)
    if ordered:
        return [slice(a, b) for a, b in zip(cuts[:-1], cuts[1:])]
    return [np.sort(order[a:b]) for a, b in zip(cuts[:-1], cuts[1:])]


def _seeds(seed_cache, i, obj, inst, params):
    """The seeds of effect inst of object i, made once per render (the same for every range of pixel
    samples, and for effects.need's emit regions)."""
    key = (i, _position(obj.effects, inst))
    if key not in seed_cache:
        from .seeds import make_seed_fn
        seed_cache[key] = make_seed_fn(obj.motion, params, seed_vertices=obj.seed_vertices)
    return seed_cache[key]


# trace need-driven objects with a tile mask of their TAO intervals (effects.need.interval_mask)
# instead of the plan's regions: the same image, fewer segments (False: the regions, to compare)
TRACE_MASK = True


def _need_masks(traced, plans, needs, prepared, camera, dt) -> tuple:
    """({frame of reference: its needs' NeedGrid}, {position in traced: the object's tile mask}) for
    the objects whose plan has regions (TRACE_MASK; a moving object's, the grid usable)."""
    from .need import NeedGrid, interval_mask
    grids = {ref: NeedGrid(n, camera, dt) for ref, n in needs.items()}
    masks = {}
    if TRACE_MASK:
        for k, (i, _, _, ref) in enumerate(traced):
            if plans.get(ref, {}).get(i) is not None and ref in grids and not prepared[k].static:
                m = interval_mask(grids[ref], prepared[k].times)
                if m is not None:
                    masks[k] = m
    return grids, masks


def _need_plans(traced, windows, camera, frame, dt, seed_cache, warnings) -> tuple:
    """({object index: kernel regions (effects.need.trace_plan) or None (traced everywhere)}, the
    objects' needs together (effects.need.scene_needs))."""
    from .need import object_needs, scene_needs, trace_plan
    per_object = [None] * len(windows)
    for i, obj, effects, _ in traced:
        per_object[i] = object_needs(obj.name, effects, frame, dt, camera, obj.motion,
                                     lambda inst, params, i=i, obj=obj: _seeds(seed_cache, i, obj, inst, params),
                                     warnings)
    needs = scene_needs(per_object, windows, dt)
    return {i: trace_plan(needs, windows[i], camera, dt) for i, *_ in traced}, needs


def _position(effects, inst) -> int:
    for n, e in enumerate(effects):
        if e is inst:
            return n
    return 0

