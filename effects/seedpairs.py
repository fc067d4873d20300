"""The speed-line seed search (effects/builtin/speed_lines.py, _nearest_seed_culled), compiled.

Imported when a speed-line program runs, not when the add-on starts (numba).
"""
from __future__ import annotations

import numpy as np

from ..tao._numba import njit


@njit(cache=True, inline="always")
def _interval(ts, t):
    """SeedFn.interval_of for one time: times[i] <= t < times[i + 1], clamped to 0 .. len - 2."""
    i = np.searchsorted(ts, t, side="right") - 1
    return min(max(i, 0), ts.shape[0] - 2)


@njit(cache=True, inline="always")
def _seed_at(P, ts, t, s):
    """SeedFn.positions_of for one (time, seed): linear between the sample times, held outside."""
    if ts.shape[0] == 1:
        return P[0, s, 0], P[0, s, 1], P[0, s, 2]
    i = _interval(ts, t)
    tau = min(max((t - ts[i]) / (ts[i + 1] - ts[i]), 0.0), 1.0)
    a0, a1, a2 = P[i, s, 0], P[i, s, 1], P[i, s, 2]
    return (a0 + tau * (P[i + 1, s, 0] - a0), a1 + tau * (P[i + 1, s, 1] - a1),
            a2 + tau * (P[i + 1, s, 2] - a2))


def nearest_seeds(a, b, pos, P, ts, margin, tol):
    """Per fragment r (part [a[r], b[r]], surface point pos[r]) the seed whose chord from its position
    at a to its position at b passes nearest pos, among the seeds whose path box over the part's TAO
    intervals (grown by margin) holds pos: (seed index or -1, squared distance or inf, chord
    parameter, nearest chord point).  P (N_t, k, 3) the seeds at the sample times ts.  The same
    numbers as speed_lines._nearest_seed_culled's numpy passes (the interval of the part's middle,
    or, for a part reaching past that interval's ends by more than tol, the box of the intervals
    from a's to b's; the smallest distance, ties to the lower seed index).  The results are numpy's
    arrays (large ones on transparent huge pages where the system offers them; numba's would be
    faulted in page by page), filled by the compiled pass."""
    n = a.shape[0]
    j = np.full(n, -1, np.int64)
    d2 = np.full(n, np.inf)
    lam = np.zeros(n)
    spos = np.zeros((n, 3))
    _nearest_into(a, b, pos, P, ts, float(margin), float(tol), j, d2, lam, spos)
    return j, d2, lam, spos


