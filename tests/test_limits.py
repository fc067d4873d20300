"""Hard limits, cost estimates, cancel polls and messages (issue 19 items 6, 7, 8), through Blender
where it is Blender behaviour: a window or spacing that would hang or exhaust memory becomes a
warning naming object, effect and parameter (the object renders without effects); Esc is polled
between every unit of work of every stage; values the UI can set are accepted."""
from __future__ import annotations

import math
import os
import sys
import time

import numpy as np
import pytest

import bpy
from blender_util import (add_camera, add_effect, add_square, addon, emission_material,  # noqa: F401
                          empty_scene, key_location, render_to_exr, scene_frame_set)

from motion_effects.effects.api import get_effect
from motion_effects.engine import depsgraph as dg
from motion_effects.engine import final, passes
from motion_effects.engine.sampling import grid_times


def _square_scene(scene, type_id="MOTION_BLUR", past=4.0, **params):
    """The unit emissive square sliding x = -2 .. 2 over frames 1 .. 11 under a top-down
    orthographic camera (0.25 units per pixel at 32x24), with one effect, at frame 6."""
    add_camera(scene, location=(0.0, 0.0, 10.0), ortho_scale=8.0)
    sq = add_square(scene)
    sq.data.materials.append(emission_material("White"))
    key_location(sq, [(1, (-2.0, 0.0, 0.0)), (11, (2.0, 0.0, 0.0))])
    entry = add_effect(sq, type_id, past=past, **params)
    scene.motion_effects.emission_only = True
    scene.render.film_transparent = True
    scene.frame_set(6)
    return sq, entry


def _render_warnings():
    # the scene reader's and the renderer's warnings, as the user is shown them (engine/final.py)
    return list(final.LAST_STATS.get("warnings", []))


# -- item 6/8: windows -------------------------------------------------------------------------------

@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_non_finite_window_warns_names_parameter_and_renders(empty_scene, value):
    """A NaN Past (stored as NaN) gave 'index 0 is out of bounds'; an inf one (Blender stores
    float32's maximum) looped for ever in grid_times.  Both: a warning naming object, effect and
    parameter, the object rendered without effects, the frame finished."""
    sq, entry = _square_scene(empty_scene)
    entry.window_past = value
    assert math.isnan(entry.window_past) or entry.window_past > 1e38
    bpy.ops.render.render()
    assert "error" not in final.LAST_STATS and "seconds" in final.LAST_STATS
    msg = [w for w in _render_warnings() if "window_past" in w]
    assert len(msg) == 1
    assert "object 'Square', effect 'Motion Blur', parameter 'Past' (window_past)" in msg[0]
    assert "without effects" in msg[0]
    assert final.LAST_STATS["objects"]["Square"] == "STATIC"


def test_window_limits_in_the_pure_renderer_and_grid_times():
    from motion_effects.effects import limits
    from motion_effects.effects.scene import EffectInstance

    with pytest.raises(limits.LimitError, match=r"effect 'Blur', parameter 'Future' \(window_future\): must be "
                                                r"at most 100000 frames"):
        limits.check_windows("Ball", [EffectInstance("MOTION_BLUR", window_future=3.4e38, name="Blur")])
    with pytest.raises(ValueError, match="finite"):
        grid_times([(float("-inf"), 0.0)], 4)
    with pytest.raises(ValueError, match="more than 100000"):
        grid_times([(0.0, 1.0e5)], 256)
    # the count estimate bounds what grid_times makes
    for w, k in [([(0.3, 7.9)], 4), ([(-2.0, 2.0), (5.05, 5.05)], 3), ([(0.0, 0.0)], 1)]:
        assert len(grid_times(w, k)) <= limits.tao_sample_count(w, k)


def test_tao_samples_over_the_limit_warn_before_sampling(empty_scene):
    """1000 frames at 256 samples per frame: 256,001 TAO samples.  Refused before any frame_set
    with a message naming the effect, its window and the setting to lower."""
    sq, entry = _square_scene(empty_scene, past=1000.0)
    empty_scene.motion_effects.tao_samples_per_frame = 256
    snap, warnings, stats = dg.read_scene(bpy.context.evaluated_depsgraph_get(), scene_frame_set(empty_scene))
    assert stats["frame_sets"] == 0
    assert len(warnings) == 1 and "object 'Square', effect 'Motion Blur'" in warnings[0]
    assert "TAO samples" in warnings[0] and "Samples per Frame" in warnings[0]
    assert snap.objects[0].effects == [] and snap.objects[0].motion.n_samples == 1


