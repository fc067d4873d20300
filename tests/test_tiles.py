"""Bounded memory (issue 18 item 1): the renderer works in bands of pixel rows from kernel to
filter (effects/render.py), and the image equals the untiled render bit for bit."""

import numpy as np
import pytest

from motion_effects.bench import scenes
from motion_effects.effects.limits import LimitError, check_object
from motion_effects.effects.render import render
from motion_effects.effects.scene import EffectInstance, Material, ObjectSnapshot
from motion_effects.effects.windows import required_windows
from motion_effects.tao.camera import Camera, look_at, perspective_frame
from motion_effects.tao.kernel import TraceCancelled, trace_object
from motion_effects.tao.motion import MotionData

UNBOUNDED = None


def _ball_scene(width=96, height=54, spp=4, filt="BOX", fw=1.5, extra_static=True):
    """bench/scenes.fig1_ball at a small size, with speed lines, blur, strobe and a time shift, and a
    still object without effects (the instant render) crossing the path."""
    sc = scenes.fig1_ball(width=width, height=height, spp=spp, tao_samples=64)
    ball = sc.objects[0]
    ball.effects = [EffectInstance("SPEED_LINES", window_past=10.0, params={"length": 8.0, "width": 0.08,
                                                                           "seed_count": 12}, name="Lines"),
                    EffectInstance("MOTION_BLUR", window_past=2.0, name="Blur"),
                    EffectInstance("TIME_SHIFT", params={"magnitude": -0.3, "max_shift": 1.0}, name="Shift"),
                    EffectInstance("STROBOSCOPIC", window_past=6.0, params={"spacing": 2.0}, name="Strobe")]
    if extra_static:
        verts, faces, _ = scenes.uv_sphere(0.6, 12, 8)
        still = MotionData("Still", faces, np.array([16.0]), (verts + [0.5, -1.5, -0.3])[None])
        sc.objects.append(ObjectSnapshot("Still", still, material=Material(base_color=(0.2, 0.5, 0.9))))
    sc.settings.filter = filt
    sc.settings.filter_width = fw
    return sc


def _render(sc, budget, **kw):
    sc.settings.memory_budget = budget
    stats = {}
    out = render(sc, stats=stats, dtype=np.float64, **kw)
    return out, stats


def _assert_bit_identical(a, b):
    assert a.keys() == b.keys()
    for name in a:
        assert np.array_equal(a[name], b[name]), name


def test_tiled_equals_untiled_bit_for_bit_box():
    sc = _ball_scene()
    ref, one = _render(sc, UNBOUNDED)
    assert one["bands"] == 1 and one["n_emitted"] > 0
    budget = one["peak_bytes"] // 5
    got, many = _render(sc, budget)
    print("bands", many["bands"], "peak", many["peak_bytes"], "budget", budget, "untiled peak", one["peak_bytes"])
    assert many["bands"] >= 4
    assert many["peak_bytes"] <= budget
    for k in ("n_emitted:SPEED_LINES", "n_emitted:STROBOSCOPIC", "n_emitted:MOTION_BLUR", "n_instant_hits"):
        assert many[k] == one[k] > 0, k
    _assert_bit_identical(ref, got)


def test_tiled_equals_untiled_with_a_blackman_harris_filter_of_radius_two():
    # filter width 3.2: every pixel reads samples 2 rows away, so bands overlap by 2 sample rows
    sc = _ball_scene(width=80, height=45, spp=2, filt="BLACKMAN_HARRIS", fw=3.2)
    ref, one = _render(sc, UNBOUNDED)
    # a third of what one band held beside the kernel's boxes shared by every band (held once)
    budget = (one["peak_bytes"] - one["shared_bytes"]) // 3 + one["shared_bytes"]
    got, many = _render(sc, budget)
    assert many["bands"] >= 4 and many["peak_bytes"] <= budget
    _assert_bit_identical(ref, got)


