"""The per-TVE test (DESIGN.md §3): one TVE (face over one sampling interval) against the candidate
pixel samples of its box, writing the segments where the ray is inside the face, with their end
kinds, crossed edges and (when asked) end barycentrics and depths."""
from __future__ import annotations

import math

import numpy as np

from .._numba import fma, njit
from ..soa import CROSS_EDGE, CROSS_SAMPLE, CROSS_WINDOW
from .boxes import _SPAN_PAD, _hull_pairs, _pixel_xy, _slab_span
from .nearplane import _front_parts
from .roots import _edge_signs


@njit(cache=True, inline="always")
def _first_zero(v0, v1, v2):
    """The first corner whose edge value is exactly 0 (-1: none)."""
    return 0 if v0 == 0.0 else (1 if v1 == 0.0 else (2 if v2 == 0.0 else -1))


@njit(cache=True, inline="always")
def _edge_value_at(fs, a, b, c, e1, tau):
    if tau == 0.0:
        return fs * c
    if tau == 1.0:
        return fs * e1
    return fs * ((a * tau + b) * tau + c)


@njit(cache=True, inline="always")
def _end_time(from_window, window_time, tau, tg0, tg1):
    """Absolute time of a segment end: the window's own time when the window cut it there, the sample
    times themselves at tau 0 and 1 (so ends abut bit-exactly), else linear in tau."""
    if from_window:
        return window_time
    if tau == 0.0:
        return tg0
    if tau == 1.0:
        return tg1
    return tg0 + tau * (tg1 - tg0)


@njit(cache=True, inline="always")
def _bary_depth(e0, e1, e2, d0, d1, d2):
    """Barycentrics (edge values over their sum; the centroid when the sum is not positive and
    finite) and the depth they interpolate from the corner depths d."""
    ssum = e0 + e1 + e2
    if ssum > 0.0 and math.isfinite(ssum):
        b0 = e0 / ssum
        b1 = e1 / ssum
        b2 = e2 / ssum
    else:
        b0 = 1.0 / 3.0
        b1 = 1.0 / 3.0
        b2 = 1.0 / 3.0
    return b0, b1, b2, b0 * d0 + b1 * d1 + b2 * d2


@njit(cache=True, inline="always")
def _simple_piece(k0, k1, k2, ra0, ra1, ra2, p00, p01, p10, p11, p20, p21, fs0, fs1, fs2, const_sign,
                  cc0, cc1, cc2, ce0, ce1, ce2):
    """The direct path: (pieces 0 or 1, lo, hi, kind at lo, kind at hi, corner at lo, corner at hi) of
    a hit where one or two edges change sign once each and the others keep const_sign."""
    nseg = 0
    r_lo = 0.0
    r_hi = 1.0
    r_kl = CROSS_SAMPLE
    r_kh = CROSS_SAMPLE
    r_el = -1
    r_eh = -1
    # one or two edges change sign, once each (the ray enters or leaves the face
    # within the interval, or both), the others keep const_sign: at most one of
    # the pieces between the cuts has every edge at const_sign (each cut flips
    # one edge), found here as the general path below finds it.  Its end at a
    # cut crosses that cut's edge; where both cut at the same tau the ray passes
    # through their shared vertex (no single edge, -1); an end at tau 0 or 1
    # names the first edge exactly 0 there
    # edge A: the first with a root; B: the second, or none (const_sign to tau 1)
    two = k0 + k1 + k2 == 2
    if k0 == 1:
        ea, xa, ga0, ga1 = 0, ra0, p00 * fs0, p01 * fs0
    elif k1 == 1:
        ea, xa, ga0, ga1 = 1, ra1, p10 * fs1, p11 * fs1
    else:
        ea, xa, ga0, ga1 = 2, ra2, p20 * fs2, p21 * fs2
    eb, xb, gb0, gb1 = ea, 1.0, const_sign, const_sign
    if two:
        if k2 == 1:
            eb, xb, gb0, gb1 = 2, ra2, p20 * fs2, p21 * fs2
        else:
            eb, xb, gb0, gb1 = 1, ra1, p10 * fs1, p11 * fs1
        if xb < xa:
            ea, xa, ga0, ga1, eb, xb, gb0, gb1 = eb, xb, gb0, gb1, ea, xa, ga0, ga1
    lo, hi = 1.0, 0.0
    if ga0 == const_sign and gb0 == const_sign:
        lo, hi = 0.0, xa
    elif ga1 == const_sign and gb0 == const_sign:
        lo, hi = xa, xb
    elif ga1 == const_sign and gb1 == const_sign:
        lo, hi = xb, 1.0
    through_vertex = two and xa == xb
    cl = -1 if through_vertex else (ea if lo == xa else eb)
    ch = -1 if through_vertex else (ea if hi == xa else eb)
    if hi > lo:
        r_lo = lo
        r_hi = hi
        nseg = 1
        # 0 <= lo < 1 and 0 < hi <= 1 here
        if lo == 0.0:
            r_el = _first_zero(cc0, cc1, cc2)
        else:
            r_kl = CROSS_EDGE
            r_el = cl
        if hi == 1.0:
            r_eh = _first_zero(ce0, ce1, ce2)
        else:
            r_kh = CROSS_EDGE
            r_eh = ch
    return nseg, r_lo, r_hi, r_kl, r_kh, r_el, r_eh


