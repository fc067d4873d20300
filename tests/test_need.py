"""Need-driven tracing (effects/need.py): objects are traced only where some effect can emit, and the
image is the one a full trace gives."""
import math

import numpy as np
import pytest

from motion_effects.effects import need as need_module
from motion_effects.effects.builtin import SPEED_LINES
from motion_effects.effects.need import pad_to_bins, tile_windows, trace_plan
from motion_effects.effects.render import render
from motion_effects.effects.seeds import make_seed_fn
from motion_effects.effects.scene import (EffectInstance, Light, Material, ObjectSnapshot, RenderSettings,
                                          SceneSnapshot)
from motion_effects.bench import scenes
from motion_effects.tao.camera import Camera, look_at, perspective_frame
from motion_effects.tao.kernel import trace_object
from motion_effects.tao.motion import MotionData


def _uv_sphere(segments=16, rings=10):
    verts, faces, _ = scenes.uv_sphere(1.0, segments, rings)
    return verts, faces


def _rolling_ball(name="ball", x0=-6.0, x1=6.0, y=0.0, z=0.0, frames=(1.0, 48.0), turns=2.0, per_frame=2):
    """The issue's ball: rolling along x from x0 to x1 over the frames (turns about the y axis),
    sampled per_frame times per frame."""
    verts, faces = _uv_sphere()
    times = np.linspace(frames[0], frames[1], int((frames[1] - frames[0]) * per_frame) + 1)
    pos = []
    for t in times:
        f = (t - frames[0]) / (frames[1] - frames[0])
        ang = -2.0 * math.pi * turns * f
        c, s = math.cos(ang), math.sin(ang)
        rot = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
        pos.append(verts @ rot.T + [x0 + (x1 - x0) * f, y, z])
    return MotionData(name, faces, times, np.array(pos))


LIT = Material(base_color=(0.7, 0.5, 0.3))


def _scene(objects, width=96, height=54, frame=30.0, dt=0.25, spp=1, eye=(0.0, -16.0, 0.0)):
    cam = Camera(look_at(eye, (0.0, 0.0, 0.0), up=(0, 0, 1)), width, height, perspective_frame(width, height),
                 samples=spp)
    lights = [Light("SUN", direction=(0.3, 0.6, -1.0), energy=3.0)]
    return SceneSnapshot(cam, objects, lights=lights,
                         settings=RenderSettings(frame=frame, dt=dt, world_color=(0.05, 0.05, 0.08)))


def _lines(past=20.0, **params):
    p = {"width": 0.06, "length": 20.0, "seed_count": 12}
    p.update(params)
    return EffectInstance("SPEED_LINES", window_past=past, params=p)


def _both(scene):
    full_stats, need_stats = {}, {}
    full = render(scene, stats=full_stats, dtype=np.float64, need_driven=False)
    got = render(scene, stats=need_stats, dtype=np.float64)
    return full, got, full_stats, need_stats


def _assert_same(full, got, tol=1e-6):
    for name in full:
        d = np.abs(full[name].astype(np.float64) - got[name].astype(np.float64))
        if name == "Depth":
            assert np.array_equal(full[name], got[name]), name
        else:
            assert d.max() <= tol, (name, d.max())


