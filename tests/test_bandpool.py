"""Two bands of pixel rows at once (effects/bandpool.py, effects/render.py _band_workers): the same
image and the same plan as one band at a time, results taken in order, Blender's callbacks only
from the calling thread, cancel and failures as before."""

import dataclasses
import threading
import time

import numpy as np
import pytest

from motion_effects.bench import scenes
from motion_effects.effects import api
from motion_effects.effects import render as render_module
from motion_effects.effects.bandpool import BandPool, threadsafe_numba
from motion_effects.effects.render import _band_workers, _held_at_once, render
from motion_effects.effects.scene import EffectInstance, Light, Material, ObjectSnapshot, RenderSettings, SceneSnapshot
from motion_effects.tao.camera import Camera, look_at, perspective_frame
from motion_effects.tao.kernel import TraceCancelled
from motion_effects.tao.motion import MotionData
from test_tiles import _assert_bit_identical as _same, _render as render_tiles


def _ball(width=160, height=90, spp=2):
    """The issue-18 ball (speed lines + blur) with a still, lit object crossing its path (instant)."""
    verts, faces, _ = scenes.uv_sphere(1.0, 32, 20)
    times, pos = scenes.issue18_roll(verts, per_frame=2)
    effects = [EffectInstance("SPEED_LINES", window_past=20.0, name="Lines"),
               EffectInstance("MOTION_BLUR", window_past=2.0, name="Blur")]
    ball = ObjectSnapshot("Ball", MotionData("Ball", faces, times, pos),
                          material=Material(base_color=(0.8, 0.3, 0.1)), effects=effects)
    v2, f2, _ = scenes.uv_sphere(0.8, 12, 8)
    still = ObjectSnapshot("Still", MotionData("Still", f2, np.array([30.0]), (v2 + [1.0, -2.0, 0.3])[None]),
                           material=Material(base_color=(0.2, 0.5, 0.9)))
    cam = Camera(look_at((0.0, -16.0, 0.0), (0.0, 0.0, 0.0), up=(0, 0, 1)), width, height,
                 perspective_frame(width, height), samples=spp)
    return SceneSnapshot(cam, [ball, still], lights=[Light("SUN", direction=(0.3, 0.6, -1.0), energy=3.0)],
                         settings=RenderSettings(frame=30.0, dt=0.1, world_color=(0.05, 0.05, 0.05),
                                                 filter="BLACKMAN_HARRIS", filter_width=1.5))


@pytest.fixture
def two_bands_at_once(monkeypatch):
    """Every render of the test uses two workers (not only those of PARALLEL_MIN_SAMPLES or more)."""
    monkeypatch.setattr(render_module, "PARALLEL_MIN_SAMPLES", 0)


def _render(sc, budget=None, **kw):
    return render_tiles(sc, budget, **kw)


def test_workers_follow_size_programs_and_the_threading_layer(monkeypatch):
    traced = [(0, None, [EffectInstance("MOTION_BLUR", window_past=2.0)], "WORLD")]
    # a threadsafe numba layer (omp, tbb) lets two bands run at once; numba's workqueue aborts on it
    want = 2 if threadsafe_numba() else 1
    assert _band_workers(render_module.PARALLEL_MIN_SAMPLES, traced) == want
    assert _band_workers(render_module.PARALLEL_MIN_SAMPLES - 1, traced) == 1
    scripted = [(0, None, [EffectInstance("MOTION_BLUR", window_past=2.0), EffectInstance("MY_SCRIPT")], "WORLD")]
    assert _band_workers(10 ** 7, scripted) == 1
    monkeypatch.setattr(render_module, "BAND_WORKERS", 1)
    assert _band_workers(10 ** 7, traced) == 1


def test_bytes_held_at_once_add_the_bands_that_overlapped():
    base = 100
    done = [(0.0, 2.0, 300), (1.0, 3.0, 250), (3.0, 4.0, 400)]
    # band 0 ran beside band 1: 300 + (250 - 100); band 2 beside none (they touch at 3.0 only)
    assert [_held_at_once(done, k, base) for k in range(3)] == [450, 450, 400]


# Where numba's threading layer is not threadsafe (workqueue) renders keep one band at a time: the
# tests below then check that fallback (the same image, one band) instead of two at once.
AT_ONCE = threadsafe_numba()