def test_need_driven_and_full_traces_are_each_tiled_bit_for_bit():
    """The issue's rolling ball (effects/need.py traces the long speed-line window only near the
    seeds' paths; need_driven=False everywhere): at a budget of a quarter of the untiled peak (the
    speed lines make fragments of the faces near their seeds only, so a sixth would be less than
    one pixel row holds)."""
    sc = _issue_ball(72, 40, 2)
    for need in (True, False):
        ref, one = _render(sc, UNBOUNDED, need_driven=need)
        budget = one["peak_bytes"] // 4
        got, many = _render(sc, budget, need_driven=need)
        assert many["bands"] >= 4 and many["peak_bytes"] <= budget, (need, many["bands"], many["peak_bytes"])
        assert many["n_emitted"] == one["n_emitted"] > 0
        _assert_bit_identical(ref, got)


def _issue_ball(width, height, spp):
    verts, faces, uvs = scenes.uv_sphere(1.0, 32, 20)
    times, pos = scenes.issue18_roll(verts, per_frame=2)
    motion = MotionData("Ball", faces, times, pos)
    from motion_effects.effects.scene import Light, RenderSettings, SceneSnapshot
    effects = [EffectInstance("SPEED_LINES", window_past=20.0, name="Lines"),
               EffectInstance("MOTION_BLUR", window_past=2.0, name="Blur")]
    ball = ObjectSnapshot("Ball", motion, material=Material(base_color=(0.8, 0.3, 0.1)), effects=effects)
    cam = Camera(look_at((0.0, -16.0, 0.0), (0.0, 0.0, 0.0), up=(0, 0, 1)), width, height,
                 perspective_frame(width, height), samples=spp)
    return SceneSnapshot(cam, [ball], lights=[Light("SUN", direction=(0.3, 0.6, -1.0), energy=3.0)],
                         settings=RenderSettings(frame=30.0, dt=0.1, world_color=(0.05, 0.05, 0.05)))


def test_a_tiny_budget_is_kept_and_gives_the_unbounded_image():
    """Budget 8 MiB at 160x90, 4 samples: the renderer's own arrays (output images, directions,
    segments, fragments, emitted fragments, compositing) never held more in any band."""
    sc = _issue_ball(160, 90, 4)
    ref, one = _render(sc, UNBOUNDED)
    got, many = _render(sc, 8 << 20)
    print("untiled peak", one["peak_bytes"], "bands", many["bands"], "peak", many["peak_bytes"])
    assert one["peak_bytes"] > 4 * (8 << 20)
    assert many["peak_bytes"] <= 8 << 20 and many["bands"] >= 5
    assert not [w for w in many["warnings"] if "memory budget" in w]
    assert many["n_fragments"] == one["n_fragments"] and many["n_segments"] == one["n_segments"]
    _assert_bit_identical(ref, got)


def test_one_row_that_cannot_fit_names_object_and_effect():
    """Trace Spacing 1e-4 over a 20-frame window: millions of fragments in one pixel row, more than a
    1 MiB budget: LimitError naming the object and the longest effect, and the render gives that
    sentence and draws the object without effects."""
    sc = _issue_ball(64, 36, 1)
    sc.settings.dt = 1e-4
    sc.settings.memory_budget = 1 << 20
    obj = sc.objects[0]
    w = required_windows(obj.effects, sc.settings.frame, dt=sc.settings.dt)
    with pytest.raises(LimitError, match=r"object 'Ball', effect 'Lines': .* in one row of pixel samples .* "
                                         r"more than the memory budget of 1 MiB; shorten the effect's window") as err:
        check_object("Ball", obj.effects, w, obj.motion, sc.camera, sc.settings)
    assert err.value.obj == "Ball" and err.value.effect == "Lines"
    stats = {}
    render(sc, stats=stats)
    msg = [m for m in stats["warnings"] if "in one row of pixel samples" in m]
    assert len(msg) == 1 and "object 'Ball', effect 'Lines'" in msg[0] and "without effects" in msg[0]
    assert stats["n_objects_traced"] == 0 and stats["n_objects_instant"] == 1


def test_cancel_during_the_bands_stops_the_render():
    sc = _issue_ball(96, 54, 2)
    sc.settings.memory_budget = 2 << 20
    seen = []

    def progress(f, message=""):
        seen.append(message)

    def should_cancel():
        # cancel once the third band has started
        return any(", band 3 (" in m for m in seen)

    with pytest.raises(TraceCancelled):
        render(sc, progress=progress, should_cancel=should_cancel)
    assert any(", band 2 (" in m for m in seen)
    assert not any(", band 4 (" in m for m in seen)


