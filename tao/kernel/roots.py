"""Root and sign math of the edge quadratics (DESIGN.md §3): the sign of a number, the
cancellation-free root of a quadratic in a monotone bracket, and the piecewise-constant sign of one
edge function over tau in [0, 1] with the tie rule."""
from __future__ import annotations

import math

import numpy as np

from .._numba import difference_of_products, njit


@njit(cache=True, inline="always")
def _sgn(x):
    if x > 0.0:
        return 1
    if x < 0.0:
        return -1
    return 0


@njit(cache=True)
def _root(a, b, c, lo, hi, which):
    """The root of c + b t + a t^2 in the bracket [lo, hi] where the end signs differ.  which = -1 /
    +1: the smaller / larger root (brackets left / right of the vertex), 0: the one in [lo, hi] = [0, 1]
    (monotone case: the vertex -b / 2a is not inside).  q = -(b + sign(b) sqrt(D)) / 2, r1 = q / a,
    r2 = c / q never subtracts nearly equal numbers; a root pushed just outside its bracket by rounding
    is clamped back in.  Which of the two a bracket holds follows from the signs alone, so only its
    division runs: |q| >= |b| / 2, so r1 is the root of larger magnitude, of sign -sign(a b).  With the
    vertex inside (0, 1) (a, b of opposite signs) r1 > 0 is the larger root and r2 the smaller; in the
    monotone case r1 < 0 (a, b of one sign) or r1 >= -b / 2a >= 1, so the root in [0, 1] is r2.  (b = 0
    has roots of both signs: the one nearer [lo, hi].)"""
    if a == 0.0:
        if b != 0.0:
            r = -c / b
        else:
            r = 0.5 * (lo + hi)
    else:
        disc = difference_of_products(b, b, 4.0 * a, c)
        if disc < 0.0:
            disc = 0.0  # rounding below a double root: the two roots meet at the vertex
        sq = math.sqrt(disc)
        q = -0.5 * (b + math.copysign(sq, b))
        if which > 0:
            r = q / a
        elif b != 0.0:
            r = c / q
        else:
            r1 = q / a
            r2 = c / q if q != 0.0 else r1
            rlo = min(r1, r2)
            rhi = max(r1, r2)
            d1 = max(lo - rlo, rlo - hi, 0.0)
            d2 = max(lo - rhi, rhi - hi, 0.0)
            r = rlo if d1 <= d2 else rhi
    if not r >= lo:  # also catches NaN
        r = lo
    if not r <= hi:
        r = hi
    return r


@njit(cache=True, inline="always")
def _edge_signs(a, b, c, e1, tie):
    """Piecewise-constant sign of an edge function over [0, 1].  Returns (n, r0, r1, g0, g1, g2): n <= 2
    sorted cut points r and the n+1 signs g between them.  c = E(0), e1 = E(1) are the exact sample
    values; a sign 0 (E identically zero on a bracket) takes the edge's tie sign."""
    # the usual case first, in one test: c and e1 of one sign and the vertex -b / 2a not inside (0, 1)
    # (a b > 0 or |b| >= 2 |a|) is exactly what the code below returns as a constant sign
    if (c * e1 > 0.0) & ((a * b > 0.0) | (abs(b) >= 2.0 * abs(a))):
        return 0, 0.0, 0.0, 1 if c > 0.0 else -1, 0, 0
    sc = _sgn(c)
    s1 = _sgn(e1)
    if a != 0.0 and b != 0.0 and (a > 0.0) != (b > 0.0) and abs(b) < 2.0 * abs(a):
        tv = -b / (2.0 * a)
        ev = (a * tv + b) * tv + c
        sv = _sgn(ev)
        has_l = sc * sv < 0
        if has_l:
            ra = _root(a, b, c, 0.0, tv, np.int64(-1))  # np.int64: one compile, not one per literal
            l0 = sc
            l1 = sv
        else:
            ra = 0.0
            l0 = sc if sc != 0 else (sv if sv != 0 else tie)
            l1 = l0
        has_r = sv * s1 < 0
        if has_r:
            rb = _root(a, b, c, tv, 1.0, np.int64(1))
            q0 = sv
            q1 = s1
        else:
            rb = 0.0
            q0 = sv if sv != 0 else (s1 if s1 != 0 else tie)
            q1 = q0
        n = 0
        r0 = 0.0
        r1 = 0.0
        g0 = l0
        g1 = 0
        g2 = 0
        last = l0
        if has_l:
            r0 = ra
            g1 = l1
            last = l1
            n = 1
        if q0 != last:
            if n == 0:
                r0 = tv
                g1 = q0
            else:
                r1 = tv
                g2 = q0
            n += 1
            last = q0
        if has_r:
            if n == 0:
                r0 = rb
                g1 = q1
            else:
                r1 = rb
                g2 = q1
            n += 1
        return n, r0, r1, g0, g1, g2
    if sc * s1 < 0:
        return 1, _root(a, b, c, 0.0, 1.0, np.int64(0)), 0.0, sc, s1, 0
    s = sc if sc != 0 else (s1 if s1 != 0 else tie)
    return 0, 0.0, 0.0, s, 0, 0