def test_two_bands_at_once_give_the_one_band_image_and_plan(two_bands_at_once, monkeypatch):
    sc = _ball()
    monkeypatch.setattr(render_module, "BAND_WORKERS", 1)
    ref, one = _render(sc)
    assert one["bands"] == 1
    monkeypatch.setattr(render_module, "BAND_WORKERS", 2)
    got, two = _render(sc)
    # rows per band at most a quarter of the image: both workers busy
    assert two["bands"] >= 4 if AT_ONCE else two["bands"] == 1
    _same(ref, got)
    # (counts of work differ: each band also makes the filter's reach rows beside its own)
    for key in ("n_lean_objects", "n_adaptive_objects", "n_objects_traced", "n_objects_instant"):
        assert two.get(key) == one.get(key), key
    # under a budget: each band keeps to half of it, so both at once keep to all of it (a third of
    # the one band's peak: the output images and the shared kernel arrays are held whole by both)
    budget = one["peak_bytes"] // 3
    got_b, banded = _render(sc, budget)
    assert banded["bands"] >= 6 and banded["peak_bytes"] <= budget
    _same(ref, got_b)
    # the plan is decided in band order, whatever thread finished first: the same bands and counts
    _, again = _render(sc, budget)
    for key in ("bands", "n_segments", "n_fragments", "n_chunks", "n_emitted", "peak_bytes"):
        if key == "peak_bytes":
            continue    # an upper bound from the bands' times: which ran beside which may differ
        assert again[key] == banded[key], key


def test_callbacks_and_band_writes_stay_on_the_calling_thread(two_bands_at_once):
    sc = _ball(120, 68, 2)
    me = threading.get_ident()
    threads = set()
    rows = []

    def progress(f, message=""):
        threads.add(threading.get_ident())

    def should_cancel():
        threads.add(threading.get_ident())
        return False

    def on_band(o0, o1, layers):
        threads.add(threading.get_ident())
        rows.append((o0, o1))

    ref, _ = _render(sc)
    sc.settings.memory_budget = None
    assert render(sc, progress=progress, should_cancel=should_cancel, on_band=on_band, dtype=np.float64) is None
    assert threads == {me}
    covered = np.zeros(sc.camera.height, int)
    for o0, o1 in rows:
        covered[o0:o1] += 1
    assert (len(rows) >= 4 if AT_ONCE else len(rows) == 1) and np.all(covered == 1)
    assert not [t for t in threading.enumerate() if t.name.startswith("motion-effects-band")]


def test_cancel_stops_both_bands(two_bands_at_once):
    sc = _ball(160, 90, 2)
    seen = []

    def progress(f, message=""):
        seen.append(message)

    def should_cancel():
        # once the first band reaches its effects (the second is running beside it)
        return any(m.startswith("effects, band 1 (") for m in seen)

    t0 = time.perf_counter()
    with pytest.raises(TraceCancelled):
        render(sc, progress=progress, should_cancel=should_cancel)
    assert any(m.startswith("effects, band 1 (") for m in seen)
    # no band starts after the cancel (4 bands of a quarter of the rows each)
    assert not any("band 4 (" in m for m in seen)
    assert not [t for t in threading.enumerate() if t.name.startswith("motion-effects-band")]
    with pytest.raises(TraceCancelled):
        render(sc, should_cancel=lambda: True)
    assert time.perf_counter() - t0 < 600      # (a hang fails; no timing is asserted otherwise)


def test_effects_failing_in_a_later_band_restart_the_bands(two_bands_at_once, monkeypatch):
    """A built-in-like program that fails on the lower rows: the bands start again with the object
    instant, as one band at a time does (the same image), the warning given once."""
    from motion_effects.effects.builtin import MOTION_BLUR, motion_blur_program

    sc = _ball(120, 68, 1)
    first_bad = sc.camera.sample_range((40, 41))[0]

    def picky(frags, ctx):
        if len(frags) and int(frags.sample.max()) >= first_bad:
            raise api.EffectParamError("effect 'PICKY': fails on rows from 40")
        return motion_blur_program(frags, ctx)

    api.register_effect(dataclasses.replace(MOTION_BLUR, type_id="PICKY", label="Picky", program=picky))
    monkeypatch.setattr(render_module, "BUILTIN_TYPE_IDS", set(render_module.BUILTIN_TYPE_IDS) | {"PICKY"})
    try:
        sc.objects[0].effects = [EffectInstance("PICKY", window_past=2.0)]
        monkeypatch.setattr(render_module, "BAND_WORKERS", 1)
        ref, one = _render(sc)
        monkeypatch.setattr(render_module, "BAND_WORKERS", 2)
        got, two = _render(sc)
    finally:
        api.unregister_effect("PICKY")
    assert two["bands"] >= 4 if AT_ONCE else two["bands"] == 1
    for st in (one, two):
        assert st["n_objects_instant"] == 2 and st["n_objects_traced"] == 0
        msg = [w for w in st["warnings"] if "fails on rows from 40" in w]
        assert len(msg) == 1 and "object 'Ball'" in msg[0] and "without effects" in msg[0]
    _same(ref, got)


