"""Connected traces (DESIGN.md §4): segments of one pixel sample and one object that meet at the same
crossing form one trace.

Two segments meet when (same sample, same object, and bit-identical time, which the kernel guarantees
for both sides of a crossing):
- one ends crossing edge e at time t and another starts crossing e at t (the ray passes from a face to
  its neighbour across e; the kernel also names an edge whose value is exactly 0 at a sample time), or
- one ends at tau = 1 of interval i on face f and another starts at tau = 0 of interval i+1 on f
  (CROSS_SAMPLE on both sides), or
- what is left after those two rules (the ray passes exactly through a vertex, or runs along an edge
  onto a vertex, so the two sides name different edges or none): an unmatched end and an unmatched
  start, not window cuts, with the same facing at the bit-identical time.  Only two distinct surfaces
  of the same facing with unmatched crossings at exactly the same instant could be joined wrongly.
Only an end meets a start: at a silhouette edge two segments end (or start) together and belong to
different surfaces, and are not joined.  Window cuts (CROSS_WINDOW) never join.
"""
from __future__ import annotations

import numpy as np

from ._numba import njit, prange
from .soa import CROSS_SAMPLE, CROSS_WINDOW, Segments


@njit(cache=True)
def _find(parent, x):
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


@njit(cache=True)
def _union(parent, a, b):
    x = _find(parent, a)
    y = _find(parent, b)
    if x < y:
        parent[y] = x
    elif y < x:
        parent[x] = y


@njit(cache=True)
def _meets_direct(e, s, obj, face, interval, tau0, tau1, kind0, kind1, edge0, edge1):
    """End of segment e meets start of segment s (same sample, bit-identical time already checked):
    across the same edge, or on the same face into the next interval."""
    if obj[e] != obj[s]:
        return False
    if edge1[e] >= 0 and edge1[e] == edge0[s]:
        return True
    return (kind1[e] == CROSS_SAMPLE and kind0[s] == CROSS_SAMPLE and tau1[e] == 1.0 and tau0[s] == 0.0
            and face[e] == face[s] and interval[s] == interval[e] + 1)


@njit(parallel=True, cache=True)
def _connect(sample, obj, face, interval, tau0, tau1, t0, t1, kind0, kind1, edge0, edge1, facing, n_samples):
    """Per pixel sample (in parallel): sort its segments' starts by time, look up each end's time, join
    by the two direct rules, then join what is left by (object, facing, time).  Local union-find;
    ids numbered by pixel sample, then by each trace's first segment."""
    n = sample.shape[0]
    count = np.zeros(n_samples + 1, np.int64)
    for i in range(n):
        count[sample[i] + 1] += 1
    ptr = np.cumsum(count)
    order = np.empty(n, np.int64)
    fillp = ptr[:-1].copy()
    for i in range(n):
        q = sample[i]
        order[fillp[q]] = i
        fillp[q] += 1
    local = np.empty(n, np.int64)
    ncomp = np.zeros(n_samples + 1, np.int64)
    for q in prange(n_samples):
        a = ptr[q]
        b = ptr[q + 1]
        k = b - a
        if k == 0:
            continue
        mem = order[a:b]
        st = np.empty(k)
        for j in range(k):
            st[j] = t0[mem[j]]
        by_t0 = np.argsort(st, kind="mergesort")
        st_sorted = st[by_t0]
        parent = np.arange(k)
        end_done = np.zeros(k, np.bool_)
        start_done = np.zeros(k, np.bool_)
        for rule in range(2):
            for j in range(k):
                e = mem[j]
                if kind1[e] == CROSS_WINDOW or (rule == 1 and end_done[j]):
                    continue
                x = t1[e]
                lo = np.searchsorted(st_sorted, x)
                while lo < k and st_sorted[lo] == x:
                    jj = by_t0[lo]
                    s = mem[jj]
                    lo += 1
                    if kind0[s] == CROSS_WINDOW:
                        continue
                    if rule == 0:
                        ok = _meets_direct(e, s, obj, face, interval, tau0, tau1, kind0, kind1, edge0, edge1)
                    else:
                        ok = (not start_done[jj]) and obj[e] == obj[s] and facing[e] == facing[s]
                    if ok:
                        if rule == 0:
                            end_done[j] = True
                            start_done[jj] = True
                        _union(parent, j, jj)
        lab = np.full(k, -1, np.int64)
        nxt = 0
        for j in range(k):
            r = _find(parent, j)
            if lab[r] < 0:
                lab[r] = nxt
                nxt += 1
            local[a + j] = lab[r]
        ncomp[q + 1] = nxt
    base = np.cumsum(ncomp)
    out = np.empty(n, np.int64)
    for q in prange(n_samples):
        for j in range(ptr[q], ptr[q + 1]):
            out[order[j]] = base[q] + local[j]
    return out


def connect_traces(seg: Segments) -> np.ndarray:
    """(n,) int64 connected-trace ids 0.., numbered by pixel sample, then by each trace's first
    segment."""
    n = len(seg)
    if n == 0:
        return np.zeros(0, np.int64)
    c = np.ascontiguousarray
    n_samples = int(seg.sample.max()) + 1
    if int(seg.sample.min()) < 0:
        raise ValueError("connect_traces: segments have a negative pixel sample index")
    return _connect(c(seg.sample, np.int64), c(seg.obj, np.int32), c(seg.face, np.int32),
                    c(seg.interval, np.int32), c(seg.tau0, np.float64), c(seg.tau1, np.float64),
                    c(seg.t0, np.float64), c(seg.t1, np.float64), c(seg.kind0, np.int8), c(seg.kind1, np.int8),
                    c(seg.edge0, np.int32), c(seg.edge1, np.int32), c(seg.facing, np.int8), n_samples)
