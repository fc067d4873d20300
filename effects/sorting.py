"""Compiled per-fragment helpers of shading and compositing: a two-key stable sort, the four-key
sort of a time shift's surfaces, the strata sharing of soft shadows and the sRGB decode of texture
lookups (DESIGN.md §5-6).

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


@njit(cache=True, nogil=True)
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


@njit(cache=True, parallel=True, nogil=True)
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
    order, starts = _major_runs(major)
    with serial_below(n):
        _sort_runs(order, minor, starts)
    return order


def _major_runs(major: np.ndarray):
    """(order, starts) of the stable order by the int64 keys `major` (at least one): a counting sort
    when their range is within a few times their number (pixel sample numbers of a band), else
    numpy's stable sort; starts (runs + 1,) the first position of each run of equal keys."""
    n = major.shape[0]
    lo, hi = int(major.min()), int(major.max())
    span = hi - lo + 1
    if span <= 4 * n + 1024:
        return _count_order(major, lo, span)
    order = np.argsort(major, kind="stable").astype(np.int64)
    s = major[order]
    return order, np.concatenate([[0], np.flatnonzero(s[1:] != s[:-1]) + 1, [n]]).astype(np.int64)


@njit(cache=True, inline="always")
def _surface_lt(x, y, obj, surf, t):
    """(obj, surf, t, position) of row x before that of row y (t in numpy's float order)."""
    if obj[x] != obj[y]:
        return obj[x] < obj[y]
    if surf[x] != surf[y]:
        return surf[x] < surf[y]
    if _lt(t[x], t[y]):
        return True
    if _lt(t[y], t[x]):
        return False
    return x < y


@njit(cache=True, parallel=True, nogil=True)
def _sort_surface_runs(order, obj, surf, t, starts):
    """Sort each run order[starts[g]:starts[g + 1]] by (obj, surf, t, position) in place: insertion
    for short runs, a merge sort (its scratch per run) for longer ones."""
    for g in prange(starts.shape[0] - 1):
        a = starts[g]
        b = starts[g + 1]
        m = b - a
        if m < 2:
            continue
        if m <= _INSERTION:
            for i in range(a + 1, b):
                x = order[i]
                j = i - 1
                while j >= a and _surface_lt(x, order[j], obj, surf, t):
                    order[j + 1] = order[j]
                    j -= 1
                order[j + 1] = x
            continue
        src = order[a:b].copy()
        dst = np.empty(m, np.int64)
        width = 1
        while width < m:
            lo = 0
            while lo < m:
                mid = min(lo + width, m)
                hi = min(lo + 2 * width, m)
                i, j, k = lo, mid, lo
                while i < mid and j < hi:
                    if _surface_lt(src[j], src[i], obj, surf, t):
                        dst[k] = src[j]
                        j += 1
                    else:
                        dst[k] = src[i]
                        i += 1
                    k += 1
                while i < mid:
                    dst[k] = src[i]
                    i += 1
                    k += 1
                while j < hi:
                    dst[k] = src[j]
                    j += 1
                    k += 1
                lo = hi
            src, dst = dst, src
            width *= 2
        for i in range(m):
            order[a + i] = src[i]


def surface_order(sample: np.ndarray, obj: np.ndarray, surf: np.ndarray, t: np.ndarray) -> np.ndarray:
    """np.lexsort((t, surf, obj, sample)): rows by integer pixel sample, object and surface, then by
    float time (NaN last), then input position; the same permutation.  The counting sort of lex_order
    on the sample, then each sample's run sorted by the other three keys in one compiled pass."""
    sample = np.ascontiguousarray(sample, dtype=np.int64)
    n = sample.shape[0]
    obj = np.ascontiguousarray(obj, dtype=np.int64)
    surf = np.ascontiguousarray(surf, dtype=np.int64)
    t = np.ascontiguousarray(t, dtype=np.float64)
    if not (obj.shape[0] == surf.shape[0] == t.shape[0] == n):
        raise ValueError(f"surface_order: keys of lengths {n}, {obj.shape[0]}, {surf.shape[0]}, {t.shape[0]}")
    if n == 0:
        return np.zeros(0, np.int64)
    order, starts = _major_runs(sample)
    with serial_below(n):
        _sort_surface_runs(order, obj, surf, t, starts)
    return order


@njit(cache=True, nogil=True)
def surface_links(order, sample, obj, surf, t, a, b, shift, tol, sa, sb, has_next, has_prev):
    """The time shift's ends along each surface (effects/builtin/time_shift.py _shift_at_ends), in one
    pass over surface_order's `order`: each row and the next in it abut (the same sample, object
    and surface; |b - a| <= tol) are linked, and get at their shared end the line through their two
    midpoints (shift at time t; their mean when the midpoints coincide); sb of the first and sa of
    the second are set, has_next / has_prev marked.  Then a surface's free first (last) end takes
    the line of the link next to it, extended.  sa and sb come in as copies of shift; the same
    floats as the numpy passes it replaces (tests/test_sorting.py)."""
    n = order.shape[0]
    prev_slope = np.zeros(n)
    next_slope = np.zeros(n)
    for q in range(n - 1):
        i = order[q]
        j = order[q + 1]
        if not (sample[i] == sample[j] and obj[i] == obj[j] and surf[i] == surf[j]
                and abs(b[i] - a[j]) <= tol):
            continue
        gap = t[j] - t[i]
        if gap > 0:
            slope = (shift[j] - shift[i]) / gap
            s_mid = shift[i] + slope * (b[i] - t[i])
        else:
            slope = 0.0
            s_mid = 0.5 * (shift[i] + shift[j])
        sb[i] = s_mid
        sa[j] = s_mid
        has_next[i] = True
        has_prev[j] = True
        prev_slope[j] = slope
        next_slope[i] = slope
    for i in range(n):
        if has_prev[i] and not has_next[i]:
            sb[i] = shift[i] + prev_slope[i] * (b[i] - t[i])
        if has_next[i] and not has_prev[i]:
            sa[i] = shift[i] - next_slope[i] * (t[i] - a[i])


@njit(cache=True, nogil=True)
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


@njit(cache=True, parallel=True, nogil=True)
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
