"""Connected traces (DESIGN.md §4): segments of one pixel sample and one object that meet at the same
crossing form one trace.

Two segments meet when (same sample, same object, and bit-identical time, which the kernel guarantees
for both sides of a crossing):
- one ends crossing edge e at time t and another starts crossing e at t (the ray passes from a face to
  its neighbour across e; the kernel also names an edge whose value is exactly 0 at a sample time), or
- one ends at tau = 1 of interval i (its interval1) on face f and another starts at tau = 0 of interval
  i+1 on f (CROSS_SAMPLE on both sides; the kernel merges most of these into one segment, not those at
  its chunk and block boundaries, nor with merging off), or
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


_END_WINDOW = 1
_START_WINDOW = 2
_END_SAMPLE_AT_1 = 4
_START_SAMPLE_AT_0 = 8
_FRONT = 16


@njit(cache=True, inline="always")
def _flags(kind0, kind1, tau0, tau1, facing):
    f = 0
    if kind1 == CROSS_WINDOW:
        f |= _END_WINDOW
    if kind0 == CROSS_WINDOW:
        f |= _START_WINDOW
    if kind1 == CROSS_SAMPLE and tau1 == 1.0:
        f |= _END_SAMPLE_AT_1
    if kind0 == CROSS_SAMPLE and tau0 == 0.0:
        f |= _START_SAMPLE_AT_0
    if facing > 0:
        f |= _FRONT
    return f


@njit(cache=True, inline="always")
def _less(oa, ta, ob, tb):
    return oa < ob or (oa == ob and ta < tb)


@njit(cache=True)
def _sort_starts(a, k, obj, t0, key_o, key_t, idx):
    """Sort the group's starts by (object, t0) into key_o/key_t/idx.  The kernel emits a sample's
    segments object by object in interval order, so this is nearly sorted and insertion sort is about
    linear; past 32 shifts per element it falls back to a merge sort."""
    shifts = 0
    for j in range(k):
        o = obj[a + j]
        x = t0[a + j]
        i = j
        while i > 0 and _less(o, x, key_o[i - 1], key_t[i - 1]):
            key_o[i] = key_o[i - 1]
            key_t[i] = key_t[i - 1]
            idx[i] = idx[i - 1]
            i -= 1
            shifts += 1
        key_o[i] = o
        key_t[i] = x
        idx[i] = j
        if shifts > 32 * (j + 1) + 1024:
            _merge_sort_starts(a, k, obj, t0, key_o, key_t, idx)
            return


@njit(cache=True)
def _merge_sort_starts(a, k, obj, t0, key_o, key_t, idx):
    """_sort_starts' fallback: a stable bottom-up merge sort of the k starts by (object, t0), ties in
    index order (written out: numba's np.argsort(kind="mergesort") costs seconds of first compile)."""
    src = np.arange(k)
    dst = np.empty(k, np.int64)
    width = 1
    while width < k:
        for lo in range(0, k, 2 * width):
            mid = min(lo + width, k)
            hi = min(lo + 2 * width, k)
            i = lo
            j = mid
            for m in range(lo, hi):
                if j < hi and (i >= mid or _less(obj[a + src[j]], t0[a + src[j]], obj[a + src[i]],
                                                 t0[a + src[i]])):
                    dst[m] = src[j]
                    j += 1
                else:
                    dst[m] = src[i]
                    i += 1
        src, dst = dst, src
        width *= 2
    for jj in range(k):
        q = src[jj]
        idx[jj] = q
        key_o[jj] = obj[a + q]
        key_t[jj] = t0[a + q]


@njit(cache=True)
def _group(a, k, g_obj, g_face, g_int, g_int1, g_t0, g_t1, g_e0, g_e1, g_flag,
           key_o, key_t, idx, parent, end_done, start_done, lab, local):
    """The k segments of one pixel sample at a..a+k-1 of the gathered arrays (in segment order): sort
    their starts by (object, time), look up each end's time, join by the two direct rules, then join
    what is left by (object, facing, time).  Writes local[a + j] = the trace number within the sample
    (numbered by each trace's first segment); returns the number of traces.  end_done / start_done
    come in as the ends / starts already joined by the edge rule elsewhere (False: none)."""
    _sort_starts(a, k, g_obj, g_t0, key_o, key_t, idx)
    for j in range(k):
        parent[j] = j
        lab[j] = -1
    for rule in range(2):
        for j in range(k):
            e = a + j
            fe = g_flag[e]
            if (fe & _END_WINDOW) or (rule == 1 and end_done[j]):
                continue
            oe = g_obj[e]
            x = g_t1[e]
            lo = 0
            hi = k
            while lo < hi:  # first start with (object, t0) >= (oe, x)
                mid = (lo + hi) >> 1
                if _less(key_o[mid], key_t[mid], oe, x):
                    lo = mid + 1
                else:
                    hi = mid
            while lo < k and key_o[lo] == oe and key_t[lo] == x:
                jj = idx[lo]
                s = a + jj
                lo += 1
                fs = g_flag[s]
                if fs & _START_WINDOW:
                    continue
                if rule == 0:
                    # across the same edge, or on the same face into the next interval
                    ok = (g_e1[e] >= 0 and g_e1[e] == g_e0[s]) or (
                        (fe & _END_SAMPLE_AT_1) != 0 and (fs & _START_SAMPLE_AT_0) != 0
                        and g_face[e] == g_face[s] and g_int[s] == g_int1[e] + 1)
                else:
                    ok = (not start_done[jj]) and ((fe & _FRONT) == (fs & _FRONT))
                if ok:
                    if rule == 0:
                        end_done[j] = True
                        start_done[jj] = True
                    _union(parent, j, jj)
    nxt = 0
    for j in range(k):
        r = _find(parent, j)
        if lab[r] < 0:
            lab[r] = nxt
            nxt += 1
        local[a + j] = lab[r]
    return nxt


@njit(cache=True)
def _gathered(n):
    """Arrays for what the rules read of n segments, gathered into sample order (_gather)."""
    return (np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n, np.int64),
            np.empty(n), np.empty(n), np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n, np.int64))


