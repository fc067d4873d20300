"""tao/kernel/dispatch.FastCall: the compiled code for exactly the arguments' types, without numba's
per-call Python typing of tuples of many arrays."""
import numba
import numpy as np
import pytest
from numba.core import dispatcher as numba_dispatcher

from motion_effects.tao.kernel import driver, trace_object
from motion_effects.tao.kernel.dispatch import FastCall

from test_kernel import grid_camera, tumbling_cube


@numba.njit(nogil=True)
def _weighted(P, G):
    """P = (scale, offset); G = six arrays: sum(scale * a + offset) over them, with their items' size
    as a check of which specialisation ran."""
    s = 0.0
    for a in G:
        for x in a.ravel():
            s += P[0] * x + P[1]
    return s, G[0].itemsize


@pytest.fixture
def python_typeof_calls(monkeypatch):
    """Counts numba's fallback to its Python typeof (what FastCall avoids)."""
    calls = [0]
    orig = numba_dispatcher._DispatcherBase.typeof_pyval

    def counting(self, val):
        calls[0] += 1
        return orig(self, val)

    monkeypatch.setattr(numba_dispatcher._DispatcherBase, "typeof_pyval", counting)
    return calls


def test_fastcall_same_results_without_python_typing(python_typeof_calls):
    fc = FastCall(_weighted)
    g64 = tuple(np.arange(k + 3, dtype=np.float64) for k in range(6))
    g32 = tuple(np.arange(k + 3, dtype=np.float32) for k in range(6))
    gi = tuple(np.arange(k + 3, dtype=np.int64) for k in range(6))
    expected = {id(g): _weighted((2.0, 1.0), g) for g in (g64, g32, gi)}
    assert expected[id(g64)] == (2.0 * sum(float(a.sum()) for a in g64) + sum(a.size for a in g64), 8)
    assert expected[id(g32)][1] == 4
    for g in (g64, g32, gi):
        assert fc((2.0, 1.0), g) == expected[id(g)]       # first call of these types: the dispatcher
    assert fc.misses == 3 and fc.hits == 0
    python_typeof_calls[0] = 0
    for _ in range(5):
        for g in (g64, g32, gi):
            assert fc((2.0, 1.0), g) == expected[id(g)]
    assert fc.hits == 15 and fc.misses == 3
    assert python_typeof_calls[0] == 0
    # other values of the same types: the same entry, their own result
    g2 = tuple(a * 3.0 for a in g64)
    assert fc((0.5, -1.0), g2) == _weighted((0.5, -1.0), g2) and fc.hits == 16


def test_fastcall_keeps_readonly_and_layouts_apart():
    fc = FastCall(_weighted)
    g = tuple(np.arange(12.0).reshape(3, 4) for _ in range(6))
    ro = tuple(a.copy() for a in g)
    for a in ro:
        a.flags.writeable = False
    strided = tuple(a[:, ::2] for a in g)       # not contiguous: another numba type
    for args in ((1.0, 0.0), g), ((1.0, 0.0), ro), ((1.0, 0.0), strided):
        assert fc(*args) == _weighted(*args)
    assert fc.misses == 3
    for args in ((1.0, 0.0), g), ((1.0, 0.0), ro), ((1.0, 0.0), strided):
        assert fc(*args) == _weighted(*args)
    assert fc.hits == 3 and len(fc._entries) == 3


def test_fastcall_falls_back_for_values_it_cannot_key():
    import collections

    @numba.njit
    def total(t):
        return t.first.sum() + t.second_array_of_the_tuple.sum()

    # a named tuple's fingerprint holds its names: longer than numba's exact 40 bytes
    Pair = collections.namedtuple("Pair", ["first", "second_array_of_the_tuple"])
    fc = FastCall(total)
    for k in range(3):
        assert fc(Pair(np.arange(4.0) + k, np.ones(2))) == 6.0 + 4 * k + 2.0
    assert fc.hits == 0 and fc.misses == 0 and not fc._entries


def test_kernel_traces_through_fastcall_give_the_dispatchers_segments(monkeypatch):
    from dataclasses import fields
    m, cam = tumbling_cube(), grid_camera(24, half=0.45, clip_start=4.9)
    assert isinstance(driver._run_bands, FastCall) and isinstance(driver._connect_bands, FastCall)
    trace_object(m, cam)
    hits = driver._run_bands.hits, driver._connect_bands.hits
    got = trace_object(m, cam)
    assert driver._run_bands.hits > hits[0] and driver._connect_bands.hits > hits[1]
    monkeypatch.setattr(driver, "_run_bands", driver._run_bands.dispatcher)
    monkeypatch.setattr(driver, "_connect_bands", driver._connect_bands.dispatcher)
    ref = trace_object(m, cam)
    assert len(ref) > 1000
    for f in fields(ref):
        assert np.array_equal(getattr(got, f.name), getattr(ref, f.name)), f.name
