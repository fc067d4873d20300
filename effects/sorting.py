"""Compiled per-fragment helpers of shading and compositing: a two-key stable sort, the strata
sharing of soft shadows and the sRGB decode of texture lookups (DESIGN.md §5-6).

Each gives exactly what the numpy formula it replaces gives (tests/test_sorting.py compares them on
random input with ties): the order is np.lexsort((minor, major)) itself, the same permutation, not
merely an equivalent one.  Kept in a module of their own, apart from the plain-Python modules that
call them (effects/composite.py's callers, effects/shadows.py, effects/textures.py's lookups), so
that the numba cache digest (tao/_numba.py compiled_sources) does not change when those do.
"""
from __future__ import annotations

import numpy as np

from ..tao._numba import njit, prange, serial_below

# groups up to this size are sorted by insertion, larger ones by a merge sort
_INSERTION = 24


@njit(cache=True, inline="always")
def _lt(a, b):
    """numpy's sort order of floats: a < b, NaN after every number."""
    return a < b or (b != b and a == a)


@njit(cache=True)
def _count_order(major, lo, span):
    """Counting sort of major - lo in [0, span): (order, starts), starts (span + 1,) the first
    position of each value in order; stable (equal values keep their input order)."""
    n = major.shape[0]
    starts = np.zeros(span + 1, np.int64)
    for i in range(n):
        starts[major[i] - lo + 1] += 1
    for k in range(span):
        starts[k + 1] += starts[k]
    fill = starts[:span].copy()
    order = np.empty(n, np.int64)
    for i in range(n):
        k = major[i] - lo
        order[fill[k]] = i
        fill[k] += 1
    return order, starts


@njit(cache=True, parallel=True)
def _sort_runs(order, minor, starts):
    """Sort each run order[starts[g]:starts[g + 1]] stably by minor[order[...]] (in place)."""
    for g in prange(starts.shape[0] - 1):
        a = starts[g]
        b = starts[g + 1]
        m = b - a
        if m < 2:
            continue
        if m <= _INSERTION:
            for i in range(a + 1, b):
                x = order[i]
                key = minor[x]
                j = i - 1
                while j >= a and _lt(key, minor[order[j]]):
                    order[j + 1] = order[j]
                    j -= 1
                order[j + 1] = x
        else:
            sub = order[a:b].copy()
            keys = np.empty(m)
            for i in range(m):
                keys[i] = minor[sub[i]]
            perm = np.argsort(keys, kind="mergesort")
            for i in range(m):
                order[a + i] = sub[perm[i]]


def lex_order(major: np.ndarray, minor: np.ndarray) -> np.ndarray:
    """np.lexsort((minor, major)): the stable order by integer `major`, then float `minor` (NaN last),
    then input position; the same permutation.  A counting sort on major when its range is within a
    few times the length (pixel sample numbers of a band), else numpy's stable sort; then each run of
    equal major sorted by minor."""
    major = np.ascontiguousarray(major, dtype=np.int64)
    minor = np.ascontiguousarray(minor, dtype=np.float64)
    n = major.shape[0]
    if n != minor.shape[0]:
        raise ValueError(f"lex_order: {n} major keys, {minor.shape[0]} minor keys")
    if n == 0:
        return np.zeros(0, np.int64)
    lo, hi = int(major.min()), int(major.max())
    span = hi - lo + 1
    if span <= 4 * n + 1024:
        order, starts = _count_order(major, lo, span)
    else:
        order = np.argsort(major, kind="stable").astype(np.int64)
        s = major[order]
        starts = np.concatenate([[0], np.flatnonzero(s[1:] != s[:-1]) + 1, [n]]).astype(np.int64)
    with serial_below(n):
        _sort_runs(order, minor, starts)
    return order


@njit(cache=True)
def _share(order, sample, k):
    n = order.shape[0]
    n_strata = np.empty(n, np.int64)
    first = np.empty(n, np.int64)
    a = 0
    while a < n:
        s = sample[order[a]]
        b = a + 1
        while b < n and sample[order[b]] == s:
            b += 1
        count = b - a
        per = -(-k // count)
        for r in range(count):
            i = order[a + r]
            n_strata[i] = per
            first[i] = (r * per) % k
        a = b
    return n_strata, first


def share_counts(sample: np.ndarray, time: np.ndarray, k: int):
    """effects.shadows.share_strata's two arrays (n_strata, first), computed from lex_order(sample,
    time) in one compiled pass instead of numpy's lexsort, repeat and scatter."""
    order = lex_order(sample, time)
    return _share(order, np.ascontiguousarray(sample, dtype=np.int64), int(k))


@njit(cache=True, parallel=True)
def _srgb_rows(out, nc):
    for r in prange(out.shape[0]):
        for c in range(nc):
            x = out[r, c]
            if x <= 0.04045:
                out[r, c] = x / 12.92
            else:       # x > 0.04045 or NaN: max(x, 0.04045) is x
                out[r, c] = ((x + 0.055) / 1.055) ** 2.4


def srgb_to_linear_inplace(out: np.ndarray, nc: int) -> None:
    """out[:, :nc] = effects.textures.srgb_to_linear(out[:, :nc]) for a C-contiguous (n, C) float64
    array, in place and in parallel: the same operations, so the same bits."""
    if out.dtype != np.float64 or out.ndim != 2 or not out.flags.c_contiguous:
        raise ValueError("srgb_to_linear_inplace: out must be a C-contiguous (n, C) float64 array")
    _srgb_rows(out, int(min(nc, out.shape[1])))
