"""The exact trace kernel (DESIGN.md §3) and connected traces (§4): analytic scenes with known answers."""
import numpy as np
import pytest

from motion_effects.tao.camera import Camera
from motion_effects.tao.kernel import TraceCancelled, trace_object, trace_scene
from motion_effects.tao.motion import MotionData
from motion_effects.tao.soa import CROSS_EDGE, CROSS_SAMPLE, CROSS_WINDOW
from motion_effects.tao.traces import connect_traces

SQUARE = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]])
SQUARE_FACES = np.array([[0, 1, 2], [0, 2, 3]])


def pixel_camera(dirs_xy, origin=(0.0, 0.0, 0.0), **kw):
    """A 1-pixel-high camera at origin looking down -Z whose pixel centres have exactly the given
    kernel directions (u, v, -1) when they are dyadic; otherwise to within an ulp."""
    m = np.eye(4)
    m[:3, 3] = origin
    (u, v), = dirs_xy
    h = 0.25
    return Camera(m, 1, 1, (u - h, v - h, u + h, v + h), **kw)


def grid_camera(n, half=1.0, origin=(0.0, 0.0, 0.0), **kw):
    """n x n pixels over [-half, half]^2 on z = -1: directions -half + (i + 0.5) * 2 half / n."""
    m = np.eye(4)
    m[:3, 3] = origin
    return Camera(m, n, n, (-half, -half, half, half), **kw)


def square_motion(offsets, times, z=-5.0, name="square", base=SQUARE):
    pos = np.stack([base + np.array([0.0, 0.0, z]) + np.asarray(o, float) for o in offsets])
    return MotionData(name, SQUARE_FACES, np.asarray(times, float), pos)


def trace_intervals(seg, sample=0):
    """Union of the connected traces of one sample: sorted list of (t0, t1) per trace id."""
    out = {}
    m = seg.sample == sample
    for tid in np.unique(seg.trace[m]):
        k = m & (seg.trace == tid)
        out[int(tid)] = (seg.t0[k].min(), seg.t1[k].max(), float(np.sum(seg.t1[k] - seg.t0[k])))
    return sorted(out.values())


def same_partition(a, b):
    """The two labellings group the segments identically (a bijection between their labels)."""
    pairs = set(zip(a.tolist(), b.tolist()))
    return len(pairs) == len(set(a.tolist())) == len(set(b.tolist()))


def tumbling_cube(n_samples=13):
    """A unit cube (12 triangles) turning about a tilted axis while it drifts: every kind of crossing."""
    c = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)])
    q = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = np.array([f for a, b, cc, d in q for f in ((a, b, cc), (a, cc, d))])
    times = np.linspace(0.0, 2.0, n_samples)
    axis = np.array([0.3, 1.0, 0.5]) / np.linalg.norm([0.3, 1.0, 0.5])
    pos = []
    for t in times:
        ang = 1.1 * t
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        r = np.eye(3) + np.sin(ang) * k + (1 - np.cos(ang)) * (k @ k)
        pos.append(c @ r.T + np.array([0.4 * t - 0.4, 0.1 * t, -6.0]))
    return MotionData("cube", faces, times, np.stack(pos))


def _sorted(seg):
    return seg.take(np.lexsort((seg.tau0, seg.interval, seg.face, seg.t0, seg.sample)))


def test_kernel_trace_ids_are_those_of_connect_traces():
    # the kernel connects each band of pixel rows right after tracing it; numbering and grouping must
    # be exactly what connect_traces gives on the whole result
    seg = trace_object(tumbling_cube(), grid_camera(40, half=0.45))
    assert len(seg) > 1000 and len(np.unique(seg.trace)) > 100
    assert np.array_equal(seg.trace, connect_traces(seg))