def test_speed_lines_and_short_blur_trace_less_and_give_the_same_image():
    # the ball at 192 x 108: lines over 20 frames, blur over 2
    ball = ObjectSnapshot("ball", _rolling_ball(), material=LIT,
                          effects=[_lines(width=0.03, seed_count=2), EffectInstance("MOTION_BLUR", window_past=2.0)])
    full, got, fs, ns = _both(_scene([ball], width=192, height=108))
    _assert_same(full, got)
    assert fs["n_emitted:SPEED_LINES"] > 30 and ns["n_emitted:SPEED_LINES"] == fs["n_emitted:SPEED_LINES"]
    assert ns["n_emitted"] == fs["n_emitted"]
    # traced once with a tile mask of its needed TAO intervals (effects.need.interval_mask)
    assert ns["n_masked_traces"] == 1 and fs["n_trace_regions"] == 1 and fs.get("n_masked_traces", 0) == 0
    assert ns["n_segments"] < 0.5 * fs["n_segments"], (ns["n_segments"], fs["n_segments"])
    assert ns["kernel_stats"]["tests"] < 0.5 * fs["kernel_stats"]["tests"]
    # of what was traced, fragments are made only for the segments some effect can read
    # (effects.need.needed_segments: the needs on a grid of 4-pixel tiles and single bins)
    assert fs["n_segments_read"] == fs["n_segments"] and ns["n_segments_read"] < ns["n_segments"]


def test_a_speed_line_hidden_by_its_own_object_stays_hidden():
    # the ball rolls toward the camera's side at an angle, so the lines of seeds on its far side run
    # behind the ball's own later positions: a full render hides part of them (visibility), and the
    # need-driven one must trace the ball there too
    ball = ObjectSnapshot("ball", _rolling_ball(x0=-6.0, x1=6.0, y=6.0, z=0.0), material=LIT,
                          effects=[_lines(width=0.05, seed_count=6, use_hidden=False)])
    scene = _scene([ball], eye=(8.0, -16.0, 2.0), width=192, height=108)
    full, got, fs, ns = _both(scene)
    _assert_same(full, got)
    hidden = dict(ball.effects[0].params, use_hidden=True)
    ball_h = ObjectSnapshot("ball", ball.motion, material=LIT, effects=[_lines(**hidden)])
    with_hidden = render(_scene([ball_h], eye=(8.0, -16.0, 2.0), width=192, height=108), dtype=np.float64)
    # the scene does hide some line: drawing hidden parts too changes the layer
    assert np.abs(with_hidden["SpeedLines"] - full["SpeedLines"]).max() > 1e-3
    assert ns["n_segments"] < fs["n_segments"]


def test_strobe_traces_only_its_instants_and_gives_the_same_image():
    ball = ObjectSnapshot("ball", _rolling_ball(), material=LIT,
                          effects=[EffectInstance("STROBOSCOPIC", window_past=20.0, params={"spacing": 4.0}),
                                   EffectInstance("MOTION_BLUR", window_past=1.0)])
    full, got, fs, ns = _both(_scene([ball]))
    _assert_same(full, got)
    assert ns["n_emitted:STROBOSCOPIC"] == fs["n_emitted:STROBOSCOPIC"] > 0
    assert ns["n_segments"] < 0.5 * fs["n_segments"]


def test_blur_and_time_shift_scenes_are_traced_as_before():
    blur = ObjectSnapshot("ball", _rolling_ball(), material=LIT,
                          effects=[EffectInstance("MOTION_BLUR", window_past=3.0, params={"reference": "TRACE_END"})])
    shift = ObjectSnapshot("ball2", _rolling_ball(z=2.5), material=LIT,
                           effects=[EffectInstance("TIME_SHIFT", params={"magnitude": -2.0, "max_shift": 4.0}),
                                    _lines(past=10.0, length=8.0)])
    full, got, fs, ns = _both(_scene([blur, shift]))
    _assert_same(full, got)
    assert ns["n_segments"] == fs["n_segments"] and ns["n_trace_regions"] == 2


def test_a_long_speed_line_window_on_one_object_keeps_another_objects_blur_occluded():
    # a second ball, blurred over 20 frames, passes behind the first one's path: where the first
    # ball was during that time (outside its own lines) it must still be traced, or the second
    # ball's blur would show through it
    front = ObjectSnapshot("front", _rolling_ball(x0=-6.0, x1=6.0, y=-2.0), material=LIT,
                           effects=[_lines(), EffectInstance("MOTION_BLUR", window_past=1.0)])
    back = ObjectSnapshot("back", _rolling_ball(x0=6.0, x1=-6.0, y=3.0), material=Material(base_color=(0.2, 0.3, 0.9)),
                          effects=[EffectInstance("MOTION_BLUR", window_past=20.0)])
    full, got, fs, ns = _both(_scene([front, back]))
    _assert_same(full, got)


