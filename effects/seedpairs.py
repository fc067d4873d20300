"""The (fragment, seed) pairs of the speed-line seed search (effects/builtin/speed_lines.py, _nearest_seed_culled), compiled.

Imported when a speed-line program runs, not when the add-on starts (numba).
"""
from __future__ import annotations

import numpy as np

from ..tao._numba import njit


@njit(cache=True, nogil=True)
def _scan(rows, pos, box_lo, box_hi, fr, sj, fill):
    """Count the pairs box_pairs describes; with fill, also write them into fr, sj."""
    at = 0
    for i in range(rows.shape[0]):
        r = rows[i]
        x, y, z = pos[r, 0], pos[r, 1], pos[r, 2]
        for s in range(box_lo.shape[0]):
            if box_lo[s, 0] <= x <= box_hi[s, 0] and box_lo[s, 1] <= y <= box_hi[s, 1] and \
                    box_lo[s, 2] <= z <= box_hi[s, 2]:
                if fill:
                    fr[at] = r
                    sj[at] = s
                at += 1
    return at


@njit(cache=True, nogil=True)
def box_pairs(rows, pos, box_lo, box_hi):
    """(fragments, seeds): every pair of a fragment index r in rows and a seed s with pos[r] inside
    the seed's box box_lo[s] .. box_hi[s] (closed, all three axes; NaN is outside), in the order of
    rows, then of seeds: what np.nonzero over the (rows, seeds) grid of the three tests gives.  Two
    passes (count, then fill), so no (rows, seeds) grid is stored."""
    none = np.empty(0, np.int64)
    count = _scan(rows, pos, box_lo, box_hi, none, none, False)
    fr = np.empty(count, np.int64)
    sj = np.empty(count, np.int64)
    _scan(rows, pos, box_lo, box_hi, fr, sj, True)
    return fr, sj
