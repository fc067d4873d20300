"""Band scheduling (DESIGN.md §3): the TVEs of a chunk binned into bands of pixel rows, one thread
visiting its bands' TVEs face by face in interval order (so a ray's pieces on one face merge across
sample times), and connecting each band's traces while they are in cache."""
from __future__ import annotations

import numpy as np

from .._numba import njit
from ..traces import connect_local
from .output import _grow_out
from .tve import _tve


@njit(cache=True)
def _band_lists(boxes, n_int, nf, band_rows, n_bands):
    """Per band of band_rows pixel rows, the TVEs whose box reaches into it (CSR ptr, lst), each band's
    list face by face and, within a face, in interval order (so the merge follows a face in time)."""
    ptr = np.zeros(n_bands + 1, np.int64)
    for f in range(nf):
        for s in range(n_int):
            k = s * nf + f
            if boxes[k, 1] >= boxes[k, 0] and boxes[k, 3] >= boxes[k, 2]:
                for b in range(boxes[k, 2] // band_rows, boxes[k, 3] // band_rows + 1):
                    ptr[b + 1] += 1
    for b in range(n_bands):
        ptr[b + 1] += ptr[b]
    pos = ptr[:-1].copy()
    lst = np.empty(ptr[n_bands], np.int64)
    for f in range(nf):
        for s in range(n_int):
            k = s * nf + f
            if boxes[k, 1] >= boxes[k, 0] and boxes[k, 3] >= boxes[k, 2]:
                for b in range(boxes[k, 2] // band_rows, boxes[k, 3] // band_rows + 1):
                    lst[pos[b]] = k
                    pos[b] += 1
    return ptr, lst


@njit(cache=True, _nrt=False)
def _visit_band(j, j_hi, row_lo, row_hi, n, lst, boxes, merge, O, P, G, C, S, maps):
    """Visit the TVEs lst[j:j_hi] of one band (rows row_lo..row_hi) from segment row n of O: returns
    (next j, n, tests, samples in boxes, 0), or, when the next TVE's worst case would not fit in O,
    its j and the capacity it needs (the caller grows O and calls again; the state of the band's last
    visit stays in box and maps).  Compiled without numba's runtime, like _tve: the per-visit loop in
    _run_bands, which has it, would take an atomic incref and decref of every array it hands _tve per
    visit (docs/PERFORMANCE.md)."""
    g0, f0, nf, spp, width, height, ortho, near, ends, use_spans, direct = P
    A3, B3, C3, E13, nr, rr, sg, cuts, seg, segk, segs, parts, fsg, wv0, wv1, box, hs = S
    clip_ptr = C[0]
    tests = 0
    in_boxes = 0
    while j < j_hi:
        k = lst[j]
        c0 = boxes[k, 0]
        c1 = boxes[k, 1]
        r0 = max(boxes[k, 2], row_lo)
        r1 = min(boxes[k, 3], row_hi)
        need = (c1 - c0 + 1) * (r1 - r0 + 1) * spp
        g = g0 + k // nf
        worst = need * 8 * max(clip_ptr[g + 1] - clip_ptr[g], 1)
        if n + worst > O[0].shape[0]:
            return j, n, tests, in_boxes, n + worst
        box[0] = c0
        box[1] = c1
        box[2] = r0
        box[3] = r1
        box[4] = boxes[k, 4]
        # the previous visit was this face in the previous interval: its open ends continue here
        prev_k = box[10]
        box[9] = 1 if (merge and prev_k >= 0 and k == prev_k + nf) else 0
        par = box[11]
        prev_map = maps[par]
        cur_map = maps[1 - par]
        for i in range(need):
            cur_map[i] = -1
        cnt, ntest = _tve(k, n, P, G, C, O, A3, B3, C3, E13, nr, rr, sg, cuts, seg, segk, segs, parts,
                          fsg, wv0, wv1, box, hs, prev_map, cur_map)
        n += cnt
        tests += ntest
        in_boxes += need
        box[11] = 1 - par
        box[5] = c0
        box[6] = c1
        box[7] = r0
        box[8] = r1
        box[10] = k
        j += 1
    return j, n, tests, in_boxes, 0


@njit(nogil=True, cache=True)
def _run_bands(b_lo, b_hi, band_rows, ptr, lst, boxes, merge, O, P, G, C):
    """Trace bands b_lo..b_hi-1 (one thread, no GIL) in a single pass: every TVE reaching into a band
    over the band's rows of its box, each segment written once into the arrays O (the calling
    thread's buffer, reused from task to task; grown by doubling: before each TVE the capacity covers
    its worst case of 8 pieces per candidate pixel sample and window range: 4 hit pieces, each cut by
    the near plane).  Returns (count, arrays, pixel-TVE tests, pixel samples in the TVEs' boxes (the
    tests without the per-row spans), first row of each band).  A face's pieces continue from one
    interval into the next within a band.  P = (g0, f0, nf, spp, width, height, ortho, near, ends,
    use_spans, direct): ends, write the end barycentrics and depths; use_spans, test only each row's
    span of the hull (_slab_span) instead of the whole box; direct, hits with at most two single
    roots skip the general path (_DIRECT_HITS).  The visits themselves run in _visit_band."""
    g0, f0, nf, spp, width, height, ortho, near, ends, use_spans, direct = P
    n = np.int64(0)  # not the literal 0: numba would compile _tve once for Literal[int](0), once for int64
    tests = 0
    in_boxes = 0
    # the open ends of the previous visit and of this one (each over its box's rows in the band)
    big = 1
    for b in range(b_lo, b_hi):
        row_lo = b * band_rows
        row_hi = min(row_lo + band_rows, height) - 1
        for j in range(ptr[b], ptr[b + 1]):
            k = lst[j]
            rows = min(boxes[k, 3], row_hi) - max(boxes[k, 2], row_lo) + 1
            big = max(big, (boxes[k, 1] - boxes[k, 0] + 1) * rows * spp)
    maps = np.empty((2, big), np.int64)
    S = (np.empty(3), np.empty(3), np.empty(3), np.empty(3),     # A3, B3, C3, E13
         np.empty(3, np.int64), np.empty((3, 2)), np.empty((3, 3), np.int64),   # nr, rr, sg
         np.empty(20),                  # cuts: 8 for a sample's cut points, 12 of scratch for _front_parts
         np.empty((16, 4)),             # seg: lo, hi, corner_lo, corner_hi
         np.empty((16, 2), np.int64), np.empty(16, np.int64),     # segk, segs
         np.empty((2, 4)),              # parts
         np.empty(3), np.empty(3), np.empty(3),   # fsg, wv0, wv1
         np.zeros(12, np.int64),        # box: this visit, the previous one, previous TVE, map parity
         np.empty((15, 4)))             # hs: the pairs of the hull's six points (_hull_pairs)
    box = S[15]
    starts = np.empty(b_hi - b_lo, np.int64)
    for b in range(b_lo, b_hi):
        starts[b - b_lo] = n
        row_lo = b * band_rows
        row_hi = min(row_lo + band_rows, height) - 1
        box[10] = -1
        j = ptr[b]
        while True:
            j, n, t, ib, cap = _visit_band(j, ptr[b + 1], row_lo, row_hi, n, lst, boxes, merge, O, P, G, C,
                                           S, maps)
            tests += t
            in_boxes += ib
            if j >= ptr[b + 1]:
                break
            O = _grow_out(O, n, max(2 * O[0].shape[0], cap), ends)
    return n, O, tests, in_boxes, starts


@njit(nogil=True, cache=True)
def _connect_bands(n, starts, b_lo, band_rows, width, height, spp, obj, O):
    """Trace ids of a task's n segments, connected band by band (each band's segments are all of its
    pixel samples', and still in cache): numbered by band, then as connect_traces numbers them."""
    ids = np.empty(n, np.int64)
    base = 0
    for i in range(starts.shape[0]):
        a = starts[i]
        e = starts[i + 1] if i + 1 < starts.shape[0] else n
        if e > a:
            b = b_lo + i
            q_lo = b * band_rows * width * spp
            q_hi = min((b + 1) * band_rows, height) * width * spp
            lab, nt = connect_local(e - a, q_lo, q_hi, O[0][a:e], obj[a:e], O[1][a:e], O[2][a:e], O[16][a:e],
                                    O[3][a:e], O[4][a:e], O[5][a:e], O[6][a:e], O[12][a:e], O[13][a:e],
                                    O[14][a:e], O[15][a:e], O[11][a:e])
            for j in range(e - a):
                ids[a + j] = lab[j] + base
            base += nt
    return ids, base