def test_scripted_effect_without_a_declaration_gets_full_tracing(monkeypatch):
    from motion_effects.effects import api
    from motion_effects.effects.builtin import instant_program
    decl = api.EffectDecl("NEED_TEST", "Need test", "", (), instant_program, "Instant")
    api.register_effect(decl)
    try:
        ball = ObjectSnapshot("ball", _rolling_ball(), material=LIT, effects=[_lines(), EffectInstance("NEED_TEST")])
        stats = {}
        render(_scene([ball]), stats=stats, dtype=np.float64)
        assert stats["n_trace_regions"] == 1
    finally:
        api.unregister_effect("NEED_TEST")


def test_a_failing_declaration_falls_back_to_full_tracing_with_a_warning(monkeypatch):
    import dataclasses
    from motion_effects.effects import api

    def broken(params, inp):
        return [(0.0, float("nan"), None)]

    monkeypatch.setitem(api._REGISTRY, "SPEED_LINES", dataclasses.replace(SPEED_LINES, emits=broken))
    ball = ObjectSnapshot("ball", _rolling_ball(), material=LIT, effects=[_lines()])
    stats = {}
    render(_scene([ball]), stats=stats, dtype=np.float64)
    assert stats["n_trace_regions"] == 1
    assert any("object 'ball', effect 'SPEED_LINES'" in w and "traced everywhere" in w for w in stats["warnings"])


def _spy_emitted():
    """(list receiving each _run_effects result, the spying replacement)."""
    from motion_effects.effects import render as render_module
    seen = []
    orig = render_module._run_effects

    def spy(frags, *args, **kwargs):
        parts = orig(frags, *args, **kwargs)
        seen.append(parts)
        return parts

    return seen, spy


def test_every_speed_line_fragment_of_a_full_render_lies_in_its_declared_region(monkeypatch):
    from motion_effects.effects import render as render_module
    scene = _scene([ObjectSnapshot("ball", _rolling_ball(), material=LIT, effects=[_lines(width=0.1)])], dt=0.5)
    seen, spy = _spy_emitted()
    monkeypatch.setattr(render_module, "_run_effects", spy)
    render(scene, dtype=np.float64, need_driven=False)
    cam = scene.camera
    obj = scene.objects[0]
    needs = need_module.object_needs("ball", obj.effects, 30.0, 0.5, cam, obj.motion,
                                     lambda inst, params: make_seed_fn(obj.motion, params))
    assert needs and all(r is not None for _, _, r in needs)
    assert _emitted_inside(seen, needs, cam) > 50


@pytest.mark.parametrize("effect", [
    EffectInstance("MOTION_BLUR", window_past=6.0),
    EffectInstance("INSTANT"),
    EffectInstance("STROBOSCOPIC", window_past=12.0, params={"spacing": 3.0}),
])
def test_every_fragment_of_a_full_render_lies_in_its_own_footprint(monkeypatch, effect):
    """Instant, Motion Blur and Stroboscopic emit their own object's fragments: each at a pixel
    sample and time inside the rectangle its TAO interval declares (footprint_needs)."""
    from motion_effects.effects import render as render_module
    scene = _scene([ObjectSnapshot("ball", _rolling_ball(), material=LIT, effects=[effect])], dt=0.5)
    seen, spy = _spy_emitted()
    monkeypatch.setattr(render_module, "_run_effects", spy)
    render(scene, dtype=np.float64, need_driven=False)
    cam = scene.camera
    obj = scene.objects[0]
    needs = need_module.object_needs("ball", obj.effects, 30.0, 0.5, cam, obj.motion)
    assert needs and all(r is not None for _, _, r in needs)
    # a rectangle per TAO interval, far smaller than the image (the ball is 2 of 12 units wide)
    assert max(int((r[:, 2] - r[:, 0]).max()) for _, _, r in needs) < cam.width // 3
    assert _emitted_inside(seen, needs, cam) > 50