# -- item 6: estimates against the memory budget -----------------------------------------------------

def test_fragment_estimate_follows_the_real_count(empty_scene):
    """The estimate made before tracing is within a factor of two of the fragments made."""
    from motion_effects.effects import limits
    from motion_effects.effects.render import render
    from motion_effects.effects.windows import required_windows

    _square_scene(empty_scene, past=4.0)
    snap, _, _ = dg.read_scene(bpy.context.evaluated_depsgraph_get(), scene_frame_set(empty_scene))
    o = snap.objects[0]
    w = required_windows(o.effects, 6.0)
    est = limits.estimate_fragments(o.motion, snap.camera, w, snap.settings.dt)
    stats = {}
    render(snap, stats=stats)
    # emission only: lean fragments (one per visible or hidden part of a segment): the estimate of
    # fragments of one time bin is far above, the lean one (as many as segments) within a factor of 2
    lean = limits.estimate_fragments(o.motion, snap.camera, w, snap.settings.dt, lean=True)
    assert stats["n_lean_objects"] == 1 and est > 4 * stats["n_fragments"]
    assert 0.5 < lean / stats["n_fragments"] < 2.0, (lean, stats["n_fragments"])
    empty_scene.motion_effects.emission_only = False     # lit: the shading reads the normal
    snap, _, _ = dg.read_scene(bpy.context.evaluated_depsgraph_get(), scene_frame_set(empty_scene))
    stats = {}
    render(snap, stats=stats)
    # its fragments adapt (a flat square: nothing its shading reads changes along a piece), so the
    # estimate of one fragment per bin bounds them; on the grid it is within a factor of 2
    assert stats["n_lean_objects"] == 0 and stats["n_adaptive_objects"] == 1
    assert stats["n_fragments"] < est
    from motion_effects.effects import render as render_module
    try:
        render_module.ADAPTIVE_FRAGMENTS = False
        stats = {}
        render(snap, stats=stats)
    finally:
        render_module.ADAPTIVE_FRAGMENTS = True
    assert 0.5 < est / stats["n_fragments"] < 2.0


def test_trace_spacing_over_budget_warns(empty_scene):
    """Trace Spacing 1e-4 over a 10-frame window: about 1.7 M fragments at 64x48 (300 MiB) against a
    64 MiB budget: a warning naming object, effect and Trace Spacing, before tracing."""
    _square_scene(empty_scene, past=10.0)
    empty_scene.render.resolution_x, empty_scene.render.resolution_y = 64, 48
    empty_scene.motion_effects.trace_spacing = 1e-4
    empty_scene.motion_effects.memory_budget = 64
    bpy.ops.render.render()
    assert "error" not in final.LAST_STATS
    msg = [w for w in _render_warnings() if "fragments" in w]
    assert len(msg) == 1, _render_warnings()
    assert "object 'Square', effect 'Motion Blur'" in msg[0] and "Trace Spacing" in msg[0]
    assert "memory budget of 64 MiB" in msg[0]
    assert final.LAST_STATS["render"]["n_objects_traced"] == 0


def test_strobe_spacing_over_budget_warns(empty_scene):
    """Stroboscopic Spacing 0.01 over 240 frames at Trace Spacing 0.1: ~11 instants per fragment,
    ~0.5 M copies (main emitted 384,016 of them), more than a 64 MiB budget at once: rendered in
    bands of pixel rows that fit (effects/render.py).  Spacing 0.001 (~100 instants per fragment)
    does not fit in one row: a warning naming the Spacing parameter, before tracing."""
    sq, entry = _square_scene(empty_scene, "STROBOSCOPIC", past=240.0, spacing=0.01)
    empty_scene.motion_effects.memory_budget = 64
    bpy.ops.render.render()
    assert "error" not in final.LAST_STATS
    assert not [w for w in _render_warnings() if "budget" in w]
    st = final.LAST_STATS["render"]
    assert st["n_emitted:STROBOSCOPIC"] > 300_000
    assert st["bands"] > 1 and st["peak_bytes"] <= 64 << 20
    entry.stroboscopic.spacing = 0.001
    bpy.ops.render.render()
    assert "error" not in final.LAST_STATS
    msg = [w for w in _render_warnings() if "'Spacing' (spacing)" in w]
    assert len(msg) == 1, _render_warnings()
    assert "object 'Square', effect 'Stroboscopic'" in msg[0] and "in one row of pixel samples" in msg[0]
    assert "n_emitted:STROBOSCOPIC" not in final.LAST_STATS["render"]


