"""Exact visibility: per pixel sample, the nearest surface as a function of time (DESIGN.md §4).

The pieces of one pixel sample (trace segments of every object, clipped to their object's windows)
are swept in time.  Between two consecutive events (a piece starting or ending) the set of pieces
under the ray is fixed, and the visible one is the lower envelope of their depths, split where the
depths cross.  Every piece comes back cut into sub-pieces that are wholly visible or wholly hidden,
so the visible sub-pieces of a sample tile exactly the time some surface covers it, whatever dt.

Depth along a piece at time t is the kernel's own: in the TAO interval holding t, the barycentrics
are the three edge functions D . (H_j(tau) x H_k(tau)) normalised by their sum (as in
tao.fragments), and depth = -(sum b_c z_c(tau)).

Crossings.  Over an event interval [u, v] with k pieces under the ray, the depths of all k are taken
at u and v (the value at u is the one computed at the previous event).  If one piece is strictly
nearest at both ends it is visible over the whole interval.  Otherwise (a tie at an end, such as
the front and back faces of a closed mesh meeting at its silhouette, or a change of the nearest
piece) the interval is resolved recursively: W = the nearest at the midpoint; for each piece j
strictly nearer than W at an end, the time where it stops being so is a bracketed root (Illinois
regula falsi on depth_j - depth_W between that end and the midpoint, on which the sign is known from
the bracket ends, never from evaluating near the root); W is visible between the latest such root
on the left and the earliest on the right, and the two rest intervals (each at most half the parent)
are resolved the same way.  A pair whose depths cross twice inside one event interval without
changing their order at its ends is not split (that needs a surface to pass through another and
back between two events of the sample; a rigid translation gives depths linear in time, which cross
once at most).

The tie rule (the one rule).  Depths within DEPTH_TIE (relative) are equal; between equal depths
the lower object index wins, then the lower segment row (the kernel's order).  Coplanar overlapping
surfaces therefore show the lower object, and a mesh's front and back faces meeting at a silhouette
are told apart by the midpoint, not by the tie.

Cost.  Pieces are counting-sorted by pixel sample (O(n)); per sample they are heap-sorted by start
(O(m log m)); a sample whose pieces do not overlap in time (one surface at a time: a plane, one side
of a mesh) is visible whole without one depth evaluation; otherwise the sweep evaluates each piece
under the ray once per event.  All scratch is allocated once per block of samples; nothing is
allocated per sample or per pair.
"""
from __future__ import annotations

import numpy as np

from ._numba import njit, prange

# depths closer than this (relative to their size) are equal and the tie rule decides
DEPTH_TIE = 1.0e-12
# in-order resolution stack per block (entries; each level of halving adds at most two)
_STACK = 512
# Illinois iterations for a crossing (each at least halves the bracket in the worst case)
_MAX_ROOT_ITER = 200


@njit(cache=True, inline="always")
def _lerp_row(cam, r0, r1, x, tau):
    a = cam[r0, x]
    return a + tau * (cam[r1, x] - a)


@njit(cache=True, inline="always")
def _edge_rows(cam, base0, base1, va, vb, tau, ortho, dx, dy, dz):
    """Canonical edge function D . (H_j x H_k), j < k, at tau, on the flat (rows, 3) camera-space
    positions: vertex v of TAO sample i is row base_i + v."""
    j = min(va, vb)
    k = max(va, vb)
    hj0 = _lerp_row(cam, base0 + j, base1 + j, 0, tau)
    hj1 = _lerp_row(cam, base0 + j, base1 + j, 1, tau)
    hk0 = _lerp_row(cam, base0 + k, base1 + k, 0, tau)
    hk1 = _lerp_row(cam, base0 + k, base1 + k, 1, tau)
    if ortho:
        hj2 = -1.0
        hk2 = -1.0
    else:
        hj2 = _lerp_row(cam, base0 + j, base1 + j, 2, tau)
        hk2 = _lerp_row(cam, base0 + k, base1 + k, 2, tau)
    return dx * (hj1 * hk2 - hj2 * hk1) + dy * (hj2 * hk0 - hj0 * hk2) + dz * (hj0 * hk1 - hj1 * hk0)


