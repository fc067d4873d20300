"""Compiled shadow rays toward a sun with an angle (effects/shadows.py, DESIGN.md §5 "Shadows").

sun_rays makes, in one pass per ray, what effects.shadows' numpy chain makes for a soft sun:
strata_points (the stratum's cell centre shifted by the fragment's hash), concentric_disk,
cone_directions about the one axis toward the sun, and _cast's origin offset and float32 rays,
with the same floating-point operations in the same order, so the same bits (tests/test_shadows.py
compares it with that chain).  Every pass here is serial and nogil: SHADE calls them once per group
of fragments (hundreds of times a frame), where a parallel launch per call waited on a busy core,
and two bands shade at once in two threads.  Kept apart from effects/shadows.py, which stays plain Python, so that
the numba cache digest (tao/_numba.py compiled_sources) does not change when that module does.
"""
from __future__ import annotations

import numpy as np

from ..tao._numba import njit

_M30 = np.uint64(30)
_M27 = np.uint64(27)
_M31 = np.uint64(31)
_M11 = np.uint64(11)
_C1 = np.uint64(0xBF58476D1CE4E5B9)
_C2 = np.uint64(0x94D049BB133111EB)
_INV53 = 1.0 / (1 << 53)
_QUARTER_PI = np.pi / 4
_HALF_PI = np.pi / 2
_FAR32 = 3.0e38


@njit(cache=True, inline="always")
def _hash(key, add):
    """effects.shadows._hash_uniform of one key (add: the stream's constant)."""
    z = key + add
    z = (z ^ (z >> _M30)) * _C1
    z = (z ^ (z >> _M27)) * _C2
    z = z ^ (z >> _M31)
    return np.float64(z >> _M11) * _INV53


