"""The exact trace kernel (DESIGN.md §3): pixel rays against the TVEs of a TAO.

A TVE is face f over interval [t_i, t_{i+1}] with every vertex moving linearly in tau in [0, 1].  For an
edge (j, k) (canonical j < k) and a kernel direction d the edge function is the quadratic

    E(tau) = d . (a_j(tau) x a_k(tau)) = c + b tau + a tau^2,
    c = d . N0,  b = d . N1,  a = d . N2,
    N0 = a_j x a_k,  N1 = a_j x D_k + D_j x a_k,  N2 = D_j x D_k          (a = H(t_i), D = H(t_{i+1}) - H(t_i))

with H the camera-space homogeneous vertices (tao/camera.py).  N0, N1, N2 are computed once per (edge,
interval) and shared by both faces of the edge, so the two faces read bit-identical polynomials and
agree on every root.  E at tau = 1 is d . (a_j(t_{i+1}) x a_k(t_{i+1})) from the sample itself, which
is exactly E at tau = 0 of the next interval: segments of consecutive intervals abut bit-exactly.

Per pixel sample and edge the quadratic is reduced to a piecewise-constant sign over [0, 1]: the
vertex tau_v = -b / 2a splits [0, 1] into monotone brackets, a bracket holds a root exactly when the
signs at its ends differ strictly, and the root (cancellation-free quadratic formula, discriminant by
an FMA difference of products) is clamped into its bracket.  The signs of a bracket come from its end
values, never from evaluating E near a root, so both faces of an edge see the same sign on either side
of the same root.  A face is hit on the pieces between the cuts where its three face-signed edge signs
agree; adjacent hit pieces merge.  No depth sorting and no entry/exit pairing.

Tie rule (E exactly 0 over a bracket, e.g. a ray on a shared edge of a static mesh): the edge takes the
sign of d . N at the image-plane perturbation d + (eps, eps^2, 0), i.e. sign(N.x), else sign(N.y), with
N the edge's normal at tau = 1/2.  The rule depends on the edge only, so one of the two faces claims
the ray (never both, never neither), and, being one perturbation for all edges, one face of a fan
claims a ray through a shared vertex.  A face seen edge-on has all three edges at 0 with mixed tie
signs: no hit and no division.

Near plane: the homogeneous test is for the whole line through the eye.  Depth at tau is
sum_c e_c (w_c - near) / sum_c e_c + near with e_c the face-signed edge values, so inside a hit piece
(sign sigma) depth > near  <=>  sigma * sum_c e_c(tau) (w_c(tau) - near) > 0, a cubic in tau.  Only TVEs
with vertices on both sides of the near plane need it (convexity: otherwise all or none of the TVE is
in front); there the cubic is cut at its roots (monotone brackets from its derivative, then bisection
to full precision) and the cut ends are marked CROSS_WINDOW (the trace is clipped there).

Segment ends (tao/soa.py kinds): CROSS_EDGE with the object edge crossed at an exact root, or edge -1
when the ray passes exactly through a vertex (two edges change sign at the same root); CROSS_SAMPLE at
tau = 0 / 1 inside a window, with edge >= 0 when that edge's value is exactly 0 there (the ray is on
the edge at the sample time, so the trace may continue on the neighbouring face); CROSS_WINDOW at a
window end, at the end of the sampled range, or at the near plane.  A static object (one sample) is
traced once as a single virtual interval (interval 0, tau 0..1) and each hit spans each whole window.

Work: one pass.  Runs of consecutive intervals (chunks; split only to bound the edge coefficients'
memory) have their TVEs' candidate boxes binned into bands of a few pixel rows; tasks of consecutive
bands run concurrently on a thread pool (numba nogil functions), each visiting, band by band, every
TVE that reaches into it face by face in interval order (so a ray's pieces on one face merge across
sample times into one segment) and writing each segment once into arrays of its own.  Within its box
a TVE in front of the near plane tests, row by row, only the columns of the convex hull of its six
projected vertices (the swept triangle lies inside it: about half the box on a spinning ball).  With the object
in one chunk, each task then connects its traces while they are in cache (every segment of a pixel
sample is in its band).  Cancel and progress between tasks; the parts are joined in band order.
"""
from __future__ import annotations

import math
import time

import numpy as np

from ._numba import difference_of_products, fma, njit, prange
from .camera import Camera
from .motion import MotionData, edges_of
from .soa import CROSS_EDGE, CROSS_SAMPLE, CROSS_WINDOW, Segments, SkippedAttribute
from .traces import connect_local


# Longest wait for a band task before cancel is polled again (seconds).
_POLL_SECONDS = 0.1


class TraceCancelled(Exception):
    """Raised by trace_object / trace_scene when should_cancel() returned True."""


# Work per task between cancel checks: at ~40-80 ns per pixel-TVE test on one busy core, 5e6 tests
# take well under a second, so cancel answers within about a second.
_TASK_TESTS = 5_000_000
# candidate pixel samples per task at least, when a trace covers rectangles (trace_object(regions=)):
# many small rectangles would otherwise each pay for 8 tasks per thread
_RECT_TASK_SAMPLES = 20_000
# Edge coefficient memory per chunk (N at the samples, N1, N2: 9 float64 per edge and interval).
_CHUNK_COEFF_BYTES = 128 * 1024 * 1024


# ------------------------------------------------------------------------------------------------
# per-edge sign structure
# ------------------------------------------------------------------------------------------------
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


# ------------------------------------------------------------------------------------------------
# per (edge, interval) coefficients
# ------------------------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _cross(ax, ay, az, bx, by, bz):
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


@njit(parallel=True, cache=True)
def _edge_coeffs(H, edges, s0, n_int, Ns, N1, N2, tie):
    """Ns[e, s] = a_j x a_k at sample s0+s (both tau = 1 of interval s0+s-1 and tau = 0 of s0+s read it),
    N1, N2 per interval, and the tie sign (perturbation rule, see module doc) per interval."""
    ne = edges.shape[0]
    for e in prange(ne):
        j = edges[e, 0]
        k = edges[e, 1]
        for s in range(n_int + 1):
            g = s0 + s
            x, y, z = _cross(H[g, j, 0], H[g, j, 1], H[g, j, 2], H[g, k, 0], H[g, k, 1], H[g, k, 2])
            Ns[e, s, 0] = x
            Ns[e, s, 1] = y
            Ns[e, s, 2] = z
        for s in range(n_int):
            g = s0 + s
            ajx, ajy, ajz = H[g, j, 0], H[g, j, 1], H[g, j, 2]
            akx, aky, akz = H[g, k, 0], H[g, k, 1], H[g, k, 2]
            djx, djy, djz = H[g + 1, j, 0] - ajx, H[g + 1, j, 1] - ajy, H[g + 1, j, 2] - ajz
            dkx, dky, dkz = H[g + 1, k, 0] - akx, H[g + 1, k, 1] - aky, H[g + 1, k, 2] - akz
            p1x, p1y, p1z = _cross(ajx, ajy, ajz, dkx, dky, dkz)
            p2x, p2y, p2z = _cross(djx, djy, djz, akx, aky, akz)
            n1x, n1y, n1z = p1x + p2x, p1y + p2y, p1z + p2z
            n2x, n2y, n2z = _cross(djx, djy, djz, dkx, dky, dkz)
            N1[e, s, 0] = n1x
            N1[e, s, 1] = n1y
            N1[e, s, 2] = n1z
            N2[e, s, 0] = n2x
            N2[e, s, 1] = n2y
            N2[e, s, 2] = n2z
            mx = Ns[e, s, 0] + 0.5 * n1x + 0.25 * n2x
            my = Ns[e, s, 1] + 0.5 * n1y + 0.25 * n2y
            t = _sgn(mx)
            if t == 0:
                t = _sgn(my)
            if t == 0:
                t = _sgn(Ns[e, s, 0])
            if t == 0:
                t = _sgn(Ns[e, s, 1])
            if t == 0:
                t = _sgn(Ns[e, s + 1, 0])
            if t == 0:
                t = _sgn(Ns[e, s + 1, 1])
            tie[e, s] = t