@njit(cache=True, inline="always")
def _general_pieces(nr, rr, sg, cuts, seg, segs):
    """The general path: the hit pieces of one pixel sample (rows of seg: lo, hi; segs: sign) between
    the sorted cuts (every edge's roots) where all three face-signed edge signs agree, adjacent pieces
    of one sign merged; returns their count (at most 4)."""
    nseg = 0
    ncut = 1
    cuts[0] = 0.0
    for c in range(3):
        for m in range(nr[c]):
            x = rr[c, m]
            j = ncut
            while j > 1 and cuts[j - 1] > x:
                cuts[j] = cuts[j - 1]
                j -= 1
            cuts[j] = x
            ncut += 1
    cuts[ncut] = 1.0
    ncut += 1
    open_ = False
    cur = 0
    for m in range(ncut - 1):
        lo = cuts[m]
        hi = cuts[m + 1]
        if not hi > lo:
            continue
        sigma = 0
        ok = True
        for c in range(3):
            idx = 0
            for q in range(nr[c]):
                if rr[c, q] <= lo:
                    idx += 1
            sc = sg[c, idx]
            if c == 0:
                sigma = sc
            elif sc != sigma:
                ok = False
        if ok and sigma != 0:
            if open_ and cur == sigma:
                seg[nseg - 1, 1] = hi
            else:
                seg[nseg, 0] = lo
                seg[nseg, 1] = hi
                segs[nseg] = sigma
                nseg += 1
                open_ = True
                cur = sigma
        else:
            open_ = False
    return nseg


@njit(cache=True, inline="always")
def _end_corners(nseg, seg, segk, C3, E13, nr, rr, sg):
    """Kinds (segk) and crossed corners (seg columns 2, 3) of the ends of the general path's pieces:
    CROSS_SAMPLE at tau 0 / 1 (with the first edge exactly 0 there), else CROSS_EDGE with the edge
    whose sign changes at that root (-1 where two change: the ray passes through their vertex)."""
    for m in range(nseg):
        for side in range(2):
            x = seg[m, side]
            corner = -1
            if x == 0.0 or x == 1.0:
                segk[m, side] = CROSS_SAMPLE
                # a crossing exactly at the sample time: name the edge so
                # connect_traces can follow it into the next interval
                for c in range(3):
                    val = C3[c] if x == 0.0 else E13[c]
                    if val == 0.0 and corner < 0:
                        corner = c
            else:
                segk[m, side] = CROSS_EDGE
                first = -1
                n_change = 0
                for c in range(3):
                    ib = 0
                    ia = 0
                    for q in range(nr[c]):
                        if rr[c, q] < x:
                            ib += 1
                        if rr[c, q] <= x:
                            ia += 1
                    if ia > ib:
                        if first < 0:
                            first = c
                        if sg[c, ib] != sg[c, ia]:
                            n_change += 1
                            if corner < 0:
                                corner = c
                if corner < 0:
                    corner = first
                if n_change > 1:
                    corner = -1  # through a vertex: no single edge crossed
            seg[m, 2 + side] = corner