def test_bands_and_chunks_do_not_change_the_segments(monkeypatch):
    from dataclasses import fields
    from motion_effects.tao.kernel import driver as kernel

    m, cam = tumbling_cube(), grid_camera(24, half=0.45)
    ref = {merge: _sorted(trace_object(m, cam, merge=merge)) for merge in (False, True)}
    # one pixel row per band, then the whole image in one band: the same segments, merged the same
    for rows in (1, 10 ** 6):
        monkeypatch.setattr(kernel, "_band_rows", lambda width, spp, rows=rows: rows)
        for merge in (False, True):
            got = _sorted(trace_object(m, cam, merge=merge))
            for f in fields(got):
                assert np.array_equal(getattr(got, f.name), getattr(ref[merge], f.name)), (rows, merge, f.name)
    monkeypatch.undo()
    # one chunk per interval (coefficient memory): pieces no longer merge across chunks, traces are
    # then connected over the whole object afterwards; unmerged, everything is identical
    monkeypatch.setattr(kernel, "_CHUNK_COEFF_BYTES", 1)
    assert len(list(kernel._Prepared(m, cam, 0, None).chunks())) == m.n_samples - 1
    got = _sorted(trace_object(m, cam, merge=False))
    for f in fields(got):
        if f.name != "trace":
            assert np.array_equal(getattr(got, f.name), getattr(ref[False], f.name)), f.name
    assert same_partition(got.trace, ref[False].trace)
    assert len(_sorted(trace_object(m, cam, merge=True))) == len(ref[False])
    # chunks of 3 intervals: merged within chunks only
    monkeypatch.setattr(kernel, "_CHUNK_COEFF_BYTES", 3 * 80 * 18)
    merged = _sorted(trace_object(m, cam, merge=True))
    assert len(ref[True]) < len(merged) < len(ref[False])
    assert np.sum(merged.t1 - merged.t0) == pytest.approx(np.sum(ref[True].t1 - ref[True].t0), abs=1e-9)


def test_numpy_output_buffers_have_the_compiled_types():
    """The trace's buffers and result arrays are allocated by numpy (_alloc_out_numpy: huge pages
    where the system offers them) in the types the compiled _alloc_out gives, so the compiled
    kernel takes either without another specialisation."""
    import numba
    from motion_effects.tao.kernel.output import _alloc_out, _alloc_out_numpy
    for ends in (False, True):
        for n in (1, 1000):
            a, b = _alloc_out(n, ends), _alloc_out_numpy(n, ends)
            assert numba.typeof(a) == numba.typeof(b)
            assert [x.shape for x in a] == [x.shape for x in b]


def test_output_growth_mid_band_changes_nothing(monkeypatch):
    """Each task's output buffer starts at one row: the kernel stops before every TVE whose worst case
    does not fit, grows the buffer and resumes with the band's merge state (the previous visit's open
    ends) intact.  Same bits as the default capacity, merged or not, with and without end attributes."""
    from dataclasses import fields
    from motion_effects.tao.kernel import driver as kernel
    from motion_effects.tao.kernel.output import _alloc_out

    m, cam = tumbling_cube(), grid_camera(24, half=0.45, clip_start=4.9)
    run = kernel._run_bands

    def one_row_buffer(b_lo, b_hi, band_rows, ptr, lst, boxes, merge, O, P, G, C):
        return run(b_lo, b_hi, band_rows, ptr, lst, boxes, merge, _alloc_out(1, P[8]), P, G, C)

    for merge in (False, True):
        for ends in (False, True):
            ref = trace_object(m, cam, merge=merge, end_attributes=ends)
            monkeypatch.setattr(kernel, "_run_bands", one_row_buffer)
            got = trace_object(m, cam, merge=merge, end_attributes=ends)
            monkeypatch.undo()
            assert len(ref) > 1000
            for f in fields(got):
                if ends or f.name not in ("bary0", "bary1", "depth0", "depth1"):
                    assert np.array_equal(getattr(got, f.name), getattr(ref, f.name)), (merge, ends, f.name)


_JOIN_FIELDS = ("sample", "face", "interval", "interval1", "tau0", "tau1", "t0", "t1", "kind0", "kind1",
                "edge0", "edge1", "facing")


def _join_pieces(seg):
    """Plain Python: the pieces of merge=False joined where a face's piece ends at tau 1 of its
    interval on no edge and the same face's piece of the next interval, at the same pixel sample and
    facing, starts there at tau 0 (as merge=True joins them); rows of the fields compared."""
    names = _JOIN_FIELDS
    cols = [np.asarray(getattr(seg, n)).tolist() for n in names]
    rows = sorted(zip(*cols), key=lambda r: (r[0], r[1], r[2], r[4]))
    out = []
    for r in rows:
        r = dict(zip(names, r))
        last = out[-1] if out else None
        if (last is not None and last["sample"] == r["sample"] and last["face"] == r["face"]
                and last["facing"] == r["facing"] and last["interval1"] + 1 == r["interval"]
                and last["tau1"] == 1.0 and last["kind1"] == CROSS_SAMPLE and last["edge1"] == -1
                and r["tau0"] == 0.0 and r["kind0"] == CROSS_SAMPLE and r["edge0"] == -1):
            for n in ("interval1", "tau1", "t1", "kind1", "edge1"):
                last[n] = r[n]
        else:
            out.append(r)
    return [tuple(r[n] for n in names) for r in out]