# ------------------------------------------------------------------------------------------------
# candidate pixels
# ------------------------------------------------------------------------------------------------
@njit(cache=True)
def _tve_bbox(H, w, faces, f, g, ortho, near, frame, width, height):
    """Pixel box (c0, c1, r0, r1) of the part of TVE (f, g) in front of the near plane, and its
    near-plane state: 0 all in front, 1 straddling, 2 all behind (then the box is empty).  A linearly
    moving point projects to a segment while it stays in front, so the box of the six projected
    vertices (plus, when straddling, the projected crossings of every vertex pair with the near plane)
    holds the swept triangle."""
    u0, v0, u1, v1 = frame[0], frame[1], frame[2], frame[3]
    n_front = 0
    for q in range(6):
        s = g + q // 3
        v = faces[f, q % 3]
        if w[s, v] > near:
            n_front += 1
    if n_front == 0:
        return 0, -1, 0, -1, 2
    state = 0 if n_front == 6 else 1
    umin = np.inf
    umax = -np.inf
    vmin = np.inf
    vmax = -np.inf
    full = False
    for q in range(6):
        s = g + q // 3
        v = faces[f, q % 3]
        if ortho:
            x = H[s, v, 0]
            y = H[s, v, 1]
        else:
            wq = w[s, v]
            if not wq > near:
                continue
            x = H[s, v, 0] / wq
            y = H[s, v, 1] / wq
        umin = min(umin, x)
        umax = max(umax, x)
        vmin = min(vmin, y)
        vmax = max(vmax, y)
    if state == 1 and not ortho:
        if near <= 0.0:
            full = True
        else:
            for q in range(6):
                sq = g + q // 3
                vq = faces[f, q % 3]
                wq = w[sq, vq]
                if not wq > near:
                    continue
                for p in range(6):
                    sp = g + p // 3
                    vp = faces[f, p % 3]
                    wp = w[sp, vp]
                    if wp > near:
                        continue
                    lam = (wq - near) / (wq - wp)
                    x = (H[sq, vq, 0] + lam * (H[sp, vp, 0] - H[sq, vq, 0])) / near
                    y = (H[sq, vq, 1] + lam * (H[sp, vp, 1] - H[sq, vq, 1])) / near
                    umin = min(umin, x)
                    umax = max(umax, x)
                    vmin = min(vmin, y)
                    vmax = max(vmax, y)
    if full:
        return 0, width - 1, 0, height - 1, state
    # pixel coordinates, padded for the rounding of both this projection and sample_directions
    px0 = (umin - u0) / (u1 - u0) * width
    px1 = (umax - u0) / (u1 - u0) * width
    py0 = (vmin - v0) / (v1 - v0) * height
    py1 = (vmax - v0) / (v1 - v0) * height
    pad = 1e-6 + 1e-9 * max(abs(px0), abs(px1), abs(py0), abs(py1))
    px0 -= pad
    px1 += pad
    py0 -= pad
    py1 += pad
    if not (px1 >= 0.0 and py1 >= 0.0 and px0 < width and py0 < height):
        return 0, -1, 0, -1, state
    c0 = int(math.floor(max(px0, 0.0)))
    c1 = int(math.floor(min(px1, width - 0.5)))
    r0 = int(math.floor(max(py0, 0.0)))
    r1 = int(math.floor(min(py1, height - 0.5)))
    return c0, c1, r0, r1, state


@njit(parallel=True, cache=True)
def _interval_tests(H, w, faces, ints, ortho, near, frame, width, height, spp, out):
    """Pixel-TVE tests per listed interval (for chunking and progress); no per-TVE storage, so it
    stays small for big meshes."""
    nf = faces.shape[0]
    for i in prange(ints.shape[0]):
        g = ints[i]
        acc = 0
        for f in range(nf):
            c0, c1, r0, r1, st = _tve_bbox(H, w, faces, f, g, ortho, near, frame, width, height)
            if c1 >= c0 and r1 >= r0:
                acc += (c1 - c0 + 1) * (r1 - r0 + 1) * spp
        out[i] = acc


# ------------------------------------------------------------------------------------------------
# near-plane cubic
# ------------------------------------------------------------------------------------------------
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


# ------------------------------------------------------------------------------------------------
# the kernel
# ------------------------------------------------------------------------------------------------
# pad of the per-row candidate spans, in pixels (plus 1e-9 of the largest coordinate): far above the
# rounding of the projection, so a ray on or within rounding of the swept triangle is always tested
_SPAN_PAD = 1e-3


# per-row candidate spans in the kernel (False: whole boxes; tests compare the two)
_ROW_SPANS = True
# hits with at most two edges changing sign once each take the direct path in _tve (False: every
# hit takes the general path; tests compare the two)
_DIRECT_HITS = True


@njit(cache=True, inline="always")
def _pixel_xy(H, w, v, s, ortho, frame, sx, sy):
    """Continuous pixel coordinates of vertex v at sample s (in front of the camera), as _tve_bbox
    projects it up to rounding (one division, not four; sx, sy: pixels per unit of the frame); w
    vertex-major."""
    x = H[s, v, 0]
    y = H[s, v, 1]
    if not ortho:
        iw = 1.0 / w[v, s]
        x = x * iw
        y = y * iw
    return (x - frame[0]) * sx, (y - frame[1]) * sy


@njit(cache=True, _nrt=False)
def _hull_pairs(xs, ys, hs):
    """The 15 segments between the six points (xs[i], ys[i]) as rows (y_lo, y_hi, x at y_lo, dx/dy) of
    hs, for _slab_span: the hull's edges are among them and the others lie inside it.  Horizontal
    segments, and those whose slope overflows (a height below 1e-308 of their width), are left out
    (rows that meet no slab): their ends are points of the six, and every slab is taller than them."""
    m = 0
    for a in range(6):
        for b in range(a + 1, 6):
            ya = ys[a]
            yb = ys[b]
            s = (xs[b] - xs[a]) / (yb - ya) if yb != ya else np.inf
            if math.isfinite(s):
                lo = a if ya < yb else b
                hs[m, 0] = ys[lo]
                hs[m, 1] = max(ya, yb)
                hs[m, 2] = xs[lo]
                hs[m, 3] = s
            else:
                hs[m, 0] = np.inf
                hs[m, 1] = -np.inf
                hs[m, 2] = 0.0
                hs[m, 3] = 0.0
            m += 1