@njit(cache=True, inline="always")
def _near_plane_parts(nseg, seg, segk, segs, fsg, wv0, wv1, near, A3, B3, C3, parts, cuts):
    """A straddling TVE's pieces (rows 0..nseg-1 of seg, segk, segs) cut to where depth > near: each
    piece's near-plane cubic from the edge quadratics and the corner depths, its positive parts
    (_front_parts) replacing it, their cut ends CROSS_WINDOW; returns the new count (at most 8)."""
    nk = 0
    # at most 4 hit segments, each split into at most 2 parts
    tmp_n = nseg
    for m in range(tmp_n):
        seg[8 + m, 0] = seg[m, 0]
        seg[8 + m, 1] = seg[m, 1]
        seg[8 + m, 2] = seg[m, 2]
        seg[8 + m, 3] = seg[m, 3]
        segk[8 + m, 0] = segk[m, 0]
        segk[8 + m, 1] = segk[m, 1]
        segs[8 + m] = segs[m]
    for m in range(tmp_n):
        src = 8 + m
        sgm = segs[src]
        k3 = 0.0
        k2 = 0.0
        k1 = 0.0
        k0 = 0.0
        for c in range(3):
            fs = fsg[c] * sgm
            W0 = wv0[c] - near
            V0 = wv1[c] - wv0[c]
            k3 += fs * A3[c] * V0
            k2 += fs * (A3[c] * W0 + B3[c] * V0)
            k1 += fs * (B3[c] * W0 + C3[c] * V0)
            k0 += fs * C3[c] * W0
        npart = _front_parts(k3, k2, k1, k0, seg[src, 0], seg[src, 1], parts, cuts[8:20])
        for q in range(npart):
            seg[nk, 0] = parts[q, 0]
            seg[nk, 1] = parts[q, 1]
            if parts[q, 2] > 0.5:
                segk[nk, 0] = CROSS_WINDOW
                seg[nk, 2] = -1
            else:
                segk[nk, 0] = segk[src, 0]
                seg[nk, 2] = seg[src, 2]
            if parts[q, 3] > 0.5:
                segk[nk, 1] = CROSS_WINDOW
                seg[nk, 3] = -1
            else:
                segk[nk, 1] = segk[src, 1]
                seg[nk, 3] = seg[src, 3]
            segs[nk] = sgm
            nk += 1
    return nk


@njit(cache=True, inline="always")
def _end_attributes(o, merged, lo, hi, kl, kh, el, eh, sgm, fsg, A3, B3, C3, E13, wv0, wv1, o_bary0,
                    o_bary1, o_depth0, o_depth1):
    """Barycentrics and depth at the ends of output segment o (only its end at hi when the segment
    continues one of the previous interval): edge values at tau made positive inside, the crossed
    edge's exactly 0, interpolating the corner depths."""
    for side in range(1 if merged else 0, 2):
        tau = lo if side == 0 else hi
        crossed = (el if kl == CROSS_EDGE else -1) if side == 0 else \
            (eh if kh == CROSS_EDGE else -1)
        e0v = 0.0
        e1v = 0.0
        e2v = 0.0
        for c in range(3):
            val = _edge_value_at(fsg[c], A3[c], B3[c], C3[c], E13[c], tau)
            val = val * sgm  # all of sign sigma inside: make them positive
            if c == crossed or not val > 0.0:
                val = 0.0
            if c == 0:
                e0v = val
            elif c == 1:
                e1v = val
            else:
                e2v = val
        if tau == 0.0:
            d0, d1, d2 = wv0[0], wv0[1], wv0[2]
        elif tau == 1.0:
            d0, d1, d2 = wv1[0], wv1[1], wv1[2]
        else:
            d0 = wv0[0] + tau * (wv1[0] - wv0[0])
            d1 = wv0[1] + tau * (wv1[1] - wv0[1])
            d2 = wv0[2] + tau * (wv1[2] - wv0[2])
        b0, b1, b2, depth = _bary_depth(e0v, e1v, e2v, d0, d1, d2)
        if side == 0:
            o_bary0[o, 0] = b0
            o_bary0[o, 1] = b1
            o_bary0[o, 2] = b2
            o_depth0[o] = depth
        else:
            o_bary1[o, 0] = b0
            o_bary1[o, 1] = b1
            o_bary1[o, 2] = b2
            o_depth1[o] = depth


