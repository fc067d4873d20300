"""Candidate pixels (DESIGN.md §3): each TVE's screen box and near-plane state, the test counts per
interval (chunking, progress), and the per-row spans of the convex hull of a TVE's six projected
vertices, which hold every pixel sample the swept triangle can cover."""
from __future__ import annotations

import math

import numpy as np

from .._numba import njit, prange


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


# pad of the per-row candidate spans, in pixels (plus 1e-9 of the largest coordinate): far above the
# rounding of the projection, so a ray on or within rounding of the swept triangle is always tested
_SPAN_PAD = 1e-3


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
def _det3(a0, a1, a2, b0, b1, b2, c0, c1, c2):
    return a0 * (b1 * c2 - b2 * c1) - a1 * (b0 * c2 - b2 * c0) + a2 * (b0 * c1 - b1 * c0)


@njit(cache=True)
def _back_throughout(H, faces, f, g, cull):
    """True when face f faces away from the eye over all of interval g: cull * det(H_a, H_b, H_c) > 0
    for every tau in [0, 1], shown by its four Bernstein coefficients (the determinant of three
    linearly moving vertices is a cubic in tau, trilinear in them, so its coefficient k is the mean
    of the determinants with k of the vertices at the interval's end), each beyond a margin far above
    their rounding.  False says nothing (near edge-on, turning, or facing the eye)."""
    ia = faces[f, 0]
    ib = faces[f, 1]
    ic = faces[f, 2]
    b0 = 0.0
    b1 = 0.0
    b2 = 0.0
    b3 = 0.0
    scale = 0.0
    for m in range(8):
        sa = g + (m & 1)
        sb = g + ((m >> 1) & 1)
        sc = g + ((m >> 2) & 1)
        d = _det3(H[sa, ia, 0], H[sa, ia, 1], H[sa, ia, 2], H[sb, ib, 0], H[sb, ib, 1], H[sb, ib, 2],
                  H[sc, ic, 0], H[sc, ic, 1], H[sc, ic, 2])
        k = (m & 1) + ((m >> 1) & 1) + ((m >> 2) & 1)
        if k == 0:
            b0 = d
        elif k == 1:
            b1 += d
        elif k == 2:
            b2 += d
        else:
            b3 = d
    for m in range(2):
        s = g + m
        na = math.sqrt(H[s, ia, 0] ** 2 + H[s, ia, 1] ** 2 + H[s, ia, 2] ** 2)
        nb = math.sqrt(H[s, ib, 0] ** 2 + H[s, ib, 1] ** 2 + H[s, ib, 2] ** 2)
        nc = math.sqrt(H[s, ic, 0] ** 2 + H[s, ic, 1] ** 2 + H[s, ic, 2] ** 2)
        scale = max(scale, max(na, max(nb, nc)))
    margin = 1e-9 * scale * scale * scale
    # b1, b2 are sums of three determinants (three times the coefficient): three margins
    return cull * b0 > margin and cull * b1 > 3.0 * margin and cull * b2 > 3.0 * margin and cull * b3 > margin


@njit(parallel=True, cache=True)
def _chunk_boxes(H, w, faces, g0, n_int, f0, nf, clip_ptr, ortho, near, frame, width, height, cull, out):
    """Candidate box (c0, c1, r0, r1, near-plane state) of every TVE k = s * nf + f of a chunk; empty
    (c1 < c0) for intervals no window needs, and where cull (+1 or -1, 0: none) says the object's
    back faces are never seen (tao/kernel/driver.py _back_sign) for a TVE facing away from the eye
    over its whole interval (_back_throughout)."""
    for k in prange(n_int * nf):
        g = g0 + k // nf
        f = f0 + k % nf
        c0, c1, r0, r1, st = 0, -1, 0, -1, 2
        if clip_ptr[g + 1] > clip_ptr[g]:
            c0, c1, r0, r1, st = _tve_bbox(H, w, faces, f, g, ortho, near, frame, width, height)
            if cull != 0.0 and c1 >= c0 and r1 >= r0 and _back_throughout(H, faces, f, g, cull):
                c0, c1, r0, r1 = 0, -1, 0, -1
        out[k, 0] = c0
        out[k, 1] = c1
        out[k, 2] = r0
        out[k, 3] = r1
        out[k, 4] = st