@njit(cache=True)
def _depth(s, t, seg_obj, seg_face, seg_interval, seg_interval1, seg_tau0, seg_tau1, seg_sample, seg_dir,
           dir_by_sample, objinfo, times, cam, faces, signs, ortho):
    """Planar camera depth of segment s's surface under its ray at time t (frames).  objinfo[o] =
    (first row of o's times, its sample count, first row of its positions, its vertex count, first
    row of its faces)."""
    o = seg_obj[s]
    toff = objinfo[o, 0]
    nt = objinfo[o, 1]
    coff = objinfo[o, 2]
    nv = objinfo[o, 3]
    f = objinfo[o, 4] + seg_face[s]
    if nt == 1:
        i0 = 0
        i1 = 0
        tau = 0.0
    else:
        ia = seg_interval[s]
        ib = max(seg_interval1[s], ia)
        lo = ia
        hi = ib
        while lo < hi:
            mid = (lo + hi + 1) // 2
            if times[toff + mid] <= t:
                lo = mid
            else:
                hi = mid - 1
        i0 = lo
        i1 = i0 + 1
        tau = (t - times[toff + i0]) / (times[toff + i1] - times[toff + i0])
        if ia == ib:
            tlo = min(seg_tau0[s], seg_tau1[s])
            thi = max(seg_tau0[s], seg_tau1[s])
        else:
            tlo = seg_tau0[s] if i0 == ia else 0.0
            thi = seg_tau1[s] if i0 == ib else 1.0
        if tau < tlo:
            tau = tlo
        if tau > thi:
            tau = thi
    ds = seg_sample[s] if dir_by_sample else s
    dx = seg_dir[ds, 0]
    dy = seg_dir[ds, 1]
    dz = seg_dir[ds, 2]
    b0 = coff + i0 * nv
    b1 = coff + i1 * nv
    v0 = faces[f, 0]
    v1 = faces[f, 1]
    v2 = faces[f, 2]
    e0 = signs[f, 0] * _edge_rows(cam, b0, b1, v1, v2, tau, ortho, dx, dy, dz)
    e1 = signs[f, 1] * _edge_rows(cam, b0, b1, v2, v0, tau, ortho, dx, dy, dz)
    e2 = signs[f, 2] * _edge_rows(cam, b0, b1, v0, v1, tau, ortho, dx, dy, dz)
    esum = e0 + e1 + e2
    z0 = _lerp_row(cam, b0 + v0, b1 + v0, 2, tau)
    z1 = _lerp_row(cam, b0 + v1, b1 + v1, 2, tau)
    z2 = _lerp_row(cam, b0 + v2, b1 + v2, 2, tau)
    if esum == 0.0:
        return -(z0 + z1 + z2) / 3.0
    return -(e0 * z0 + e1 * z1 + e2 * z2) / esum


@njit(cache=True, inline="always")
def _front(dp, op, sp, dq, oq, sq):
    """True when surface p (depth dp, object op, segment row sp) is in front of q by the tie rule."""
    tol = DEPTH_TIE * max(abs(dp), abs(dq))
    if dp < dq - tol:
        return True
    if dp > dq + tol:
        return False
    return op < oq or (op == oq and sp < sq)


@njit(cache=True, inline="always")
def _strictly(dp, dq):
    """p strictly nearer than q (beyond the tie tolerance)."""
    return dp < dq - DEPTH_TIE * max(abs(dp), abs(dq))


