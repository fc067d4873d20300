"""The one pure render entry point (DESIGN.md §1): SceneSnapshot -> layers.

Pipeline, per frame:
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

import dataclasses
import time as _time
import zlib

import numpy as np

from ..tao.fragments import ATTRIBUTES, FragmentBudgetError, make_fragments
from ..tao.kernel import TraceCancelled, kernels_ready, trace_object
from ..tao.motion import (MotionData, MotionDataError, camera_relative_matrices, camera_relative_positions,
                          normals_to_world)
from ..tao.soa import Segments
from .api import EffectContext, EffectParamError, get_effect, relative_to
from .builtin import run_object_effects, shade_reads
from .composite import Compositor, EmittedSet, over_background, rgba
from .filter import pixel_filter
from .instant import instant_fragments
from .limits import LimitError, check_object, check_windows
from .passes import COMBINED, DEPTH, list_passes
from .scripted import ScriptError
from .scene import SceneSnapshot
from .seeds import SeedError
from .shade import shade
from .textures import TextureCache
from .windows import effect_window, required_windows


NO_DEPTH = 1.0e10   # Blender's depth for pixels where nothing was hit

# Segments per range of pixel samples whose fragments are made and run through the effects at once:
# bounds the fragments (~180 bytes each, about 1.2 per segment) and the programs' temporaries to a
# few hundred MB instead of all of a frame's at once (15.8 M fragments, 2.8 GB, on the bench ball).
CHUNK_SEGMENTS = 1_000_000


class RenderError(ValueError):
    """A scene that cannot be rendered; the message names the object or setting and the fix."""


class _Clock:
    """Accumulates seconds per stage into a stats dict."""

    def __init__(self, stats: dict):
        self.stats = stats

    def add(self, key: str, seconds: float):
        self.stats[key] = self.stats.get(key, 0.0) + seconds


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


def _rng_seed(obj_name: str, k: int, type_id: str) -> int:
    return zlib.crc32(f"{obj_name}\0{k}\0{type_id}".encode())


def render(scene: SceneSnapshot, progress=None, should_cancel=None, stats: dict | None = None,
           layer_holdout: bool | None = None, dtype=np.float32, chunk_segments: int | None = None,
           need_driven: bool = True) -> dict:
    """Render one frame of `scene` into {pass name: float32 (H, W, C)} for every pass in list_passes().

    progress(fraction, message) is called with the overall fraction done and the stage; should_cancel() is polled between
    stages and inside the kernel (TraceCancelled is raised).  stats, when given, receives seconds
    per stage ('kernel', 'fragments', 'effect:<TYPE>' without its shading, 'shading', 'instant',
    'compositing', 'filter', 'total'), counts ('n_objects_traced', 'n_objects_instant',
    'n_traces' (one per object and frame of reference), 'n_segments', 'n_fragments',
    'n_emitted:<TYPE>', 'n_instant_hits', 'n_emitted'), the kernel's
    own 'kernel_stats', 'fragment_attributes' (the optional fragment attributes computed: what the
    traced objects' effects and their SHADE read, _fragment_attributes) and 'warnings' (a list of
    sentences).  layer_holdout: effect layers held out
    by the rest (default: settings.layer_holdout when present, else False).  dtype: of the returned
    arrays (float32 for Blender; float64 keeps the full precision of compositing for tests).
    chunk_segments: segments per range of pixel samples rendered at once (default CHUNK_SEGMENTS);
    with only built-in effect programs the result does not depend on it (compositing is order
    independent), it bounds memory; stats['n_chunks'] is the number of ranges.
    need_driven: trace each object only where some effect can emit (effects.need; the same image);
    False traces every object everywhere over its windows.  stats['n_trace_regions'] counts the
    kernel regions (one per object traced everywhere)."""
    t_start = _time.perf_counter()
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
    n_samples = camera.n_pixel_samples
    report = progress if progress is not None else (lambda f, message='': None)
    textures = TextureCache()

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

    # -- trace kernel --------------------------------------------------------------------------
    seed_cache: dict = {}   # speed-line seeds per (object, effect): made once, for the need plan and the programs
    segs = {}               # frame of reference -> [Segments per traced object]
    kstats: dict = {}       # summed over objects (trace_object overwrites the dict it is given)
    t0 = _time.perf_counter()
    plans = {}              # frame of reference -> {object index: kernel regions or None}
    if need_driven:
        for ref in windows:
            plans[ref] = _need_plans([t for t in traced if t[3] == ref], windows[ref], camera, frame, dt,
                                     seed_cache, warnings)
    stats["n_trace_regions"] = 0
    for k, (i, obj, _, ref) in enumerate(traced):
        _cancelled(should_cancel)

        def obj_progress(f, *_, k=k):
            # the first trace in a process loads the kernel, or compiles it after an install (shown
            # until the next message)
            note = "" if kernels_ready() else " (loading, or after installing compiling the trace kernel: " \
                                              "up to a minute)"
            report(0.7 * (k + float(f)) / max(len(traced), 1), f"tracing object {k + 1} of {len(traced)}{note}")

        obj_progress(0.0)
        one: dict = {}
        regions = plans.get(ref, {}).get(i)
        segs.setdefault(ref, []).append(trace_object(obj.motion, camera, obj_index=i, windows=windows[ref][i],
                                                     regions=regions, should_cancel=should_cancel,
                                                     progress=obj_progress, stats=one, end_attributes=False))
        stats["n_trace_regions"] += 1 if regions is None else len(regions)
        for key, value in one.items():
            if isinstance(value, (int, float)):
                kstats[key] = kstats.get(key, 0) + value
    clock.add("kernel", _time.perf_counter() - t0)
    stats["kernel_stats"] = kstats
    report(0.7, "fragments")

    # -- fragments and effect programs, per frame of reference and range of pixel samples -----
    _cancelled(should_cancel)
    parts = []            # EmittedSet per effect run
    shifted_parts = []    # per part: (m,) bool, emitted by an effect after a time shift
    if traced:
        stats["n_segments"] = 0
        stats["n_fragments"] = 0
        stats["n_chunks"] = 0
        attributes = _fragment_attributes(traced)
        stats["fragment_attributes"] = attributes
        budget = chunk_segments if chunk_segments is not None else CHUNK_SEGMENTS
        if not all(_sample_local(effects) for _, _, effects, _ in traced):
            budget = None
    failed: dict = {}     # scene index of a traced object whose effects failed -> the warning given
    for ref in list(segs):
        group = [t for t in traced if t[3] == ref]
        ref_segs = segs.pop(ref)
        segments = ref_segs[0] if len(ref_segs) == 1 else Segments.concat(ref_segs)
        del ref_segs
        stats["n_segments"] += len(segments)
        motions = [None] * len(scene.objects)
        for i, o, _, _ in group:
            motions[i] = o.motion
        spans = _lean_objects(group, len(scene.objects), frame, dt)
        stats["n_lean_objects"] = stats.get("n_lean_objects", 0) + sum(spans)
        t0 = _time.perf_counter()
        chunks = _sample_chunks(segments.sample, n_samples, budget)
        stats["n_chunks"] += len(chunks)
        if len(chunks) > 1:
            # segment rows grouped by range, increasing within each: a stable sort of small range
            # numbers (radix sort for int16, O(n))
            of_sample = np.repeat(np.arange(len(chunks), dtype=np.int16 if len(chunks) < 2 ** 15 else np.int64),
                                  [b - a for a, b in chunks])
            cid = of_sample[segments.sample]
            del of_sample
            order = np.argsort(cid, kind="stable")
            ends = np.cumsum(np.bincount(cid, minlength=len(chunks)))
            del cid
        clock.add("fragments", _time.perf_counter() - t0)
        for c in range(len(chunks)):
            _cancelled(should_cancel)
            t0 = _time.perf_counter()
            rows = None if len(chunks) == 1 else order[(ends[c - 1] if c else 0):ends[c]]
            try:
                frags = make_fragments(segments, motions, camera, dt, windows=windows[ref], rows=rows,
                                       attributes=attributes, max_bytes=settings.memory_budget, spans=spans)
            except FragmentBudgetError as err:
                names = ", ".join(f"'{o.name}'" for _, o, _, _ in group)
                raise RenderError(f"objects {names}: their effects' windows in time bins of Trace Spacing "
                                  f"{dt:g} frames make {err.n_fragments:,} fragments ({err.nbytes >> 20:,} MiB), "
                                  f"more than the memory budget of {settings.memory_budget >> 20:,} MiB; "
                                  f"shorten the effects' windows (Past/Future), raise Render Properties > "
                                  f"Motion Effects > Trace Spacing, or raise Memory Budget") from None
            del rows
            clock.add("fragments", _time.perf_counter() - t0)
            stats["n_fragments"] += len(frags)
            report(0.7 + 0.15 * c / len(chunks), "effects")
            for part, after_shift in _run_effects(frags, group, scene, camera, world, frame, dt, textures,
                                                  warnings, layer_index, clock, stats, seed_cache,
                                                  should_cancel, failed):
                parts.append(part)
                shifted_parts.append(np.full(len(part), after_shift))
            del frags
        del segments
        if len(chunks) > 1:
            del order
    if failed:
        # what an earlier range of pixel samples (or frame of reference) emitted for them goes too:
        # they render instantly, as the scene gave them
        keep = [k for k, part in enumerate(parts) if int(part.obj[0]) not in failed]
        parts = [parts[k] for k in keep]
        shifted_parts = [shifted_parts[k] for k in keep]
        instant.extend((i, scene.objects[i]) for i in sorted(failed))
        instant.sort(key=lambda io: io[0])
        stats["n_objects_traced"] -= len(failed)
        stats["n_objects_instant"] += len(failed)
    report(0.85, "instant render")

    # -- instant render of objects without effects -------------------------------------------
    _cancelled(should_cancel)
    if instant:
        t0 = _time.perf_counter()
        fi = instant_fragments([(i, o.motion) for i, o in instant], camera, frame)
        clock.add("instant", _time.perf_counter() - t0)
        stats["n_instant_hits"] = len(fi)
        inst_layer = layer_index.get(get_effect("INSTANT").layer, -1)
        t0 = _time.perf_counter()
        for i, obj in instant:
            _cancelled(should_cancel)
            sel = np.flatnonzero(fi.obj == i)
            if sel.size == 0:
                continue
            fo = fi.take(sel)
            col = shade(fo, obj.material, scene.lights, world, camera, textures=textures, warnings=warnings,
                        motion=obj.motion)
            parts.append(EmittedSet(sample=fo.sample, depth=fo.depth, coverage=np.ones(sel.size), color=col,
                                    layer=np.full(sel.size, inst_layer, np.int32),
                                    obj=np.full(sel.size, i, np.int32), time=fo.time))
            shifted_parts.append(np.zeros(sel.size, bool))
        clock.add("shading", _time.perf_counter() - t0)

    # -- compositing ---------------------------------------------------------------------------
    _cancelled(should_cancel)
    t0 = _time.perf_counter()
    emitted = EmittedSet.concat(parts)
    # EmittedSet.concat drops empty parts; so does this
    shifted = np.concatenate([f for f, e in zip(shifted_parts, parts) if len(e)] or [np.zeros(0, bool)])
    stats["n_emitted"] = len(emitted)
    try:
        comp = Compositor(emitted, n_samples)
    except ValueError as err:
        raise RenderError(f"compositing: {err}") from None
    rgb, alpha, nearest = comp.composite()
    planes = [over_background(rgb, alpha, world, settings.transparent)]
    shift_layer = layer_index.get(get_effect("TIME_SHIFT").layer, -1)
    for li in range(len(layer_names)):
        _cancelled(should_cancel)     # one layer composite between polls
        if li == shift_layer:   # what the effects after a time shift emitted (see effects/builtin.py)
            lr, la, _ = comp.subset_composite(shifted, holdout=layer_holdout)
        else:
            lr, la, _ = comp.layer_composite(li, holdout=layer_holdout)
        planes.append(rgba(lr, la))
    h, w, s = camera.height, camera.width, camera.samples
    depth = nearest.reshape(h, w, s).min(axis=2)
    depth[~np.isfinite(depth)] = NO_DEPTH
    clock.add("compositing", _time.perf_counter() - t0)
    report(0.95, "pixel filter")

    # -- pixel filter --------------------------------------------------------------------------
    # one layer at a time, polling cancel between them (the filter works per channel: the same bits
    # as filtering all layers at once)
    t0 = _time.perf_counter()
    positions = camera.sample_positions() if settings.filter != "BOX" else None
    filtered = []
    for plane in planes:
        _cancelled(should_cancel)
        filtered.append(pixel_filter(plane, camera, settings.filter, settings.filter_width, positions=positions))
    del positions
    clock.add("filter", _time.perf_counter() - t0)

    out = {COMBINED.name: filtered[0].astype(dtype), DEPTH.name: depth[:, :, None].astype(dtype)}
    for li, name in enumerate(layer_names):
        out[name] = filtered[li + 1].astype(dtype)
    clock.add("total", _time.perf_counter() - t_start)
    report(1.0, "done")
    return out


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
    camera.matrix_world), normals likewise.  None when the camera is the current one at every sample
    time (nothing to change)."""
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
    current = np.asarray(camera.matrix_world, dtype=np.float64).reshape(4, 4)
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
    from .windows import effect_window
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