def test_merged_segments_are_the_unmerged_pieces_joined():
    """merge=True gives exactly the pieces of merge=False joined across sample times, at every pixel
    sample of a pixel (3 per pixel here: the kernel's open-end maps are indexed per sample) and for
    a face that spins through many intervals (the Table 1 ball)."""
    from motion_effects.bench import scenes

    ball = scenes.fig1_ball(width=40, height=24, spp=3, tao_samples=12)
    m, cam = ball.objects[0].motion, ball.camera
    pieces = trace_object(m, cam, merge=False, end_attributes=False)
    merged = trace_object(m, cam, merge=True, end_attributes=False)
    joined = _join_pieces(pieces)
    assert len(pieces) - len(merged) > 2000       # many joins (4052): the test is not vacuous
    assert len({r[0] % 3 for r in joined}) == 3   # every sample slot of a pixel is hit
    got = sorted(zip(*[np.asarray(getattr(merged, n)).tolist() for n in _JOIN_FIELDS]),
                 key=lambda r: (r[0], r[1], r[2], r[4]))
    assert got == joined


def _hull_span(xs, ys, y0, y1):
    from motion_effects.tao.kernel.boxes import _hull_pairs, _slab_span

    hs = np.empty((15, 4))
    _hull_pairs(xs, ys, hs)
    return _slab_span(xs, ys, hs, y0, y1)


def _hull_span_reference(xs, ys, y0, y1):
    """Plain Python: the points in the slab and the crossings of its two lines by every segment."""
    xs_in = [x for x, y in zip(xs, ys) if y0 <= y <= y1]
    for a in range(6):
        for b in range(a + 1, 6):
            for yl in (y0, y1):
                if min(ys[a], ys[b]) < yl < max(ys[a], ys[b]):
                    xs_in.append(xs[a] + (yl - ys[a]) / (ys[b] - ys[a]) * (xs[b] - xs[a]))
    return (min(xs_in), max(xs_in)) if xs_in else (np.inf, -np.inf)


def test_hull_span_exact():
    # a triangle (0,0) (4,0) (0,4) moving by (2, 0): the hull's right edge runs from (6,0) to (2,4)
    xs = (0.0, 4.0, 0.0, 2.0, 6.0, 2.0)
    ys = (0.0, 0.0, 4.0, 0.0, 0.0, 4.0)
    assert _hull_span(xs, ys, 1.0, 2.0) == (0.0, 5.0)
    assert _hull_span(xs, ys, 3.5, 10.0) == (0.0, 2.5)      # the top edge (0,4)-(2,4) is inside
    lo, hi = _hull_span(xs, ys, 4.5, 5.0)                 # above every point
    assert lo > hi
    # all six on one line inside the slab; and the slab's lines through vertices
    assert _hull_span((3.0, 1.0, 2.0, 5.0, 4.0, 0.5), (1.0,) * 6, 0.0, 2.0) == (0.5, 5.0)
    assert _hull_span(xs, ys, 0.0, 0.0) == (0.0, 6.0)
    assert _hull_span(xs, ys, 4.0, 4.0) == (0.0, 2.0)
    # a segment whose slope overflows (height 5e-324, width 1000) is left out; its ends stay
    flat = (0.0, 1000.0, 500.0, 500.0, 500.0, 500.0)
    assert _hull_span(flat, (3.0, 3.0 + 5e-324, 7.0, 7.0, 7.0, 7.0), 2.5, 3.5) == (0.0, 1000.0)
    # random point sets: the reference's divisions per crossing, within rounding
    rng = np.random.default_rng(5)
    for i in range(300):
        px = tuple(rng.uniform(-50, 1300, 6))
        py = tuple(rng.uniform(-50, 800, 6)) if i % 3 else tuple(np.round(rng.uniform(-5, 20, 6)))
        y0 = float(rng.integers(-10, 20)) if i % 3 == 0 else float(rng.uniform(-60, 810))
        got = _hull_span(px, py, y0, y0 + 1.0)
        ref = _hull_span_reference(px, py, y0, y0 + 1.0)
        if ref[0] > ref[1]:
            assert got[0] > got[1]
        else:
            assert got == pytest.approx(ref, rel=0, abs=1e-9)