@njit(cache=True, nogil=True)
def _nearest_into(a, b, pos, P, ts, margin, tol, j, d2, lam, spos):
    """nearest_seeds' pass: j, d2, lam and spos (given as -1, inf, 0 and 0) filled in place."""
    n = a.shape[0]
    k = P.shape[1]
    nt = ts.shape[0]
    last = nt - 2
    # per TAO interval and seed the box of its path, grown by margin (SeedFn.interval_boxes)
    ni = max(nt - 1, 1)
    blo = np.empty((ni, k, 3))
    bhi = np.empty((ni, k, 3))
    for i in range(ni):
        for s in range(k):
            for d in range(3):
                p0 = P[i, s, d]
                p1 = P[i + 1, s, d] if nt > 1 else p0
                blo[i, s, d] = min(p0, p1) - margin
                bhi[i, s, d] = max(p0, p1) + margin
    for r in range(n):
        ar = a[r]
        br = b[r]
        x, y, z = pos[r, 0], pos[r, 1], pos[r, 2]
        if nt > 1:
            ia = _interval(ts, 0.5 * (ar + br))
            if (ar < ts[ia] - tol and ia > 0) or (br > ts[ia + 1] + tol and ia < last):
                i0 = _interval(ts, ar)
                i1 = _interval(ts, br)
            else:
                i0 = ia
                i1 = ia
        else:
            i0 = 0
            i1 = 0           # a static object's seeds: the box of their one position
        best = -1
        for s in range(k):
            if i0 == i1:
                if not (blo[i0, s, 0] <= x <= bhi[i0, s, 0] and blo[i0, s, 1] <= y <= bhi[i0, s, 1] and
                        blo[i0, s, 2] <= z <= bhi[i0, s, 2]):
                    continue
            else:
                inside = True
                for d in range(3):
                    lo_d = np.inf
                    hi_d = -np.inf
                    for i in range(i0, i1 + 1):
                        lo_d = min(lo_d, blo[i, s, d])
                        hi_d = max(hi_d, bhi[i, s, d])
                    v = x if d == 0 else (y if d == 1 else z)
                    if not (lo_d <= v <= hi_d):
                        inside = False
                        break
                if not inside:
                    continue
            sa0, sa1, sa2 = _seed_at(P, ts, ar, s)
            sb0, sb1, sb2 = _seed_at(P, ts, br, s)
            e0, e1, e2 = sb0 - sa0, sb1 - sa1, sb2 - sa2
            ee = e0 * e0 + e1 * e1 + e2 * e2
            q0, q1, q2 = x - sa0, y - sa1, z - sa2
            lm = (q0 * e0 + q1 * e1 + q2 * e2) / ee if ee > 0 else 0.0
            lm = min(max(lm, 0.0), 1.0)
            c0 = sa0 + lm * e0
            c1 = sa1 + lm * e1
            c2 = sa2 + lm * e2
            f0, f1, f2 = x - c0, y - c1, z - c2
            dd = f0 * f0 + f1 * f1 + f2 * f2
            # lexsort's order: the smallest distance, NaN after every number, ties to the lower seed
            if best < 0 or dd < d2[r] or (d2[r] != d2[r] and dd == dd):
                best = s
                d2[r] = dd
                lam[r] = lm
                spos[r, 0] = c0
                spos[r, 1] = c1
                spos[r, 2] = c2
        j[r] = best


@njit(cache=True, inline="always")
def _stretch_box(lo_v, hi_v, t0, t1, i, d):
    """(min of lo_v, max of hi_v) over samples t0 .. t1 - 1 of item i, axis d."""
    lo = np.inf
    hi = -np.inf
    for t in range(t0, t1):
        lo = min(lo, lo_v[t, i, d])
        hi = max(hi, hi_v[t, i, d])
    return lo, hi


@njit(cache=True, nogil=True)
def faces_near_seeds(f_lo, f_hi, S, j0, j1, reach2):
    """speed_lines._speed_lines_faces' test, compiled: face f is near when, for some stretch q (the
    samples j0[q] .. j1[q] - 1), the box of its corners f_lo/f_hi (m, F, 3) over the stretch comes
    within sqrt(reach2) of the box of some seed's positions S (m, k, 3) over it (the gap per axis,
    squared and summed in axis order).  A face stops being tested at its first near stretch."""
    m1 = j0.shape[0]
    nf = f_lo.shape[1]
    k = S.shape[1]
    sl = np.empty((m1, k, 3))
    sh = np.empty((m1, k, 3))
    for q in range(m1):
        for s in range(k):
            for d in range(3):
                sl[q, s, d], sh[q, s, d] = _stretch_box(S, S, j0[q], j1[q], s, d)
    near = np.zeros(nf, np.bool_)
    fl = np.empty(3)
    fh = np.empty(3)
    for f in range(nf):
        for q in range(m1):
            for d in range(3):
                fl[d], fh[d] = _stretch_box(f_lo, f_hi, j0[q], j1[q], f, d)
            for s in range(k):
                g2 = 0.0
                for d in range(3):
                    g = max(max(fl[d] - sh[q, s, d], sl[q, s, d] - fh[d]), 0.0)
                    g2 += g * g
                if g2 <= reach2:
                    near[f] = True
                    break
            if near[f]:
                break
    return near