def test_camera_rows_are_the_whole_image_rows():
    cam = Camera(look_at((0.0, -5.0, 1.0), (0.0, 0.0, 0.0)), 37, 23, perspective_frame(37, 23), samples=5, seed=7)
    pos = cam.sample_positions()
    dirs = cam.sample_directions()
    for r0, r1 in ((0, 1), (3, 9), (22, 23), (0, 23)):
        p0, p1 = cam.sample_range((r0, r1))
        assert (p0, p1) == (r0 * 37 * 5, r1 * 37 * 5)
        assert np.array_equal(cam.sample_positions(rows=(r0, r1)), pos[p0:p1])
        assert np.array_equal(cam.sample_directions(rows=(r0, r1)), dirs[p0:p1])
        band = cam.in_rows((r0, r1))
        assert np.array_equal(band.sample_positions()[p0:p1], pos[p0:p1])
        assert np.array_equal(band.sample_directions()[p0:p1], dirs[p0:p1])
        assert not band.sample_positions()[:p0].any() and not band.sample_positions()[p1:].any()
    with pytest.raises(ValueError, match="rows"):
        cam.sample_positions(rows=(5, 24))


def test_trace_object_in_rows_with_a_preparation_gives_the_rows_segments():
    from motion_effects.tao.kernel import prepare_object
    sc = _issue_ball(48, 27, 2)
    m, cam = sc.objects[0].motion, sc.camera
    win = [(20.0, 30.0)]
    full = trace_object(m, cam, windows=win, end_attributes=False)
    prep = prepare_object(m, cam, windows=win, end_attributes=False)
    n = cam.width * cam.samples
    total = 0
    for r0, r1 in ((0, 12), (12, 13), (13, 15), (15, 27)):
        part = trace_object(m, cam, windows=win, end_attributes=False, prepared=prep, rows=(r0, r1))
        sel = (full.sample >= r0 * n) & (full.sample < r1 * n)
        assert len(part) == int(sel.sum())
        total += len(part)
        a, b = full.take(sel), part
        ka = np.lexsort((a.t0, a.face, a.sample))
        kb = np.lexsort((b.t0, b.face, b.sample))
        for f in ("sample", "face", "t0", "t1", "tau0", "tau1", "kind0", "kind1", "edge0", "edge1"):
            assert np.array_equal(getattr(a, f)[ka], getattr(b, f)[kb]), f
    assert total == len(full) > 0
    with pytest.raises(ValueError, match="another object's preparation"):
        trace_object(m, cam, obj_index=3, windows=win, prepared=prep, rows=(0, 3))


def test_pixel_filter_rows_are_the_whole_image_rows():
    from motion_effects.effects.filter import filter_reach, pixel_filter
    cam = Camera(look_at((0.0, -5.0, 1.0), (0.0, 0.0, 0.0)), 19, 17, perspective_frame(19, 17), samples=3)
    vals = np.random.default_rng(1).random((cam.n_pixel_samples, 4))
    for kind, width in (("BOX", 1.0), ("BLACKMAN_HARRIS", 1.5), ("BLACKMAN_HARRIS", 4.5)):
        whole = pixel_filter(vals, cam, kind, width)
        reach = filter_reach(kind, width)
        for o0, o1 in ((0, 4), (4, 5), (5, 13), (13, 17)):
            s0, s1 = max(0, o0 - reach), min(17, o1 + reach)
            p0, p1 = cam.sample_range((s0, s1))
            got = pixel_filter(vals[p0:p1], cam, kind, width, positions=cam.sample_positions(rows=(s0, s1)),
                               sample_rows=(s0, s1), out_rows=(o0, o1))
            assert np.array_equal(got, whole[o0:o1]), (kind, width, o0)
        if reach:
            with pytest.raises(ValueError, match="need the sample rows"):
                pixel_filter(vals[:cam.sample_range((0, 5))[1]], cam, kind, width, sample_rows=(0, 5),
                             out_rows=(0, 5))