def test_footprint_needs_are_the_vertex_boxes_of_each_tao_interval():
    from motion_effects.effects.api import EmitInputs
    from motion_effects.effects.builtin.common import footprint_needs
    tri = np.array([(0.0, 0.0, -5.0), (1.0, 0.0, -5.0), (0.0, 1.0, -5.0)])
    motion = MotionData("tri", np.array([[0, 1, 2]], np.int32), np.array([0.0, 1.0, 2.0]),
                        np.stack([tri + (2.0 * k, 0.0, 0.0) for k in range(3)]))
    # orthographic, 10 x 10 pixels over x, y in [-5, 5]: pixel x = world x + 5, y up
    cam = Camera(np.eye(4), 10, 10, (-5.0, -5.0, 5.0, 5.0), projection="ORTHO", clip_start=0.1)

    def needs(ranges, m=motion, c=cam):
        return [(a, b, r.tolist()) for a, b, r in
                footprint_needs(EmitInputs(current_time=1.0, window=(0.0, 2.0), camera=c, dt=0.5, motion=m), ranges)]

    # samples' boxes [4, 4, 8, 8], [6, 4, 10, 8], [8, 4, 10 (12 clipped), 8]; each interval their union
    assert needs([(0.5, 1.5)]) == [(0.5, 1.0, [[4, 4, 10, 8]]), (1.0, 1.5, [[6, 4, 10, 8]])]
    assert needs([(1.0, 1.0)]) == [(1.0, 1.0, [[6, 4, 10, 8]])]          # an instant at a sample
    assert needs([(0.0, 0.0), (2.0, 2.0)]) == [(0.0, 0.0, [[4, 4, 10, 8]]), (2.0, 2.0, [[6, 4, 10, 8]])]
    assert needs([(3.0, 4.0), (-2.0, -1.0)]) == []                          # no surface then
    # a vertex behind a perspective camera at one end: that interval anywhere on the image
    persp = Camera(np.eye(4), 10, 10, (-1.0, -1.0, 1.0, 1.0), clip_start=0.1)
    behind = MotionData("tri", motion.faces, motion.times,
                        np.stack([tri, tri + (0.0, 0.0, 10.0), tri + (0.0, 0.0, 10.0)]))
    got = needs([(0.25, 1.5)], behind, persp)
    assert [(a, b) for a, b, _ in got] == [(0.25, 1.0), (1.0, 1.5)]
    assert all(r == [[0, 0, 10, 10]] for _, _, r in got)
    # a static (one-sample) or unknown motion: anywhere
    assert footprint_needs(EmitInputs(current_time=1.0, window=(0.0, 2.0), camera=cam, dt=0.5), [(0.0, 2.0)]) \
        == [(0.0, 2.0, None)]


def test_a_long_blur_traces_another_object_only_where_it_passes():
    """A ball blurred over 20 frames across the top of the image, and one with speed lines over 20
    frames and a blur over 1 at the bottom: the second is traced over its lines' window only near
    its lines and where the first passes (its footprint per TAO interval), not over the whole image,
    and the image is a full trace's."""
    from motion_effects.effects.builtin import common
    top = ObjectSnapshot("top", _rolling_ball(x0=-6.0, x1=6.0, z=2.2), material=LIT,
                         effects=[EffectInstance("MOTION_BLUR", window_past=20.0)])
    bottom = ObjectSnapshot("bottom", _rolling_ball(x0=6.0, x1=-6.0, z=-2.2), material=Material(base_color=(0.2, 0.3, 0.9)),
                            effects=[_lines(width=0.03, seed_count=2), EffectInstance("MOTION_BLUR", window_past=1.0)])
    scene = _scene([top, bottom], width=192, height=108)
    full, got, fs, ns = _both(scene)
    _assert_same(full, got)
    anywhere = {}
    real = common.footprint_needs
    try:
        common.footprint_needs = lambda inp, ranges: [(float(a), float(b), None) for a, b in ranges]
        before = render(scene, stats=anywhere, dtype=np.float64)
    finally:
        common.footprint_needs = real
    _assert_same(full, before)
    assert ns["n_segments"] < 0.8 * anywhere["n_segments"], (ns["n_segments"], anywhere["n_segments"])
    assert ns["n_emitted"] == fs["n_emitted"] == anywhere["n_emitted"]


