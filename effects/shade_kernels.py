"""Compiled per-fragment passes of SHADE's vector algebra (effects/shade.py, DESIGN.md §5).

Each pass repeats, for (n, 3) float64 rows, what shade.py's numpy chain computed with whole-array
temporaries: unit vectors (_unit), the view directions, dot products and the half-vector terms of
a light, and the light's lobes added into the radiance.  A dot product of 3-vectors adds its
products as ((0 + x) + z) + y: what np.einsum("ij,ij->i") and np.einsum("...i,...i->...") give on
C-contiguous (n, 3) rows and on a broadcast row (its two-lane sum over the three), so the results
are the same numbers; shade.py takes these passes only for such rows (tests/test_shade_kernels.py
compares both on random input with edge values).  Every pass is pure and nogil (two bands may shade
at once in two threads).  Kept apart from shade.py, which stays plain Python, so that the numba
cache digest (tao/_numba.py compiled_sources) does not change when SHADE does.
"""
from __future__ import annotations

import numpy as np

from ..tao._numba import njit


@njit(cache=True, inline="always")
def _dot3(a0, a1, a2, b0, b1, b2):
    return ((0.0 + a0 * b0) + a2 * b2) + a1 * b1


@njit(cache=True, inline="always")
def _inv(n):
    """np.where(n > 0, 1.0 / n, 0.0): 0 for 0 and NaN."""
    return 1.0 / n if n > 0 else 0.0


@njit(cache=True, nogil=True)
def _unit_rows(v, u, norm):
    for i in range(v.shape[0]):
        x, y, z = v[i, 0], v[i, 1], v[i, 2]
        n = np.sqrt(_dot3(x, y, z, x, y, z))
        inv = _inv(n)
        u[i, 0], u[i, 1], u[i, 2] = x * inv, y * inv, z * inv
        norm[i] = n


def contiguous_rows(v) -> bool:
    """True for a C-contiguous float64 (n, 3) array: the rows these passes take as shade.py's
    numpy chain would (np.einsum's order over them)."""
    return (isinstance(v, np.ndarray) and v.dtype == np.float64 and v.ndim == 2 and v.shape[1] == 3
            and v.flags.c_contiguous)


def unit_rows(v: np.ndarray):
    """(u, n): effects.shade._unit of C-contiguous float64 (n, 3) rows v (contiguous_rows)."""
    n = v.shape[0]
    u = np.empty((n, 3))
    norm = np.empty(n)
    if n:
        _unit_rows(v, u, norm)
    return u, norm


@njit(cache=True, nogil=True)
def _view_dirs(origin, p, u):
    o0, o1, o2 = origin[0], origin[1], origin[2]
    for i in range(p.shape[0]):
        x, y, z = o0 - p[i, 0], o1 - p[i, 1], o2 - p[i, 2]
        inv = _inv(np.sqrt(_dot3(x, y, z, x, y, z)))
        u[i, 0], u[i, 1], u[i, 2] = x * inv, y * inv, z * inv


def view_dirs(origin: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """_unit(origin - positions)[0] for an origin (3,) and float64 positions (n, 3) of any layout
    (the difference is a new contiguous array in the numpy chain)."""
    n = positions.shape[0]
    u = np.empty((n, 3))
    if n:
        _view_dirs(np.ascontiguousarray(origin, dtype=np.float64), positions, u)
    return u


@njit(cache=True, nogil=True)
def _dot_rows(a, b, out):
    for i in range(a.shape[0]):
        out[i] = _dot3(a[i, 0], a[i, 1], a[i, 2], b[i, 0], b[i, 1], b[i, 2])


def dot_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.einsum("ij,ij->i", a, b) of two contiguous_rows arrays."""
    out = np.empty(a.shape[0])
    if a.shape[0]:
        _dot_rows(a, b, out)
    return out


@njit(cache=True, nogil=True)
def _light_terms(nrm, l, v, cos_nl, nh, hv):
    one = l.shape[0] == 1
    for i in range(nrm.shape[0]):
        j = 0 if one else i
        l0, l1, l2 = l[j, 0], l[j, 1], l[j, 2]
        n0, n1, n2 = nrm[i, 0], nrm[i, 1], nrm[i, 2]
        cos_nl[i] = _dot3(n0, n1, n2, l0, l1, l2)
        x, y, z = l0 + v[i, 0], l1 + v[i, 1], l2 + v[i, 2]
        inv = _inv(np.sqrt(_dot3(x, y, z, x, y, z)))
        x, y, z = x * inv, y * inv, z * inv
        nh[i] = _dot3(n0, n1, n2, x, y, z)
        hv[i] = _dot3(x, y, z, v[i, 0], v[i, 1], v[i, 2])


def light_terms(nrm: np.ndarray, l: np.ndarray, v: np.ndarray):
    """(cos_nl, n.h, h.v) per fragment with h = _unit(l + v)[0]: the three np.einsum dots of SHADE's
    light loop.  nrm and v contiguous_rows; l (n, 3) contiguous_rows, or one direction for every
    fragment: a (3,) vector or its np.broadcast_to (n, 3)."""
    n = nrm.shape[0]
    if l.ndim == 1 or (n and l.strides[0] == 0):
        l = np.array(np.asarray(l, dtype=np.float64).reshape(-1, 3)[:1])   # a writable copy: one signature
    cos_nl, nh, hv = np.empty(n), np.empty(n), np.empty(n)
    if n:
        _light_terms(nrm, l, v, cos_nl, nh, hv)
    return cos_nl, nh, hv


@njit(cache=True, nogil=True)
def _add_lobes(out, lit, e, cos_nl, f):
    for i in range(out.shape[0]):
        if lit[i]:
            c = cos_nl[i]
            for k in range(3):
                out[i, k] = out[i, k] + e[i, k] / c * f[i, k]
        else:
            for k in range(3):
                out[i, k] = out[i, k] + 0.0


def add_lobes(out: np.ndarray, lit: np.ndarray, e: np.ndarray, cos_nl: np.ndarray, f: np.ndarray) -> None:
    """out += np.where(lit[:, None], e / np.where(lit, cos_nl, 1.0)[:, None] * f, 0.0) in place:
    out, e and f float64 (n, 3), lit (n,) bool, cos_nl (n,)."""
    if out.shape[0]:
        _add_lobes(out, np.ascontiguousarray(lit, dtype=np.bool_), np.ascontiguousarray(e, dtype=np.float64),
                   np.ascontiguousarray(cos_nl, dtype=np.float64), np.ascontiguousarray(f, dtype=np.float64))