def test_row_spans_skip_only_samples_the_swept_triangle_misses(monkeypatch):
    """The kernel tests, row by row, only the columns of the convex hull of a TVE's six projected
    vertices: the segments are the same bits as testing its whole box, with far fewer tests."""
    from dataclasses import fields
    from motion_effects.bench import scenes
    from motion_effects.tao.kernel import driver as kernel

    ball = scenes.fig1_ball(width=96, height=54, spp=2, tao_samples=24)
    # (motion, camera, the most of the box samples the spans may keep: 0.58, 0.77, 0.59, 0.85 measured)
    cases = [(tumbling_cube(), grid_camera(24, half=0.45), 0.65),
             (tumbling_cube(), grid_camera(24, half=0.45, clip_start=4.9), 0.85),    # straddling TVEs
             (tumbling_cube(), Camera(np.eye(4), 20, 16, (-2.0, -1.6, 2.0, 1.6), projection="ORTHO"), 0.65),
             (ball.objects[0].motion, ball.camera, 0.9)]                           # small triangles, 2 spp
    for motion, cam, most in cases:
        stats = {}
        got = trace_object(motion, cam, stats=stats)
        monkeypatch.setattr(kernel, "_ROW_SPANS", False)
        box_stats = {}
        ref = trace_object(motion, cam, stats=box_stats)
        monkeypatch.undo()
        assert len(got) > 500
        for f in fields(got):
            assert np.array_equal(getattr(got, f.name), getattr(ref, f.name)), f.name
        assert box_stats["tests"] == box_stats["box_tests"] == stats["box_tests"]
        assert stats["tests"] < most * stats["box_tests"]


def test_stage_times_share_the_wall_time_of_the_trace():
    """stats splits the band tasks' wall time between the kernel proper, connecting traces and copying
    the parts into the result (time_output): each is positive on a trace with segments, and with the
    setup they add up to no more than the call's wall time."""
    import time
    from motion_effects.bench import scenes
    ball = scenes.fig1_ball(width=96, height=54, spp=2, tao_samples=24)
    stats = {}
    t = time.perf_counter()
    seg = trace_object(ball.objects[0].motion, ball.camera, stats=stats)
    wall = time.perf_counter() - t
    assert len(seg) > 1000 and stats["segments"] == len(seg)
    stages = [stats[k] for k in ("time_setup", "time_kernel", "time_connect", "time_output")]
    assert all(x > 0.0 for x in stages), stages
    assert sum(stages) <= wall


def test_direct_hits_are_the_general_paths_bits(monkeypatch):
    """Hits where one or two edges change sign once take a direct path to their segment; every field
    is the same bits as the general path's (cut sort, pieces, crossing search) gives, merged or not,
    with the near plane cutting, orthographic, and on the ball at 2 spp with end attributes."""
    from dataclasses import fields
    from motion_effects.bench import scenes
    from motion_effects.tao.kernel import driver as kernel

    ball = scenes.fig1_ball(width=96, height=54, spp=2, tao_samples=24)
    cases = [(tumbling_cube(), grid_camera(24, half=0.45), True),
             (tumbling_cube(), grid_camera(24, half=0.45, clip_start=4.9), False),
             (tumbling_cube(), Camera(np.eye(4), 20, 16, (-2.0, -1.6, 2.0, 1.6), projection="ORTHO"), True),
             (ball.objects[0].motion, ball.camera, True)]
    for motion, cam, merge in cases:
        got = trace_object(motion, cam, merge=merge)
        monkeypatch.setattr(kernel, "_DIRECT_HITS", False)
        ref = trace_object(motion, cam, merge=merge)
        monkeypatch.undo()
        assert len(got) > 500 and (got.kind0 == CROSS_EDGE).any() and (got.kind1 == CROSS_EDGE).any()
        for f in fields(got):
            assert np.array_equal(getattr(got, f.name), getattr(ref, f.name)), f.name