def _emitted_inside(seen, needs, cam) -> int:
    """Check every fragment the spied programs emitted lies in a need (its time in [lo, hi], its
    pixel in one of the need's rectangles); the number of fragments checked."""
    n = 0
    for parts in seen:
        for em, _ in parts:
            for s, t in zip(em.sample.tolist(), em.time.tolist()):
                px = s // cam.samples
                x, y = px % cam.width, px // cam.width
                assert any(lo <= t <= hi and _inside(r, x, y) for lo, hi, r in needs), (x, y, t)
                n += 1
    return n


def _inside(rects, x, y):
    return bool(np.any((rects[:, 0] <= x) & (x < rects[:, 2]) & (rects[:, 1] <= y) & (y < rects[:, 3])))


def test_trace_plan_passes_are_disjoint_in_time_per_sample_and_cover_tile_windows():
    cam = _scene([]).camera
    dt = 0.25
    needs = [pad_to_bins(28.0, 30.0, dt) + (None,),
             pad_to_bins(14.0, 14.5, dt) + (np.array([[10, 10, 20, 14], [40, 0, 41, 54]]),),
             pad_to_bins(21.2, 23.0, dt) + (np.array([[12, 12, 30, 30]]),)]
    windows = [(10.0, 30.0)]
    plan = trace_plan(needs, windows, cam, dt)
    assert plan[0] == ([(pad_to_bins(28.0, 30.0, dt)[0], 30.0)], None)
    for x in range(0, 96, 3):
        for y in range(0, 54, 3):
            traced = []
            for w, rects in plan:
                if rects is None or _inside(np.array(rects), x, y):
                    traced += w
            traced.sort()
            for (a0, a1), (b0, b1) in zip(traced[:-1], traced[1:]):
                assert a1 <= b0
            want = tile_windows(needs, (x, y, x + 1, y + 1), windows)
            for lo, hi in want:
                assert any(a <= lo and hi <= b for a, b in need_module.merge_ranges(traced)), (x, y, lo, hi)


def test_trace_object_in_regions_gives_each_sample_its_whole_image_segments():
    # two regions of one trace: rectangles over 20..30 and a strip over 22.5..24 only; each sample
    # gets the segments of a whole-image trace over its region's windows, bit for bit
    cam = _scene([], spp=2).camera
    motion = _rolling_ball()
    rects = [(30, 10, 50, 30), (50, 20, 70, 25), (0, 0, 96, 3)]
    strip = [(0, 30, 96, 40)]
    part = trace_object(motion, cam, end_attributes=False,
                        regions=[([(20.0, 30.0)], rects), ([(22.5, 24.0)], strip)])
    full = trace_object(motion, cam, windows=[(20.0, 30.0)], end_attributes=False)
    short = trace_object(motion, cam, windows=[(22.5, 24.0)], end_attributes=False)

    def inside(seg, rs):
        px = seg.sample // cam.samples
        x, y = px % cam.width, px // cam.width
        m = np.zeros(len(seg), bool)
        for x0, y0, x1, y1 in rs:
            m |= (x >= x0) & (x < x1) & (y >= y0) & (y < y1)
        return m

    a, b = inside(full, rects), inside(short, strip)
    assert a.sum() > 100 and b.sum() > 100 and a.sum() + b.sum() == len(part)
    expect = full.take(np.flatnonzero(a))
    expect = type(full).concat([expect, short.take(np.flatnonzero(b))])

    def rows(seg, sel=None):
        sel = np.arange(len(seg)) if sel is None else np.flatnonzero(sel)
        keys = [seg.sample[sel], seg.face[sel], seg.t0[sel], seg.t1[sel], seg.facing[sel], seg.kind0[sel],
                seg.kind1[sel], seg.edge0[sel], seg.edge1[sel], seg.interval[sel], seg.interval1[sel]]
        order = np.lexsort(keys[::-1])
        return [k[order] for k in keys]

    for x, y in zip(rows(expect), rows(part)):
        assert np.array_equal(x, y)