@njit(cache=True)
def _heapsort(idx, n, key, tie):
    """Sort idx[0:n] by (key[idx], tie[idx]) in place, without allocating."""
    for start in range((n - 2) // 2, -1, -1):
        _sift(idx, start, n, key, tie)
    for end in range(n - 1, 0, -1):
        tmp = idx[0]
        idx[0] = idx[end]
        idx[end] = tmp
        _sift(idx, 0, end, key, tie)


@njit(cache=True, inline="always")
def _less(key, tie, a, b):
    return key[a] < key[b] or (key[a] == key[b] and tie[a] < tie[b])


@njit(cache=True)
def _sift(idx, root, end, key, tie):
    while True:
        child = 2 * root + 1
        if child >= end:
            return
        if child + 1 < end and _less(key, tie, idx[child], idx[child + 1]):
            child += 1
        if _less(key, tie, idx[root], idx[child]):
            tmp = idx[root]
            idx[root] = idx[child]
            idx[child] = tmp
            root = child
        else:
            return


@njit(cache=True)
def _envelope(bstart, perm, kstart, pseg, pa, pb,
              seg_obj, seg_face, seg_interval, seg_interval1, seg_tau0, seg_tau1, seg_sample, seg_dir,
              dir_by_sample, objinfo, times, cam, faces, signs, ortho,
              obase, ocap, out_p, out_a, out_b, out_v, count, overflow, grow):
    """Per block of pixel samples (block b: sample keys bstart[b] .. bstart[b + 1] - 1; key k's pieces
    are perm[kstart[k] .. kstart[k + 1] - 1], in piece order), every piece cut into wholly visible
    or hidden sub-pieces: rows obase[b] .. obase[b] + count[b] - 1 of out_* (out_p: the piece, out_a,
    out_b: the sub-piece's times, out_v: visible).  A piece's sub-pieces are consecutive and in time
    order.  A block that needs more than ocap[b] rows (or whose scratch is too small) sets
    overflow[b] and stops; the caller runs it again with a larger grow."""
    n_blocks = bstart.shape[0] - 1
    for blk in prange(n_blocks):
        k0 = bstart[blk]
        k1 = bstart[blk + 1]
        m_max = 1
        for k in range(k0, k1):
            m_max = max(m_max, kstart[k + 1] - kstart[k])
        pos = np.empty(m_max, np.int64)          # local: positive-length pieces, sorted by start
        zer = np.empty(m_max, np.int64)
        act = np.empty(m_max, np.int64)          # indices into pos under the ray now
        dcur = np.empty(m_max, np.float64)       # their depth at the current event time
        dnext = np.empty(m_max, np.float64)
        dm = np.empty(m_max, np.float64)
        dlo = np.empty(m_max, np.float64)
        dhi = np.empty(m_max, np.float64)
        cnt = np.zeros(m_max + 1, np.int64)
        capv = grow * (4 * m_max + 16)
        vp = np.empty(capv, np.int64)            # visible intervals of the sample: local piece, times
        vl = np.empty(capv, np.float64)
        vr = np.empty(capv, np.float64)
        vord = np.empty(capv, np.int64)
        st_lo = np.empty(_STACK, np.float64)     # resolution stack: interval, or (piece, emit) entry
        st_hi = np.empty(_STACK, np.float64)
        st_w = np.empty(_STACK, np.int64)
        gkey = np.empty(m_max, np.float64)       # start times of the local pieces (sort key)
        gtie = np.empty(m_max, np.int64)
        w = obase[blk]
        wend = w + ocap[blk]
        bad = False
        for k in range(k0, k1):
            q0 = kstart[k]
            m = kstart[k + 1] - q0
            if m == 0:
                continue
            if w + m > wend:
                bad = True
                break
            if m == 1:
                p = perm[q0]
                out_p[w] = p
                out_a[w] = pa[p]
                out_b[w] = pb[p]
                out_v[w] = True
                w += 1
                continue
            npos = 0
            nz = 0
            for i in range(m):
                p = perm[q0 + i]
                gkey[i] = pa[p]
                gtie[i] = i
                if pb[p] > pa[p]:
                    pos[npos] = i
                    npos += 1
                else:
                    zer[nz] = i
                    nz += 1
            _heapsort(pos, npos, gkey, gtie)
            overlap = False
            maxb = -np.inf
            for i in range(npos):
                p = perm[q0 + pos[i]]
                if pa[p] < maxb:
                    overlap = True
                    break
                maxb = max(maxb, pb[p])
            if not overlap:
                for i in range(npos):
                    p = perm[q0 + pos[i]]
                    out_p[w] = p
                    out_a[w] = pa[p]
                    out_b[w] = pb[p]
                    out_v[w] = True
                    w += 1
            else:
                # -- the sweep: visible intervals (local piece, L, R) in time order ------------------
                nvis = 0
                nxt = 0
                nact = 0
                u = pa[perm[q0 + pos[0]]]
                while True:
                    # drop the pieces that end at u, then take in those that start there
                    j = 0
                    for i in range(nact):
                        if pb[perm[q0 + act[i]]] > u:
                            act[j] = act[i]
                            dcur[j] = dcur[i]
                            j += 1
                    nact = j
                    while nxt < npos and pa[perm[q0 + pos[nxt]]] <= u:
                        act[nact] = pos[nxt]
                        dcur[nact] = np.nan     # evaluated when needed
                        nact += 1
                        nxt += 1
                    if nact == 0:
                        if nxt >= npos:
                            break
                        u = pa[perm[q0 + pos[nxt]]]
                        continue
                    v = np.inf
                    for i in range(nact):
                        v = min(v, pb[perm[q0 + act[i]]])
                    if nxt < npos:
                        v = min(v, pa[perm[q0 + pos[nxt]]])
                    if nact == 1:
                        wi = act[0]
                        dcur[0] = np.nan
                        lo_ = u
                        hi_ = v
                        # emit
                        if nvis > 0 and vp[nvis - 1] == wi and vr[nvis - 1] == lo_:
                            vr[nvis - 1] = hi_
                        else:
                            if nvis >= capv:
                                bad = True
                                break
                            vp[nvis] = wi
                            vl[nvis] = lo_
                            vr[nvis] = hi_
                            nvis += 1
                        u = v
                        continue
                    # depths at both ends
                    bu = -1
                    bv = -1
                    for i in range(nact):
                        s = pseg[perm[q0 + act[i]]]
                        if dcur[i] != dcur[i]:
                            dcur[i] = _depth(s, u, seg_obj, seg_face, seg_interval, seg_interval1, seg_tau0,
                                             seg_tau1, seg_sample, seg_dir, dir_by_sample, objinfo, times, cam,
                                             faces, signs, ortho)
                        dnext[i] = _depth(s, v, seg_obj, seg_face, seg_interval, seg_interval1, seg_tau0,
                                          seg_tau1, seg_sample, seg_dir, dir_by_sample, objinfo, times, cam,
                                          faces, signs, ortho)
                        if bu < 0 or dcur[i] < dcur[bu]:
                            bu = i
                        if bv < 0 or dnext[i] < dnext[bv]:
                            bv = i
                    simple = bu == bv
                    if simple:
                        for i in range(nact):
                            if i != bu and not (_strictly(dcur[bu], dcur[i]) and _strictly(dnext[bu], dnext[i])):
                                simple = False
                                break
                    if simple:
                        wi = act[bu]
                        if nvis > 0 and vp[nvis - 1] == wi and vr[nvis - 1] == u:
                            vr[nvis - 1] = v
                        else:
                            if nvis >= capv:
                                bad = True
                                break
                            vp[nvis] = wi
                            vl[nvis] = u
                            vr[nvis] = v
                            nvis += 1
                    else:
                        # in-order resolution of [u, v]: st_w >= 0 is an emit entry of that act slot
                        sp = 0
                        st_lo[0] = u
                        st_hi[0] = v
                        st_w[0] = -1
                        sp = 1
                        while sp > 0:
                            sp -= 1
                            lo_ = st_lo[sp]
                            hi_ = st_hi[sp]
                            we = st_w[sp]
                            if we < 0:
                                mid = 0.5 * (lo_ + hi_)
                                wb = _winner_at(mid, act, nact, perm, q0, pseg, dm, seg_obj, seg_face,
                                                seg_interval, seg_interval1, seg_tau0, seg_tau1, seg_sample,
                                                seg_dir, dir_by_sample, objinfo, times, cam, faces, signs, ortho)
                                L = lo_
                                R = hi_
                                if mid > lo_ and mid < hi_ and sp + 3 <= _STACK:
                                    sw = pseg[perm[q0 + act[wb]]]
                                    for i in range(nact):
                                        s = pseg[perm[q0 + act[i]]]
                                        dlo[i] = _depth(s, lo_, seg_obj, seg_face, seg_interval, seg_interval1,
                                                        seg_tau0, seg_tau1, seg_sample, seg_dir, dir_by_sample,
                                                        objinfo, times, cam, faces, signs, ortho)
                                        dhi[i] = _depth(s, hi_, seg_obj, seg_face, seg_interval, seg_interval1,
                                                        seg_tau0, seg_tau1, seg_sample, seg_dir, dir_by_sample,
                                                        objinfo, times, cam, faces, signs, ortho)
                                    for i in range(nact):
                                        if i == wb:
                                            continue
                                        s = pseg[perm[q0 + act[i]]]
                                        tol = DEPTH_TIE * max(abs(dlo[i]), abs(dlo[wb]), abs(dm[i]), abs(dm[wb]),
                                                              abs(dhi[i]), abs(dhi[wb]))
                                        if _strictly(dlo[i], dlo[wb]) and L < mid:
                                            r = _crossing(s, sw, lo_, mid, dlo[i] - dlo[wb], dm[i] - dm[wb], tol,
                                                          True, seg_obj, seg_face, seg_interval, seg_interval1,
                                                          seg_tau0, seg_tau1, seg_sample, seg_dir, dir_by_sample,
                                                          objinfo, times, cam, faces, signs, ortho)
                                            L = max(L, r)
                                        if _strictly(dhi[i], dhi[wb]) and R > mid:
                                            r = _crossing(s, sw, mid, hi_, dm[i] - dm[wb], dhi[i] - dhi[wb], tol,
                                                          False, seg_obj, seg_face, seg_interval, seg_interval1,
                                                          seg_tau0, seg_tau1, seg_sample, seg_dir, dir_by_sample,
                                                          objinfo, times, cam, faces, signs, ortho)
                                            R = min(R, r)
                                    if L > mid:
                                        L = mid
                                    if R < mid:
                                        R = mid
                                if R < hi_:
                                    st_lo[sp] = R
                                    st_hi[sp] = hi_
                                    st_w[sp] = -1
                                    sp += 1
                                st_lo[sp] = L
                                st_hi[sp] = R
                                st_w[sp] = wb
                                sp += 1
                                if L > lo_:
                                    st_lo[sp] = lo_
                                    st_hi[sp] = L
                                    st_w[sp] = -1
                                    sp += 1
                            elif hi_ > lo_:
                                wi = act[we]
                                if nvis > 0 and vp[nvis - 1] == wi and vr[nvis - 1] == lo_:
                                    vr[nvis - 1] = hi_
                                else:
                                    if nvis >= capv:
                                        bad = True
                                        break
                                    vp[nvis] = wi
                                    vl[nvis] = lo_
                                    vr[nvis] = hi_
                                    nvis += 1
                        if bad:
                            break
                    for i in range(nact):
                        dcur[i] = dnext[i]
                    u = v
                if bad:
                    break
                # -- each piece: its visible intervals in time order, the rest hidden ----------------
                for i in range(m + 1):
                    cnt[i] = 0
                for q in range(nvis):
                    cnt[vp[q] + 1] += 1
                for i in range(m):
                    cnt[i + 1] += cnt[i]
                for q in range(nvis):
                    li = vp[q]
                    vord[cnt[li]] = q
                    cnt[li] += 1
                # cnt[li] is now the end of li's run; its start is the end of li - 1's
                need = 0
                for i in range(npos):
                    li = pos[i]
                    c0 = cnt[li - 1] if li > 0 else 0
                    need += 1 + 2 * (cnt[li] - c0)
                if w + need + nz > wend:
                    bad = True
                    break
                for i in range(npos):
                    li = pos[i]
                    p = perm[q0 + li]
                    c0 = cnt[li - 1] if li > 0 else 0
                    cur = pa[p]
                    for qq in range(c0, cnt[li]):
                        q = vord[qq]
                        if vl[q] > cur:
                            out_p[w] = p
                            out_a[w] = cur
                            out_b[w] = vl[q]
                            out_v[w] = False
                            w += 1
                        out_p[w] = p
                        out_a[w] = vl[q]
                        out_b[w] = vr[q]
                        out_v[w] = True
                        w += 1
                        cur = vr[q]
                    if cur < pb[p]:
                        out_p[w] = p
                        out_a[w] = cur
                        out_b[w] = pb[p]
                        out_v[w] = False
                        w += 1
            # -- instants (zero-length pieces): visible when nearest among the pieces holding them -----
            for iz in range(nz):
                li = zer[iz]
                p = perm[q0 + li]
                t = pa[p]
                s = pseg[p]
                d = _depth(s, t, seg_obj, seg_face, seg_interval, seg_interval1, seg_tau0, seg_tau1, seg_sample,
                           seg_dir, dir_by_sample, objinfo, times, cam, faces, signs, ortho)
                vis = True
                for i in range(m):
                    if i == li:
                        continue
                    p2 = perm[q0 + i]
                    if pa[p2] <= t and pb[p2] >= t:
                        s2 = pseg[p2]
                        d2 = _depth(s2, t, seg_obj, seg_face, seg_interval, seg_interval1, seg_tau0, seg_tau1,
                                    seg_sample, seg_dir, dir_by_sample, objinfo, times, cam, faces, signs, ortho)
                        if _front(d2, seg_obj[s2], s2, d, seg_obj[s], s):
                            vis = False
                            break
                out_p[w] = p
                out_a[w] = t
                out_b[w] = t
                out_v[w] = vis
                w += 1
        count[blk] = w - obase[blk]
        overflow[blk] = bad


@njit(cache=True)
def _winner_at(t, act, nact, perm, q0, pseg, dm, seg_obj, seg_face, seg_interval, seg_interval1, seg_tau0,
               seg_tau1, seg_sample, seg_dir, dir_by_sample, objinfo, times, cam, faces, signs, ortho):
    """The act slot nearest at time t by the tie rule; dm[i] = each slot's depth at t."""
    best = 0
    for i in range(nact):
        s = pseg[perm[q0 + act[i]]]
        dm[i] = _depth(s, t, seg_obj, seg_face, seg_interval, seg_interval1, seg_tau0, seg_tau1, seg_sample,
                       seg_dir, dir_by_sample, objinfo, times, cam, faces, signs, ortho)
        if i > 0:
            sb = pseg[perm[q0 + act[best]]]
            if _front(dm[i], seg_obj[s], s, dm[best], seg_obj[sb], sb):
                best = i
    return best


@njit(cache=True)
def _crossing(sj, sw, x0, x1, g0, g1, tol, left, seg_obj, seg_face, seg_interval, seg_interval1, seg_tau0,
              seg_tau1, seg_sample, seg_dir, dir_by_sample, objinfo, times, cam, faces, signs, ortho):
    """Where surface sj stops being strictly nearer than sw inside [x0, x1]: g = depth_j - depth_w is
    g0 at x0 and g1 at x1, strictly negative (below -tol) at x0 when `left`, else at x1, and not so
    at the other end.  The function whose sign changes is g itself when its signs at the ends
    differ (a real crossing: the switch is at the crossing), otherwise g + tol (j stops being
    strictly in front where it comes within the tie tolerance).  Illinois regula falsi, every step
    inside the bracket, bisection when it would not be; the signs come from the bracket ends.
    Returns the bracket end on W's side (where j is no longer strictly in front)."""
    off = 0.0
    if (g0 < 0.0) == (g1 < 0.0):
        off = tol
    f0 = g0 + off
    f1 = g1 + off
    if (f0 < 0.0) == (f1 < 0.0):
        return x1 if left else x0
    side = 0
    for _ in range(_MAX_ROOT_ITER):
        if x1 - x0 <= 4.5e-16 * max(abs(x0), abs(x1)) or f1 == f0:
            break
        x = x1 - f1 * (x1 - x0) / (f1 - f0)
        if not (x > x0 and x < x1):
            x = 0.5 * (x0 + x1)
            if not (x > x0 and x < x1):
                break
        dj = _depth(sj, x, seg_obj, seg_face, seg_interval, seg_interval1, seg_tau0, seg_tau1, seg_sample,
                    seg_dir, dir_by_sample, objinfo, times, cam, faces, signs, ortho)
        dw = _depth(sw, x, seg_obj, seg_face, seg_interval, seg_interval1, seg_tau0, seg_tau1, seg_sample,
                    seg_dir, dir_by_sample, objinfo, times, cam, faces, signs, ortho)
        fx = dj - dw + off
        if fx == 0.0:
            return x
        if (fx < 0.0) == (f0 < 0.0):
            x0 = x
            f0 = fx
            if side == -1:
                f1 *= 0.5
            side = -1
        else:
            x1 = x
            f1 = fx
            if side == 1:
                f0 *= 0.5
            side = 1
    return x1 if left else x0


@njit(cache=True)
def _scatter_by_key(keys, kmin, counts, perm):
    """Stable counting sort: perm = piece indices ordered by key (counts: (1, n_keys) offsets)."""
    for i in range(keys.shape[0]):
        k = keys[i] - kmin
        q = counts[0, k]
        counts[0, k] = q + 1
        perm[q] = i


@njit(cache=True)
def _regroup(out_p, out_a, out_b, out_v, blk_base, blk_count, n_pieces, pa, pb, pv):
    """Sub-pieces back in piece order (a piece's own stay in time order): pa, pb, pv of length of the
    total, returns the piece index of each row in order."""
    cnt = np.zeros(n_pieces + 1, np.int64)
    for b in range(blk_base.shape[0]):
        for r in range(blk_base[b], blk_base[b] + blk_count[b]):
            cnt[out_p[r] + 1] += 1
    for i in range(n_pieces):
        cnt[i + 1] += cnt[i]
    idx = np.empty(cnt[n_pieces], np.int64)
    for b in range(blk_base.shape[0]):
        for r in range(blk_base[b], blk_base[b] + blk_count[b]):
            p = out_p[r]
            q = cnt[p]
            cnt[p] = q + 1
            idx[q] = p
            pa[q] = out_a[r]
            pb[q] = out_b[r]
            pv[q] = out_v[r]
    return idx


@njit(cache=True)
def _scatter_flags(out_p, out_v, blk_base, blk_count, pv):
    for b in range(blk_base.shape[0]):
        for r in range(blk_base[b], blk_base[b] + blk_count[b]):
            pv[out_p[r]] = out_v[r]


def exact_visibility(pseg, pa, pb, seg_sample, seg_obj, seg_face, seg_interval, seg_interval1, seg_tau0,
                     seg_tau1, seg_dir, dir_by_sample, object_data, ortho, threads):
    """Cut the pieces (segment pseg[p] over [pa[p], pb[p]]) into wholly visible or hidden sub-pieces.

    object_data[o] = (times, camera-space positions (N_t, V, 3), faces, face edge signs) of object o
    (None for an object without pieces).  Returns (piece of each sub-piece, a, b, visible); when no
    piece is cut the first is None and a, b are pa, pb themselves (visible per piece)."""
    n = pseg.shape[0]
    if n == 0:
        return None, pa, pb, np.zeros(0, bool)
    # per-object data, flat, with offsets (one object: views, no copies)
    objinfo = np.zeros((max(len(object_data), 1), 5), np.int64)
    tl, cl, fl, sl = [], [], [], []
    toff = coff = foff = 0
    for o, od in enumerate(object_data):
        if od is None:
            continue
        times, cam, faces, signs = od
        objinfo[o] = (toff, times.shape[0], coff, cam.shape[1], foff)
        tl.append(np.asarray(times, np.float64))
        cl.append(cam.reshape(-1, 3))
        fl.append(np.asarray(faces, np.int64))
        sl.append(np.asarray(signs, np.float64))
        toff += times.shape[0]
        coff += cam.shape[0] * cam.shape[1]
        foff += faces.shape[0]
    one = len(tl) == 1

    def cat(parts, cols):
        return parts[0] if one else (np.concatenate(parts) if parts else np.zeros((0, cols)))

    times = tl[0] if one else np.concatenate(tl)
    cam = np.ascontiguousarray(cat(cl, 3))
    faces = np.ascontiguousarray(cat(fl, 3))
    signs = np.ascontiguousarray(cat(sl, 3))

    # pieces by pixel sample: a stable counting sort (sample keys compressed when sparse)
    keys = seg_sample[pseg]
    kmin = int(keys.min())
    n_keys = int(keys.max()) - kmin + 1
    if n_keys > 4 * n + (1 << 20):
        uniq, keys = np.unique(keys, return_inverse=True)
        keys = keys.astype(np.int64)
        kmin, n_keys = 0, uniq.shape[0]
    kstart = np.zeros(n_keys + 1, np.int64)
    np.cumsum(np.bincount(keys - kmin, minlength=n_keys), out=kstart[1:])
    offs = kstart[:-1].copy().reshape(1, -1)
    perm = np.empty(n, np.int64)
    _scatter_by_key(keys, kmin, offs, perm)
    del offs, keys
    # blocks of samples holding about equal numbers of pieces
    n_blocks = max(1, min(n_keys, 16 * threads, n // 64 + 1))
    targets = (np.arange(1, n_blocks, dtype=np.int64) * n) // n_blocks
    bstart = np.concatenate(([0], np.searchsorted(kstart, targets, side="right") - 1, [n_keys])).astype(np.int64)
    bstart = np.maximum.accumulate(bstart)
    bpieces = kstart[bstart[1:]] - kstart[bstart[:-1]]
    grow = 1
    while True:
        ocap = grow * (3 * bpieces + 64)
        obase = np.zeros(n_blocks, np.int64)
        np.cumsum(ocap[:-1], out=obase[1:])
        total = int(ocap.sum())
        out_p = np.empty(total, np.int64)
        out_a = np.empty(total, np.float64)
        out_b = np.empty(total, np.float64)
        out_v = np.empty(total, np.bool_)
        count = np.zeros(n_blocks, np.int64)
        overflow = np.zeros(n_blocks, np.bool_)
        _envelope(bstart, perm, kstart, pseg, pa, pb, seg_obj, seg_face, seg_interval, seg_interval1, seg_tau0,
                  seg_tau1, seg_sample, seg_dir, dir_by_sample, objinfo, times, cam, faces, signs, ortho,
                  obase, ocap, out_p, out_a, out_b, out_v, count, overflow, grow)
        if not overflow.any():
            break
        grow *= 4
    del perm, kstart
    n_out = int(count.sum())
    if n_out == n:
        pv = np.empty(n, np.bool_)
        _scatter_flags(out_p, out_v, obase, count, pv)
        return None, pa, pb, pv
    na = np.empty(n_out, np.float64)
    nb = np.empty(n_out, np.float64)
    nv = np.empty(n_out, np.bool_)
    piece = _regroup(out_p, out_a, out_b, out_v, obase, count, n, na, nb, nv)
    return piece, na, nb, nv