@njit(cache=True, _nrt=False, inline="always")
def _tve(k, out, P, G, C, O, A3, B3, C3, E13, nr, rr, sg, cuts, seg, segk, segs, parts, fsg,
         wv0, wv1, box, hs, prev_map, cur_map):
    """Segments of TVE k of the chunk over the candidate pixels in box, written from row out of O:
    (number of new segments, pixel-TVE tests).  box = (c0, c1, r0, r1, state of this TVE, then pc0,
    pc1, pr0, pr1 of the previous visit, 1 when that was the same face in the previous interval): a
    piece that starts at tau = 0 continuing a piece of that TVE which ended at tau = 1 at the same
    pixel sample (looked up in prev_map over the previous box) extends it instead of starting a
    segment; this TVE's open ends go to cur_map (over its own box), as (segment << 1) | front-facing,
    -1 where none.  P as for _run_bands.  Inlined into _visit_band's loop (numba IR inlining), because a call
    per visit passes every array field by field; not into _run_bands, whose IR would grow too large to
    compile quickly.  Its arguments are packed in a few tuples (first-call compile time).  Without
    numba's runtime (_nrt=False, as _visit_band it is inlined into; it allocates nothing, _front_parts
    gets scratch), which would take an atomic incref and decref of every array per visit.
    docs/PERFORMANCE.md has the measurements."""
    g0, f0, nf, spp, width, height, ortho, near, ends, use_spans, direct = P
    D, frame, faces, face_edges, face_sign, H, w, times, Ns, N1, N2, tie = G
    clip_ptr, clip_lo, clip_hi, clip_klo, clip_khi, clip_tlo, clip_thi, tmask, t_px, t_nx, use_mask = C
    (o_sample, o_face, o_interval, o_tau0, o_tau1, o_t0, o_t1, o_bary0, o_bary1,
     o_depth0, o_depth1, o_facing, o_kind0, o_kind1, o_edge0, o_edge1, o_interval1) = O
    s_loc = k // nf
    f = f0 + k % nf
    g = g0 + s_loc
    cnt = 0
    ntest = 0
    cp0 = clip_ptr[g]
    cp1 = clip_ptr[g + 1]
    if cp1 <= cp0:
        return cnt, ntest
    c0, c1, r0, r1, state = box[0], box[1], box[2], box[3], box[4]
    ncl = cp1 - cp0
    pc0, pc1, pr0, pr1, prev_ok = box[5], box[6], box[7], box[8], box[9]
    pcols = pc1 - pc0 + 1
    ccols = c1 - c0 + 1
    if not (c1 >= c0 and r1 >= r0):
        return cnt, ntest
    straddle = state == 1
    for c in range(3):
        fsg[c] = face_sign[f, c]
        v = faces[f, c]
        wv0[c] = w[v, g]     # w is vertex-major here (wT): consecutive samples side by side
        wv1[c] = w[v, g + 1]
    tg0 = times[g]
    tg1 = times[g + 1]
    # candidate columns row by row: the swept triangle lies in the convex hull of its six
    # projected vertices while they are all in front (a point of it is a convex combination
    # of the six in camera space, and projection keeps that), about half its box on a
    # spinning ball; straddling TVEs test their whole box
    spans = use_spans and not straddle
    xs = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    ys = xs
    pad = 0.0
    if spans:
        # the pad covers the rounding by which these differ from _tve_bbox's projection
        sx = width / (frame[2] - frame[0])
        sy = height / (frame[3] - frame[1])
        x0, y0 = _pixel_xy(H, w, faces[f, 0], g, ortho, frame, sx, sy)
        x1, y1 = _pixel_xy(H, w, faces[f, 1], g, ortho, frame, sx, sy)
        x2, y2 = _pixel_xy(H, w, faces[f, 2], g, ortho, frame, sx, sy)
        x3, y3 = _pixel_xy(H, w, faces[f, 0], g + 1, ortho, frame, sx, sy)
        x4, y4 = _pixel_xy(H, w, faces[f, 1], g + 1, ortho, frame, sx, sy)
        x5, y5 = _pixel_xy(H, w, faces[f, 2], g + 1, ortho, frame, sx, sy)
        xs = (x0, x1, x2, x3, x4, x5)
        ys = (y0, y1, y2, y3, y4, y5)
        big = max(max(abs(x0), abs(x1), abs(x2), abs(x3), abs(x4), abs(x5)),
                  max(abs(y0), abs(y1), abs(y2), abs(y3), abs(y4), abs(y5)))
        pad = _SPAN_PAD + 1e-9 * big
        spans = math.isfinite(big)
        if spans:
            _hull_pairs(xs, ys, hs)
    # loop invariants as scalars, read straight from the edge coefficients: corner c, N0 (c0), N
    # at tau = 1 (c1), N1 (c2), N2 (c3)
    e0 = face_edges[f, 0]
    e1 = face_edges[f, 1]
    e2 = face_edges[f, 2]
    s1 = s_loc + 1
    n00x, n00y, n00z = Ns[e0, s_loc, 0], Ns[e0, s_loc, 1], Ns[e0, s_loc, 2]
    n01x, n01y, n01z = Ns[e0, s1, 0], Ns[e0, s1, 1], Ns[e0, s1, 2]
    n02x, n02y, n02z = N1[e0, s_loc, 0], N1[e0, s_loc, 1], N1[e0, s_loc, 2]
    n03x, n03y, n03z = N2[e0, s_loc, 0], N2[e0, s_loc, 1], N2[e0, s_loc, 2]
    n10x, n10y, n10z = Ns[e1, s_loc, 0], Ns[e1, s_loc, 1], Ns[e1, s_loc, 2]
    n11x, n11y, n11z = Ns[e1, s1, 0], Ns[e1, s1, 1], Ns[e1, s1, 2]
    n12x, n12y, n12z = N1[e1, s_loc, 0], N1[e1, s_loc, 1], N1[e1, s_loc, 2]
    n13x, n13y, n13z = N2[e1, s_loc, 0], N2[e1, s_loc, 1], N2[e1, s_loc, 2]
    n20x, n20y, n20z = Ns[e2, s_loc, 0], Ns[e2, s_loc, 1], Ns[e2, s_loc, 2]
    n21x, n21y, n21z = Ns[e2, s1, 0], Ns[e2, s1, 1], Ns[e2, s1, 2]
    n22x, n22y, n22z = N1[e2, s_loc, 0], N1[e2, s_loc, 1], N1[e2, s_loc, 2]
    n23x, n23y, n23z = N2[e2, s_loc, 0], N2[e2, s_loc, 1], N2[e2, s_loc, 2]
    fs0 = int(fsg[0])
    fs1 = int(fsg[1])
    fs2 = int(fsg[2])
    tie0 = tie[e0, s_loc]
    tie1 = tie[e1, s_loc]
    tie2 = tie[e2, s_loc]
    # D = (u, v, -1) (Camera.sample_directions), so d . N = u N.x + (v N.y - N.z), each step
    # one FMA (two roundings instead of four), and the inner one is the same along a row (and,
    # with several samples per pixel, wherever v repeats): computed when v changes.  Per test
    # 12 FMAs remain of 36 multiplications and 24 additions (a single-thread kernel spent ~20%
    # of its time in those).  Both faces of an edge, and E(1) of an interval and E(0) of the
    # next, still evaluate one expression on the same numbers: the same bits
    ly = np.nan
    y00 = y01 = y02 = y03 = y10 = y11 = y12 = y13 = y20 = y21 = y22 = y23 = 0.0
    n_all = clip_ptr.shape[0] - 1    # intervals of the whole TAO: the tile mask's row length
    for row in range(r0, r1 + 1):
        cs0 = c0
        cs1 = c1
        if spans:
            lo, hi = _slab_span(xs, ys, hs, row - pad, row + 1.0 + pad)
            if not hi >= lo:
                continue
            lo = math.floor(lo - pad)
            hi = math.floor(hi + pad)
            if lo > c1 or hi < c0:
                continue
            if lo > c0:
                cs0 = int(lo)
            if hi < c1:
                cs1 = int(hi)
        # one loop over the row's samples (p = (row * width + col) * spp + smp; q = p - rq:
        # col * spp + smp); the open-end maps are indexed from q
        rq = row * width * spp
        row_prev = prev_ok and pr0 <= row <= pr1
        q_lo = pc0 * spp
        q_hi = (pc1 + 1) * spp
        prev_base = (row - pr0) * pcols * spp - q_lo
        cur_base = (row - r0) * ccols * spp - c0 * spp
        # with a tile mask (trace_object(mask=)): the row's span tile by tile, each tile's samples
        # only where the mask needs this interval; where it needs not the interval before (after),
        # a piece starting (ending) at the sample time ends at a window there, as a region's
        # window ending at that sample time would end it
        tc_lo = cs0 // t_px if use_mask else 0
        tc_hi = cs1 // t_px if use_mask else 0
        m_row = (row // t_px) * t_nx
        for tc in range(tc_lo, tc_hi + 1):
            a_col = cs0
            b_col = cs1
            m_lo = False
            m_hi = False
            if use_mask:
                mi = (m_row + tc) * n_all + g
                if tmask[mi] == 0:
                    continue
                a_col = max(cs0, tc * t_px)
                b_col = min(cs1, tc * t_px + t_px - 1)
                m_lo = g > 0 and tmask[mi - 1] == 0
                m_hi = g + 1 < n_all and tmask[mi + 1] == 0
            ntest += (b_col - a_col + 1) * spp
            for p in range(rq + a_col * spp, rq + (b_col + 1) * spp):
                pu = np.uint64(p)  # unsigned indices here and at the stores: no wraparound code
                dx = D[pu, 0]
                dy = D[pu, 1]
                if dy != ly:
                    ly = dy
                    y00 = fma(dy, n00y, -n00z)
                    y01 = fma(dy, n01y, -n01z)
                    y02 = fma(dy, n02y, -n02z)
                    y03 = fma(dy, n03y, -n03z)
                    y10 = fma(dy, n10y, -n10z)
                    y11 = fma(dy, n11y, -n11z)
                    y12 = fma(dy, n12y, -n12z)
                    y13 = fma(dy, n13y, -n13z)
                    y20 = fma(dy, n20y, -n20z)
                    y21 = fma(dy, n21y, -n21z)
                    y22 = fma(dy, n22y, -n22z)
                    y23 = fma(dy, n23y, -n23z)
                # --- edge sign structures in registers, with early rejection on constant
                # signs (most candidate pixels); only survivors are stored for the general path
                cc0 = fma(dx, n00x, y00)
                ce0 = fma(dx, n01x, y01)
                cb0 = fma(dx, n02x, y02)
                ca0 = fma(dx, n03x, y03)
                k0, ra0, rb0, p00, p01, p02 = _edge_signs(ca0, cb0, cc0, ce0, tie0)
                const_sign = 0
                if k0 == 0:
                    const_sign = p00 * fs0
                    if const_sign == 0:
                        continue
                cc1 = fma(dx, n10x, y10)
                ce1 = fma(dx, n11x, y11)
                cb1 = fma(dx, n12x, y12)
                ca1 = fma(dx, n13x, y13)
                k1, ra1, rb1, p10, p11, p12 = _edge_signs(ca1, cb1, cc1, ce1, tie1)
                if k1 == 0:
                    sf = p10 * fs1
                    if sf == 0 or (const_sign != 0 and sf != const_sign):
                        continue
                    const_sign = sf
                cc2 = fma(dx, n20x, y20)
                ce2 = fma(dx, n21x, y21)
                cb2 = fma(dx, n22x, y22)
                ca2 = fma(dx, n23x, y23)
                k2, ra2, rb2, p20, p21, p22 = _edge_signs(ca2, cb2, cc2, ce2, tie2)
                if k2 == 0:
                    sf = p20 * fs2
                    if sf == 0 or (const_sign != 0 and sf != const_sign):
                        continue
                    const_sign = sf
                any_roots = k0 + k1 + k2 > 0
                simple = not any_roots or (direct and k0 < 2 and k1 < 2 and k2 < 2 and
                                           k0 + k1 + k2 <= 2)
                # the scratch arrays only for what reads them: the general path, the near
                # plane and the end attributes (30 stores a test otherwise)
                if straddle or ends or not simple:
                    A3[0] = ca0
                    A3[1] = ca1
                    A3[2] = ca2
                    B3[0] = cb0
                    B3[1] = cb1
                    B3[2] = cb2
                    C3[0] = cc0
                    C3[1] = cc1
                    C3[2] = cc2
                    E13[0] = ce0
                    E13[1] = ce1
                    E13[2] = ce2
                    nr[0] = k0
                    nr[1] = k1
                    nr[2] = k2
                    rr[0, 0] = ra0
                    rr[0, 1] = rb0
                    rr[1, 0] = ra1
                    rr[1, 1] = rb1
                    rr[2, 0] = ra2
                    rr[2, 1] = rb2
                    sg[0, 0] = p00 * fs0
                    sg[0, 1] = p01 * fs0
                    sg[0, 2] = p02 * fs0
                    sg[1, 0] = p10 * fs1
                    sg[1, 1] = p11 * fs1
                    sg[1, 2] = p12 * fs1
                    sg[2, 0] = p20 * fs2
                    sg[2, 1] = p21 * fs2
                    sg[2, 2] = p22 * fs2
                # --- hit pieces -> segments (lo, hi, kinds, crossing corners, sign)
                # the one piece of the whole hit and of the simple path stays in registers (r_*:
                # its ends, kinds and corners); the general path and the near plane build theirs
                # in the scratch arrays
                nseg = 0
                kinds_done = False
                in_regs = False
                r_lo = 0.0
                r_hi = 1.0
                r_kl = CROSS_SAMPLE
                r_kh = CROSS_SAMPLE
                r_el = -1
                r_eh = -1
                if not any_roots:
                    nseg = 1
                    r_el = _first_zero(cc0, cc1, cc2)
                    r_eh = _first_zero(ce0, ce1, ce2)
                    kinds_done = True
                    in_regs = True
                elif simple:
                    nseg, r_lo, r_hi, r_kl, r_kh, r_el, r_eh = _simple_piece(
                        k0, k1, k2, ra0, ra1, ra2, p00, p01, p10, p11, p20, p21, fs0, fs1, fs2, const_sign,
                        cc0, cc1, cc2, ce0, ce1, ce2)
                    kinds_done = True
                    in_regs = True
                else:
                    nseg = _general_pieces(nr, rr, sg, cuts, seg, segs)
                if nseg == 0:
                    continue
                if not kinds_done:
                    _end_corners(nseg, seg, segk, C3, E13, nr, rr, sg)
                # --- near plane (straddling TVEs only): keep depth > near
                if straddle:
                    if in_regs:
                        seg[0, 0] = r_lo
                        seg[0, 1] = r_hi
                        seg[0, 2] = r_el
                        seg[0, 3] = r_eh
                        segk[0, 0] = r_kl
                        segk[0, 1] = r_kh
                        segs[0] = const_sign
                        in_regs = False
                    nseg = _near_plane_parts(nseg, seg, segk, segs, fsg, wv0, wv1, near, A3, B3, C3,
                                             parts, cuts)
                # --- window clip and output
                # pieces times window ranges in one loop (usually one of each); each iteration takes
                # its piece's ends, kinds and corners afresh (a window cut overwrites kinds and corners)
                for j in range(nseg * ncl):
                    if ncl == 1:
                        m = j
                        ci = cp0
                    else:
                        m = j // ncl
                        ci = cp0 + j - m * ncl
                    if in_regs:
                        p_lo, p_hi, kl, kh, el, eh, sgm = r_lo, r_hi, r_kl, r_kh, r_el, r_eh, const_sign
                    else:
                        p_lo, p_hi, sgm = seg[m, 0], seg[m, 1], segs[m]
                        kl, kh, el, eh = segk[m, 0], segk[m, 1], int(seg[m, 2]), int(seg[m, 3])
                    wlo = clip_lo[ci]
                    whi = clip_hi[ci]
                    if whi > wlo:
                        lo = max(p_lo, wlo)
                        hi = min(p_hi, whi)
                        if not hi > lo:
                            continue
                    else:
                        # a point window: half-open so one face claims a crossing
                        if not ((p_lo <= wlo < p_hi) or (wlo == 1.0 and p_hi == 1.0)):
                            continue
                        lo = wlo
                        hi = wlo
                    from_win_lo = (wlo >= p_lo and clip_klo[ci] == CROSS_WINDOW) or wlo > p_lo
                    from_win_hi = (whi <= p_hi and clip_khi[ci] == CROSS_WINDOW) or whi < p_hi
                    if from_win_lo or (m_lo and lo == 0.0):
                        kl = CROSS_WINDOW
                        el = -1
                    if from_win_hi or (m_hi and hi == 1.0):
                        kh = CROSS_WINDOW
                        eh = -1
                    front = 1 if sgm < 0 else 0
                    # a start at the sample time, inside the window and off every edge,
                    # continues this face's piece that ended there in the previous interval
                    o = -1
                    if row_prev and lo == 0.0 and kl == CROSS_SAMPLE and el < 0 and \
                            q_lo <= p - rq < q_hi:
                        v = prev_map[np.uint64(prev_base + p - rq)]
                        if v >= 0 and (v & 1) == front:
                            o = v >> 1
                    merged = o >= 0
                    if not merged:
                        o = out + cnt
                        cnt += 1
                    if hi == 1.0 and kh == CROSS_SAMPLE and eh < 0:
                        cur_map[np.uint64(cur_base + p - rq)] = (o << 1) | front
                    tl = _end_time(from_win_lo, clip_tlo[ci], lo, tg0, tg1)
                    th = _end_time(from_win_hi, clip_thi[ci], hi, tg0, tg1)
                    uo = np.uint64(o)  # o >= 0
                    if not merged:
                        o_sample[uo] = p
                        o_face[uo] = f
                        o_interval[uo] = g
                        o_tau0[uo] = lo
                        o_t0[uo] = tl
                        o_facing[uo] = -sgm
                        o_kind0[uo] = kl
                        o_edge0[uo] = face_edges[f, el] if el >= 0 else -1
                    o_interval1[uo] = g
                    o_tau1[uo] = hi
                    o_t1[uo] = th
                    o_kind1[uo] = kh
                    o_edge1[uo] = face_edges[f, eh] if eh >= 0 else -1
                    if not ends:
                        continue
                    _end_attributes(o, merged, lo, hi, kl, kh, el, eh, sgm, fsg, A3, B3, C3, E13, wv0,
                                    wv1, o_bary0, o_bary1, o_depth0, o_depth1)
    return cnt, ntest