def test_many_small_regions_traced_in_flight_give_the_whole_image_segments():
    # hundreds of small rectangles over three windows (the shape of a speed-line trace plan): the
    # calling thread prepares the next rectangles while earlier ones are traced, and every sample
    # still gets its whole-image segments over its region's windows, bit for bit
    cam = _scene([], spp=2).camera
    motion = _rolling_ball()
    rng = np.random.default_rng(7)
    wins = [[(20.0, 22.0)], [(22.0, 25.0)], [(26.0, 28.5)]]
    regions = []
    taken = np.zeros((cam.height, cam.width), bool)
    taken[-1] = True      # the top row: one strip wider than the candidate grid's cells, below
    for w in wins:
        rects = [(0, cam.height - 1, cam.width, cam.height)] if w is wins[0] else []
        for _ in range(120):
            x, y = int(rng.integers(0, cam.width - 4)), int(rng.integers(0, cam.height - 4))
            sx, sy = int(rng.integers(1, 5)), int(rng.integers(1, 5))
            if taken[y:y + sy, x:x + sx].any():
                continue
            taken[y:y + sy, x:x + sx] = True
            rects.append((x, y, x + sx, y + sy))
        regions.append((w, rects))
    part = trace_object(motion, cam, end_attributes=False, regions=regions)
    expect = []
    for w, rects in regions:
        full = trace_object(motion, cam, windows=w, end_attributes=False)
        px = full.sample // cam.samples
        x, y = px % cam.width, px // cam.width
        m = np.zeros(len(full), bool)
        for x0, y0, x1, y1 in rects:
            m |= (x >= x0) & (x < x1) & (y >= y0) & (y < y1)
        expect.append(full.take(np.flatnonzero(m)))
    expect = type(part).concat(expect)
    assert len(expect) > 1000 and len(part) == len(expect)

    def rows(seg):
        keys = [seg.sample, seg.face, seg.t0, seg.t1, seg.facing, seg.kind0, seg.kind1, seg.edge0, seg.edge1,
                seg.interval, seg.interval1]
        order = np.lexsort(keys[::-1])
        return [k[order] for k in keys]

    for a, b in zip(rows(expect), rows(part)):
        assert np.array_equal(a, b)


