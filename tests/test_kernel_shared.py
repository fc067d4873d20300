"""The candidate boxes a preparation makes once for every band of rows (tao.kernel.prepare_object
.share, effects/render.py): the same segments, bit for bit and in the same order, as a preparation
that makes them again in each band; their bytes counted once in the memory budget."""

import numpy as np
import pytest

from motion_effects.bench import scenes
from motion_effects.effects.render import render
from motion_effects.tao.kernel import driver, prepare_object, trace_object

FIELDS = ("sample", "obj", "face", "interval", "interval1", "tau0", "tau1", "t0", "t1", "facing", "kind0",
          "kind1", "edge0", "edge1", "trace")
BANDS = ((0, 5), (5, 6), (6, 17), (17, 30), (30, 36))


def _wave(width=64, height=36, spp=2):
    sc = scenes.wave_mesh(2000, width, height, spp, 12, 0.1)
    return sc, sc.objects[0].motion, sc.camera


def _assert_same(a, b):
    assert len(a) == len(b)
    for f in FIELDS:
        assert np.array_equal(getattr(a, f), getattr(b, f)), f


@pytest.mark.parametrize("chunk_bytes", [None, 20_000])
def test_shared_boxes_give_every_band_the_segments_of_a_fresh_preparation(monkeypatch, chunk_bytes):
    if chunk_bytes is not None:
        # several chunks of intervals (their traces connected afterwards)
        monkeypatch.setattr(driver, "_CHUNK_COEFF_BYTES", chunk_bytes)
    sc, m, cam = _wave()
    win = [(9.2, 10.0)]
    shared = prepare_object(m, cam, windows=win, end_attributes=False)
    nbytes = shared.share()
    assert shared.shared is not None and len(shared.shared) == len(list(shared.chunks()))
    assert (len(shared.shared) == 1) if chunk_bytes is None else len(shared.shared) > 1
    assert 0 < nbytes <= 16 * shared.ints.shape[0] * shared.faces.shape[0]
    total = 0
    for rows in BANDS:
        fresh = prepare_object(m, cam, windows=win, end_attributes=False)
        want = trace_object(m, cam, windows=win, end_attributes=False, prepared=fresh, rows=rows)
        got = trace_object(m, cam, windows=win, end_attributes=False, prepared=shared, rows=rows)
        assert fresh.shared is None
        _assert_same(got, want)
        total += len(got)
    assert total > 0
    # and small rectangles (a need-driven trace) inside the bands, over two sets of windows
    regions = [([(9.2, 9.6)], [(3, 2, 20, 9), (40, 0, 64, 36)]), ([(9.6, 10.0)], [(10, 10, 30, 30)])]
    for rows in BANDS:
        fresh = prepare_object(m, cam, windows=win, end_attributes=False)
        want = trace_object(m, cam, windows=win, end_attributes=False, regions=regions, prepared=fresh, rows=rows)
        got = trace_object(m, cam, windows=win, end_attributes=False, regions=regions, prepared=shared, rows=rows)
        _assert_same(got, want)


def test_rows_meeting_is_every_candidate_reaching_into_the_rows():
    rng = np.random.default_rng(3)
    n = 500
    boxes = np.empty((n, 5), np.int64)
    boxes[:, 0] = rng.integers(0, 50, n)
    boxes[:, 1] = boxes[:, 0] + rng.integers(-3, 20, n)       # some empty (c1 < c0)
    boxes[:, 2] = rng.integers(0, 40, n)
    boxes[:, 3] = boxes[:, 2] + rng.integers(-2, 30, n)       # some empty, some tall
    boxes[:, 4] = rng.integers(0, 3, n)
    sb = driver._SharedBoxes(boxes)
    ok = (boxes[:, 1] >= boxes[:, 0]) & (boxes[:, 3] >= boxes[:, 2])
    assert sb.nbytes == 16 * int(ok.sum()) and sb.cols.dtype == np.int16
    for r0, r1 in ((0, 0), (0, 69), (5, 9), (39, 39), (60, 80), (70, 90)):
        rows, got = sb.rows_meeting(r0, r1)
        want = np.flatnonzero(ok & (boxes[:, 2] <= r1) & (boxes[:, 3] >= r0))
        assert np.array_equal(rows, want) and rows.dtype == np.int64
        assert np.array_equal(got, boxes[want]) and got.dtype == np.int64 and got.flags.c_contiguous


def test_share_refuses_more_than_max_bytes():
    sc, m, cam = _wave(32, 18, 1)
    prep = prepare_object(m, cam, end_attributes=False)
    bound = 16 * prep.ints.shape[0] * prep.faces.shape[0]
    assert prep.share(bound - 1) == 0 and prep.shared is None
    assert 0 < prep.share(bound) <= bound and prep.shared is not None


def test_render_counts_the_shared_boxes_once_and_the_image_is_the_same(monkeypatch):
    import motion_effects.effects.render as R
    sc, m, cam = _wave(48, 27, 1)
    sc.settings.memory_budget = None
    st_one: dict = {}
    ref = render(sc, stats=st_one, dtype=np.float64)
    assert st_one["shared_bytes"] > 0 and st_one["peak_bytes"] > st_one["shared_bytes"]
    # several bands, the boxes shared by all of them, then made band by band: the same image
    sc.settings.memory_budget = 16 * 200 * 2**20
    monkeypatch.setattr(R, "_band_workers", lambda *a: 2)
    for cap, shared in ((R.SHARED_KERNEL_BYTES, True), (0, False)):
        monkeypatch.setattr(R, "SHARED_KERNEL_BYTES", cap)
        monkeypatch.setattr(R._BandPlanner, "next", lambda self, o0, budget=None: min(self.H, o0 + 4))
        st: dict = {}
        got = render(sc, stats=st, dtype=np.float64)
        assert st["bands"] >= 6
        # (shared_bytes counts the need masks too: the blur's footprint needs give the wave one)
        assert st["mask_bytes"] == st_one["mask_bytes"] > 0
        boxes = st["shared_bytes"] - st["mask_bytes"]
        assert (boxes == st_one["shared_bytes"] - st_one["mask_bytes"] > 0) if shared else boxes == 0
        # counted once in what the bands held at once (the base), not once per band
        assert st["peak_bytes"] >= st["shared_bytes"]
        for name in ref:
            assert np.array_equal(ref[name], got[name]), name
