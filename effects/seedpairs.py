"""The (fragment, seed) pairs of the speed-line seed search (builtin._nearest_seed_culled), compiled.

Imported when a speed-line program runs, not when the add-on starts (numba).
"""
from __future__ import annotations

import numpy as np

from ..tao._numba import njit


@njit(cache=True, nogil=True)
def box_pairs(rows, pos, box_lo, box_hi):
    """(fragments, seeds): every pair of a fragment index r in rows and a seed s with pos[r] inside
    the seed's box box_lo[s] .. box_hi[s] (closed, all three axes; NaN is outside), in the order of
    rows, then of seeds: what np.nonzero over the (rows, seeds) grid of the three tests gives.  Two
    passes (count, then fill), so no (rows, seeds) grid is stored."""
    k = box_lo.shape[0]
    count = 0
    for i in range(rows.shape[0]):
        r = rows[i]
        x, y, z = pos[r, 0], pos[r, 1], pos[r, 2]
        for s in range(k):
            if box_lo[s, 0] <= x <= box_hi[s, 0] and box_lo[s, 1] <= y <= box_hi[s, 1] and \
                    box_lo[s, 2] <= z <= box_hi[s, 2]:
                count += 1
    fr = np.empty(count, np.int64)
    sj = np.empty(count, np.int64)
    at = 0
    for i in range(rows.shape[0]):
        r = rows[i]
        x, y, z = pos[r, 0], pos[r, 1], pos[r, 2]
        for s in range(k):
            if box_lo[s, 0] <= x <= box_hi[s, 0] and box_lo[s, 1] <= y <= box_hi[s, 1] and \
                    box_lo[s, 2] <= z <= box_hi[s, 2]:
                fr[at] = r
                sj[at] = s
                at += 1
    return fr, sj