@njit(cache=True, inline="always")
def _slab_span(xs, ys, hs, y0, y1):
    """x extent (lo, hi) of the convex hull of the six points (xs[i], ys[i]) within the slab
    y0 <= y <= y1; lo > hi when they miss it: the extremes over the points inside the slab and over
    the ends of each segment of _hull_pairs(xs, ys, hs) clipped to the slab (x is linear along a
    segment).  Per TVE the pairs' slopes are computed once; per row no division.  The kernel pads the
    slab by much more than the rounding of y, so the rounding of y_lo - y_clip, multiplied by a steep
    slope, stays inside the x the pad adds."""
    lo = np.inf
    hi = -np.inf
    for a in range(6):
        if y0 <= ys[a] <= y1:
            lo = min(lo, xs[a])
            hi = max(hi, xs[a])
    for m in range(15):
        ya = max(y0, hs[m, 0])
        yb = min(y1, hs[m, 1])
        if ya <= yb:
            xa = hs[m, 2] + (ya - hs[m, 0]) * hs[m, 3]
            xb = hs[m, 2] + (yb - hs[m, 0]) * hs[m, 3]
            lo = min(lo, min(xa, xb))
            hi = max(hi, max(xa, xb))
    return lo, hi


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


@njit(cache=True, _nrt=False, inline="always")
def _tve(k, out, P, G, C, O, A3, B3, C3, E13, nr, rr, sg, cuts, seg, segk, segs, parts, fsg,
         wv0, wv1, box, hs, prev_map, cur_map):
    """Segments of TVE k of the chunk over the candidate pixels in box, written from row out of O:
    (number of new segments, pixel-TVE tests).  box = (c0, c1, r0, r1, state of this TVE, then pc0,
    pc1, pr0, pr1 of the previous visit, 1 when that was the same face in the previous interval): a
    piece that starts at tau = 0 continuing a piece of that TVE which ended at tau = 1 at the same
    pixel sample (looked up in prev_map over the previous box) extends it instead of starting a
    segment; this TVE's open ends go to cur_map (over its own box), as (segment << 1) | front-facing,
    -1 where none.  P as for _run_bands.  Inlined into _visit_band's loop (numba IR inlining): a call
    per visit passes every array field by field, ~400 words; inlined, a single-thread kernel on the
    Table 1 ball ran 0.922x as long (12 pairs in one process against 907f03b) and a first compile from
    an empty cache took 55.0 instead of 38.9 s (numba's compile time grows steeply with the size of one
    function's IR; not inlined into _run_bands, which has the runtime).  Its arguments are packed in a
    few tuples (first-call compile time).  Without numba's runtime (_nrt=False, as _visit_band it is
    inlined into; it allocates nothing, _front_parts gets scratch): with it, every array handed to a
    called _tve took an atomic incref and decref per visit, ~60 per visit (perf: 13% of the kernel's
    samples in those two stubs at 7-row bands, 21% at 1-row bands)."""
    g0, f0, nf, spp, width, height, ortho, near, ends, use_spans, direct = P
    D, frame, faces, face_edges, face_sign, H, w, times, Ns, N1, N2, tie = G
    clip_ptr, clip_lo, clip_hi, clip_klo, clip_khi, clip_tlo, clip_thi = C
    (o_sample, o_face, o_interval, o_tau0, o_tau1, o_t0, o_t1, o_bary0, o_bary1,
     o_depth0, o_depth1, o_facing, o_kind0, o_kind1, o_edge0, o_edge1, o_interval1) = O
    s_loc = k // nf
    f = f0 + k % nf
    g = g0 + s_loc
    cnt = 0
    ntest = 0
    cp0 = clip_ptr[g]
    cp1 = clip_ptr[g + 1]
    if cp1 > cp0:
        c0, c1, r0, r1, state = box[0], box[1], box[2], box[3], box[4]
        ncl = cp1 - cp0
        pc0, pc1, pr0, pr1, prev_ok = box[5], box[6], box[7], box[8], box[9]
        pcols = pc1 - pc0 + 1
        ccols = c1 - c0 + 1
        if c1 >= c0 and r1 >= r0:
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
                ntest += (cs1 - cs0 + 1) * spp
                # one loop over the row's samples (p = (row * width + col) * spp + smp; q = p - rq:
                # col * spp + smp); the open-end maps are indexed from q
                rq = row * width * spp
                row_prev = prev_ok and pr0 <= row <= pr1
                q_lo = pc0 * spp
                q_hi = (pc1 + 1) * spp
                prev_base = (row - pr0) * pcols * spp - q_lo
                cur_base = (row - r0) * ccols * spp - c0 * spp
                for p in range(rq + cs0 * spp, rq + (cs1 + 1) * spp):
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
                        kinds_done = True
                        in_regs = True
                    else:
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
                    if nseg == 0:
                        continue
                    # crossing kinds and corners at the ends
                    for m in range(0 if kinds_done else nseg):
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
                        nseg = nk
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
                        if from_win_lo:
                            kl = CROSS_WINDOW
                            el = -1
                        if from_win_hi:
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
    return cnt, ntest

@njit(cache=True)
def _alloc_out(n, ends):
    """Output arrays of capacity n, in _OUT_FIELDS order (the tuple _tve writes through); without ends
    (end barycentrics and depths not wanted) those four have no rows."""
    m = n if ends else 0
    return (np.empty(n, np.int64), np.empty(n, np.int32), np.empty(n, np.int32), np.empty(n), np.empty(n),
            np.empty(n), np.empty(n), np.empty((m, 3)), np.empty((m, 3)), np.empty(m), np.empty(m),
            np.empty(n, np.int8), np.empty(n, np.int8), np.empty(n, np.int8), np.empty(n, np.int32),
            np.empty(n, np.int32), np.empty(n, np.int32))


@njit(cache=True)
def _grow_out(O, n, cap, ends):
    """A copy of the first n rows of the output arrays O in arrays of capacity cap."""
    N = _alloc_out(cap, ends)
    N[0][:n] = O[0][:n]
    N[1][:n] = O[1][:n]
    N[2][:n] = O[2][:n]
    N[3][:n] = O[3][:n]
    N[4][:n] = O[4][:n]
    N[5][:n] = O[5][:n]
    N[6][:n] = O[6][:n]
    if ends:
        N[7][:n] = O[7][:n]
        N[8][:n] = O[8][:n]
        N[9][:n] = O[9][:n]
        N[10][:n] = O[10][:n]
    N[11][:n] = O[11][:n]
    N[12][:n] = O[12][:n]
    N[13][:n] = O[13][:n]
    N[14][:n] = O[14][:n]
    N[15][:n] = O[15][:n]
    N[16][:n] = O[16][:n]
    return N