def _splat_reference(vals, pos, h, w, width, reach):
    """The Blackman-Harris splat as one sequential pass in sample order, in plain Python."""
    import math
    num = [[0.0] * vals.shape[1] for _ in range(h * w)]
    den = [0.0] * (h * w)

    def bh(x):
        if abs(x) >= 0.5 * width:
            return 0.0
        c = math.cos(2.0 * math.pi * x / width)     # cos 2a and cos 3a from cos a, as effects.filter
        c2 = 2.0 * c * c - 1.0
        return 0.35875 + 0.48829 * c + 0.14128 * c2 + 0.01168 * (c * (2.0 * c2 - 1.0))

    for p in range(vals.shape[0]):
        bx, by = math.floor(pos[p, 0]), math.floor(pos[p, 1])
        for ky in range(2 * reach + 1):
            py = by + ky - reach
            wy = bh(by + (ky - reach) + 0.5 - pos[p, 1])
            if py < 0 or py >= h or wy == 0.0:
                continue
            for kx in range(2 * reach + 1):
                px = bx + kx - reach
                wx = bh(bx + (kx - reach) + 0.5 - pos[p, 0])
                if px < 0 or px >= w or wx == 0.0:
                    continue
                q = py * w + px
                den[q] += wx * wy
                for c in range(vals.shape[1]):
                    num[q][c] += wx * wy * float(vals[p, c])
    return np.array(num), np.array(den)


def test_the_parallel_splat_sums_in_sample_order():
    """effects.filter._splat gathers by output row in parallel; each pixel's sums keep the order of
    one sequential pass over the samples, so its bits are those of a plain sequential splat; the
    column groups whose values are all zero at a sample (skipped there) change no bit."""
    from motion_effects.effects.filter import _splat
    cam = Camera(look_at((0.0, -5.0, 1.0), (0.0, 0.0, 0.0)), 9, 7, perspective_frame(9, 7), samples=2)
    rng = np.random.default_rng(4)
    vals = rng.normal(size=(cam.n_pixel_samples, 6))
    # sparse groups: columns 0-1 zero at most samples, columns 2-4 at some (-0.0 among them), 5 never
    vals[rng.random(cam.n_pixel_samples) < 0.8, 0:2] = 0.0
    vals[rng.random(cam.n_pixel_samples) < 0.4, 2:5] = -0.0
    pos = cam.sample_positions()
    for width in (1.5, 3.0, 0.7):
        reach = int(np.ceil(0.5 * width))
        num, den = _splat_reference(vals, pos, 7, 9, width, reach)
        want = num / np.where(den > 0, den, 1.0)[:, None]
        for groups in ((0, 6), (0, 2, 5, 6), (0, 1, 2, 3, 4, 5, 6)):
            got, has = _splat(vals, pos, 0.0, 7, 9, width, reach, 0, 7, np.array(groups, np.int64))
            assert np.array_equal(has.ravel(), den > 0), (width, groups)
            assert np.array_equal(got.reshape(63, 6)[den > 0], want[den > 0]), (width, groups)
        # rows 2..5 of the same samples, counted from row 1 (a band's positions): the same rows' bits
        p0, p1 = cam.sample_range((1, 7))
        got, has = _splat(vals[p0:p1], pos[p0:p1], 1.0, 6, 9, width, reach, 1, 4, np.array((0, 2, 6), np.int64))
        if reach == 1:
            rows = slice(2 * 9, 5 * 9)
            assert np.array_equal(got.reshape(27, 6)[has.ravel()], want[rows][(den > 0)[rows]]), width