def test_bands_written_into_blenders_result_give_the_one_band_image(empty_scene, tmp_path):
    """The engine writes each band of rows into Blender's result as it is done (engine/passes.py
    BandWriter): the strobe scene above in bands under 64 MiB, with a render border, gives the EXR
    of one band (a budget far above the frame's), every layer bit for bit."""
    _square_scene(empty_scene, "STROBOSCOPIC", past=240.0, spacing=0.01)
    r = empty_scene.render
    r.use_border, r.use_crop_to_border = True, True
    r.border_min_x, r.border_max_x, r.border_min_y, r.border_max_y = 0.1, 0.9, 0.15, 0.8
    empty_scene.motion_effects.memory_budget = 64
    banded = render_to_exr(empty_scene, tmp_path / "banded.exr")
    assert final.LAST_STATS["render"]["bands"] > 1
    empty_scene.motion_effects.memory_budget = 1 << 16
    one = render_to_exr(empty_scene, tmp_path / "one.exr")
    assert final.LAST_STATS["render"]["bands"] == 1
    assert banded.keys() == one.keys() and len(one) >= 3
    for name in one:
        assert one[name].shape[:2] == (int(0.8 * 24) - int(0.15 * 24), int(0.9 * 32) - int(0.1 * 32))
        assert np.array_equal(banded[name], one[name]), name
    assert np.abs(one["Combined"]).max() > 0


# -- item 8: messages and float32 bounds ------------------------------------------------------------

@pytest.mark.parametrize("type_id,name", [("MOTION_BLUR", "blur_length"), ("SPEED_LINES", "noise_scale")])
def test_slider_minimum_is_accepted(empty_scene, type_id, name):
    """Blender stores the 1e-6 minimum as float32 9.99999997e-07; reading it must not be refused."""
    sq, entry = _square_scene(empty_scene, type_id)
    group = getattr(entry, type_id.lower())
    setattr(group, name, 0.0)                     # clamped by Blender to its minimum
    stored = getattr(group, name)
    assert stored < 1e-6
    effects = dg.read_effects(sq)
    assert effects[0].params[name] == stored
    get_effect(type_id).param(name).validate(type_id, np.array([stored, 1.0]))   # per-fragment too
    with pytest.raises(ValueError, match=f"'{name}': must be >= 1e-06"):
        get_effect(type_id).param(name).validate(type_id, 9.9e-7)


def test_huge_seed_vertex_names_the_limit(empty_scene):
    sq, entry = _square_scene(empty_scene, "SPEED_LINES", seed_mode="VERTICES")
    entry.speed_lines.seed_vertices = "99999999999999999999"
    with pytest.raises(dg.SceneReadError, match=r"object 'Square'.*parameter 'seed_vertices': must be <= "
                                                r"2147483647, got 99999999999999999999"):
        dg.read_effects(sq)
    with pytest.raises(ValueError, match="must be <= 100000, got 10000000000000000000000"):
        get_effect("STROBOSCOPIC").param("max_copies").validate("STROBOSCOPIC", 10 ** 22)


# -- item 7: cancel is polled between every unit of work --------------------------------------------