@njit(parallel=True, cache=True)
def _chunk_boxes(H, w, faces, g0, n_int, f0, nf, clip_ptr, ortho, near, frame, width, height, out):
    """Candidate box (c0, c1, r0, r1, near-plane state) of every TVE k = s * nf + f of a chunk; empty
    (c1 < c0) for intervals no window needs."""
    for k in prange(n_int * nf):
        g = g0 + k // nf
        f = f0 + k % nf
        c0, c1, r0, r1, st = 0, -1, 0, -1, 2
        if clip_ptr[g + 1] > clip_ptr[g]:
            c0, c1, r0, r1, st = _tve_bbox(H, w, faces, f, g, ortho, near, frame, width, height)
        out[k, 0] = c0
        out[k, 1] = c1
        out[k, 2] = r0
        out[k, 3] = r1
        out[k, 4] = st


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
    _run_bands, which has it, took an atomic incref and decref of every array it handed _tve per
    visit (perf: 8% of a single-thread trace's samples in those two stubs)."""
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


# ------------------------------------------------------------------------------------------------
# Python driver: windows, chunks, progress, cancel
# ------------------------------------------------------------------------------------------------
def _merge_windows(windows, name):
    out = []
    for w in windows:
        try:
            lo, hi = (float(x) for x in w)
        except (TypeError, ValueError):
            raise ValueError(f"object '{name}': each window must be a (t_lo, t_hi) pair of frame numbers, got {w!r}")
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f"object '{name}': window {w!r} is not finite; give finite frame numbers")
        if hi < lo:
            raise ValueError(f"object '{name}': window {w!r} ends before it starts; swap t_lo and t_hi")
        out.append((lo, hi))
    out.sort()
    merged = []
    for lo, hi in out:
        if merged and lo <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], hi)
        else:
            merged.append([lo, hi])
    return [(a, b) for a, b in merged]


def _intersect_windows(a, b):
    """Intersection of two merged lists of (lo, hi) windows (instants kept)."""
    out = []
    for lo, hi in a:
        for blo, bhi in b:
            x, y = max(lo, blo), min(hi, bhi)
            if x <= y:
                out.append((x, y))
    return _merge_windows(out, "")


def _clip_ranges(times, windows):
    """Per interval the tau ranges to keep (CSR), with the kind and absolute time at each end: a
    window end is CROSS_WINDOW at exactly the window's time, a sample inside a window CROSS_SAMPLE.
    windows are merged (disjoint, sorted); vectorised over intervals."""
    n_int = times.shape[0] - 1
    t_first, t_last = float(times[0]), float(times[-1])
    cols = [[] for _ in range(7)]  # interval, tau_lo, tau_hi, kind_lo, kind_hi, t_lo, t_hi
    for lo, hi in windows:
        lo = max(lo, t_first)
        hi = min(hi, t_last)
        if lo > hi:
            continue
        if lo == hi:
            g = int(np.searchsorted(times, lo, side="right") - 1)
            g = min(max(g, 0), n_int - 1)
            a, b = float(times[g]), float(times[g + 1])
            tau = 0.0 if lo == a else (1.0 if lo == b else (lo - a) / (b - a))
            row = ([g], [tau], [tau], [CROSS_WINDOW], [CROSS_WINDOW], [lo], [lo])
        else:
            g_lo = max(int(np.searchsorted(times, lo, side="right") - 1), 0)
            g_hi = min(int(np.searchsorted(times, hi, side="left")), n_int)
            g = np.arange(g_lo, g_hi)
            a, b = times[g], times[g + 1]
            keep = (b > lo) & (a < hi)
            g, a, b = g[keep], a[keep], b[keep]
            cut_lo = lo > a
            cut_hi = hi < b
            row = (g,
                   np.where(cut_lo, (lo - a) / (b - a), 0.0),
                   np.where(cut_hi, (hi - a) / (b - a), 1.0),
                   np.where(cut_lo | (lo == a), CROSS_WINDOW, CROSS_SAMPLE),
                   np.where(cut_hi | (hi == b), CROSS_WINDOW, CROSS_SAMPLE),
                   np.where(cut_lo, lo, a),
                   np.where(cut_hi, hi, b))
        for c, x in zip(cols, row):
            c.append(np.asarray(x))
    if cols[0]:
        g, tlo, thi, klo, khi, wlo, whi = (np.concatenate(c) for c in cols)
    else:
        g = np.zeros(0, np.int64)
        tlo = thi = wlo = whi = np.zeros(0)
        klo = khi = np.zeros(0, np.int64)
    order = np.lexsort((tlo, g))
    ptr = np.zeros(n_int + 1, np.int64)
    ptr[1:] = np.cumsum(np.bincount(g.astype(np.int64), minlength=n_int))
    return (ptr, np.ascontiguousarray(tlo[order], np.float64), np.ascontiguousarray(thi[order], np.float64),
            np.ascontiguousarray(klo[order], np.int64), np.ascontiguousarray(khi[order], np.int64),
            np.ascontiguousarray(wlo[order], np.float64), np.ascontiguousarray(whi[order], np.float64))


def _out_fields(ends):
    """(position in _alloc_out's tuple, field name) of the fields a trace fills (without ends: not the
    end barycentrics and depths)."""
    return [(j, name) for j, name in enumerate(_OUT_FIELDS) if ends or name not in _END_FIELDS]


def _empty_out(n, ends=True):
    """The kernel's output arrays of the fields a trace fills, by name."""
    arrays = _alloc_out(n, ends)
    return {name: arrays[j] for j, name in _out_fields(ends)}


# Segments fields only trace_object(end_attributes=True) computes
_END_FIELDS = ("bary0", "bary1", "depth0", "depth1")


def _skipped_ends() -> dict:
    return {name: SkippedAttribute(name, f"segment field '{name}' was not computed: the trace ran with "
                                         f"end_attributes=False (as the render engine traces: fragments "
                                         f"compute their own barycentrics and depth); trace with "
                                         f"end_attributes=True for {', '.join(_END_FIELDS)}")
            for name in _END_FIELDS}


class _Progress:
    def __init__(self, total, progress, should_cancel):
        self.total = max(int(total), 1)
        self.done = 0
        self.progress = progress
        self.should_cancel = should_cancel

    def check(self):
        if self.should_cancel is not None and self.should_cancel():
            raise TraceCancelled("trace cancelled")

    def advance(self, n):
        self.done += float(n)
        if self.progress is not None:
            self.progress(min(1.0, self.done / self.total))

    def finish(self):
        if self.progress is not None:
            self.progress(1.0)


