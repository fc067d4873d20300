"""The near-plane cubic (DESIGN.md §3): inside a hit piece, depth > near exactly where a cubic in tau
is positive; its positive parts are found from monotone brackets of its derivative and bisection."""
from __future__ import annotations

import math

from .._numba import difference_of_products, njit


@njit(cache=True, inline="always")
def _cubic(k3, k2, k1, k0, t):
    return ((k3 * t + k2) * t + k1) * t + k0


@njit(cache=True)
def _bisect_cubic(k3, k2, k1, k0, lo, hi):
    glo = _cubic(k3, k2, k1, k0, lo)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if not (lo < mid < hi):
            break
        gm = _cubic(k3, k2, k1, k0, mid)
        if gm == 0.0:
            return mid
        if (gm > 0.0) == (glo > 0.0):
            lo = mid
            glo = gm
        else:
            hi = mid
    return 0.5 * (lo + hi)


@njit(cache=True)
def _front_parts(k3, k2, k1, k0, p, q, out, scratch):
    """Sub-intervals of [p, q] where the cubic is > 0, into out (rows lo, hi, lo_is_cut, hi_is_cut).
    Returns their count (<= 2).  scratch: 12 floats (its caller runs without numba's allocator)."""
    cuts = scratch[0:6]
    nc = 0
    cuts[nc] = p
    nc += 1
    # critical points split [p, q] into monotone brackets
    A = 3.0 * k3
    B = 2.0 * k2
    C = k1
    crit = scratch[6:8]
    ncr = 0
    if A != 0.0:
        disc = difference_of_products(B, B, 4.0 * A, C)
        if disc > 0.0:
            sq = math.sqrt(disc)
            qq = -0.5 * (B + math.copysign(sq, B))
            c1 = qq / A
            c2 = C / qq if qq != 0.0 else c1
            crit[0] = min(c1, c2)
            crit[1] = max(c1, c2)
            ncr = 2
    elif B != 0.0:
        crit[0] = -C / B
        ncr = 1
    brk = scratch[8:12]
    nb = 0
    brk[nb] = p
    nb += 1
    for m in range(ncr):
        if p < crit[m] < q:
            brk[nb] = crit[m]
            nb += 1
    brk[nb] = q
    nb += 1
    for m in range(nb - 1):
        lo = brk[m]
        hi = brk[m + 1]
        glo = _cubic(k3, k2, k1, k0, lo)
        ghi = _cubic(k3, k2, k1, k0, hi)
        if (glo > 0.0 and ghi < 0.0) or (glo < 0.0 and ghi > 0.0):
            cuts[nc] = _bisect_cubic(k3, k2, k1, k0, lo, hi)
            nc += 1
    cuts[nc] = q
    nc += 1
    n = 0
    open_ = False
    for m in range(nc - 1):
        lo = cuts[m]
        hi = cuts[m + 1]
        if not hi > lo:
            continue
        pos = _cubic(k3, k2, k1, k0, 0.5 * (lo + hi)) > 0.0
        if pos:
            if open_:
                out[n - 1, 1] = hi
                out[n - 1, 3] = 1.0 if m + 1 < nc - 1 else 0.0
            else:
                out[n, 0] = lo
                out[n, 1] = hi
                out[n, 2] = 1.0 if m > 0 else 0.0
                out[n, 3] = 1.0 if m + 1 < nc - 1 else 0.0
                n += 1
                open_ = True
        else:
            open_ = False
    return n