@njit(cache=True, nogil=True)
def _sun_rays(p, ng, off, strata, m, keys, add0, add1, axis, e1, e2, one_minus_cos, org, dirs, ok):
    n, c = strata.shape
    for i in range(n):
        sh0 = _hash(keys[i], add0) / m
        sh1 = _hash(keys[i], add1) / m
        for j in range(c):
            s = strata[i, j]
            g0 = (s // m + 0.5) / m
            g1 = (s % m + 0.5) / m
            u0 = (g0 + sh0) % 1.0
            u1 = (g1 + sh1) % 1.0
            # concentric_disk
            a = 2.0 * u0 - 1.0
            b = 2.0 * u1 - 1.0
            if abs(a) > abs(b):
                r = a
                phi = _QUARTER_PI * (b / (a if a != 0 else 1.0))
            else:
                r = b
                phi = _HALF_PI - _QUARTER_PI * (a / (b if b != 0 else 1.0))
            if a == 0 and b == 0:
                r = 0.0
            d0 = r * np.cos(phi)
            d1 = r * np.sin(phi)
            # cone_directions
            r2 = d0 * d0 + d1 * d1
            if not r2 <= 1.0 and r2 == r2:      # np.minimum(r2, 1.0), NaN kept
                r2 = 1.0
            cos_t = 1.0 - r2 * one_minus_cos
            q = 1.0 - cos_t * cos_t
            if q < 0.0:                          # np.maximum(0.0, q), NaN kept
                q = 0.0
            sin_t = np.sqrt(q)
            rr = np.sqrt(r2)
            f = sin_t / rr if rr > 0 else 0.0
            x = cos_t * axis[0] + (f * d0) * e1[0] + (f * d1) * e2[0]
            y = cos_t * axis[1] + (f * d0) * e1[1] + (f * d1) * e2[1]
            z = cos_t * axis[2] + (f * d0) * e1[2] + (f * d1) * e2[2]
            # _cast: leave by the side of the triangle the ray goes to
            dot = x * ng[i, 0] + y * ng[i, 1] + z * ng[i, 2]
            side = 1.0 if dot >= 0.0 else -1.0
            so = side * off[i]
            k = i * c + j
            org[k, 0] = np.float32(p[i, 0] + so * ng[i, 0])
            org[k, 1] = np.float32(p[i, 1] + so * ng[i, 1])
            org[k, 2] = np.float32(p[i, 2] + so * ng[i, 2])
            dirs[k, 0] = np.float32(x)
            dirs[k, 1] = np.float32(y)
            dirs[k, 2] = np.float32(z)
            good = True
            for t in range(3):
                if not (np.isfinite(org[k, t]) and np.isfinite(dirs[k, t])):
                    good = False
            ok[k] = good


def sun_rays(p, ng, off, strata, m, keys, add0, add1, axis, e1, e2, cos_max):
    """Shadow rays of a soft sun for points p (n, 3) leaving their triangles (geometric normals ng,
    offsets off): strata (n, c) of the m x m grid, keys (n,) uint64 and the two streams' constants
    add0, add1 (effects.shadows._hash_uniform), axis (3,) the unit direction to the sun and e1, e2
    (3,) its frame (effects.shadows._frame), cos_max the cosine of half its angle.  Returns float32
    origins and directions (n c, 3) and which rays are finite (n c,) bool."""
    strata = np.ascontiguousarray(strata, dtype=np.int64)
    n, c = strata.shape
    org = np.empty((n * c, 3), np.float32)
    dirs = np.empty((n * c, 3), np.float32)
    ok = np.empty(n * c, np.bool_)
    if n * c:
        _sun_rays(np.ascontiguousarray(p, dtype=np.float64), np.ascontiguousarray(ng, dtype=np.float64),
                  np.ascontiguousarray(off, dtype=np.float64), strata, int(m),
                  np.ascontiguousarray(keys, dtype=np.uint64), np.uint64(add0), np.uint64(add1),
                  np.ascontiguousarray(axis, dtype=np.float64), np.ascontiguousarray(e1, dtype=np.float64),
                  np.ascontiguousarray(e2, dtype=np.float64), float(1.0 - cos_max), org, dirs, ok)
    return org, dirs, ok


# -- every shadow ray: the point on its triangle, and hard shadows ------------------------------
# Dot products of 3-vectors here add the products as ((0 + x) + z) + y: what np.einsum("ij,ij->i") and
# np.einsum("...i,...i->...") give on C-contiguous float64 (n, 3) rows (its two-lane sum over the
# three, from +0), and sums over corners ((0 + b0 v0) + b1 v1) + b2 v2 as np.einsum("ij,ijk->ik"):
# the numpy chain of effects.shadows; tests/test_shadow_kernels.py checks the bits.

@njit(cache=True, inline="always")
def _dot3(a0, a1, a2, b0, b1, b2):
    return ((0.0 + a0 * b0) + a2 * b2) + a1 * b1


@njit(cache=True, inline="always")
def _corner(rel, i0, i1, i2, k, b0, b1, b2, err_scale):
    """Coordinate k of sum_i b_i v_i and of its error bound err_scale sum_i b_i |v_i|."""
    x0, x1, x2 = rel[i0, k], rel[i1, k], rel[i2, k]
    return (((0.0 + b0 * x0) + b1 * x1) + b2 * x2,
            err_scale * (((0.0 + b0 * abs(x0)) + b1 * abs(x1)) + b2 * abs(x2)))


@njit(cache=True, inline="always")
def _surface1(rel, i0, i1, i2, b0, b1, b2, err_scale, min_offset):
    """One fragment's point p, unit geometric normal ng and origin offset (surface_points)."""
    p0, e0 = _corner(rel, i0, i1, i2, 0, b0, b1, b2, err_scale)
    p1, e1 = _corner(rel, i0, i1, i2, 1, b0, b1, b2, err_scale)
    p2, e2 = _corner(rel, i0, i1, i2, 2, b0, b1, b2, err_scale)
    a0 = rel[i1, 0] - rel[i0, 0]
    a1 = rel[i1, 1] - rel[i0, 1]
    a2 = rel[i1, 2] - rel[i0, 2]
    c0 = rel[i2, 0] - rel[i0, 0]
    c1 = rel[i2, 1] - rel[i0, 1]
    c2 = rel[i2, 2] - rel[i0, 2]
    n0 = a1 * c2 - a2 * c1              # np.cross
    n1 = a2 * c0 - a0 * c2
    n2 = a0 * c1 - a1 * c0
    ln = np.sqrt(_dot3(n0, n1, n2, n0, n1, n2))
    inv = 1.0 / ln if ln > 0 else 0.0
    n0, n1, n2 = n0 * inv, n1 * inv, n2 * inv
    o = _dot3(abs(n0), abs(n1), abs(n2), e0, e1, e2)
    if o < min_offset:                  # np.maximum(o, min_offset): NaN kept
        o = min_offset
    return p0, p1, p2, n0, n1, n2, o


@njit(cache=True, nogil=True)
def _surface(rel, faces, face, bary, err_scale, min_offset, p, ng, off):
    n = face.shape[0]
    for i in range(n):
        f = face[i]
        p0, p1, p2, n0, n1, n2, o = _surface1(rel, faces[f, 0], faces[f, 1], faces[f, 2], bary[i, 0],
                                              bary[i, 1], bary[i, 2], err_scale, min_offset)
        p[i, 0], p[i, 1], p[i, 2] = p0, p1, p2
        ng[i, 0], ng[i, 1], ng[i, 2] = n0, n1, n2
        off[i] = o


def _ints(a):
    """a as a contiguous int32 or int64 array (no copy when it is one already)."""
    a = np.asarray(a)
    return np.ascontiguousarray(a if a.dtype in (np.int32, np.int64) else a.astype(np.int64))


def surface_points(rel, faces, face, bary, err_scale, min_offset):
    """Per shadow ray's fragment (face (n,), bary (n, 3)) on the posed camera-relative vertices rel
    (V, 3) of the triangles faces (F, 3): the point p (n, 3) = sum_i b_i v_i, the unit geometric
    normal ng (n, 3) (0 for a degenerate triangle) and the origin offset off (n,) =
    max(|ng| . err_scale sum_i b_i |v_i|, min_offset), in one pass: the same bits as effects.shadows'
    numpy chain (einsum, np.cross, _unit, np.maximum)."""
    face = _ints(face)
    n = face.shape[0]
    p = np.empty((n, 3))
    ng = np.empty((n, 3))
    off = np.empty(n)
    if n:
        _surface(np.ascontiguousarray(rel, dtype=np.float64), _ints(faces), face,
                 np.ascontiguousarray(bary, dtype=np.float64), float(err_scale), float(min_offset), p, ng, off)
    return p, ng, off


@njit(cache=True, inline="always")
def _sun_axis(light):
    """The unit direction toward a sun, -light (light: the sun's direction), as _unit gives it."""
    s0, s1, s2 = -light[0], -light[1], -light[2]
    ln = np.sqrt(_dot3(s0, s1, s2, s0, s1, s2))
    inv = 1.0 / ln if ln > 0 else 0.0
    return s0 * inv, s1 * inv, s2 * inv


@njit(cache=True, inline="always")
def _hard1(p0, p1, p2, n0, n1, n2, o, light, sun, s0, s1, s2, org, dirs, far, ok, i):
    """Ray i of hard_rays from the point p leaving its triangle (normal n, offset o)."""
    if sun:
        x, y, z = s0, s1, s2
        d = np.inf
    else:   # toward the light's centre (light: camera-relative), ending there
        t0 = light[0] - p0
        t1 = light[1] - p1
        t2 = light[2] - p2
        d = np.sqrt(_dot3(t0, t1, t2, t0, t1, t2))
        inv = 1.0 / d if d > 0 else 0.0
        x, y, z = t0 * inv, t1 * inv, t2 * inv
    dot = _dot3(x, y, z, n0, n1, n2)
    so = (1.0 if dot >= 0.0 else -1.0) * o
    org[i, 0] = np.float32(p0 + so * n0)
    org[i, 1] = np.float32(p1 + so * n1)
    org[i, 2] = np.float32(p2 + so * n2)
    dirs[i, 0] = np.float32(x)
    dirs[i, 1] = np.float32(y)
    dirs[i, 2] = np.float32(z)
    far[i] = np.float32(d if np.isfinite(d) else _FAR32)
    good = far[i] > 0
    for t in range(3):
        if not (np.isfinite(org[i, t]) and np.isfinite(dirs[i, t])):
            good = False
    ok[i] = good


@njit(cache=True, nogil=True)
def _hard_rays(p, ng, off, light, sun, org, dirs, far, ok):
    n = p.shape[0]
    s0 = s1 = s2 = 0.0
    if sun:
        s0, s1, s2 = _sun_axis(light)
    for i in range(n):
        _hard1(p[i, 0], p[i, 1], p[i, 2], ng[i, 0], ng[i, 1], ng[i, 2], off[i], light, sun, s0, s1, s2,
               org, dirs, far, ok, i)


@njit(cache=True, nogil=True)
def _surface_hard_rays(rel, faces, face, bary, rows, err_scale, min_offset, light, sun, org, dirs, far, ok):
    s0 = s1 = s2 = 0.0
    if sun:
        s0, s1, s2 = _sun_axis(light)
    for i in range(rows.shape[0]):
        r = rows[i]
        f = face[r]
        p0, p1, p2, n0, n1, n2, o = _surface1(rel, faces[f, 0], faces[f, 1], faces[f, 2], bary[r, 0],
                                              bary[r, 1], bary[r, 2], err_scale, min_offset)
        _hard1(p0, p1, p2, n0, n1, n2, o, light, sun, s0, s1, s2, org, dirs, far, ok, i)


def hard_rays(p, ng, off, light, sun: bool):
    """One shadow ray per point p (n, 3) leaving its triangle (geometric normal ng, offset off): toward
    a sun (sun=True, light its direction (3,)) or a light's centre (light (3,) camera-relative),
    as float32 origins (n, 3), directions (n, 3), lengths (n,) (3e38 for a sun) and which rays are
    finite and of positive length (n,) bool: the same bits as effects.shadows' _light_rays and
    _float32_rays for a light without size."""
    n = p.shape[0]
    org = np.empty((n, 3), np.float32)
    dirs = np.empty((n, 3), np.float32)
    far = np.empty(n, np.float32)
    ok = np.empty(n, np.bool_)
    if n:
        _hard_rays(np.ascontiguousarray(p, dtype=np.float64), np.ascontiguousarray(ng, dtype=np.float64),
                   np.ascontiguousarray(off, dtype=np.float64), np.ascontiguousarray(light, dtype=np.float64),
                   bool(sun), org, dirs, far, ok)
    return org, dirs, far, ok


def surface_hard_rays(rel, faces, face, bary, rows, err_scale, min_offset, light, sun: bool, out=None):
    """surface_points then hard_rays of the fragments rows (r,) of the whole band's face (n,) and bary
    (n, 3) in one pass, without gathering them: the same bits.  out: four arrays of at least r rows
    (origins, directions, lengths, ok) to fill and return views of, or None for new ones."""
    n = rows.shape[0]
    if out is None:
        out = (np.empty((n, 3), np.float32), np.empty((n, 3), np.float32), np.empty(n, np.float32),
               np.empty(n, np.bool_))
    org, dirs, far, ok = (a[:n] for a in out)
    if n:
        _surface_hard_rays(np.ascontiguousarray(rel, dtype=np.float64), _ints(faces), _ints(face),
                           np.ascontiguousarray(bary, dtype=np.float64), _ints(rows), float(err_scale),
                           float(min_offset), np.ascontiguousarray(light, dtype=np.float64), bool(sun),
                           org, dirs, far, ok)
    return org, dirs, far, ok


@njit(cache=True, nogil=True)
def _group_rows(key, idx, span, rows, starts, face, bary, face_out, bary_out):
    n = key.shape[0]
    for i in range(n):
        starts[key[i] + 1] += 1
    for k in range(span):
        starts[k + 1] += starts[k]
    fill = starts[:span].copy()
    gather = face_out.shape[0] == n
    for i in range(n):
        k = key[i]
        j = fill[k]
        r = idx[i]
        rows[j] = r
        if gather:      # the rows' face and bary in the same order, read in idx's (increasing) order
            face_out[j] = face[r]
            bary_out[j, 0] = bary[r, 0]
            bary_out[j, 1] = bary[r, 1]
            bary_out[j, 2] = bary[r, 2]
        fill[k] = j + 1


@njit(cache=True, nogil=True)
def _pair_keys(a, b, b_lo, b_span, key):
    for i in range(a.shape[0]):
        key[i] = a[i] * b_span + (b[i] - b_lo)


def group_rows(a, b, idx, face=None, bary=None):
    """idx (n,) ordered by the pair (a, b) of non-negative a and integer b (n,), stably (a counting
    sort: the order np.lexsort((b, a)) gives), as (rows, groups): rows = idx in that order, groups a
    list of (a, b, start, stop) for each pair present, in increasing order.  Given the band's face
    (N,) and bary (N, 3), also face[rows] and bary[rows] (float64), gathered in the same pass:
    (rows, groups, face_rows, bary_rows)."""
    n = idx.shape[0]
    with_rows = face is not None
    if n == 0:
        empty = (np.zeros(0, np.int64), [])
        return empty + ((np.zeros(0, np.int64), np.zeros((0, 3))) if with_rows else ())
    a = _ints(a)
    b = _ints(b)
    b_lo = int(b.min())
    b_span = int(b.max()) - b_lo + 1
    span = (int(a.max()) + 1) * b_span
    if span > max(4 * n, 1 << 20):      # sparse keys: a sort instead of a table of every pair
        order = np.lexsort((b, a))
        ka, kb = a[order], b[order]
        cut = np.flatnonzero((ka[1:] != ka[:-1]) | (kb[1:] != kb[:-1])) + 1
        bounds = [0] + cut.tolist() + [n]
        rows = np.asarray(idx, dtype=np.int64)[order]
        groups = [(int(ka[s0]), int(kb[s0]), s0, s1) for s0, s1 in zip(bounds[:-1], bounds[1:])]
        if not with_rows:
            return rows, groups
        return rows, groups, np.asarray(face)[rows], np.asarray(bary, dtype=np.float64)[rows]
    key = np.empty(n, np.int64)
    _pair_keys(a, b, b_lo, b_span, key)
    rows = np.empty(n, np.int64)
    starts = np.zeros(span + 1, np.int64)
    if with_rows:
        face = _ints(face)
        face_out = np.empty(n, face.dtype)
        bary = np.ascontiguousarray(bary, dtype=np.float64)
        bary_out = np.empty((n, 3))
    else:
        face, face_out = np.zeros(0, np.int64), np.zeros(0, np.int64)
        bary, bary_out = np.zeros((0, 3)), np.zeros((0, 3))
    _group_rows(key, _ints(idx), span, rows, starts, face, bary, face_out, bary_out)
    present = np.flatnonzero(starts[1:] > starts[:-1])
    groups = [(int(k) // b_span, int(k) % b_span + b_lo, int(starts[k]), int(starts[k + 1])) for k in present]
    return (rows, groups, face_out, bary_out) if with_rows else (rows, groups)


@njit(cache=True, nogil=True)
def _snap(times, t, out):
    m = times.shape[0]
    for i in range(t.shape[0]):
        x = t[i]
        if x != x:
            j = m               # np.searchsorted puts NaN after every (finite) time
        else:
            lo, hi = 0, m
            while lo < hi:      # the first time >= x (side='left')
                mid = (lo + hi) >> 1
                if times[mid] < x:
                    lo = mid + 1
                else:
                    hi = mid
            j = lo
        j = min(max(j, 1), m - 1)
        out[i] = j - 1 if x - times[j - 1] <= times[j] - x else j


def snap_indices(times, t):
    """effects.shadows.ShadowScene.snap for sorted finite `times` (at least 2) in one pass: the
    index of the nearest time to each t (ties to the earlier; NaN to the last)."""
    t = np.ascontiguousarray(t, dtype=np.float64)
    out = np.empty(t.shape, np.int64)
    if t.size:
        _snap(np.ascontiguousarray(times, dtype=np.float64), t.reshape(-1), out.reshape(-1))
    return out