class _Prepared:
    """Everything the kernel needs for one object, in camera space."""

    def __init__(self, motion: MotionData, camera: Camera, obj_index, windows, merge=True, ends=True):
        self.motion = motion
        self.merge = bool(merge)
        self.ends = bool(ends)
        self.obj = int(obj_index)
        self.static = motion.n_samples == 1
        cam = camera.to_camera(motion.positions)
        H = camera.to_homogeneous(cam)
        w = -cam[..., 2]
        times = motion.times
        if windows is None:
            windows = [(float(times[0]), float(times[-1]))]
        self.windows = _merge_windows(windows, motion.name)
        if self.static:
            # one virtual interval with two bit-identical samples: every hit lasts the whole interval
            H = np.concatenate([H, H], axis=0)
            w = np.concatenate([w, w], axis=0)
            times = np.array([0.0, 1.0])
            clip = _clip_ranges(times, [(0.0, 1.0)] if self.windows else [])
        else:
            clip = _clip_ranges(times, self.windows)
        self.H = np.ascontiguousarray(H)
        self.w = np.ascontiguousarray(w)
        self.wT = np.ascontiguousarray(self.w.T)
        self.times = times
        self.clip = clip
        edges, face_edges, face_sign = edges_of(motion.faces)
        # C order always: one layout means one compiled specialisation of the kernel
        self.edges = np.ascontiguousarray(edges, np.int32)
        self.face_edges = np.ascontiguousarray(face_edges, np.int32)
        self.face_sign = np.ascontiguousarray(face_sign, np.int64)
        self.faces = np.ascontiguousarray(motion.faces, np.int32)
        self.ints = np.nonzero(np.diff(clip[0]) > 0)[0].astype(np.int64)
        self.frame = np.array(camera.frame, dtype=np.float64)
        self.ortho = bool(camera.is_ortho)
        self.near = float(camera.clip_start)
        self.width, self.height, self.spp = camera.width, camera.height, camera.samples
        self.per_int = np.zeros(self.ints.shape[0], np.int64)
        if self.ints.shape[0]:
            _interval_tests(self.H, self.w, self.faces, self.ints, self.ortho, self.near, self.frame,
                            self.width, self.height, self.spp, self.per_int)

    def chunks(self):
        """(first interval, n intervals, first face, n faces, tests) of runs of consecutive listed
        intervals, split only where their edge coefficients would exceed _CHUNK_COEFF_BYTES (the
        work inside a chunk is split in bands of pixel rows, see _trace_prepared)."""
        nf = self.faces.shape[0]
        ne = self.edges.shape[0]
        max_int = max(1, _CHUNK_COEFF_BYTES // max(1, ne * 80))
        ints, per = self.ints, self.per_int
        n = ints.shape[0]
        if n == 0:
            return
        brk = np.ones(n, bool)
        brk[1:] = ints[1:] != ints[:-1] + 1
        grp = np.cumsum(brk) - 1
        first = np.nonzero(brk)[0]
        pos = np.arange(n) - first[grp]
        brk |= (pos % max_int) == 0
        starts = np.nonzero(brk)[0]
        ends = np.append(starts[1:], n)
        csum = np.concatenate([[0], np.cumsum(per)])
        for m0, m1 in zip(starts.tolist(), ends.tolist()):
            yield int(ints[m0]), m1 - m0, 0, nf, int(csum[m1] - csum[m0])


_OUT_FIELDS = ("sample", "face", "interval", "tau0", "tau1", "t0", "t1", "bary0", "bary1",
               "depth0", "depth1", "facing", "kind0", "kind1", "edge0", "edge1", "interval1")


_SEGMENT_BYTES = Segments.empty(1).nbytes()


def _available_memory():
    """Bytes the OS can still hand out (Linux MemAvailable), or None where unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def _check_memory(name, n_segments):
    """Refuse (clearly) before allocating more segments than fit, instead of being killed by the OS."""
    need = n_segments * _SEGMENT_BYTES
    avail = _available_memory()
    if avail is not None and need > 0.9 * avail:
        raise MemoryError(
            f"object '{name}': {n_segments:,} trace segments need {need / 2**30:.1f} GiB but only "
            f"{avail / 2**30:.1f} GiB of memory is free; render fewer pixels at once (a border / lower "
            f"resolution / fewer samples per pixel), use fewer TAO samples, or shorten the effect windows")


def _chunk_coeffs(prep, g0, n_int):
    ne = prep.edges.shape[0]
    # edge-major: a face's TVEs are visited interval after interval, so its edges' coefficients for
    # consecutive intervals sit side by side in memory
    Ns = np.empty((ne, n_int + 1, 3))
    N1 = np.empty((ne, n_int, 3))
    N2 = np.empty((ne, n_int, 3))
    tie = np.empty((ne, n_int), np.int64)
    _edge_coeffs(prep.H, prep.edges, g0, n_int, Ns, N1, N2, tie)
    return Ns, N1, N2, tie


class _Sink:
    """The result arrays, filled part by part in task order while later tasks are still being traced:
    each task, once its predecessor has taken its rows, takes the next rows and copies its part (and
    its trace ids, offset by the traces before it, and the object's index) there.  Capacity is an estimate, grown (by doubling) when a
    part does not fit; untouched capacity costs no memory.  Trimmed views at the end."""

    def __init__(self, cap, ends, obj):
        import threading
        self.cond = threading.Condition()
        self.next = 0          # index of the task whose part goes in next
        self.aborted = False   # set when the trace stops early (cancel, error): waiting tasks give up
        self.copying = 0       # parts being copied right now (outside the lock)
        self.n = 0
        self.n_traces = 0
        self.cap = max(int(cap), 1024)
        self.ends = ends
        self.fields = _out_fields(ends)
        self.arrays = _empty_out(self.cap, ends)
        self.trace = np.empty(self.cap, np.int64)
        self.obj = obj
        self.objs = np.empty(self.cap, np.int32)   # the obj column, filled part by part like the rest

    def put(self, index, n, O, ids, n_tr):
        with self.cond:
            while self.next != index and not self.aborted:
                self.cond.wait()
            if self.aborted:
                return
            try:
                if self.n + n > self.cap:
                    # grow only when no copy is in flight (they write into the current arrays)
                    while self.copying:
                        self.cond.wait()
                    cap = max(2 * self.cap, self.n + n)
                    grown = _empty_out(cap, self.ends)
                    for name, arr in self.arrays.items():
                        grown[name][:self.n] = arr[:self.n]
                    trace = np.empty(cap, np.int64)
                    trace[:self.n] = self.trace[:self.n]
                    objs = np.empty(cap, np.int32)
                    objs[:self.n] = self.obj
                    self.arrays, self.trace, self.objs, self.cap = grown, trace, objs, cap
                a, b = self.n, self.n + n
                base = self.n_traces
                arrays, trace, objs = self.arrays, self.trace, self.objs
                self.n = b
                self.n_traces += n_tr
                self.copying += 1
            finally:
                self.next = index + 1
                self.cond.notify_all()
        # the copy itself outside the lock: the next task reserves its rows meanwhile
        try:
            for j, name in self.fields:
                arrays[name][a:b] = O[j][:n]
            if ids is not None:
                np.add(ids, base, out=trace[a:b])
            else:
                trace[a:b] = -1
            objs[a:b] = self.obj
        finally:
            with self.cond:
                self.copying -= 1
                self.cond.notify_all()

    def skip(self, index):
        with self.cond:
            while self.next != index and not self.aborted:
                self.cond.wait()
            self.next = index + 1
            self.cond.notify_all()

    def abort(self):
        with self.cond:
            self.aborted = True
            self.cond.notify_all()

    def result(self):
        out = {name: arr[:self.n] for name, arr in self.arrays.items()}
        if not self.ends:
            out.update(_skipped_ends())
        return out, self.trace[:self.n], self.objs[:self.n]


class _Ran:
    """A task run in the calling thread, answering like a finished concurrent.futures.Future."""

    def __init__(self, fn, *args):
        self._error = None
        self._value = None
        try:
            self._value = fn(*args)
        except BaseException as err:   # noqa: BLE001 - re-raised by result(), as a Future does
            self._error = err

    def result(self, timeout=None):
        if self._error is not None:
            raise self._error
        return self._value

    def cancel(self):
        return False


def _band_rows(camera_width, spp):
    """Rows per band: about 6144 pixel samples.  Smaller bands keep a band's segments in cache when
    its traces are connected, larger ones visit each TVE fewer times; on the Table 1 ball
    (1280x720, 2 threads, trace_object as the render engine runs it, 5 alternated runs in one
    process) 2, 3, 4, 5 and 7 rows took 4.97, 4.59, 4.12, 4.08 and 4.63 s (medians; kernel 3.67, 3.28,
    2.71, 2.58, 2.84 s; connect 1.00, 1.12, 1.19, 1.21, 1.52 s)."""
    return max(1, -(-6144 // max(1, camera_width * spp)))


def _check_rects(rects, width, height, name):
    """rects as a list of (c0, c1, r0, r1) inclusive pixel bounds clipped to the image (empty ones
    dropped); None: the whole image.  Input: (x0, y0, x1, y1) half-open pixel rectangles."""
    if rects is None:
        return [(0, width - 1, 0, height - 1)]
    out = []
    for r in rects:
        try:
            x0, y0, x1, y1 = (int(v) for v in r)
        except (TypeError, ValueError):
            raise ValueError(f"object '{name}': each traced rectangle must be (x0, y0, x1, y1) pixel "
                             f"integers, got {r!r}")
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, width), min(y1, height)
        if x1 > x0 and y1 > y0:
            out.append((x0, x1 - 1, y0, y1 - 1))
    return out


def _trace_prepared(prep: _Prepared, camera: Camera, D, prog: _Progress, stats_acc: dict, jobs=None):
    """One pass, band-major: per chunk of intervals the candidate boxes of its TVEs, binned into bands
    of pixel rows; tasks of consecutive bands run concurrently (numba nogil functions on a thread pool,
    each thread writing its segments once into a buffer of its own, reused from task to task), and
    when the object is one chunk each task connects its traces band by band (all of a pixel sample's
    segments are in its band).  Each task then copies its part into the result in task order, so the
    result does not depend on the schedule.  jobs: None (prep.clip over the whole image), or a list
    of (clip, rects), clip a _clip_ranges of windows inside prep.windows and rects a list of
    (c0, c1, r0, r1) pixel bounds (_check_rects): the pixel samples inside rects are traced over
    clip's windows, by clipping the candidate boxes of the TVEs of the intervals clip needs to each
    rectangle in turn (the kernel tests only a box's samples, and a sample's tests do not depend on
    the box, so its segments are the ones a whole-image trace over those windows gives it).
    Returns (segments, traced): traced tells whether the trace ids are already set."""
    import threading
    from concurrent.futures import ThreadPoolExecutor
    from concurrent.futures import TimeoutError as FuturesTimeout
    from ._numba import thread_count

    chunks = list(prep.chunks())
    inline_connect = len(chunks) == 1 and not prep.static
    threads = max(1, thread_count())
    width, height, spp = prep.width, prep.height, prep.spp
    band_rows = _band_rows(width, spp)
    n_bands = -(-height // band_rows)
    ratio = 0.25          # segments per box sample (est), re-estimated after every chunk (for capacities)
    cap = sum(c[4] for c in chunks) * ratio
    if jobs is not None:
        # rectangles (a band of rows): a few segments per sample of theirs to start with (the
        # capacity grows by doubling), not a share of the whole image's estimate
        cap = min(cap, 4 * spp * sum((c1 - c0 + 1) * (r1 - r0 + 1) for _, rl in jobs for c0, c1, r0, r1 in rl))
    sink = _Sink(cap, prep.ends, prep.obj)
    local = threading.local()
    t_kernel = 0.0        # thread-seconds in the kernel proper / in connecting / in copying the parts
    t_conn = 0.0          # into the result, to split the wall time
    t_out = 0.0
    t_a = time.perf_counter()
    c_a = time.process_time()
    task_index = 0
    chunk_key = None

    def work(index, b_lo, b_hi, cap, ptr, lst, boxes, P, G, C):
        try:
            t0 = time.perf_counter()
            O = getattr(local, "buf", None)
            if O is None:
                O = _alloc_out(max(cap, 1024), prep.ends)
            n, O, tests, in_boxes, starts = _run_bands(b_lo, b_hi, band_rows, ptr, lst, boxes, prep.merge, O, P,
                                                       G, C)
            local.buf = O
            t1 = time.perf_counter()
            ids, n_tr = None, 0
            if inline_connect and n:
                objs = getattr(local, "objs", None)   # one object: the obj column, reused by the thread's tasks
                if objs is None or objs.shape[0] < n:
                    objs = local.objs = np.full(2 * n, prep.obj, np.int32)
                ids, n_tr = _connect_bands(n, starts, b_lo, band_rows, width, height, spp, objs, O)
            t2 = time.perf_counter()
        except BaseException:
            sink.skip(index)
            raise
        sink.put(index, n, O, ids, n_tr)
        return n, tests, in_boxes, t1 - t0, t2 - t1, time.perf_counter() - t2

    def units():
        # (chunk, clip, rectangle or None, first and last local interval the clip needs, share of est)
        for c in chunks:
            if jobs is None:
                yield c, prep.clip, None, 0, c[1] - 1, 1.0
                continue
            g0, n_int = c[0], c[1]
            n_rect = sum(len(r) for _, r in jobs)
            for clip, rect_list in jobs:
                used = np.flatnonzero(np.diff(clip[0])[g0:g0 + n_int] > 0)
                if used.shape[0] == 0:
                    continue
                for rect in rect_list:
                    yield c, clip, rect, int(used[0]), int(used[-1]), 1.0 / max(n_rect, 1)

    pool = ThreadPoolExecutor(max_workers=threads)
    stopped = False
    try:
        for (g0, n_int, f0, nf, est_all), C, rect, s_lo, s_hi, share in units():
            est = est_all * share
            prog.check()
            if rect is None:
                _check_memory(prep.motion.name, sink.n + int(est * ratio))
            if chunk_key != (g0, n_int, f0, nf):
                chunk_key = (g0, n_int, f0, nf)
                Ns, N1, N2, tie = _chunk_coeffs(prep, g0, n_int)
                all_boxes = np.empty((n_int * nf, 5), np.int64)
                _chunk_boxes(prep.H, prep.w, prep.faces, g0, n_int, f0, nf, prep.clip[0], prep.ortho, prep.near,
                             prep.frame, width, height, all_boxes)
            if rect is None:
                boxes = all_boxes
                ptr, lst = _band_lists(boxes, n_int, nf, band_rows, n_bands)
            else:
                # the rows of the intervals this clip needs, clipped to the rectangle; the other rows
                # are never read (lst does not name them)
                rc0, rc1, rr0, rr1 = rect
                boxes = np.empty_like(all_boxes)
                view = boxes[s_lo * nf:(s_hi + 1) * nf]
                view[:] = all_boxes[s_lo * nf:(s_hi + 1) * nf]
                np.maximum(view[:, 0], rc0, out=view[:, 0])
                np.minimum(view[:, 1], rc1, out=view[:, 1])
                np.maximum(view[:, 2], rr0, out=view[:, 2])
                np.minimum(view[:, 3], rr1, out=view[:, 3])
                unused = np.diff(C[0])[g0 + s_lo:g0 + s_hi + 1] == 0
                if unused.any():
                    view[np.repeat(unused, nf), 1] = -1
                ptr, lst = _band_lists(view, s_hi - s_lo + 1, nf, band_rows, n_bands)
                lst += s_lo * nf
                boxes_used = view
                # a rectangle's own candidate samples (an upper bound of its tests): a small one is
                # a task or two, not 8 per thread
                area = np.maximum(view[:, 1] - view[:, 0] + 1, 0) * np.maximum(view[:, 3] - view[:, 2] + 1, 0)
                est_tasks = float(area.sum()) * spp
                # (the rectangle's own estimate: est is a share of the whole image's tests)
                _check_memory(prep.motion.name, sink.n + int(min(est, est_tasks) * ratio))
            stats_acc["tves"] += int(np.count_nonzero((boxes[:, 1] >= boxes[:, 0]) & (boxes[:, 3] >= boxes[:, 2]))) \
                if rect is None else int(np.count_nonzero((boxes_used[:, 1] >= boxes_used[:, 0])
                                                          & (boxes_used[:, 3] >= boxes_used[:, 2])))
            P = (g0, f0, nf, spp, width, height, prep.ortho, prep.near, prep.ends, _ROW_SPANS, _DIRECT_HITS)
            G = (D, prep.frame, prep.faces, prep.face_edges, prep.face_sign, prep.H, prep.wT, prep.times,
                 Ns, N1, N2, tie)
            # tasks of consecutive bands with about equal numbers of TVE visits, a few per thread
            used = np.nonzero(np.diff(ptr) > 0)[0]
            if used.shape[0] == 0:
                prog.advance(est)
                continue
            if rect is None:
                n_task = int(min(used.shape[0], max(8 * threads, est // _TASK_TESTS)))
            else:
                n_task = int(min(used.shape[0], max(min(8 * threads, 1 + est_tasks // _RECT_TASK_SAMPLES),
                                                    est_tasks // _TASK_TESTS)))
            load = np.cumsum(np.diff(ptr)[used])
            # the last two tasks of each thread half as big: the threads run out of work closer together
            weight = np.ones(n_task)
            weight[max(0, n_task - 2 * threads):] = 0.5
            cut = np.searchsorted(load, np.cumsum(weight)[:-1] / weight.sum() * load[-1], side="right")
            edges_b = np.unique(np.concatenate([[used[0]], used[np.minimum(cut, used.shape[0] - 1)],
                                                [used[-1] + 1]]))
            cap = int((est if rect is None else est_tasks) * ratio / len(edges_b)) + 1024
            futures = []
            for lo, hi in zip(edges_b[:-1], edges_b[1:]):
                if rect is not None and len(edges_b) == 2:
                    # one small task: here, not handed to a worker thread (on a busy machine each
                    # hand-over can wait a scheduler time slice)
                    futures.append(_Ran(work, task_index, int(lo), int(hi), cap, ptr, lst, boxes, P, G, C))
                else:
                    futures.append(pool.submit(work, task_index, int(lo), int(hi), cap, ptr, lst, boxes, P, G, C))
                task_index += 1
            n_chunk = 0
            t_chunk = 0
            b_chunk = 0
            try:
                for fu in futures:
                    # wait in slices, polling cancel: a task (or the kernel's first load or compile, which
                    # runs in the task) may take long, and Esc must answer within _POLL_SECONDS
                    while True:
                        try:
                            n, tests, in_boxes, tk, tc, to = fu.result(timeout=_POLL_SECONDS)
                            break
                        except FuturesTimeout:
                            prog.check()
                    n_chunk += n
                    t_chunk += tests
                    b_chunk += in_boxes
                    t_kernel += tk
                    t_conn += tc
                    t_out += to
                    prog.advance(est / len(futures))
                    prog.check()
                    _check_memory(prep.motion.name, n)
            except BaseException:
                for fu in futures:
                    fu.cancel()
                sink.abort()
                stopped = True
                raise
            if b_chunk:   # per box sample, as the estimates est count
                ratio = max(0.02, min(1.0, 1.5 * n_chunk / b_chunk))
            stats_acc["tests"] += t_chunk
            stats_acc["box_tests"] += b_chunk
    finally:
        # after a cancel or an error the running tasks finish on their own (their results are
        # dropped: the sink is aborted); the caller does not wait for them
        pool.shutdown(wait=not stopped, cancel_futures=True)
    out, trace, objs = sink.result()
    total = sink.n
    wall = time.perf_counter() - t_a
    busy = t_kernel + t_conn + t_out
    if busy > 0:
        stats_acc["time_kernel"] += wall * t_kernel / busy
        stats_acc["time_connect"] += wall * t_conn / busy
        stats_acc["time_output"] += wall * t_out / busy
    stats_acc["cpu_kernel"] += time.process_time() - c_a
    seg = Segments(obj=objs, trace=trace, **out)
    if prep.static:
        seg = _expand_static(seg, prep.windows)
    return seg, inline_connect


def _expand_static(seg: Segments, windows):
    """A static object's hits last each whole window: one segment per hit and window."""
    if not windows or len(seg) == 0:
        return seg.take(np.zeros(0, np.int64))
    parts = []
    for lo, hi in windows:
        s = seg.take(np.arange(len(seg)))
        s.interval[:] = 0
        s.interval1[:] = 0
        s.tau0[:] = 0.0
        s.tau1[:] = 1.0
        s.t0[:] = lo
        s.t1[:] = hi
        s.kind0[:] = CROSS_WINDOW
        s.kind1[:] = CROSS_WINDOW
        s.edge0[:] = -1
        s.edge1[:] = -1
        parts.append(s)
    return Segments.concat(parts)


def _new_stats():
    return {"tests": 0, "box_tests": 0, "tves": 0, "segments": 0, "time_setup": 0.0, "time_kernel": 0.0,
            "time_connect": 0.0, "time_output": 0.0, "cpu_kernel": 0.0}


def _check_inputs(motion, camera, obj_index):
    if not isinstance(motion, MotionData):
        raise TypeError(f"trace: object {obj_index} must be a MotionData, got {type(motion).__name__}")
    if not isinstance(camera, Camera):
        raise TypeError(f"trace: camera must be a tao.camera.Camera, got {type(camera).__name__}")


def kernels_ready() -> bool:
    """Whether this process has the trace kernel ready (compiled, or loaded from numba's cache); before
    its first trace it has not: loading then takes a second or two, compiling (the first render after
    installing or updating the extension) about half a minute on 2 cores."""
    return bool(_run_bands.signatures)   # (_tve, which it calls, is compiled or loaded with it)


def prepare_object(motion: MotionData, camera: Camera, obj_index: int = 0, windows: list | None = None,
                   merge: bool = True, end_attributes: bool = True) -> _Prepared:
    """One object's TAO in camera space, ready for trace_object(prepared=...): made once and traced
    band after band (effects/render.py) instead of once per call.  The arguments are trace_object's."""
    _check_inputs(motion, camera, obj_index)
    if windows is None and motion.n_samples == 1:
        windows = [(float(motion.times[0]), float(motion.times[0]))]
    return _Prepared(motion, camera, obj_index, windows, merge, end_attributes)


def trace_object(motion: MotionData, camera: Camera, obj_index: int = 0, windows: list | None = None,
                 should_cancel=None, progress=None, stats: dict | None = None, merge: bool = True,
                 end_attributes: bool = True, regions=None, prepared: _Prepared | None = None,
                 rows=None) -> Segments:
    """All trace segments of one object's TAO for every pixel sample of the camera (or of `regions`).

    windows: absolute (t_lo, t_hi) frame ranges (merged; clamped to the sampled range of a moving
    object); None = all sampled time.  A static object (one sample) is hit for each whole window (None:
    the single instant times[0]).  Segments carry obj = obj_index and connected-trace ids.
    should_cancel() is polled between band tasks (TraceCancelled); progress(fraction) after each.
    stats (if given) receives 'tests' (pixel-TVE tests), 'box_tests' (the pixel samples in the TVEs'
    screen boxes: the kernel tests only those in each row's span of a TVE), 'tves' (TVEs with candidate pixels),
    'segments', 'time_setup'/'time_kernel'/'time_connect'/'time_output' (wall seconds; the band tasks'
    wall time is shared by the kernel proper, connecting traces and copying each task's part into the
    result arrays (the first touch of their fresh pages), in proportion to their thread-seconds) and
    'cpu_kernel' (process CPU seconds of those three, all threads).
    merge: one segment for a ray that stays inside a face across TAO sample times (interval ..
    interval1); False gives one segment per interval (they abut bit-exactly at tau 1 / 0).
    end_attributes: compute bary0, bary1, depth0 and depth1 (the default).  False leaves them out
    (SkippedAttribute stand-ins that raise SkippedAttributeError when read), as the render engine
    traces: fragments compute barycentrics and depth at their own times, and the kernel then writes
    63 instead of 127 bytes per segment.  Every other field is the same bits either way.
    regions: None (every pixel sample over `windows`), or a list of (windows_r, rects_r) for a moving
    object: the pixel samples inside rects_r (half-open (x0, y0, x1, y1) pixel rectangles, row 0 at
    the bottom, clipped to the image, disjoint; None: the whole image) are traced over windows_r, in
    one preparation of the TAO over `windows` (None: the union of the windows_r), and each gets
    exactly the segments a whole-image trace over windows_r gives it (in another order, with other
    trace ids; the regions of one pixel sample should not overlap in time, or it gets both's).
    A static object ignores regions (it is traced everywhere over `windows`, else their union).
    prepared: prepare_object's result for this motion and camera (then windows, merge and
    end_attributes are the prepared ones; regions still need their windows inside them).
    rows: (r0, r1): only the pixel rows r0 <= row < r1 are traced (regions, or the whole image,
    clipped to them), each sample getting the same segments as without rows; the kernel's
    directions are made for those rows alone (Camera.sparse_rows)."""
    from .traces import connect_traces

    _check_inputs(motion, camera, obj_index)
    if regions is not None:
        regions = [(_merge_windows(w, motion.name),
                    None if r is None else _check_rects(r, camera.width, camera.height, motion.name))
                   for w, r in regions]
        if windows is None:
            windows = [x for w, _ in regions for x in w]
        if motion.n_samples == 1:
            regions = None
    acc = _new_stats()
    t0 = time.perf_counter()
    if rows is None:
        D = np.ascontiguousarray(camera.sample_directions())
    else:
        D = camera.sparse_rows(camera.sample_directions(rows=rows), rows)
    if prepared is not None:
        if prepared.motion is not motion or prepared.obj != int(obj_index):
            raise ValueError(f"trace_object: object '{motion.name}' was given another object's preparation")
        prep = prepared
    else:
        prep = prepare_object(motion, camera, obj_index, windows, merge, end_attributes)
    jobs = None
    if regions is not None or rows is not None:
        whole = [(0, camera.width - 1, 0, camera.height - 1)]
        if regions is None:
            regions = [(prep.windows, None)]
        jobs = [(_clip_ranges(prep.times, _intersect_windows(w, prep.windows)) if not prep.static else prep.clip,
                 whole if r is None else r) for w, r in regions]
        if rows is not None:
            r0, r1 = int(rows[0]), int(rows[1]) - 1
            jobs = [(clip, [(c0, c1, max(a, r0), min(b, r1)) for c0, c1, a, b in rects
                            if max(a, r0) <= min(b, r1)]) for clip, rects in jobs]
    acc["time_setup"] += time.perf_counter() - t0
    prog = _Progress(prep.per_int.sum(), progress, should_cancel)
    seg, traced = _trace_prepared(prep, camera, D, prog, acc, jobs)
    t1 = time.perf_counter()
    if not traced:
        seg.trace = connect_traces(seg)
    prog.finish()
    acc["time_connect"] += time.perf_counter() - t1
    acc["segments"] = len(seg)
    if stats is not None:
        stats.update(acc)
    return seg


def trace_scene(motions: list, camera: Camera, windows: list, should_cancel=None, progress=None,
                stats=None, merge: bool = True, end_attributes: bool = True) -> Segments:
    """trace_object for every object (obj = its index in motions), with trace ids unique scene-wide.

    windows: None (all sampled time for every object), a list of (t_lo, t_hi) pairs for all objects,
    or one entry per object (each None or a list of pairs)."""
    from .traces import connect_traces

    motions = list(motions)
    per_obj = _per_object_windows(windows, len(motions))
    acc = _new_stats()
    t0 = time.perf_counter()
    D = np.ascontiguousarray(camera.sample_directions())
    preps = []
    for k, m in enumerate(motions):
        _check_inputs(m, camera, k)
        win = per_obj[k]
        if win is None and m.n_samples == 1:
            win = [(float(m.times[0]), float(m.times[0]))]
        preps.append(_Prepared(m, camera, k, win, merge, end_attributes))
    acc["time_setup"] += time.perf_counter() - t0
    prog = _Progress(sum(int(p.per_int.sum()) for p in preps), progress, should_cancel)
    done = [_trace_prepared(p, camera, D, prog, acc) for p in preps]
    segs = [d[0] for d in done]
    t1 = time.perf_counter()
    if all(d[1] for d in done):
        # traced object by object: ids made unique scene-wide by an offset per object
        base = 0
        for sg in segs:
            if len(sg):
                sg.trace += base
                base = int(sg.trace.max()) + 1
        seg = segs[0] if len(segs) == 1 else Segments.concat(segs)
    else:
        seg = segs[0] if len(segs) == 1 else Segments.concat(segs)
        seg.trace = connect_traces(seg)
    prog.finish()
    acc["time_connect"] += time.perf_counter() - t1
    acc["segments"] = len(seg)
    if stats is not None:
        stats.update(acc)
    return seg


def _is_pair(x):
    try:
        return len(x) == 2 and all(isinstance(float(v), float) for v in x) and not hasattr(x[0], "__len__")
    except (TypeError, ValueError):
        return False


def _per_object_windows(windows, n):
    if windows is None:
        return [None] * n
    windows = list(windows)
    if windows and all(_is_pair(w) for w in windows):
        return [windows] * n
    if len(windows) != n:
        raise ValueError(f"trace_scene: windows must be None, a list of (t_lo, t_hi) pairs, or one entry "
                         f"per object ({n} objects), got {len(windows)} entries")
    return [None if w is None else list(w) for w in windows]