def _sample_local(effects) -> bool:
    """True when every program of the list is a built-in one: each reads and emits per pixel sample
    (visibility, fragments_at, trace groups, strongest per seed are all keyed by the sample), so
    rendering disjoint ranges of pixel samples apart gives the same emitted fragments.  Node and
    scripted programs may reduce over all fragments, so they get one range."""
    for inst in effects:
        if getattr(inst, "program", None) is not None:
            return False
        if getattr(get_effect(inst.type_id).program, "__module__", None) != run_object_effects.__module__:
            return False
    return True


def _sample_chunks(sample: np.ndarray, n_samples: int, budget: int | None) -> list:
    """Ranges [s0, s1) of pixel samples holding about `budget` segments each, covering all samples
    (one range when budget is None or everything fits)."""
    n = int(sample.shape[0])
    if budget is None or n <= budget:
        return [(0, n_samples)]
    if budget < 1:
        raise RenderError(f"render: chunk_segments must be >= 1, got {budget}")
    cum = np.cumsum(np.bincount(sample, minlength=n_samples))
    k = -(-n // int(budget))
    cuts = np.searchsorted(cum, np.arange(1, k) * (n / k), side="left") + 1
    edges = np.unique(np.concatenate([[0], np.clip(cuts, 0, n_samples), [n_samples]]))
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]