def test_filter_planes_equal_each_plane_filtered_alone():
    """All layers filtered in one pass (effects.filter.filter_planes, as a band does) give each
    layer's own pixel_filter bits, an all-zero layer included (zeros)."""
    from motion_effects.effects.filter import filter_planes, filter_reach, pixel_filter
    cam = Camera(look_at((0.0, -5.0, 1.0), (0.0, 0.0, 0.0)), 19, 17, perspective_frame(19, 17), samples=3)
    rng = np.random.default_rng(2)
    planes = [rng.random((cam.n_pixel_samples, 4)), np.zeros((cam.n_pixel_samples, 4)),
              rng.random((cam.n_pixel_samples, 4)), np.zeros((cam.n_pixel_samples, 1))]
    planes[2][rng.random(cam.n_pixel_samples) < 0.7] = 0.0      # a layer empty at most samples
    for kind, width in (("BOX", 1.0), ("BLACKMAN_HARRIS", 1.5), ("BLACKMAN_HARRIS", 4.5)):
        reach = filter_reach(kind, width)
        for o0, o1 in ((0, 17), (5, 13)):
            s0, s1 = max(0, o0 - reach), min(17, o1 + reach)
            p0, p1 = cam.sample_range((s0, s1))
            pos = cam.sample_positions(rows=(s0, s1)) if kind != "BOX" else None
            got = filter_planes([v[p0:p1] for v in planes], cam, kind, width, positions=pos,
                                sample_rows=(s0, s1), out_rows=(o0, o1))
            for v, g in zip(planes, got):
                want = pixel_filter(v[p0:p1], cam, kind, width, positions=pos, sample_rows=(s0, s1),
                                    out_rows=(o0, o1))
                assert g.shape == want.shape and np.array_equal(g, want), (kind, width, o0)
    assert not np.any(got[1]) and not np.any(got[3])


def test_an_object_whose_effects_fail_in_one_band_is_instant_in_every_band():
    """A program that fails only on the lower rows' fragments: untiled, the object renders instantly;
    tiled, the band that meets the failure starts the bands again, so every band draws it instantly
    too (the same image), and the warning is given once."""
    import dataclasses
    from motion_effects.effects import api
    from motion_effects.effects.builtin import MOTION_BLUR, motion_blur_program

    sc = _issue_ball(64, 36, 1)
    first_bad = sc.camera.sample_range((20, 21))[0]

    def picky(frags, ctx):
        if len(frags) and int(frags.sample.max()) >= first_bad:
            raise api.EffectParamError("effect 'PICKY': fails on rows from 20")
        return motion_blur_program(frags, ctx)

    api.register_effect(dataclasses.replace(MOTION_BLUR, type_id="PICKY", label="Picky", program=picky))
    try:
        sc.objects[0].effects = [EffectInstance("PICKY", window_past=2.0)]
        ref, one = _render(sc, UNBOUNDED)
        got, many = _render(sc, 1 << 19)
    finally:
        api.unregister_effect("PICKY")
    assert many["bands"] >= 4
    for st in (one, many):
        assert st["n_objects_instant"] == 1 and st["n_objects_traced"] == 0
        msg = [w for w in st["warnings"] if "fails on rows from 20" in w]
        assert len(msg) == 1 and "object 'Ball'" in msg[0] and "without effects" in msg[0]
        assert st["n_instant_hits"] > 0 and "n_emitted:PICKY" not in st
    _assert_bit_identical(ref, got)


def test_row_estimates_add_up_to_the_frame_estimate():
    from motion_effects.effects.limits import estimate_fragments, row_estimates
    sc = _issue_ball(64, 36, 2)
    obj = sc.objects[0]
    w = required_windows(obj.effects, sc.settings.frame, dt=sc.settings.dt)
    frags, segs = estimate_fragments(obj.motion, sc.camera, w, sc.settings.dt, segments=True)
    f_row, s_row = row_estimates(obj.motion, sc.camera, w, sc.settings.dt)
    assert f_row.shape == s_row.shape == (36,)
    # whole rows instead of the boxes' fractional extent: a little more, never less
    assert frags <= f_row.sum() <= 1.3 * frags and segs <= s_row.sum() <= 1.3 * segs
    assert f_row[:3].sum() == 0 and f_row[-3:].sum() == 0 and f_row.max() > 0
    # lean fragments (one per piece of a segment in a window): fewer than the bins, rows adding up too
    lean = estimate_fragments(obj.motion, sc.camera, w, sc.settings.dt, lean=True)
    l_row, ls_row = row_estimates(obj.motion, sc.camera, w, sc.settings.dt, lean=True)
    assert 0 < lean < 0.25 * frags and lean <= l_row.sum() <= 1.3 * lean and np.array_equal(ls_row, s_row)