@njit(cache=True)
def _group_scratch(kmax):
    """_group's work arrays for groups of up to kmax segments: key_o, key_t, idx, parent, end_done,
    start_done, lab."""
    return (np.empty(kmax, np.int64), np.empty(kmax), np.empty(kmax, np.int64), np.empty(kmax, np.int64),
            np.empty(kmax, np.bool_), np.empty(kmax, np.bool_), np.empty(kmax, np.int64))


@njit(cache=True, inline="always")
def _gather(j, i, obj, face, interval, interval1, tau0, tau1, t0, t1, kind0, kind1, edge0, edge1, facing,
            g_obj, g_face, g_int, g_int1, g_t0, g_t1, g_e0, g_e1, g_flag):
    g_obj[j] = obj[i]
    g_face[j] = face[i]
    g_int[j] = interval[i]
    g_int1[j] = max(interval1[i], interval[i])
    g_t0[j] = t0[i]
    g_t1[j] = t1[i]
    g_e0[j] = edge0[i]
    g_e1[j] = edge1[i]
    g_flag[j] = _flags(kind0[i], kind1[i], tau0[i], tau1[i], facing[i])


@njit(parallel=True, cache=True)
def _connect(sample, obj, face, interval, interval1, tau0, tau1, t0, t1, kind0, kind1, edge0, edge1, facing,
             n_samples):
    """Per pixel sample (in parallel blocks of samples), _group; ids numbered by pixel sample, then by
    each trace's first segment."""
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
    # gather what the rules read into sample order once (independent loads, so the memory system
    # overlaps them), instead of chasing scattered indices inside every group
    g_obj, g_face, g_int, g_int1, g_t0, g_t1, g_e0, g_e1, g_flag = _gathered(n)
    for j in prange(n):
        _gather(j, order[j], obj, face, interval, interval1, tau0, tau1, t0, t1, kind0, kind1, edge0, edge1,
                facing, g_obj, g_face, g_int, g_int1, g_t0, g_t1, g_e0, g_e1, g_flag)
    local = np.empty(n, np.int64)
    ncomp = np.zeros(n_samples + 1, np.int64)
    nblk = min(n_samples, 1024)
    for blk in prange(nblk):
        q_lo = blk * n_samples // nblk
        q_hi = (blk + 1) * n_samples // nblk
        kmax = np.int64(1)  # not a literal: _group_scratch compiles once
        for q in range(q_lo, q_hi):
            kmax = max(kmax, ptr[q + 1] - ptr[q])
        key_o, key_t, idx, parent, end_done, start_done, lab = _group_scratch(kmax)
        for q in range(q_lo, q_hi):
            a = ptr[q]
            k = ptr[q + 1] - a
            if k:
                end_done[:k] = False
                start_done[:k] = False
                ncomp[q + 1] = _group(a, k, g_obj, g_face, g_int, g_int1, g_t0, g_t1, g_e0, g_e1, g_flag,
                                      key_o, key_t, idx, parent, end_done, start_done, lab, local)
    base = np.cumsum(ncomp)
    out = np.empty(n, np.int64)
    for q in prange(n_samples):
        for j in range(ptr[q], ptr[q + 1]):
            out[order[j]] = base[q] + local[j]
    return out