def test_without_end_attributes_every_other_field_is_the_same_bits(monkeypatch):
    from dataclasses import fields
    from motion_effects.tao.kernel import driver as kernel
    from motion_effects.tao.fragments import make_fragments
    from motion_effects.tao.soa import Segments, SkippedAttribute, SkippedAttributeError

    skipped = ("bary0", "bary1", "depth0", "depth1")
    cube, static = tumbling_cube(), square_motion([(0.2, 0.1, -1.0)], [0.0])
    cam = grid_camera(24, half=0.45, clip_start=4.9)   # the near plane cuts the cube: window ends too
    for rows in (1, kernel._band_rows(cam.width, cam.samples)):
        monkeypatch.setattr(kernel, "_band_rows", lambda width, spp, rows=rows: rows)
        for merge in (False, True):
            full = trace_object(cube, cam, merge=merge)
            lean = trace_object(cube, cam, merge=merge, end_attributes=False)
            assert len(full) > 1000 and ((full.kind1 == CROSS_WINDOW) & (full.tau1 > 0) & (full.tau1 < 1)).any()
            for f in fields(Segments):
                if f.name in skipped:
                    assert isinstance(getattr(lean, f.name), SkippedAttribute)
                else:
                    assert np.array_equal(getattr(lean, f.name), getattr(full, f.name)), (rows, merge, f.name)
    monkeypatch.undo()
    # reading one says what to change; take / concat keep them skipped; they take no memory
    with pytest.raises(SkippedAttributeError, match="segment field 'depth0' was not computed.*end_attributes=True"):
        np.asarray(lean.depth0)
    part = lean.take(lean.sample < 100)
    both = Segments.concat([part, part])
    assert isinstance(both.bary1, SkippedAttribute) and len(both) == 2 * len(part)
    assert lean.nbytes() == full.nbytes() - sum(getattr(full, name).nbytes for name in skipped)
    # a scene with a static object (its hits expanded per window) and the fragments made from both
    full = trace_scene([cube, static], cam, windows=[(0.25, 1.5)])
    lean = trace_scene([cube, static], cam, windows=[(0.25, 1.5)], end_attributes=False)
    assert set(np.unique(full.obj)) == {0, 1}
    fa = make_fragments(full, [cube, static], cam, 0.1)
    fb = make_fragments(lean, [cube, static], cam, 0.1)
    assert len(fa) > 1000
    for f in fields(fa):
        assert np.array_equal(getattr(fa, f.name), getattr(fb, f.name)), f.name


# ------------------------------------------------------------------------------------------------
def test_static_square_whole_window():
    m = square_motion([(0, 0, 0)], [3.0])
    cam = pixel_camera([(0.05, 0.03)])
    seg = trace_object(m, cam, windows=[(2.0, 7.5)])
    assert len(seg) == 1
    assert seg.t0[0] == 2.0 and seg.t1[0] == 7.5
    assert seg.kind0[0] == CROSS_WINDOW and seg.kind1[0] == CROSS_WINDOW
    assert seg.depth0[0] == pytest.approx(5.0, abs=1e-14)
    assert seg.facing[0] == 1
    assert np.allclose(seg.bary0.sum(axis=1), 1.0)
    # two disjoint windows: two segments, separate traces; no window: the single instant
    seg = trace_object(m, cam, windows=[(0.0, 1.0), (4.0, 5.0)])
    assert sorted(zip(seg.t0, seg.t1)) == [(0.0, 1.0), (4.0, 5.0)]
    assert len(set(seg.trace)) == 2
    seg = trace_object(m, cam)
    assert len(seg) == 1 and seg.t0[0] == 3.0 and seg.t1[0] == 3.0


def test_slide_in_plane_exact_trace():
    # unit square [-1,1]^2 at distance 5 sliding +4 in x over one interval; the ray through
    # (1.5, 0.3, -5) is inside while -1 + 4t <= 1.5 <= 1 + 4t: t in [0.125, 0.625]
    m = square_motion([(0, 0, 0), (4, 0, 0)], [0.0, 1.0])
    cam = pixel_camera([(0.3, 0.06)])
    seg = trace_object(m, cam)
    assert len(seg) == 2  # crosses the diagonal, so two faces
    assert len(set(seg.trace)) == 1
    (t0, t1, total), = trace_intervals(seg)
    assert abs(t0 - 0.125) < 1e-15 and abs(t1 - 0.625) < 1e-15
    assert abs(total - 0.5) < 1e-15
    order = np.argsort(seg.t0)
    assert seg.t1[order[0]] == seg.t0[order[1]]  # the diagonal crossing is one exact root
    assert seg.kind1[order[0]] == CROSS_EDGE and seg.kind0[order[1]] == CROSS_EDGE
    assert seg.edge1[order[0]] == seg.edge0[order[1]]
    assert np.allclose(seg.depth0, 5.0) and np.allclose(seg.depth1, 5.0)
    assert np.all(seg.facing == 1)