def test_cancel_polled_between_every_unit_of_work(empty_scene, monkeypatch):
    """The should_cancel calls of a real render, in order with the work they separate: no two SHADE
    calls, layer composites, filter passes (one per band, all layers in it) or written passes run
    without a poll between them, and
    the first trace load (compile) is polled while it runs.  On main all of compositing, the filter
    and the writing of the result ran without one (2.9 s at 2000x2000)."""
    from motion_effects.effects import render as rmod
    from motion_effects.effects.composite import Compositor

    _square_scene(empty_scene, past=4.0)
    sq = empty_scene.objects["Square"]
    add_effect(sq, "STROBOSCOPIC", past=4.0, spacing=1.0)
    add_effect(sq, "SPEED_LINES", past=4.0)
    empty_scene.motion_effects.filter_type = "BLACKMAN_HARRIS"
    events = []
    t0 = time.perf_counter()

    def test_break(engine):
        events.append(("poll", time.perf_counter() - t0))
        return False

    def logged(kind, fn):
        def wrapper(*a, **k):
            events.append((kind, time.perf_counter() - t0))
            return fn(*a, **k)
        return wrapper

    monkeypatch.setattr(final, "engine_test_break", test_break)
    monkeypatch.setattr(rmod, "shade", logged("shade", rmod.shade))
    monkeypatch.setattr(rmod, "filter_planes", logged("filter", rmod.filter_planes))
    monkeypatch.setattr(Compositor, "composite", logged("composite", Compositor.composite))
    real_enabled = passes.enabled_passes

    def enabled(view_layer):
        writing = sys._getframe(1).f_code.co_name == "write"   # BandWriter.write, band by band
        for spec in real_enabled(view_layer):
            if writing:
                events.append(("write", time.perf_counter() - t0))
            yield spec

    monkeypatch.setattr(passes, "enabled_passes", enabled)
    bpy.ops.render.render()
    assert "error" not in final.LAST_STATS and "seconds" in final.LAST_STATS
    kinds = [k for k, _ in events]
    for kind in ("shade", "composite", "write"):
        assert kinds.count(kind) >= 3, (kind, kinds)
    assert kinds.count("filter") >= 1, kinds
    # between consecutive polls (and after the last one) at most one unit of each kind of work
    run = {}
    worst = {}
    for kind in kinds + ["poll"]:
        if kind == "poll":
            for k, n in run.items():
                worst[k] = max(worst.get(k, 0), n)
            run = {}
        else:
            run[kind] = run.get(kind, 0) + 1
    assert worst == {"shade": 1, "composite": 1, "filter": 1, "write": 1}, worst
    times = [t for k, t in events if k == "poll"]
    print("polls", len(times), "longest gap between polls (s):", max(np.diff(times)) if len(times) > 1 else None)


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


@pytest.mark.skipif(not os.path.exists("/proc/self/statm"), reason="needs Linux's /proc to read the resident size")
def test_release_freed_memory_gives_a_freed_heap_back():
    """glibc keeps freed heap blocks mapped: 160 MiB of 1 MiB arrays freed behind a live one stay
    resident until release_freed_memory (malloc_trim) hands them back."""
    from motion_effects.effects.limits import release_freed_memory
    big = np.ones(16 << 17)          # 16 MiB from mmap: freeing it raises glibc's mmap threshold to that
    del big
    blocks = [np.ones(1 << 17) for _ in range(160)]     # 1 MiB each, now from the heap
    pin = np.ones(1 << 17)                               # keeps the heap's top in use
    before = _rss_bytes()
    del blocks
    held = _rss_bytes()
    assert before - held < 40 << 20            # freed, but still resident
    assert release_freed_memory() is True
    after = _rss_bytes()
    assert held - after >= 120 << 20, (before >> 20, held >> 20, after >> 20)
    del pin


@pytest.mark.skipif(not os.path.exists("/proc/self/statm"), reason="needs Linux's /proc to read the resident size")
def test_release_freed_memory_skips_a_heap_with_little_free():
    """Below min_free free bytes in the heaps nothing is trimmed (and the freed blocks stay resident);
    at or above it the trim runs."""
    from motion_effects.effects.limits import heap_free_bytes, release_freed_memory
    free = heap_free_bytes()
    if free is None:
        pytest.skip("the C library cannot report its free heap bytes (glibc < 2.33 or not glibc)")
    big = np.ones(16 << 17)
    del big
    blocks = [np.ones(1 << 17) for _ in range(64)]      # 64 MiB from the heap
    pin = np.ones(1 << 17)
    del blocks
    free = heap_free_bytes()
    assert free >= 60 << 20
    held = _rss_bytes()
    assert release_freed_memory(min_free=free + (1 << 30)) is False
    assert held - _rss_bytes() < 16 << 20            # still resident
    assert release_freed_memory(min_free=free) is True
    assert held - _rss_bytes() >= 48 << 20
    del pin