def test_pool_gives_results_in_order_and_errors_in_place():
    pool = BandPool(2)
    try:
        pool.submit("a", lambda: (time.sleep(0.2), "A")[1])
        pool.submit("b", lambda: "B")
        assert pool.full() and len(pool) == 2
        assert pool.next() == ("a", "A")
        pool.submit("c", lambda: 1 / 0)
        pool.submit("d", lambda: "D")
        assert pool.next() == ("b", "B")
        with pytest.raises(ZeroDivisionError):
            pool.next()
        assert pool.next() == ("d", "D") and len(pool) == 0
    finally:
        pool.close()


def test_pool_stops_its_jobs_when_the_caller_cancels():
    calls = []

    def should_cancel():
        calls.append(threading.get_ident())
        return True

    pool = BandPool(2, should_cancel=should_cancel)

    def job():
        t0 = time.perf_counter()
        while not pool.cancelled():
            if time.perf_counter() - t0 > 30:
                return "not stopped"
            time.sleep(0.01)
        return "stopped"

    pool.submit(1, job)
    pool.submit(2, job)
    assert pool.next() == (1, "stopped")
    pool.close()
    assert set(calls) == {threading.get_ident()}


def test_one_worker_runs_in_the_callers_thread_with_its_callbacks():
    seen = []
    pool = BandPool(1, should_cancel=lambda: False, progress=lambda f, m="": seen.append((threading.get_ident(), f)))

    def job():
        pool.progress(0.5, "half")
        return threading.get_ident(), pool.cancelled()

    pool.submit("x", job)
    assert pool.next() == ("x", (threading.get_ident(), False))
    assert seen == [(threading.get_ident(), 0.5)]
    pool.close()


def test_the_fragment_and_visibility_passes_release_the_gil():
    """Two bands run in two threads: a compiled pass that kept the GIL (tao/fragments.py and
    tao/visibility.py did) would stop the other band's Python and numpy for its whole length.  Every
    compiled entry point of the modules a band runs releases it (inlined helpers have no entry)."""
    import importlib

    from numba.core.registry import CPUDispatcher

    checked = []
    for name in ("motion_effects.tao.fragments", "motion_effects.tao.visibility", "motion_effects.effects.composite",
                 "motion_effects.effects.shade_kernels", "motion_effects.effects.shadowrays",
                 "motion_effects.effects.sorting", "motion_effects.effects.textures", "motion_effects.effects.bsdf_kernels",
                 "motion_effects.effects.footprint", "motion_effects.effects.seedpairs", "motion_effects.effects.filter"):
        mod = importlib.import_module(name)
        for attr, f in vars(mod).items():
            if not isinstance(f, CPUDispatcher) or f.py_func.__module__ != name:
                continue
            if f.targetoptions.get("inline", "never") == "always":
                continue
            checked.append(f"{name}.{attr}")
            assert f.targetoptions.get("nogil") is True, f"{name}.{attr} holds the GIL"
    assert "motion_effects.tao.fragments._fill" in checked and "motion_effects.tao.visibility._envelope" in checked
    assert "motion_effects.effects.sorting._sort_runs" in checked and "motion_effects.effects.textures._trilinear" in checked


def test_each_objects_fragments_read_lazily_give_the_copied_ones_image(monkeypatch):
    """Several traced objects in one frame of reference: each object's programs get its fragments
    as a lazy take (fields copied as they are read, effects/render._object_effects); the image and
    counts are those of a full copy per object, bit for bit (a time shift copies its input again;
    SHADE reads a few fields)."""
    from motion_effects.tao.soa import Fragments

    sc = _ball(96, 54, spp=2)
    still = sc.objects[1]
    times = np.array([28.0, 30.0, 32.0])
    moving = MotionData("Mover", still.motion.faces, times,
                        still.motion.positions[0][None] + (times - 30.0)[:, None, None] * np.array([0.15, 0.0, 0.05]))
    mover = dataclasses.replace(still, name="Mover", motion=moving,
                                effects=[EffectInstance("TIME_SHIFT", window_past=1.0, window_future=1.0,
                                                        params={"magnitude": -0.5}),
                                         EffectInstance("MOTION_BLUR", window_past=2.0, name="Blur")])
    sc = dataclasses.replace(sc, objects=[sc.objects[0], mover])
    takes = []
    real = Fragments.take_lazy

    def counted(self, index):
        takes.append(len(self))
        return real(self, index)

    monkeypatch.setattr(Fragments, "take_lazy", counted)
    stats_lazy = {}
    lazy = render(sc, stats=stats_lazy, dtype=np.float64)
    assert stats_lazy["n_traces"] == 2 and takes            # two traced objects, lazily taken
    monkeypatch.setattr(Fragments, "take_lazy", lambda self, index: self.take(index))
    stats_copy = {}
    copied = render(sc, stats=stats_copy, dtype=np.float64)
    assert lazy.keys() == copied.keys()
    for name in lazy:
        assert np.array_equal(lazy[name], copied[name]), name
    assert stats_lazy["n_emitted"] == stats_copy["n_emitted"] > 0
    assert stats_lazy["n_fragments"] == stats_copy["n_fragments"]
