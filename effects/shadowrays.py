"""Compiled shadow rays toward a sun with an angle (effects/shadows.py, DESIGN.md §5 "Shadows").

sun_rays makes, in one pass per ray, what effects.shadows' numpy chain makes for a soft sun:
strata_points (the stratum's cell centre shifted by the fragment's hash), concentric_disk,
cone_directions about the one axis toward the sun, and _cast's origin offset and float32 rays,
with the same floating-point operations in the same order, so the same bits (tests/test_shadows.py
compares it with that chain).  Kept apart from effects/shadows.py, which stays plain Python, so that
the numba cache digest (tao/_numba.py compiled_sources) does not change when that module does.
"""
from __future__ import annotations

import numpy as np

from ..tao._numba import njit, prange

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


@njit(cache=True, parallel=True)
def _sun_rays(p, ng, off, strata, m, keys, add0, add1, axis, e1, e2, one_minus_cos, org, dirs, ok):
    n, c = strata.shape
    for i in prange(n):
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