def test_slide_with_window_and_frames():
    # same motion over frames 10..14 (4 frames), window 11..12.5
    m = square_motion([(0, 0, 0), (4, 0, 0)], [10.0, 14.0])
    cam = pixel_camera([(0.3, 0.06)])
    seg = trace_object(m, cam, windows=[(11.0, 12.5)])
    (t0, t1, total), = trace_intervals(seg)
    assert t0 == 11.0 and abs(t1 - 12.5) < 1e-14
    seg = trace_object(m, cam, windows=[(8.0, 30.0)])  # clamps to the sampled range
    (t0, t1, total), = trace_intervals(seg)
    assert abs(t0 - 10.5) < 1e-14 and abs(t1 - 12.5) < 1e-14
    seg = trace_object(m, cam, windows=[(0.0, 5.0)])  # outside: nothing is tested
    stats = {}
    seg = trace_object(m, cam, windows=[(0.0, 5.0)], stats=stats)
    assert len(seg) == 0 and stats["tests"] == 0


def test_motion_toward_camera():
    # depth 5 -> 3 over the window; the ray (0.25, 0, -1) meets x = 1 at depth 4: from t = 0.5 on
    m = square_motion([(0, 0, 0), (0, 0, 2)], [0.0, 1.0])
    cam = pixel_camera([(0.25, 0.0)])
    seg = trace_object(m, cam)
    (t0, t1, total), = trace_intervals(seg)
    assert abs(t0 - 0.5) < 1e-15 and t1 == 1.0
    first = np.argmin(seg.t0)
    last = np.argmax(seg.t1)
    assert abs(seg.depth0[first] - 4.0) < 1e-14 and abs(seg.depth1[last] - 3.0) < 1e-14
    # the centre ray sees the whole window, depth 5 -> 3
    cam = pixel_camera([(0.0, 0.125)])
    seg = trace_object(m, cam)
    (t0, t1, total), = trace_intervals(seg)
    assert t0 == 0.0 and t1 == 1.0 and total == 1.0


def test_cancel_and_progress():
    m = square_motion([(0, 0, 0), (4, 0, 0)], [0.0, 1.0])
    cam = grid_camera(8)
    with pytest.raises(TraceCancelled):
        trace_object(m, cam, should_cancel=lambda: True)
    seen = []
    trace_object(m, cam, progress=seen.append)
    assert seen and seen[-1] == 1.0 and all(0.0 <= x <= 1.0 for x in seen)


def test_cancel_between_band_tasks_stops_cleanly():
    # cancelled after a few of the band tasks: the running ones finish, the rest never start, and the
    # next trace is whole
    m, cam = tumbling_cube(), grid_camera(256, half=0.45)   # 8 rows per band, ~10 band tasks
    calls = []

    def cancel_late():
        calls.append(1)
        return len(calls) > 3
    with pytest.raises(TraceCancelled):
        trace_object(m, cam, should_cancel=cancel_late)
    assert len(calls) == 4
    seg = trace_object(m, cam)
    assert np.array_equal(seg.trace, connect_traces(seg))


def test_trace_scene_two_objects_unique_trace_ids():
    a = square_motion([(0, 0, 0), (4, 0, 0)], [0.0, 1.0], name="a")
    b = square_motion([(0, 0, -1), (4, 0, -1)], [0.0, 1.0], name="b")
    cam = pixel_camera([(0.3, 0.06)])
    seg = trace_scene([a, b], cam, windows=None)
    assert set(seg.obj) == {0, 1}
    assert len(set(seg.trace[seg.obj == 0]) & set(seg.trace[seg.obj == 1])) == 0
    assert same_partition(seg.trace, connect_traces(seg))


def _segments(rows):
    from motion_effects.tao.soa import Segments
    s = Segments.empty(len(rows))
    for k, r in enumerate(rows):
        for name, v in r.items():
            getattr(s, name)[k] = v
    return s


