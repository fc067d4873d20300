"""The kernel's output buffers: the Segments fields a trace writes, in one order (_OUT_FIELDS) that
_alloc_out's tuple follows and every compiled reader indexes (O_* positions); growing them; the
stand-ins for end attributes a trace left out."""
from __future__ import annotations

import numpy as np

from .._numba import njit
from ..soa import Segments, SkippedAttribute


@njit(cache=True)
def _alloc_out(n, ends):
    """Output arrays of capacity n, in _OUT_FIELDS order (the tuple _tve writes through); without ends
    (end barycentrics and depths not wanted) those four have no rows."""
    m = n if ends else 0
    return (np.empty(n, np.int64), np.empty(n, np.int32), np.empty(n, np.int32), np.empty(n), np.empty(n),
            np.empty(n), np.empty(n), np.empty((m, 3)), np.empty((m, 3)), np.empty(m), np.empty(m),
            np.empty(n, np.int8), np.empty(n, np.int8), np.empty(n, np.int8), np.empty(n, np.int32),
            np.empty(n, np.int32), np.empty(n, np.int32))


def _alloc_out_numpy(n, ends):
    """_alloc_out's arrays (the same types, so the same compiled code takes them) allocated by numpy:
    its large arrays come on transparent huge pages where the system offers them, where an array
    numba allocates is faulted in 4 KiB page by page (a trace's result arrays and each thread's
    buffer are written in full)."""
    n = int(n)
    m = n if ends else 0
    e = np.empty
    return (e(n, np.int64), e(n, np.int32), e(n, np.int32), e(n), e(n), e(n), e(n), e((m, 3)), e((m, 3)), e(m), e(m),
            e(n, np.int8), e(n, np.int8), e(n, np.int8), e(n, np.int32), e(n, np.int32), e(n, np.int32))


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


_OUT_FIELDS = ("sample", "face", "interval", "tau0", "tau1", "t0", "t1", "bary0", "bary1",
               "depth0", "depth1", "facing", "kind0", "kind1", "edge0", "edge1", "interval1")


def _out_fields(ends):
    """(position in _alloc_out's tuple, field name) of the fields a trace fills (without ends: not the
    end barycentrics and depths)."""
    return [(j, name) for j, name in enumerate(_OUT_FIELDS) if ends or name not in _END_FIELDS]


def _empty_out(n, ends=True):
    """The kernel's output arrays of the fields a trace fills, by name."""
    arrays = _alloc_out_numpy(n, ends)
    return {name: arrays[j] for j, name in _out_fields(ends)}


# Segments fields only trace_object(end_attributes=True) computes
_END_FIELDS = ("bary0", "bary1", "depth0", "depth1")


def _skipped_ends() -> dict:
    return {name: SkippedAttribute(name, f"segment field '{name}' was not computed: the trace ran with "
                                         f"end_attributes=False (as the render engine traces: fragments "
                                         f"compute their own barycentrics and depth); trace with "
                                         f"end_attributes=True for {', '.join(_END_FIELDS)}")
            for name in _END_FIELDS}


_SEGMENT_BYTES = Segments.empty(1).nbytes()
