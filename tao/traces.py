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
different surfaces, so a group of equal keys is joined only when it holds both.
"""
from __future__ import annotations

import numpy as np

from ._numba import njit
from .soa import CROSS_SAMPLE, CROSS_WINDOW, Segments


@njit(cache=True)
def _components(n, a, b):
    """Union-find over pairs (a[k], b[k]); the smallest member is each component's root."""
    parent = np.arange(n)
    for k in range(a.shape[0]):
        x = a[k]
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        y = b[k]
        while parent[y] != y:
            parent[y] = parent[parent[y]]
            y = parent[y]
        if x < y:
            parent[y] = x
        elif y < x:
            parent[x] = y
    out = np.empty(n, np.int64)
    label = np.full(n, -1, np.int64)
    nxt = 0
    for i in range(n):
        x = i
        while parent[x] != x:
            x = parent[x]
        if label[x] < 0:
            label[x] = nxt
            nxt += 1
        out[i] = label[x]
    return out


def _meeting_pairs(end_idx, start_idx, end_keys, start_keys):
    """Pairs of segment indices to join (consecutive members of every group of equal keys that holds
    at least one end and one start), and the ends and starts that found a partner."""
    none = np.zeros(0, np.int64)
    if end_idx.size == 0 or start_idx.size == 0:
        return np.zeros((0, 2), np.int64), none, none
    idx = np.concatenate([end_idx, start_idx])
    role = np.concatenate([np.zeros(end_idx.size, np.int8), np.ones(start_idx.size, np.int8)])
    keys = [np.concatenate([ek, sk]) for ek, sk in zip(end_keys, start_keys)]
    order = np.lexsort(keys[::-1])
    keys = [k[order] for k in keys]
    idx = idx[order]
    role = role[order]
    same = np.ones(idx.size - 1, bool)
    for k in keys:
        same &= k[1:] == k[:-1]
    gid = np.concatenate([[0], np.cumsum(~same)])
    n_groups = int(gid[-1]) + 1
    has_end = np.bincount(gid, weights=(role == 0), minlength=n_groups) > 0
    has_start = np.bincount(gid, weights=(role == 1), minlength=n_groups) > 0
    good = (has_end & has_start)[gid]
    ok = same & good[1:]
    pairs = np.stack([idx[:-1][ok], idx[1:][ok]], axis=1)
    return pairs, idx[good & (role == 0)], idx[good & (role == 1)]


def connect_traces(seg: Segments) -> np.ndarray:
    """(n,) int64 connected-trace ids, numbered 0.. in order of each trace's first segment."""
    n = len(seg)
    if n == 0:
        return np.zeros(0, np.int64)
    ids = np.arange(n, dtype=np.int64)
    end_done = np.zeros(n, bool)
    start_done = np.zeros(n, bool)
    pairs = []

    def join(e, s, ek, sk):
        p, me, ms = _meeting_pairs(e, s, ek, sk)
        pairs.append(p)
        end_done[me] = True
        start_done[ms] = True

    # continuation on the same face across a sample time
    e = ids[(seg.kind1 == CROSS_SAMPLE) & (seg.tau1 == 1.0)]
    s = ids[(seg.kind0 == CROSS_SAMPLE) & (seg.tau0 == 0.0)]
    join(e, s, [seg.sample[e], seg.obj[e], seg.face[e], seg.interval[e].astype(np.int64) + 1, seg.t1[e]],
         [seg.sample[s], seg.obj[s], seg.face[s], seg.interval[s].astype(np.int64), seg.t0[s]])
    # crossing an edge into the neighbouring face
    e = ids[seg.edge1 >= 0]
    s = ids[seg.edge0 >= 0]
    join(e, s, [seg.sample[e], seg.obj[e], seg.edge1[e], seg.t1[e]],
         [seg.sample[s], seg.obj[s], seg.edge0[s], seg.t0[s]])
    # what is left: through a vertex, or along an edge onto a vertex (the edges named differ)
    e = ids[~end_done & (seg.kind1 != CROSS_WINDOW)]
    s = ids[~start_done & (seg.kind0 != CROSS_WINDOW)]
    join(e, s, [seg.sample[e], seg.obj[e], seg.facing[e], seg.t1[e]],
         [seg.sample[s], seg.obj[s], seg.facing[s], seg.t0[s]])
    p = np.concatenate(pairs)
    return _components(n, np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1]))