# Per-object errors of an effect run that depend on the object's data (no seeds on a zero-area mesh,
# a per-fragment parameter out of range, a scripted program's own error): the object is rendered
# without effects, with a warning, and the frame goes on.
_OBJECT_ERRORS = (SeedError, MotionDataError, EffectParamError, ScriptError)


def _run_effects(frags, traced, scene, camera, world, frame, dt, textures, warnings, layer_index, clock,
                 stats, seed_cache, should_cancel, failed=None) -> list:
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
                                         should_cancel))
        except _OBJECT_ERRORS as err:
            msg = str(err)
            if f"'{obj.name}'" not in msg:
                msg = f"object '{obj.name}': {msg}"
            failed[i] = f"{msg}; rendering it without effects at frame {frame:g}"
            warnings.append(failed[i])
    return parts


def _object_effects(frags, traced, i, obj, effects, scene, camera, world, frame, dt, textures, warnings,
                    layer_index, clock, stats, seed_cache, should_cancel) -> list:
    """_run_effects for one traced object (index i)."""
    parts = []
    # one traced object (the common case) needs no copy of its fragments
    fo = frags if len(traced) == 1 else frags.take(frags.obj == i)
    shade_time = [0.0]

    def shade_fn(fr, obj=obj, shade_time=shade_time):
        _cancelled(should_cancel)      # one SHADE call between polls
        ts = _time.perf_counter()
        out = shade(fr, obj.material, scene.lights, world, camera, textures=textures, warnings=warnings,
                    motion=obj.motion)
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
        return EffectContext(current_time=frame, window=effect_window(inst, frame, dt), params=params,
                             shade=shade_fn, camera=camera, seeds=seeds, textures=textures, dt=dt,
                             obj_index=i, rng_seed=_rng_seed(obj.name, pos, inst.type_id),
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
        parts.append((EmittedSet(
            sample=fo.sample[idx], depth=np.asarray(em.depth, dtype=np.float64),
            coverage=np.asarray(em.coverage, dtype=np.float64),
            color=np.asarray(em.color, dtype=np.float64).reshape(m, 3),
            layer=np.full(m, layer, np.int32), obj=np.full(m, i, np.int32), time=fo.time[idx]),
            _position(effects, inst) > first_shift))
        stats[f"n_emitted:{inst.type_id}"] = stats.get(f"n_emitted:{inst.type_id}", 0) + m
    del fo, results
    return parts


def _seeds(seed_cache, i, obj, inst, params):
    """The seeds of effect inst of object i, made once per render (the same for every range of pixel
    samples, and for effects.need's emit regions)."""
    key = (i, _position(obj.effects, inst))
    if key not in seed_cache:
        from .seeds import make_seed_fn
        seed_cache[key] = make_seed_fn(obj.motion, params, seed_vertices=obj.seed_vertices)
    return seed_cache[key]


def _need_plans(traced, windows, camera, frame, dt, seed_cache, warnings) -> dict:
    """{object index: kernel regions (effects.need.trace_plan) or None (traced everywhere)}."""
    from .need import object_needs, scene_needs, trace_plan
    per_object = [None] * len(windows)
    for i, obj, effects, _ in traced:
        per_object[i] = object_needs(obj.name, effects, frame, dt, camera, obj.motion,
                                     lambda inst, params, i=i, obj=obj: _seeds(seed_cache, i, obj, inst, params),
                                     warnings)
    needs = scene_needs(per_object, windows, dt)
    return {i: trace_plan(needs, windows[i], camera, dt) for i, *_ in traced}


def _position(effects, inst) -> int:
    for n, e in enumerate(effects):
        if e is inst:
            return n
    return 0

