"""The kernel's tile mask (tao.kernel.trace_object(mask=), effects.need.interval_mask): a pixel sample
is traced over the TAO intervals its tile's mask needs, and gets exactly the segments a region of its
pixel over the windows made of those intervals gives it, bit for bit."""

import numpy as np
import pytest

from motion_effects.bench import scenes
from motion_effects.effects import render as render_module
from motion_effects.effects.need import NeedGrid, interval_mask, needed_segments
from motion_effects.tao.kernel import prepare_object, trace_object

KEYS = ("sample", "face", "interval", "interval1", "tau0", "tau1", "t0", "t1", "facing", "kind0", "kind1",
        "edge0", "edge1", "obj")


def _wave(width=64, height=36, spp=2):
    sc = scenes.wave_mesh(2000, width, height, spp, 12, 0.1)
    return sc.objects[0].motion, sc.camera


def _rows(seg):
    keys = [getattr(seg, k) for k in KEYS]
    order = np.lexsort(keys[::-1])
    return [k[order] for k in keys]


def _assert_same_sets(a, b):
    assert len(a) == len(b)
    for name, x, y in zip(KEYS, _rows(a), _rows(b)):
        assert np.array_equal(x, y), name


def _tiles(cam, tile):
    return -(-cam.width // tile), -(-cam.height // tile)


def test_a_mask_needing_everything_is_the_trace_without_one():
    m, cam = _wave()
    tile = 4
    nx, ny = _tiles(cam, tile)
    win = [(9.25, 10.0)]
    ones = np.ones((nx * ny, m.times.shape[0] - 1), np.uint8)
    for rows in (None, (5, 17)):
        want = trace_object(m, cam, windows=win, end_attributes=False, rows=rows)
        got = trace_object(m, cam, windows=win, end_attributes=False, rows=rows, mask=(ones, tile))
        assert len(want) > 1000
        for k in KEYS + ("trace",):     # the same segments in the same order
            assert np.array_equal(getattr(want, k), getattr(got, k)), k


@pytest.mark.parametrize("ends", [False, True])
def test_each_tile_gets_the_segments_of_a_region_over_its_needed_intervals(ends):
    m, cam = _wave()
    tile = 8
    nx, ny = _tiles(cam, tile)
    times = m.times
    n_int = times.shape[0] - 1
    win = [(9.25, 10.0)]           # the object's windows: cut inside an interval
    rng = np.random.default_rng(7)
    M = (rng.random((nx * ny, n_int)) < 0.55).astype(np.uint8)
    M[0] = 0                        # a tile that needs nothing
    M[1] = 1                        # one that needs everything
    got = trace_object(m, cam, windows=win, end_attributes=ends, mask=(M, tile))
    # the same by regions: tiles with the same intervals in one region, over the windows those
    # intervals make inside the object's windows
    regions = {}
    for t in range(nx * ny):
        key = M[t].tobytes()
        x0, y0 = (t % nx) * tile, (t // nx) * tile
        regions.setdefault(key, []).append((x0, y0, min(x0 + tile, cam.width), min(y0 + tile, cam.height)))
    plan = []
    for key, rects in regions.items():
        need = np.frombuffer(key, np.uint8)
        w = []
        for g in np.flatnonzero(need):
            lo, hi = max(float(times[g]), win[0][0]), min(float(times[g + 1]), win[0][1])
            if hi > lo:
                w.append((lo, hi))
        if w:
            plan.append((w, rects))
    prep = prepare_object(m, cam, windows=win, end_attributes=ends)
    want = trace_object(m, cam, windows=win, end_attributes=ends, regions=plan, prepared=prep)
    assert len(got) > 1000
    _assert_same_sets(got, want)
    if ends:
        a, b = _rows(got), _rows(want)
        assert np.array_equal(a[0], b[0])
    # and banded (rows): the same segments as the whole image's in those rows
    total = 0
    for rows in ((0, 7), (7, 20), (20, 36)):
        part = trace_object(m, cam, windows=win, end_attributes=ends, mask=(M, tile), rows=rows)
        px = got.sample // cam.samples // cam.width
        sel = np.flatnonzero((px >= rows[0]) & (px < rows[1]))
        _assert_same_sets(part, got.take(sel))
        total += len(part)
    assert total == len(got)


def test_a_mask_of_the_wrong_shape_names_the_object():
    m, cam = _wave()
    with pytest.raises(ValueError, match="trace mask .* shape"):
        trace_object(m, cam, windows=[(9.2, 10.0)], mask=(np.ones((3, 3), np.uint8), 4))


def test_interval_mask_keeps_every_interval_of_a_needed_segment():
    # a need grid of rectangle needs over a few bins: every segment needed_segments keeps lies in
    # intervals the mask needs at its tile
    m, cam = _wave(96, 54, 1)
    dt = 0.1
    needs = [(9.3, 9.5, np.array([[10, 5, 30, 20], [60, 40, 90, 54]])), (9.8, 10.0, np.array([[0, 0, 20, 54]]))]
    grid = NeedGrid(needs, cam, dt)
    M, tile = interval_mask(grid, m.times)
    assert M.shape == (grid.tx * grid.ty, m.times.shape[0] - 1) and tile == grid.tile
    seg = trace_object(m, cam, windows=[(9.0, 10.0)], end_attributes=False)
    keep = needed_segments(needs, cam, dt, (0, cam.height), seg.sample, seg.t0, seg.t1, grid=grid)
    # the grid made once gives what a grid made per call gives
    assert np.array_equal(keep, needed_segments(needs, cam, dt, (0, cam.height), seg.sample, seg.t0, seg.t1))
    k = np.flatnonzero(keep)
    assert 100 < k.shape[0] < len(seg)
    px = seg.sample[k] // cam.samples
    t = (px // cam.width // tile) * grid.tx + (px % cam.width) // tile
    # a kept segment's intervals: at least one of them needed at its tile
    lo, hi = seg.interval[k], seg.interval1[k]
    any_needed = np.zeros(k.shape[0], bool)
    for g in range(M.shape[1]):
        any_needed |= (lo <= g) & (hi >= g) & (M[t, g] == 1)
    assert any_needed.all()
    # a need anywhere needs its intervals on every tile
    grid2 = NeedGrid(needs + [(9.0, 9.1, None)], cam, dt)
    M2, _ = interval_mask(grid2, m.times)
    g_any = np.flatnonzero((m.times[:-1] <= 9.1) & (m.times[1:] >= 9.0))
    assert g_any.shape[0] > 0 and (M2[:, g_any] == 1).all()
    assert np.array_equal(np.delete(M2, g_any, axis=1), np.delete(M, g_any, axis=1))


def test_a_masked_render_is_the_region_render(monkeypatch):
    # the ball with speed lines (need-driven): the tile mask in place of the plan's regions
    # gives the same image and emits the same fragments, from fewer segments
    sc = scenes.fig1_ball(160, 90, 1, 80, 0.2)
    masked_stats, region_stats = {}, {}
    got = render_module.render(sc, stats=masked_stats, dtype=np.float64)
    monkeypatch.setattr(render_module, "TRACE_MASK", False)
    want = render_module.render(sc, stats=region_stats, dtype=np.float64)
    assert masked_stats["n_masked_traces"] >= 1 and region_stats.get("n_masked_traces", 0) == 0
    assert region_stats["n_trace_regions"] > 10
    assert masked_stats["n_emitted"] == region_stats["n_emitted"] > 100
    assert masked_stats["n_segments"] < region_stats["n_segments"]
    for name in want:
        d = np.abs(want[name] - got[name])
        assert d.max() <= 1e-6, (name, d.max())


def test_a_mask_too_large_falls_back_to_the_plan(monkeypatch):
    from motion_effects.effects import need
    sc = scenes.fig1_ball(160, 90, 1, 80, 0.2)
    masked = render_module.render(sc, dtype=np.float64)
    monkeypatch.setattr(need, "MASK_BYTES", 100)
    st = {}
    got = render_module.render(sc, stats=st, dtype=np.float64)
    assert st.get("n_masked_traces", 0) == 0 and st["n_trace_regions"] > 10
    # (the grid still made once for needed_segments: counted)
    assert st["mask_bytes"] > 0
    for name in masked:
        assert np.abs(masked[name] - got[name]).max() <= 1e-6, name


def test_row_estimates_of_a_masked_trace_follow_its_segments():
    # the issue's ball at 320x180: the estimate counts the needed tiles' rows only, within a small
    # factor of what the masked trace makes there, and below the regions' estimate
    from motion_effects.effects.limits import row_estimates
    from motion_effects.effects.need import NeedGrid, interval_mask, scene_needs, object_needs, trace_plan
    sc = scenes.fig1_ball(320, 180, 1, 160, 0.1)
    obj, cam, dt = sc.objects[0], sc.camera, sc.settings.dt
    frame = sc.settings.frame
    window = [(0.0, frame)]
    from motion_effects.effects.seeds import make_seed_fn
    needs = object_needs(obj.name, obj.effects, frame, dt, cam, obj.motion,
                         lambda inst, params: make_seed_fn(obj.motion, params), [])
    needs = scene_needs([needs], [window], dt)
    plan = trace_plan(needs, window, cam, dt)
    mask = interval_mask(NeedGrid(needs, cam, dt), obj.motion.times)
    f_m, s_m = row_estimates(obj.motion, cam, window, dt, mask=mask)
    f_r, s_r = row_estimates(obj.motion, cam, window, dt, regions=plan)
    seg = trace_object(obj.motion, cam, windows=window, end_attributes=False, mask=mask)
    rows = np.bincount(seg.sample // cam.samples // cam.width, minlength=cam.height)
    assert len(seg) > 1000
    assert 0.5 * len(seg) < s_m.sum() < 4.0 * len(seg), (s_m.sum(), len(seg))
    assert s_m.sum() < s_r.sum() and f_m.sum() < f_r.sum()
    # no estimate where no tile row is needed
    M, tile = mask
    needed_rows = np.repeat(M.reshape(-(-cam.height // tile), -(-cam.width // tile), -1).any(axis=(1, 2)), tile)
    assert np.all(s_m[~needed_rows[:cam.height]] == 0) and np.all(rows[~needed_rows[:cam.height]] == 0)