def _moving_grid(n, side, step, samples=3, depth=-5.0):
    """An n x n grid of squares (two triangles each) `side` pixels wide under an identity ortho
    camera of one pixel per unit, moving `step` pixels along x per TAO sample."""
    from test_shadows import _grid
    return _grid("Grid", 4.0, 4.0 + side, 6.0, 6.0 + side, depth, n=n, times=tuple(float(k) for k in range(samples)),
                 dx=[step * k for k in range(samples)])


def test_crossing_factors_of_a_moving_square_are_exact():
    from motion_effects.effects.limits import crossing_factors
    cam = Camera(np.eye(4), 64, 32, (0.0, 0.0, 64.0, 32.0), projection="ORTHO")
    # one 4 px square of two triangles moving 3 px per sample: one layer (its faces fill its box),
    # perimeters 2 x (4 + 4 + 4 sqrt 2) px, the box of an interval 7 x 4 px
    cross, layers = crossing_factors(_moving_grid(1, 4.0, 3.0), cam)
    assert layers == 1.0
    np.testing.assert_allclose(cross, 1.0 + 3.0 * (16.0 + 8.0 * np.sqrt(2.0)) / (np.pi * 28.0), rtol=1e-12)
    # still: one segment per interval; a static object: no intervals
    cross, _ = crossing_factors(_moving_grid(1, 4.0, 0.0), cam)
    np.testing.assert_array_equal(cross, [1.0, 1.0])
    cross, layers = crossing_factors(_moving_grid(1, 4.0, 3.0, samples=1), cam)
    assert cross.shape == (0,) and layers == 1.0
    # a perspective view with the grid's corner behind the eye at the middle sample: the vertices
    # that project give the displacement, the others none; every factor finite and at least a layer
    persp = Camera(np.eye(4), 64, 32, perspective_frame(64, 32))
    grid = _moving_grid(2, 1.0, 0.5)
    grid.positions[1, 0, 2] = 1.0          # the corner at z = +1: behind the eye (it looks down -z)
    cross, layers = crossing_factors(grid, persp)
    assert cross.shape == (2,) and np.all(np.isfinite(cross)) and np.all(cross >= layers) and layers > 0


