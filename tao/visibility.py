"""Exact visibility: per pixel sample, the nearest surface as a function of time (DESIGN.md §4).

The pieces of one pixel sample (trace segments of every object, clipped to their object's windows)
are swept in time.  Between two consecutive events (a piece starting or ending) the set of pieces
under the ray is fixed, and the visible one is the lower envelope of their depths, split where the
depths cross.  Every piece comes back cut into sub-pieces that are wholly visible or wholly hidden,
so the visible sub-pieces of a sample tile exactly the time some surface covers it, whatever dt.

Depth along a piece at time t is the kernel's own: in the TAO interval holding t, the barycentrics
are the three edge functions D . (H_j(tau) x H_k(tau)) normalised by their sum (as in
tao.fragments), and depth = -(sum b_c z_c(tau)).

Bounds first.  A piece's depth over its whole span lies within the range of its face's vertex
depths over the TAO samples it touches (a convex combination of them); where one piece's range lies
wholly in front of every other's under the ray (the front and back of a closed mesh, away from its
silhouette), it is visible without evaluating a depth.

Crossings.  Over an event interval [u, v] with k pieces under the ray, the depths of all k are taken
at u and v (the value at u is the one computed at the previous event).  If one piece is strictly
nearest at both ends it is visible over the whole interval.  Otherwise (a tie at an end, such as
the front and back faces of a closed mesh meeting at its silhouette, or a change of the nearest
piece) the interval is resolved recursively: W = the nearest at the midpoint; for each piece j
strictly nearer than W at an end, the time where it stops being so is a bracketed root (Illinois
regula falsi on depth_j - depth_W between that end and the midpoint, on which the sign is known from
the bracket ends, never from evaluating near the root); W is visible between the latest such root
on the left and the earliest on the right, and the two rest intervals (each at most half the parent)
are resolved the same way; a switch within TIME_TIE (1e-12 relative) of an event is moved onto it
(near a silhouette the two faces' depths are ill-conditioned).  A pair whose depths cross twice inside one event interval without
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
# a depth switch closer than this (relative, frames) to an event of the sweep is moved onto the
# event: near a silhouette the depths of the two faces meeting there are ill-conditioned, and a
# sliver of 1e-14 frames would only cost a fragment
TIME_TIE = 1.0e-12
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


# per-sample scratch columns: li[i] = (segment row, object, face, first interval, last interval),
# lf[i] = (start, end, tau at the start, tau at the end)
_S, _O, _F, _IA, _IB = 0, 1, 2, 3, 4
_A, _B, _T0, _T1 = 0, 1, 2, 3


@njit(cache=True, nogil=True)
def _depth(i, t, li, lf, dx, dy, dz, objinfo, times, cam, faces, signs, ortho):
    """Planar camera depth of local piece i's surface under the sample's ray at time t (frames).
    objinfo[o] = (first row of o's times, its sample count, first row of its positions, its vertex
    count, first row of its faces, first entry of its depth-range tables)."""
    o = li[i, _O]
    toff = objinfo[o, 0]
    nt = objinfo[o, 1]
    coff = objinfo[o, 2]
    nv = objinfo[o, 3]
    f = objinfo[o, 4] + li[i, _F]
    if nt == 1:
        i0 = 0
        i1 = 0
        tau = 0.0
    else:
        ia = li[i, _IA]
        ib = li[i, _IB]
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
            tlo = min(lf[i, _T0], lf[i, _T1])
            thi = max(lf[i, _T0], lf[i, _T1])
        else:
            tlo = lf[i, _T0] if i0 == ia else 0.0
            thi = lf[i, _T1] if i0 == ib else 1.0
        if tau < tlo:
            tau = tlo
        if tau > thi:
            tau = thi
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


@njit(cache=True, nogil=True)
def _depth_bounds(i, li, objinfo, zt_lo, zt_hi):
    """(lo, hi) bounds of local piece i's depth over its whole span: the range of its face's vertex
    depths over the TAO samples its intervals touch (a point of a linearly moving triangle is a
    convex combination of those), from the per-face tables zt_lo / zt_hi (one row of samples per
    face, contiguous), widened by the tie tolerance against rounding."""
    o = li[i, _O]
    nt = objinfo[o, 1]
    base = objinfo[o, 5] + li[i, _F] * nt
    if nt == 1:
        i0 = 0
        i1 = 0
    else:
        i0 = li[i, _IA]
        i1 = li[i, _IB] + 1
    lo = zt_lo[base + i0]
    hi = zt_hi[base + i0]
    for k in range(base + i0 + 1, base + i1 + 1):
        lo = min(lo, zt_lo[k])
        hi = max(hi, zt_hi[k])
    tol = 4.0 * DEPTH_TIE * max(abs(lo), abs(hi))
    return lo - tol, hi + tol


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


@njit(cache=True, nogil=True)
def _heapsort(idx, n, lf):
    """Sort idx[0:n] by (start lf[idx, 0], idx) in place, without allocating."""
    for start in range((n - 2) // 2, -1, -1):
        _sift(idx, start, n, lf)
    for end in range(n - 1, 0, -1):
        tmp = idx[0]
        idx[0] = idx[end]
        idx[end] = tmp
        _sift(idx, 0, end, lf)


@njit(cache=True, inline="always")
def _less(lf, a, b):
    return lf[a, _A] < lf[b, _A] or (lf[a, _A] == lf[b, _A] and a < b)


@njit(cache=True, nogil=True)
def _sift(idx, root, end, lf):
    while True:
        child = 2 * root + 1
        if child >= end:
            return
        if child + 1 < end and _less(lf, idx[child], idx[child + 1]):
            child += 1
        if _less(lf, idx[root], idx[child]):
            tmp = idx[root]
            idx[root] = idx[child]
            idx[child] = tmp
            root = child
        else:
            return


@njit(cache=True, inline="always")
def _emit(vp, vl, vr, nvis, wi, lo, hi):
    """Append the visible interval (local piece wi, lo, hi), merged with the last one when it
    continues it; returns the new count, or -1 when the buffer is full."""
    if nvis > 0 and vp[nvis - 1] == wi and vr[nvis - 1] == lo:
        vr[nvis - 1] = hi
        return nvis
    if nvis >= vp.shape[0]:
        return -1
    vp[nvis] = wi
    vl[nvis] = lo
    vr[nvis] = hi
    return nvis + 1


@njit(cache=True, nogil=True)
def _winner_at(t, act, nact, li, lf, dm, dx, dy, dz, objinfo, times, cam, faces, signs, ortho):
    """The act slot nearest at time t by the tie rule; dm[k] = each slot's depth at t."""
    best = 0
    for k in range(nact):
        i = act[k]
        dm[k] = _depth(i, t, li, lf, dx, dy, dz, objinfo, times, cam, faces, signs, ortho)
        if k > 0:
            j = act[best]
            if _front(dm[k], li[i, _O], li[i, _S], dm[best], li[j, _O], li[j, _S]):
                best = k
    return best