def test_connect_traces_rules():
    S, E, W = CROSS_SAMPLE, CROSS_EDGE, CROSS_WINDOW
    base = dict(sample=0, obj=0, facing=1)
    rows = [
        dict(base, face=1, interval=0, tau0=0.2, tau1=1.0, t0=0.2, t1=1.0, kind0=W, kind1=S),          # 0
        dict(base, face=1, interval=1, tau0=0.0, tau1=0.4, t0=1.0, t1=1.4, kind0=S, kind1=E, edge1=7),  # 1
        dict(base, face=2, interval=1, tau0=0.4, tau1=0.9, t0=1.4, t1=1.9, kind0=E, kind1=E, edge0=7,
             edge1=9),                                                                                  # 2
        dict(base, face=3, interval=1, tau0=0.4, tau1=0.5, t0=1.4, t1=1.5, kind0=E, kind1=W, edge0=8),  # 3
        dict(base, face=4, interval=1, tau0=0.9, tau1=1.0, t0=1.9, t1=2.0, kind0=E, kind1=W, edge0=9,
             facing=-1),                                                                                # 4 (edge rule ignores facing)
        dict(base, face=5, interval=1, tau0=0.1, tau1=0.3, t0=1.1, t1=1.3, kind0=E, kind1=E, edge0=3,
             edge1=4),                                                                                  # 5
        dict(base, face=6, interval=1, tau0=0.1, tau1=0.3, t0=1.1, t1=1.3, kind0=E, kind1=E, edge0=3,
             edge1=4),                                                                                  # 6 silhouette pair with 5
        dict(base, face=1, interval=1, tau0=0.0, tau1=0.5, t0=1.0, t1=1.5, kind0=W, kind1=W),          # 7 window start
        dict(base, sample=1, face=1, interval=1, tau0=0.0, tau1=0.4, t0=1.0, t1=1.4, kind0=S, kind1=S),  # 8 other sample
        # through a vertex: different edges named, unmatched otherwise -> joined by time and facing
        dict(base, face=10, interval=2, tau0=0.1, tau1=0.5, t0=2.1, t1=2.5, kind0=W, kind1=E, edge1=-1),  # 9
        dict(base, face=12, interval=2, tau0=0.5, tau1=0.9, t0=2.5, t1=2.9, kind0=E, kind1=W, edge0=-1),  # 10
    ]
    tr = connect_traces(_segments(rows))
    assert tr[0] == tr[1] == tr[2] == tr[4]
    assert len({tr[0], tr[3], tr[5], tr[6], tr[7], tr[8]}) == 6
    assert tr[9] == tr[10] and tr[9] != tr[0]
    assert tr.min() == 0 and len(set(tr.tolist())) == tr.max() + 1


@pytest.mark.parametrize("seed", range(4))
def test_band_connect_equals_connect_traces_on_crowded_samples(seed):
    # connect_local (each band's ids, in the kernel) against connect_traces on segment soups made to
    # stress its per-sample regions: few samples, up to 200 segments each, a handful of edges and
    # times, so that regions fill up, probes wrap around, one end meets several starts, and every
    # kind of end (edge, sample time, window) and the leftover rules occur
    from motion_effects.tao.soa import Segments
    from motion_effects.tao.traces import connect_local
    rng = np.random.default_rng(seed)
    q_lo, q_hi = 40, 46
    n = 900
    s = Segments.empty(n)
    s.sample[:] = rng.integers(q_lo, q_hi, n)
    s.obj[:] = 0
    s.face[:] = rng.integers(0, 4, n)
    s.interval[:] = rng.integers(0, 3, n)
    s.interval1[:] = s.interval
    kinds = np.array([CROSS_EDGE, CROSS_SAMPLE, CROSS_WINDOW], np.int8)
    s.kind0[:] = kinds[rng.integers(0, 3, n)]
    s.kind1[:] = kinds[rng.integers(0, 3, n)]
    s.tau0[:] = np.where(s.kind0 == CROSS_SAMPLE, 0.0, 0.5)
    s.tau1[:] = np.where(s.kind1 == CROSS_SAMPLE, 1.0, 0.5)
    times = np.array([0.25, 0.5, 1.0, 1.5])
    s.t0[:] = times[rng.integers(0, 4, n)]
    s.t1[:] = times[rng.integers(0, 4, n)]
    # half the edge crossings on edge 3, whose probes start at 0.85 of a region: they wrap around
    edges, p = np.arange(-1, 5), [0.1, 0.1, 0.1, 0.1, 0.5, 0.1]
    s.edge0[:] = np.where(s.kind0 == CROSS_WINDOW, -1, rng.choice(edges, n, p=p))
    s.edge1[:] = np.where(s.kind1 == CROSS_WINDOW, -1, rng.choice(edges, n, p=p))
    s.facing[:] = rng.choice(np.array([-1, 1], np.int8), n)
    ids, n_traces = connect_local(n, q_lo, q_hi, s.sample, s.obj, s.face, s.interval, s.interval1, s.tau0,
                                  s.tau1, s.t0, s.t1, s.kind0, s.kind1, s.edge0, s.edge1, s.facing)
    expect = connect_traces(s)
    assert np.array_equal(ids, expect)
    assert n_traces == expect.max() + 1
    joined = n - n_traces
    assert joined > n // 3, joined   # the soup really joins