def test_row_estimates_with_crossings_follow_the_kernels_segments():
    # a fine grid moving many faces per interval: the kernel ends a segment at every face edge
    from motion_effects.effects.limits import crossing_factors, row_estimates
    cam = Camera(np.eye(4), 64, 32, (0.0, 0.0, 64.0, 32.0), projection="ORTHO")
    motion = _moving_grid(8, 16.0, 12.0)
    window = [(0.0, 2.0)]
    seg = trace_object(motion, cam, obj_index=0, windows=window, end_attributes=False)
    cross, _ = crossing_factors(motion, cam)
    _, s_plain = row_estimates(motion, cam, window, 0.25)
    _, s_cross = row_estimates(motion, cam, window, 0.25, crossings=cross)
    actual = np.bincount(seg.sample // cam.width, minlength=cam.height)
    print("segments", len(seg), "estimated", s_plain.sum(), "with crossings", s_cross.sum())
    # one per box sample and interval counts a few of them; per face passing, about all (the boxes
    # of both ends of an interval hold more samples than the faces sweep)
    assert s_plain.sum() < 0.3 * len(seg)
    assert len(seg) <= s_cross.sum() <= 1.5 * len(seg)
    rows = actual > 0
    assert np.all(s_cross[rows] >= 0.5 * actual[rows])


def test_split_range_parts_a_range_of_samples_by_its_segments():
    from motion_effects.effects.render import _split_range
    sample = np.array([5, 5, 6, 7, 7, 7, 8, 9, 9, 9])
    idx = np.arange(10)[::-1].copy()
    parts = _split_range(sample, idx, 5, 10, need=300, room=100)
    # 300 bytes where 100 are left: four parts of 2.5 segments wanted; whole pixel samples give
    # samples 5-6 (3 segments), 7 (3) and 8-9 (4)
    assert [(c, d) for c, d, _ in parts] == [(5, 7), (7, 8), (8, 10)]
    got = np.sort(np.concatenate([p[2] for p in parts]))
    np.testing.assert_array_equal(got, np.arange(10))
    for c, d, sel in parts:
        assert np.all((sample[sel] >= c) & (sample[sel] < d))
    # all of it in one pixel sample: it cannot be parted
    assert len(_split_range(np.full(4, 3), np.arange(4), 3, 5, need=300, room=100)) == 1


def test_a_band_whose_fragments_outgrow_it_splits_its_samples_not_its_rows(monkeypatch):
    # estimates that count far too little (scaled to a fifth, never corrected) give bands too large:
    # their fragments are made in more ranges of pixel samples instead of tracing the band again,
    # and the image is the untiled one
    import motion_effects.effects.render as render_module
    sc = _ball_scene()
    ref, one = _render(sc, UNBOUNDED)
    monkeypatch.setattr(render_module._BandPlanner, "FIRST_SCALE", 0.2)
    monkeypatch.setattr(render_module._BandPlanner, "observe", lambda self, o0, o1, held: None)
    calls = {"split": 0, "bands": 0}
    split, band = render_module._split_range, render_module._band

    def counted_split(*a, **k):
        calls["split"] += 1
        return split(*a, **k)

    def counted_band(*a, **k):
        calls["bands"] += 1
        return band(*a, **k)
    monkeypatch.setattr(render_module, "_split_range", counted_split)
    monkeypatch.setattr(render_module, "_band", counted_band)
    budget = one["peak_bytes"] // 3
    got, many = _render(sc, budget)
    print("bands", many["bands"], "calls", calls, "peak", many["peak_bytes"], "budget", budget)
    assert calls["split"] >= 1
    assert many["peak_bytes"] <= budget
    _assert_bit_identical(ref, got)


def test_keep_free_is_the_trims_least_free_heap(monkeypatch):
    # every trim between bands skips a heap holding less free than keep_free (at least the default)
    import motion_effects.effects.render as render_module
    from motion_effects.effects.limits import TRIM_MIN_FREE
    asked = []
    monkeypatch.setattr(render_module, "release_freed_memory", lambda min_free=TRIM_MIN_FREE: asked.append(min_free))
    sc = _ball_scene()
    ref, one = _render(sc, UNBOUNDED)
    budget = one["peak_bytes"] // 3
    asked.clear()
    _, many = _render(sc, budget)
    assert many["bands"] >= 3 and len(asked) >= 2 * many["bands"] and set(asked) == {TRIM_MIN_FREE}
    asked.clear()
    sc.settings.memory_budget = budget
    got = render(sc, stats={}, dtype=np.float64, keep_free=5 << 30)
    assert len(asked) >= 2 * many["bands"] and set(asked) == {5 << 30}
    _assert_bit_identical(ref, got)
    asked.clear()
    render(sc, stats={}, dtype=np.float64, keep_free=1)
    assert set(asked) == {TRIM_MIN_FREE}


def test_the_planner_caps_a_bands_work_where_the_work_gathers():
    # unbounded memory, a cap of a quarter of the frame's work: a band ends where its rows' work
    # (row_w) reaches the cap, however few rows that is; without row_w, segments and fragments count
    from motion_effects.effects.render import _BandPlanner, _work_weight
    H = 100
    row_f = np.ones(H)
    row_w = np.ones(H)
    row_w[40:50] = 91.0          # 910 of the frame's 1000
    planner = _BandPlanner(row_f, np.zeros(H), np.zeros(H), 10, 88, 0, None, 0, None, max_rows=H,
                           max_share=0.25, row_w=row_w)
    ends, a = [], 0
    while a < H:
        a = planner.next(a)
        ends.append(a)
    # 250 of work at most per band: rows 0..39 and two rows of the strip, then two rows at a time,
    # the strip's last two and the 50 light rows after it (182 + 50)
    assert ends == [42, 44, 46, 48, 100]
    plain = _BandPlanner(row_f, row_f, np.zeros(H), 10, 88, 0, None, 0, None, max_rows=H, max_share=0.25)
    assert plain.next(0) == 25
    assert _work_weight([EffectInstance("MOTION_BLUR"), EffectInstance("INSTANT", enabled=False)]) == 2.0