def test_candidate_grid_finds_exactly_the_boxes_meeting_a_rectangle():
    from motion_effects.tao.kernel.driver import _CandidateGrid
    rng = np.random.default_rng(3)
    nf, n_int, W, H = 50, 6, 300, 200
    boxes = np.zeros((nf * n_int, 5), np.int64)
    boxes[:, 1] = -1                                    # empty
    full = rng.random(nf * n_int) < 0.7
    c0 = rng.integers(0, W, nf * n_int)
    r0 = rng.integers(0, H, nf * n_int)
    boxes[full, 0] = c0[full]
    boxes[full, 1] = np.minimum(W - 1, c0 + rng.integers(0, 40, nf * n_int))[full]
    boxes[full, 2] = r0[full]
    boxes[full, 3] = np.minimum(H - 1, r0 + rng.integers(0, 40, nf * n_int))[full]
    boxes[:, 4] = np.arange(nf * n_int)
    for big in (False, True):
        if big:   # boxes of the whole image: the cells grow until the entries are few
            boxes[full.nonzero()[0][::3], :4] = (0, W - 1, 0, H - 1)
        grid = _CandidateGrid(boxes, nf, W, H)
        for k in range(200):
            x0, y0 = int(rng.integers(0, W)), int(rng.integers(0, H))
            rect = (x0, min(W - 1, x0 + int(rng.integers(0, 90))), y0, min(H - 1, y0 + int(rng.integers(0, 9))))
            if k % 10 == 0:   # a band of rows: every candidate looked at, not the cells
                rect = (0, W - 1, y0 // 2, y0 // 2 + 60)
            need = rng.random(n_int) < 0.6
            rows, clipped = grid.select(rect, need)
            ok = (boxes[:, 1] >= boxes[:, 0]) & need[np.arange(nf * n_int) // nf]
            ok &= (boxes[:, 0] <= rect[1]) & (boxes[:, 1] >= rect[0]) & (boxes[:, 2] <= rect[3]) & (boxes[:, 3] >= rect[2])
            want = np.flatnonzero(ok)
            assert np.array_equal(rows, want)
            assert np.array_equal(clipped[:, 0], np.maximum(boxes[want, 0], rect[0]))
            assert np.array_equal(clipped[:, 3], np.minimum(boxes[want, 3], rect[3]))
            assert np.array_equal(clipped[:, 4], boxes[want, 4])


def test_cancel_during_a_many_region_trace_answers_at_once():
    from motion_effects.tao.kernel import TraceCancelled
    cam = _scene([], spp=2).camera
    motion = _rolling_ball()
    rects = [(x, y, x + 3, y + 3) for x in range(0, 93, 4) for y in range(0, 51, 4)]
    calls = []

    def cancel():
        calls.append(1)
        return len(calls) > 20

    try:
        trace_object(motion, cam, end_attributes=False, regions=[([(20.0, 30.0)], rects)], should_cancel=cancel)
    except TraceCancelled:
        pass
    else:
        raise AssertionError("the trace was not cancelled")
    assert len(calls) == 21


def _mask_rects_reference(mask, tile, width, height):
    # row by row: the runs of each tile row, merged with the rows above while the same
    out, open_runs = [], {}
    for r in range(mask.shape[0] + 1):
        runs = set()
        if r < mask.shape[0]:
            row = np.concatenate([[False], mask[r], [False]])
            d = np.flatnonzero(row[1:] != row[:-1])
            runs = set(zip(d[0::2].tolist(), d[1::2].tolist()))
        for run in list(open_runs):
            if run not in runs:
                r0 = open_runs.pop(run)
                out.append((run[0] * tile, r0 * tile, min(run[1] * tile, width), min(r * tile, height)))
        for run in runs:
            open_runs.setdefault(run, r)
    return out


def test_tile_rectangles_are_the_row_by_row_ones_in_the_same_order():
    rng = np.random.default_rng(5)
    for k in range(300):
        ty, tx = int(rng.integers(1, 14)), int(rng.integers(1, 20))
        mask = rng.random((ty, tx)) < rng.random()
        if k % 3 == 0:     # blocks: runs repeated over rows (vertical merges)
            mask = np.repeat(np.repeat(mask[: -(-ty // 3), : -(-tx // 2)], 3, axis=0), 2, axis=1)[:ty, :tx]
        W, H = tx * 8 - int(rng.integers(0, 8)), ty * 8 - int(rng.integers(0, 8))
        got = need_module._mask_rects(mask, 8, W, H)
        assert got == _mask_rects_reference(mask, 8, W, H)
        cover = np.zeros((H, W), int)
        for x0, y0, x1, y1 in got:
            cover[y0:y1, x0:x1] += 1
        want = np.repeat(np.repeat(mask, 8, axis=0), 8, axis=1)[:H, :W]
        assert np.array_equal(cover, want.astype(int))