@njit(cache=True, inline="always")
def _region_slot(e, size):
    """Where in a region of size slots the probe for edge e starts: a multiplicative hash of e,
    scaled to the region without a division."""
    h = (np.uint64(e) * np.uint64(0x9E3779B1)) & np.uint64(0xFFFFFFFF)
    return np.int64((h * np.uint64(size)) >> np.uint64(32))


@njit(nogil=True, cache=True)
def connect_local(n, q_lo, q_hi, sample, obj, face, interval, interval1, tau0, tau1, t0, t1, kind0, kind1,
                  edge0, edge1, facing):
    """connect_traces for the first n segments, all of one object and of pixel samples q_lo..q_hi-1
    (one thread, no GIL; the kernel runs it on each band of rows it has just traced, while the data
    is in cache): (ids, number of traces), ids numbered like connect_traces from 0.

    The edge rule, which joins nearly every crossing, goes through a hash table of the starts keyed
    by edge, one region of it per pixel sample (twice as many slots as the sample has starts, the
    regions side by side in sample order): each end probes its own sample's region for the starts
    crossing its edge at its bit-identical time.  A band's segments come face by face, and a face's
    row by row, so consecutive probes land in neighbouring regions, which a table hashed on (sample, edge)
    over the whole band does not (docs/PERFORMANCE.md).  The segments with a crossing left unjoined, or at a sample time
    (same-face rule), then run the general per-sample rules (_group) among themselves, with the
    edge-rule joins already made."""
    m = q_hi - q_lo
    flag = np.empty(n, np.int64)
    # the starts the edge rule can join, counted by pixel sample: region q of the table is
    # 2 * kp[q] .. 2 * kp[q + 1]
    kp = np.zeros(m + 1, np.int64)
    for i in range(n):
        flag[i] = _flags(kind0[i], kind1[i], tau0[i], tau1[i], facing[i])
        if edge0[i] >= 0 and not (flag[i] & _START_WINDOW):
            kp[sample[i] - q_lo + 1] += 1
    for q in range(m):
        kp[q + 1] += kp[q]
    # an entry: edge << 32 | segment (n < 2^32 in a band)
    table = np.full(2 * kp[m], -1, np.int64)
    for i in range(n):
        if edge0[i] >= 0 and not (flag[i] & _START_WINDOW):
            q = sample[i] - q_lo
            r0 = 2 * kp[q]
            size = 2 * (kp[q + 1] - kp[q])
            e = edge0[i]
            h = _region_slot(e, size)
            while table[r0 + h] >= 0:
                h += 1
                if h == size:
                    h = 0
            table[r0 + h] = (np.int64(e) << 32) | i
    parent = np.arange(n)
    end_done = np.zeros(n, np.bool_)
    start_done = np.zeros(n, np.bool_)
    for i in range(n):
        if edge1[i] < 0 or (flag[i] & _END_WINDOW):
            continue
        q = sample[i] - q_lo
        r0 = 2 * kp[q]
        size = 2 * (kp[q + 1] - kp[q])
        if size == 0:
            continue
        e = edge1[i]
        x = t1[i]
        h = _region_slot(e, size)
        while True:   # ends at an empty slot: at least half of each region is empty
            v = table[r0 + h]
            if v < 0:
                break
            j = v & 0xFFFFFFFF
            if (v >> 32) == e and t0[j] == x:
                end_done[i] = True
                start_done[j] = True
                _union(parent, i, j)
            h += 1
            if h == size:
                h = 0
    # what the edge rule left: unjoined crossings, and every sample-time end or start
    left = np.zeros(n, np.bool_)
    n_left = 0
    for i in range(n):
        f = flag[i]
        if ((not (f & _START_WINDOW)) and not start_done[i]) or ((not (f & _END_WINDOW)) and not end_done[i]) \
                or (f & _START_SAMPLE_AT_0) or (f & _END_SAMPLE_AT_1):
            left[i] = True
            n_left += 1
    if n_left:
        # the leftovers of each sample, gathered in sample order
        lptr = np.zeros(m + 1, np.int64)
        for i in range(n):
            if left[i]:
                lptr[sample[i] - q_lo + 1] += 1
        kmax = np.int64(1)  # not a literal: _group_scratch compiles once
        for q in range(m):
            kmax = max(kmax, lptr[q + 1])
            lptr[q + 1] += lptr[q]
        lorder = np.empty(n_left, np.int64)   # stable: a sample's leftovers in index order
        fill = lptr[:-1].copy()
        for i in range(n):
            if left[i]:
                q = sample[i] - q_lo
                lorder[fill[q]] = i
                fill[q] += 1
        g_obj, g_face, g_int, g_int1, g_t0, g_t1, g_e0, g_e1, g_flag = _gathered(n_left)
        for j in range(n_left):
            _gather(j, lorder[j], obj, face, interval, interval1, tau0, tau1, t0, t1, kind0, kind1, edge0,
                    edge1, facing, g_obj, g_face, g_int, g_int1, g_t0, g_t1, g_e0, g_e1, g_flag)
        key_o, key_t, idx, lpar, l_end, l_start, lab = _group_scratch(kmax)
        local = np.empty(n_left, np.int64)
        first = np.empty(kmax, np.int64)
        for q in range(m):
            a = lptr[q]
            k = lptr[q + 1] - a
            if k == 0:
                continue
            for j in range(k):
                l_end[j] = end_done[lorder[a + j]]
                l_start[j] = start_done[lorder[a + j]]
            nt = _group(a, k, g_obj, g_face, g_int, g_int1, g_t0, g_t1, g_e0, g_e1, g_flag,
                        key_o, key_t, idx, lpar, l_end, l_start, lab, local)
            for c in range(nt):
                first[c] = -1
            for j in range(k):
                c = local[a + j]
                if first[c] < 0:
                    first[c] = lorder[a + j]
                else:
                    _union(parent, first[c], lorder[a + j])
    # ids: by pixel sample, then by each trace's first segment.  That segment is the trace's root
    # (_union keeps the smaller root), so a sample's traces are numbered in the index order of their
    # roots, after the traces of the samples before it (no pass in sample order)
    out = np.empty(n, np.int64)
    tr_at = np.zeros(m + 1, np.int64)
    for i in range(n):
        if parent[i] == i:
            tr_at[sample[i] - q_lo + 1] += 1
    for q in range(m):
        tr_at[q + 1] += tr_at[q]
    base = tr_at[m]
    for i in range(n):
        if parent[i] == i:
            q = sample[i] - q_lo
            out[i] = tr_at[q]
            tr_at[q] += 1
        else:
            out[i] = out[_find(parent, i)]
    return out, base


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
                    c(seg.interval, np.int32), c(seg.interval1, np.int32), c(seg.tau0, np.float64), c(seg.tau1, np.float64),
                    c(seg.t0, np.float64), c(seg.t1, np.float64), c(seg.kind0, np.int8), c(seg.kind1, np.int8),
                    c(seg.edge0, np.int32), c(seg.edge1, np.int32), c(seg.facing, np.int8), n_samples)