@njit(cache=True, nogil=True)
def _crossing(ij, iw, x0, x1, g0, g1, tol, left, li, lf, dx, dy, dz, objinfo, times, cam, faces, signs, ortho):
    """Where local piece ij stops being strictly nearer than iw inside [x0, x1]: g = depth_j - depth_w
    is g0 at x0 and g1 at x1, strictly negative (below -tol) at x0 when `left`, else at x1, and not
    so at the other end.  The function whose sign changes is g itself when its signs at the ends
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
        fx = (_depth(ij, x, li, lf, dx, dy, dz, objinfo, times, cam, faces, signs, ortho)
              - _depth(iw, x, li, lf, dx, dy, dz, objinfo, times, cam, faces, signs, ortho) + off)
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


@njit(cache=True, nogil=True)
def _sweep(m, li, lf, pos, npos, act, dcur, dnext, dm, dlo, dhi, zlo, zhi, vp, vl, vr, st_lo, st_hi, st_w,
           dx, dy, dz, objinfo, times, cam, faces, signs, ortho, zt_lo, zt_hi):
    """The visible intervals (local piece vp[q], vl[q] .. vr[q]) of one sample in time order, from its
    positive-length pieces pos[0:npos] sorted by start.  Returns their count, -1 when a buffer is
    too small."""
    nvis = 0
    nxt = 0
    nact = 0
    u = lf[pos[0], _A]
    while True:
        # drop the pieces that end at u, then take in those that start there
        j = 0
        for k in range(nact):
            if lf[act[k], _B] > u:
                act[j] = act[k]
                dcur[j] = dcur[k]
                zlo[j] = zlo[k]
                zhi[j] = zhi[k]
                j += 1
        nact = j
        while nxt < npos and lf[pos[nxt], _A] <= u:
            i = pos[nxt]
            act[nact] = i
            dcur[nact] = np.nan     # evaluated when needed
            zlo[nact], zhi[nact] = _depth_bounds(i, li, objinfo, zt_lo, zt_hi)
            nact += 1
            nxt += 1
        if nact == 0:
            if nxt >= npos:
                return nvis
            u = lf[pos[nxt], _A]
            continue
        v = np.inf
        for k in range(nact):
            v = min(v, lf[act[k], _B])
        if nxt < npos:
            v = min(v, lf[pos[nxt], _A])
        if nact == 1:
            dcur[0] = np.nan
            nvis = _emit(vp, vl, vr, nvis, act[0], u, v)
            if nvis < 0:
                return -1
            u = v
            continue
        # one piece nearer than all others over their whole spans: no depth to evaluate
        bz = 0
        for k in range(1, nact):
            if zhi[k] < zhi[bz]:
                bz = k
        apart = True
        for k in range(nact):
            if k != bz and not (zhi[bz] < zlo[k]):
                apart = False
                break
        if apart:
            nvis = _emit(vp, vl, vr, nvis, act[bz], u, v)
            if nvis < 0:
                return -1
            for k in range(nact):
                dcur[k] = np.nan
            u = v
            continue
        # depths at both ends
        bu = -1
        bv = -1
        for k in range(nact):
            i = act[k]
            if dcur[k] != dcur[k]:
                dcur[k] = _depth(i, u, li, lf, dx, dy, dz, objinfo, times, cam, faces, signs, ortho)
            dnext[k] = _depth(i, v, li, lf, dx, dy, dz, objinfo, times, cam, faces, signs, ortho)
            if bu < 0 or dcur[k] < dcur[bu]:
                bu = k
            if bv < 0 or dnext[k] < dnext[bv]:
                bv = k
        simple = bu == bv
        if simple:
            for k in range(nact):
                if k != bu and not (_strictly(dcur[bu], dcur[k]) and _strictly(dnext[bu], dnext[k])):
                    simple = False
                    break
        if simple:
            nvis = _emit(vp, vl, vr, nvis, act[bu], u, v)
            if nvis < 0:
                return -1
        else:
            # in-order resolution of [u, v]: an entry with st_w >= 0 emits that act slot over it
            st_lo[0] = u
            st_hi[0] = v
            st_w[0] = -1
            sp = 1
            while sp > 0:
                sp -= 1
                lo_ = st_lo[sp]
                hi_ = st_hi[sp]
                we = st_w[sp]
                if we >= 0:
                    if hi_ > lo_:
                        nvis = _emit(vp, vl, vr, nvis, act[we], lo_, hi_)
                        if nvis < 0:
                            return -1
                    continue
                mid = 0.5 * (lo_ + hi_)
                wb = _winner_at(mid, act, nact, li, lf, dm, dx, dy, dz, objinfo, times, cam, faces, signs, ortho)
                L = lo_
                R = hi_
                teps = TIME_TIE * max(1.0, abs(u), abs(v))
                if mid > lo_ and mid < hi_ and sp + 3 <= st_lo.shape[0]:
                    iw = act[wb]
                    for k in range(nact):
                        i = act[k]
                        dlo[k] = _depth(i, lo_, li, lf, dx, dy, dz, objinfo, times, cam, faces, signs, ortho)
                        dhi[k] = _depth(i, hi_, li, lf, dx, dy, dz, objinfo, times, cam, faces, signs, ortho)
                    for k in range(nact):
                        if k == wb:
                            continue
                        i = act[k]
                        tol = DEPTH_TIE * max(abs(dlo[k]), abs(dlo[wb]), abs(dm[k]), abs(dm[wb]),
                                              abs(dhi[k]), abs(dhi[wb]))
                        if _strictly(dlo[k], dlo[wb]) and L < mid:
                            r = _crossing(i, iw, lo_, mid, dlo[k] - dlo[wb], dm[k] - dm[wb], tol, True,
                                          li, lf, dx, dy, dz, objinfo, times, cam, faces, signs, ortho)
                            if r - lo_ > teps:      # a switch within TIME_TIE of the event is the event
                                L = max(L, r)
                        if _strictly(dhi[k], dhi[wb]) and R > mid:
                            r = _crossing(i, iw, mid, hi_, dm[k] - dm[wb], dhi[k] - dhi[wb], tol, False,
                                          li, lf, dx, dy, dz, objinfo, times, cam, faces, signs, ortho)
                            if hi_ - r > teps:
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
        for k in range(nact):
            dcur[k] = dnext[k]
        u = v


@njit(parallel=True, cache=True, nogil=True)
def _envelope(bstart, kstart, rp, ra, rb, rs,
              seg_obj, seg_face, seg_interval, seg_interval1, seg_tau0, seg_tau1, seg_sample, seg_dir,
              dir_by_sample, objinfo, times, cam, faces, signs, ortho, zt_lo, zt_hi,
              obase, ocap, out_p, out_a, out_b, out_v, count, overflow, grow):
    """Per block of pixel samples (block b: sample keys bstart[b] .. bstart[b + 1] - 1; key k's pieces
    are records kstart[k] .. kstart[k + 1] - 1, in piece order: rp the piece, ra, rb its times, rs its
    segment row), every piece cut into wholly visible
    or hidden sub-pieces: rows obase[b] .. obase[b] + count[b] - 1 of out_* (out_p: the piece, out_a,
    out_b: the sub-piece's times, out_v: visible).  A piece's sub-pieces are consecutive and in time
    order.  A block that needs more than ocap[b] rows (or whose scratch is too small) sets
    overflow[b] and stops; the caller runs it again with a larger grow.

    What a sample's sweep reads of the segments is first copied into small per-block arrays (li, lf),
    in one tight loop per sample: the pieces of one sample lie scattered over the kernel's face-major
    arrays."""
    n_blocks = bstart.shape[0] - 1
    for blk in prange(n_blocks):
        k0 = bstart[blk]
        k1 = bstart[blk + 1]
        m_max = 1
        for k in range(k0, k1):
            m_max = max(m_max, kstart[k + 1] - kstart[k])
        li = np.empty((m_max, 5), np.int64)
        lf = np.empty((m_max, 4), np.float64)
        pos = np.empty(m_max, np.int64)
        zer = np.empty(m_max, np.int64)
        act = np.empty(m_max, np.int64)
        dcur = np.empty(m_max, np.float64)
        dnext = np.empty(m_max, np.float64)
        dm = np.empty(m_max, np.float64)
        dlo = np.empty(m_max, np.float64)
        dhi = np.empty(m_max, np.float64)
        zlo = np.empty(m_max, np.float64)
        zhi = np.empty(m_max, np.float64)
        cnt = np.zeros(m_max + 1, np.int64)
        capv = grow * (4 * m_max + 16)
        vp = np.empty(capv, np.int64)
        vl = np.empty(capv, np.float64)
        vr = np.empty(capv, np.float64)
        vord = np.empty(capv, np.int64)
        st_lo = np.empty(_STACK, np.float64)
        st_hi = np.empty(_STACK, np.float64)
        st_w = np.empty(_STACK, np.int64)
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
                out_p[w] = rp[q0]
                out_a[w] = ra[q0]
                out_b[w] = rb[q0]
                out_v[w] = True
                w += 1
                continue
            npos = 0
            nz = 0
            for i in range(m):
                lf[i, _A] = ra[q0 + i]
                lf[i, _B] = rb[q0 + i]
            for i in range(m):
                if lf[i, _B] > lf[i, _A]:
                    pos[npos] = i
                    npos += 1
                else:
                    zer[nz] = i
                    nz += 1
            _heapsort(pos, npos, lf)
            overlap = False
            maxb = -np.inf
            for i in range(npos):
                if lf[pos[i], _A] < maxb:
                    overlap = True
                    break
                maxb = max(maxb, lf[pos[i], _B])
            if overlap or nz > 0:
                for i in range(m):
                    s = rs[q0 + i]
                    li[i, _S] = s
                    li[i, _O] = seg_obj[s]
                    li[i, _F] = seg_face[s]
                    li[i, _IA] = seg_interval[s]
                    li[i, _IB] = max(seg_interval1[s], seg_interval[s])
                    lf[i, _T0] = seg_tau0[s]
                    lf[i, _T1] = seg_tau1[s]
                s0 = rs[q0]
                ds = seg_sample[s0] if dir_by_sample else s0
                dx = seg_dir[ds, 0]
                dy = seg_dir[ds, 1]
                dz = seg_dir[ds, 2]
            else:
                dx = 0.0
                dy = 0.0
                dz = 0.0
            if not overlap:
                for i in range(npos):
                    li_ = pos[i]
                    out_p[w] = rp[q0 + li_]
                    out_a[w] = lf[li_, _A]
                    out_b[w] = lf[li_, _B]
                    out_v[w] = True
                    w += 1
            else:
                nvis = _sweep(m, li, lf, pos, npos, act, dcur, dnext, dm, dlo, dhi, zlo, zhi, vp, vl, vr,
                              st_lo, st_hi, st_w, dx, dy, dz, objinfo, times, cam, faces, signs, ortho,
                              zt_lo, zt_hi)
                if nvis < 0:
                    bad = True
                    break
                # each piece: its visible intervals in time order, the rest hidden
                for i in range(m + 1):
                    cnt[i] = 0
                for q in range(nvis):
                    cnt[vp[q] + 1] += 1
                for i in range(m):
                    cnt[i + 1] += cnt[i]
                for q in range(nvis):
                    i = vp[q]
                    vord[cnt[i]] = q
                    cnt[i] += 1
                # cnt[i] is now the end of local piece i's run; its start is the end of i - 1's
                need = 0
                for j in range(npos):
                    i = pos[j]
                    c0 = cnt[i - 1] if i > 0 else 0
                    need += 1 + 2 * (cnt[i] - c0)
                if w + need + nz > wend:
                    bad = True
                    break
                for j in range(npos):
                    i = pos[j]
                    p = rp[q0 + i]
                    c0 = cnt[i - 1] if i > 0 else 0
                    cur = lf[i, _A]
                    for qq in range(c0, cnt[i]):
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
                    if cur < lf[i, _B]:
                        out_p[w] = p
                        out_a[w] = cur
                        out_b[w] = lf[i, _B]
                        out_v[w] = False
                        w += 1
            # instants (zero-length pieces): visible when nearest among the pieces holding them
            for iz in range(nz):
                i = zer[iz]
                t = lf[i, _A]
                d = _depth(i, t, li, lf, dx, dy, dz, objinfo, times, cam, faces, signs, ortho)
                vis = True
                for j in range(m):
                    if j == i or not (lf[j, _A] <= t and lf[j, _B] >= t):
                        continue
                    d2 = _depth(j, t, li, lf, dx, dy, dz, objinfo, times, cam, faces, signs, ortho)
                    if _front(d2, li[j, _O], li[j, _S], d, li[i, _O], li[i, _S]):
                        vis = False
                        break
                out_p[w] = rp[q0 + i]
                out_a[w] = t
                out_b[w] = t
                out_v[w] = vis
                w += 1
        count[blk] = w - obase[blk]
        overflow[blk] = bad


@njit(parallel=True, cache=True, nogil=True)
def _histogram(keys, kmin, counts):
    """counts[c, k] = how many of chunk c's pieces have key kmin + k (chunks: equal ranges of pieces)."""
    n = keys.shape[0]
    n_chunks = counts.shape[0]
    for c in prange(n_chunks):
        for i in range(c * n // n_chunks, (c + 1) * n // n_chunks):
            counts[c, keys[i] - kmin] += 1


@njit(cache=True, nogil=True)
def _offsets(counts, kstart):
    """counts -> each chunk's first record per key (keys in order, chunks in order within a key: a
    stable sort whatever the number of chunks); kstart[k] = key k's first record."""
    acc = np.int64(0)
    n_chunks, n_keys = counts.shape
    for k in range(n_keys):
        kstart[k] = acc
        for c in range(n_chunks):
            v = counts[c, k]
            counts[c, k] = acc
            acc += v
    kstart[n_keys] = acc


@njit(parallel=True, cache=True, nogil=True)
def _records(keys, kmin, counts, pa, pb, pseg, rp, ra, rb, rs):
    """The pieces as records in pixel-sample order (stable): reads in piece order, writes scattered."""
    n = keys.shape[0]
    n_chunks = counts.shape[0]
    for c in prange(n_chunks):
        for i in range(c * n // n_chunks, (c + 1) * n // n_chunks):
            k = keys[i] - kmin
            q = counts[c, k]
            counts[c, k] = q + 1
            rp[q] = i
            ra[q] = pa[i]
            rb[q] = pb[i]
            rs[q] = pseg[i]


@njit(parallel=True, cache=True, nogil=True)
def _runs(out_p, out_v, blk_base, blk_count, cnt, pv):
    """Per piece p (its sub-pieces are one run of rows in one block): cnt[p + 1] = how many, pv[p] =
    the first one's visibility (the piece's, when it was not cut)."""
    for b in prange(blk_base.shape[0]):
        r = blk_base[b]
        end = r + blk_count[b]
        while r < end:
            p = out_p[r]
            e = r + 1
            while e < end and out_p[e] == p:
                e += 1
            cnt[p + 1] = e - r
            pv[p] = out_v[r]
            r = e


@njit(parallel=True, cache=True, nogil=True)
def _regroup(out_p, out_a, out_b, out_v, blk_base, blk_count, start, pa, pb, pv, idx, na, nb, nv):
    """The sub-pieces in piece order (a piece's own in time order): piece p's at rows start[p] ..
    start[p + 1] - 1; idx[row] = p.  Uncut pieces are copied in order from pa, pb, pv; the few cut
    ones from the blocks' rows."""
    n = pa.shape[0]
    n_chunks = blk_base.shape[0]
    for c in prange(n_chunks):
        for p in range(c * n // n_chunks, (c + 1) * n // n_chunks):
            q = start[p]
            if start[p + 1] - q == 1:
                idx[q] = p
                na[q] = pa[p]
                nb[q] = pb[p]
                nv[q] = pv[p]
    for b in prange(blk_base.shape[0]):
        r = blk_base[b]
        end = r + blk_count[b]
        while r < end:
            p = out_p[r]
            e = r + 1
            while e < end and out_p[e] == p:
                e += 1
            if e - r > 1:
                q = start[p]
                for k in range(r, e):
                    idx[q] = p
                    na[q] = out_a[k]
                    nb[q] = out_b[k]
                    nv[q] = out_v[k]
                    q += 1
            r = e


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
    objinfo = np.zeros((max(len(object_data), 1), 6), np.int64)
    tl, cl, fl, sl, zl, zh = [], [], [], [], [], []
    toff = coff = foff = zoff = 0
    p_obj = seg_obj[pseg] if len(object_data) > 1 else None
    p_face = seg_face[pseg]
    for o, od in enumerate(object_data):
        if od is None:
            continue
        times, cam, faces, signs = od
        objinfo[o] = (toff, times.shape[0], coff, cam.shape[1], foff, zoff)
        # per face, its vertices' depth range at each TAO sample (rows of samples, contiguous), for
        # the faces of the pieces only (a band of rows meets a few of a large mesh's faces; the
        # other rows are never read)
        used = np.zeros(faces.shape[0], np.bool_)
        used[p_face if p_obj is None else p_face[p_obj == o]] = True
        used = np.flatnonzero(used)
        lo = np.empty((faces.shape[0], times.shape[0]))
        hi = np.empty((faces.shape[0], times.shape[0]))
        zc = -cam[:, np.asarray(faces, np.int64)[used], 2]          # (N_t, used faces, 3)
        lo[used] = zc.min(axis=2).T
        hi[used] = zc.max(axis=2).T
        zl.append(lo.ravel())
        zh.append(hi.ravel())
        del zc, lo, hi
        zoff += times.shape[0] * faces.shape[0]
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
    zt_lo = zl[0] if one else np.concatenate(zl)
    zt_hi = zh[0] if one else np.concatenate(zh)
    del zl, zh

    # pieces by pixel sample: a stable counting sort (sample keys compressed when sparse)
    keys = seg_sample[pseg]
    kmin = int(keys.min())
    n_keys = int(keys.max()) - kmin + 1
    if n_keys > 4 * n + (1 << 20):
        uniq, keys = np.unique(keys, return_inverse=True)
        keys = keys.astype(np.int64)
        kmin, n_keys = 0, uniq.shape[0]
    n_chunks = max(1, min(threads, 16, n // max(n_keys, 1)))
    counts = np.zeros((n_chunks, n_keys), np.int64)
    _histogram(keys, kmin, counts)
    kstart = np.empty(n_keys + 1, np.int64)
    _offsets(counts, kstart)
    rp = np.empty(n, np.int64)
    ra = np.empty(n, np.float64)
    rb = np.empty(n, np.float64)
    rs = np.empty(n, np.int64)
    _records(keys, kmin, counts, pa, pb, pseg, rp, ra, rb, rs)
    del counts, keys
    # blocks of samples holding about equal numbers of pieces
    n_blocks = max(1, min(n_keys, 16 * threads, n // 64 + 1))
    targets = (np.arange(1, n_blocks, dtype=np.int64) * n) // n_blocks
    bstart = np.concatenate(([0], np.searchsorted(kstart, targets, side="right") - 1, [n_keys])).astype(np.int64)
    bstart = np.maximum.accumulate(bstart)
    bpieces = kstart[bstart[1:]] - kstart[bstart[:-1]]
    grow = 1
    while True:
        ocap = grow * (bpieces + bpieces // 4 + 256)
        obase = np.zeros(n_blocks, np.int64)
        np.cumsum(ocap[:-1], out=obase[1:])
        total = int(ocap.sum())
        out_p = np.empty(total, np.int64)
        out_a = np.empty(total, np.float64)
        out_b = np.empty(total, np.float64)
        out_v = np.empty(total, np.bool_)
        count = np.zeros(n_blocks, np.int64)
        overflow = np.zeros(n_blocks, np.bool_)
        _envelope(bstart, kstart, rp, ra, rb, rs, seg_obj, seg_face, seg_interval, seg_interval1, seg_tau0,
                  seg_tau1, seg_sample, seg_dir, dir_by_sample, objinfo, times, cam, faces, signs, ortho, zt_lo, zt_hi,
                  obase, ocap, out_p, out_a, out_b, out_v, count, overflow, grow)
        if not overflow.any():
            break
        grow *= 4
    del rp, ra, rb, rs, kstart
    n_out = int(count.sum())
    cnt = np.zeros(n + 1, np.int64)
    pv = np.empty(n, np.bool_)
    _runs(out_p, out_v, obase, count, cnt, pv)
    if n_out == n:
        return None, pa, pb, pv
    start = np.cumsum(cnt)
    del cnt
    piece = np.empty(n_out, np.int64)
    na = np.empty(n_out, np.float64)
    nb = np.empty(n_out, np.float64)
    nv = np.empty(n_out, np.bool_)
    _regroup(out_p, out_a, out_b, out_v, obase, count, start, pa, pb, pv, piece, na, nb, nv)
    return piece, na, nb, nv