def test_two_windows_inside_one_interval_and_point_window():
    m = square_motion([(0, 0, 0), (4, 0, 0)], [0.0, 1.0])
    cam = pixel_camera([(0.3, 0.06)])
    seg = trace_object(m, cam, windows=[(0.3, 0.5), (0.1, 0.2)])
    iv = trace_intervals(seg)
    assert len(iv) == 2
    assert abs(iv[0][0] - 0.125) < 1e-15 and iv[0][1] == 0.2
    assert iv[1][0] == 0.3 and iv[1][1] == 0.5
    assert set(seg.kind0[seg.t0 == 0.3].tolist()) == {CROSS_WINDOW}
    # an instant: one zero-length segment, on exactly one face, at exactly that time
    for t in (0.3, 0.125, 0.625, 0.0):
        seg = trace_object(m, cam, windows=[(t, t)])
        inside = 0.125 <= t < 0.625
        assert len(seg) == int(inside), t
        if inside:
            assert seg.t0[0] == t and seg.t1[0] == t


def test_trace_scene_per_object_windows():
    a = square_motion([(0, 0, 0), (4, 0, 0)], [0.0, 1.0], name="a")
    b = square_motion([(0, 0, -1), (4, 0, -1)], [0.0, 1.0], name="b")
    cam = pixel_camera([(0.3, 0.06)])
    seg = trace_scene([a, b], cam, windows=[[(0.0, 0.25)], None])
    assert seg.t1[seg.obj == 0].max() == 0.25
    assert seg.t1[seg.obj == 1].max() > 0.25
    with pytest.raises(ValueError, match="one entry per object"):
        trace_scene([a, b], cam, windows=[[(0.0, 0.25)]])


def test_refuses_clearly_when_segments_would_not_fit(monkeypatch):
    from motion_effects.tao.kernel import driver as kernel
    m = square_motion([(0, 0, 0), (4, 0, 0)], [0.0, 1.0], name="Huge")
    cam = grid_camera(8, half=0.3)
    monkeypatch.setattr(kernel, "_available_memory", lambda: 1000)
    with pytest.raises(MemoryError, match="Huge.*GiB"):
        trace_object(m, cam)
    monkeypatch.setattr(kernel, "_available_memory", lambda: None)
    assert len(trace_object(m, cam)) > 0


@pytest.mark.parametrize("order", ["reversed", "random"])
def test_sort_starts_fallback_is_a_stable_sort_by_object_then_time(order):
    """_sort_starts' insertion sort gives up on badly ordered groups (past 32 shifts per element) and
    merge-sorts instead: both must give the stable (object, t0) order, ties in index order."""
    from motion_effects.tao.traces import _merge_sort_starts, _sort_starts
    rng = np.random.default_rng(7)
    k = 600
    obj = rng.integers(0, 3, k).astype(np.int64)
    t0 = rng.integers(0, 40, k).astype(np.float64) / 8.0   # many exact ties
    if order == "reversed":
        by = np.lexsort((t0, obj))[::-1]
        obj, t0 = obj[by].copy(), t0[by].copy()
    pad = 5                                                  # the group starts at a = pad
    obj_p = np.concatenate([np.full(pad, 9), obj])
    t0_p = np.concatenate([np.full(pad, -1.0), t0])
    expect = np.lexsort((np.arange(k), t0, obj))
    for fn in (_sort_starts, _merge_sort_starts):
        key_o, key_t, idx = np.empty(k, np.int64), np.empty(k), np.empty(k, np.int64)
        fn(pad, k, obj_p, t0_p, key_o, key_t, idx)
        assert np.array_equal(idx, expect), fn
        assert np.array_equal(key_o, obj[expect]) and np.array_equal(key_t, t0[expect])
