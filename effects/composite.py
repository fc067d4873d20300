"""Compositing of emitted fragments (DESIGN.md §6, paper §4.6).

Per pixel sample, all emitted fragments (of every object and effect, plus the instant render of the
objects without effects) are taken front to back by depth; coverage accumulates and is clamped at 1
by trimming the fragment that crosses 1; colour = sum coverage * colour (premultiplied), alpha =
sum coverage.

Order independence.  The sort key is (sample, depth, then the layer, object, time, coverage and
colour of the fragment): every field that can change the result.  Two fragments that agree on all
keys are interchangeable, so any permutation of the input gives a bit-identical result.  The sort is
that nine-key lexsort's permutation, made by the compiled two-key sort (effects/sorting.py) on
(sample, depth) and then on (layer and object packed in one integer, time) within the runs that tie,
numpy's lexsort only for what still ties (front_to_back_order); the running sums per sample
are one compiled sequential pass over the sorted rows, so each sample's sum is accumulated exactly
as a per-sample loop would (a global cumsum minus group offsets would lose ~eps * total coverage,
far above the 1e-9 the analytic tests need).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..tao._numba import njit
from .sorting import lex_order


class CompositeError(ValueError):
    """Emitted fragments that cannot be composited; the message names the producer and the fix."""


@dataclass
class EmittedSet:
    """All emitted fragments of a frame, flattened: one row per fragment.

    sample   (n,) int64 pixel sample index
    depth    (n,) float64 compositing depth
    coverage (n,) float64 in [0, 1]
    color    (n, 3) float64 scene-linear RGB (not premultiplied)
    layer    (n,) int32 index into `layer_names` (the effect layer that emitted it)
    obj      (n,) int32 object index
    time     (n,) float64 fragment time (a tie-break key only)
    """

    sample: np.ndarray
    depth: np.ndarray
    coverage: np.ndarray
    color: np.ndarray
    layer: np.ndarray
    obj: np.ndarray
    time: np.ndarray

    def __len__(self) -> int:
        return int(self.sample.shape[0])

    @classmethod
    def empty(cls) -> "EmittedSet":
        return cls(np.zeros(0, np.int64), np.zeros(0), np.zeros(0), np.zeros((0, 3)),
                   np.zeros(0, np.int32), np.zeros(0, np.int32), np.zeros(0))

    @classmethod
    def concat(cls, parts) -> "EmittedSet":
        parts = [p for p in parts if len(p)]
        if not parts:
            return cls.empty()
        return cls(*(np.concatenate([getattr(p, f) for p in parts])
                     for f in ("sample", "depth", "coverage", "color", "layer", "obj", "time")))

    def check(self, n_samples: int, what: str = "emitted fragments") -> None:
        n = len(self)
        for name in ("depth", "coverage", "layer", "obj", "time"):
            if getattr(self, name).shape != (n,):
                raise CompositeError(f"{what}: '{name}' must have shape ({n},), got {getattr(self, name).shape}")
        if self.color.shape != (n, 3):
            raise CompositeError(f"{what}: 'color' must have shape ({n}, 3), got {self.color.shape}")
        if n == 0:
            return
        if self.sample.min() < 0 or self.sample.max() >= n_samples:
            raise CompositeError(f"{what}: pixel sample indices must lie in [0, {n_samples})")
        for name in ("depth", "coverage", "time"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise CompositeError(f"{what}: '{name}' contains NaN or inf; the effect program must emit finite values")
        if not np.all(np.isfinite(self.color)):
            raise CompositeError(f"{what}: 'color' contains NaN or inf; check the material and lights")
        if self.coverage.min() < 0.0 or self.coverage.max() > 1.0:
            raise CompositeError(f"{what}: coverage must lie in [0, 1], found "
                                 f"{self.coverage.min():g}..{self.coverage.max():g}")


def _full_key_order(em: EmittedSet, rows: np.ndarray) -> np.ndarray:
    c = em.color[rows]
    # np.lexsort: the last key is the primary one
    return np.lexsort((c[:, 2], c[:, 1], c[:, 0], em.coverage[rows], em.time[rows], em.obj[rows],
                       em.layer[rows], em.depth[rows], em.sample[rows]))


def _tied_order(em: EmittedSet, rows: np.ndarray, run: np.ndarray) -> np.ndarray | None:
    """_full_key_order(em, rows) for rows that lie in runs of equal (sample, depth), given each row's
    run number `run` (non-decreasing from 0, in the order of the runs): the runs keep their places, so
    the order within them is by (layer, object, time), packed as (run, layer, object) into one integer
    and sorted with time by effects.sorting.lex_order (the two-key sort), and then by the remaining
    keys (coverage, colour) only where those three tie too.  The same permutation as the nine-key
    lexsort (both are stable: rows equal on every key keep their order).  None when the packed key
    would not fit an int64 (object or layer numbers billions apart)."""
    lay = em.layer[rows].astype(np.int64)
    obj = em.obj[rows].astype(np.int64)
    l0, o0 = int(lay.min()), int(obj.min())
    n_lay, n_obj = int(lay.max()) - l0 + 1, int(obj.max()) - o0 + 1
    if (int(run[-1]) + 1) * n_lay * n_obj >= 1 << 62:
        return None
    key = run * (n_lay * n_obj)
    if n_lay > 1:
        key += (lay - l0) * n_obj
    if n_obj > 1:
        key += obj - o0
    time = em.time[rows]
    sub = lex_order(key, time)
    k, t = key[sub], time[sub]
    eq = (k[1:] == k[:-1]) & (t[1:] == t[:-1])
    if eq.any():
        tied = np.zeros(sub.shape[0], dtype=bool)
        tied[1:] |= eq
        tied[:-1] |= eq
        pos = np.flatnonzero(tied)
        r = sub[pos]
        c = em.color[rows[r]]
        # np.lexsort: the last key is the primary one; (key, time) keep the groups apart and in place
        sub[pos] = r[np.lexsort((c[:, 2], c[:, 1], c[:, 0], em.coverage[rows[r]], t[pos], k[pos]))]
    return sub


def front_to_back_order(em: EmittedSet) -> np.ndarray:
    """The permutation sorting by (sample, depth) with the value tie-break described in the module doc.

    Sorting by the two primary keys first and then fully sorting only the runs of equal (sample,
    depth) gives the same permutation as one nine-key lexsort (the runs are contiguous and already
    in place), at a quarter of the cost when ties are rare.  The two-key sort is
    effects.sorting.lex_order: np.lexsort((depth, sample))'s permutation, by a compiled counting
    sort on the sample and a sort of each sample's few fragments by depth.  The tied runs (on a flat
    object facing the camera every fragment ties: they lie at one depth) are ordered by
    _tied_order: (run, layer, object) packed in one integer and time, by the same two-key sort, and
    the remaining keys only where those tie too (the nine-key np.lexsort of them took 0.06 s of a
    0.29 s render of the accuracy report's square, docs/PERFORMANCE.md)."""
    order = lex_order(em.sample, em.depth)
    s, d = em.sample[order], em.depth[order]
    eq = (s[1:] == s[:-1]) & (d[1:] == d[:-1])
    if eq.any():
        tied = np.zeros(order.shape[0], dtype=bool)
        tied[1:] |= eq
        tied[:-1] |= eq
        pos = np.flatnonzero(tied)
        rows = order[pos]
        # a tied position starts a run unless it continues the one before it (eq[p - 1])
        cont = np.zeros(pos.shape[0], dtype=bool)
        cont[1:] = eq[pos[1:] - 1]
        run = np.cumsum(~cont) - 1
        sub = _tied_order(em, rows, run)
        order[pos] = rows[_full_key_order(em, rows) if sub is None else sub]
    return order


@njit(cache=True, nogil=True)
def _scan(sample, coverage, color, depth, include, contribute, n_samples):
    # rgb in columns 0..2, alpha in column 3: one array, which rgba() hands on without a copy
    out = np.zeros((n_samples, 4))
    acc = np.zeros(n_samples)          # coverage accumulated, contributing or not (holdout)
    nearest = np.full(n_samples, np.inf)
    for i in range(sample.shape[0]):
        if not include[i]:
            continue
        p = sample[i]
        room = 1.0 - acc[p]
        if room <= 0.0:
            continue
        c = coverage[i]
        if c <= 0.0:
            continue
        if c >= room:
            c = room        # the fragment that crosses 1 is trimmed: the sample is now full
            acc[p] = 1.0
        else:
            acc[p] += c
        if contribute[i]:
            out[p, 3] += c
            out[p, 0] += c * color[i, 0]
            out[p, 1] += c * color[i, 1]
            out[p, 2] += c * color[i, 2]
            if nearest[p] == np.inf:
                nearest[p] = depth[i]
    # a + (1 - a) can round to 1 + ulp; coverage never exceeds 1
    for p in range(n_samples):
        if out[p, 3] > 1.0:
            out[p, 3] = 1.0
    return out, nearest


class Compositor:
    """Sorts the emitted fragments of a frame once and composites any subset of them."""

    def __init__(self, emitted: EmittedSet, n_samples: int):
        emitted.check(n_samples)
        self.n_samples = int(n_samples)
        order = front_to_back_order(emitted)
        self.sample = np.ascontiguousarray(emitted.sample[order], dtype=np.int64)
        self.coverage = np.ascontiguousarray(emitted.coverage[order], dtype=np.float64)
        self.color = np.ascontiguousarray(emitted.color[order], dtype=np.float64)
        self.depth = np.ascontiguousarray(emitted.depth[order], dtype=np.float64)
        self.layer = emitted.layer[order]
        self.order = order
        self._full = None       # the composite of every fragment (scan array, nearest), made once

    def composite(self, include: np.ndarray | None = None, contribute: np.ndarray | None = None):
        """(rgb (P, 3) premultiplied, alpha (P,), nearest depth (P,) with inf where nothing).

        include: rows taking part (default all).  contribute: rows whose colour and alpha count;
        included rows that do not contribute still take up coverage (a holdout).  The composite of
        every fragment (both None) is made once and shared, read-only: a layer that holds every
        fragment (one effect type in the frame) is the same scan."""
        if include is None and contribute is None and self._full is not None:
            out, nearest = self._full
            return out[:, :3], out[:, 3], nearest
        n = self.sample.shape[0]
        inc = np.ones(n, bool) if include is None else np.ascontiguousarray(include, dtype=bool)
        con = np.ones(n, bool) if contribute is None else np.ascontiguousarray(contribute, dtype=bool)
        out, nearest = _scan(self.sample, self.coverage, self.color, self.depth, inc, con, self.n_samples)
        if include is None and contribute is None:
            out.flags.writeable = False
            nearest.flags.writeable = False
            self._full = (out, nearest)
        return out[:, :3], out[:, 3], nearest

    def layer_composite(self, layer_index: int, holdout: bool = False):
        """The composite restricted to one layer's fragments; with holdout, every other fragment in
        front still blocks coverage but adds nothing."""
        return self._restricted(self.layer == layer_index, holdout)

    def subset_composite(self, mask: np.ndarray, holdout: bool = False):
        """layer_composite for any subset of the emitted fragments: mask (n,) bool in the order they
        were given (not the compositing order)."""
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != self.order.shape:
            raise CompositeError(f"subset mask must have shape {self.order.shape}, got {mask.shape}")
        return self._restricted(mask[self.order], holdout)

    def _restricted(self, mine: np.ndarray, holdout: bool):
        if not mine.any():
            # nothing of the subset contributes: what the scan gives (zeros, no depth) without it.
            # Most layers of a frame are empty: their zeros are read-only broadcasts of one value,
            # no memory (reading even never-written pages of np.zeros faults each of them in: 2-10 ms
            # per (P, 4) layer on the square at 16 spp), and rgba() keeps them so
            # (strides all 0: numpy's any() then runs one inner loop over them, 0.5 ms, not 2 ms)
            n = self.n_samples
            zero = np.float64(0.0)
            return np.broadcast_to(zero, (n, 3)), np.broadcast_to(zero, (n,)), np.full(n, np.inf)
        if mine.all():
            return self.composite()     # every fragment is the subset's: the full composite, held out or not
        if holdout:
            return self.composite(include=None, contribute=mine)
        return self.composite(include=mine, contribute=mine)


def composite(emitted: EmittedSet, n_samples: int):
    """One-shot composite of all fragments: (rgb (P, 3), alpha (P,), nearest depth (P,))."""
    return Compositor(emitted, n_samples).composite()


def over_background(rgb: np.ndarray, alpha: np.ndarray, world_color, transparent: bool) -> np.ndarray:
    """(P, 4) premultiplied RGBA: the world colour fills the remaining coverage with alpha 1, or the
    background stays empty (alpha 0) when the film is transparent."""
    out = np.empty((rgb.shape[0], 4))
    if transparent:
        out[:, :3] = rgb
        out[:, 3] = alpha
    else:
        # rgb + (1 - alpha) * world: numpy's (P, 3) broadcasts run an inner loop of 3; one compiled
        # pass does the same operations in the same order (the same bits)
        _over(np.asarray(rgb, dtype=np.float64), np.asarray(alpha, dtype=np.float64),
              np.ascontiguousarray(np.broadcast_to(np.asarray(world_color, dtype=np.float64), (3,))), out)
    return out


@njit(cache=True, nogil=True)
def _over(rgb, alpha, world, out):
    for p in range(out.shape[0]):
        rest = 1.0 - alpha[p]
        for c in range(3):
            out[p, c] = rgb[p, c] + rest * world[c]
        out[p, 3] = 1.0


def rgba(rgb: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """(P, 4) premultiplied RGBA of a layer without background: the array itself when rgb and alpha
    are its columns (as Compositor's composites give them), a read-only broadcast of one row when both
    are constant broadcasts (an empty layer's zeros), else a new array."""
    if rgb.ndim == 2 and rgb.shape[0] and rgb.strides[0] == 0 and alpha.strides == (0,) \
            and alpha.shape == rgb.shape[:1] and rgb.dtype == alpha.dtype:
        # every row the same (an empty layer's broadcast zeros): a broadcast of the one row they hold
        row = np.concatenate([rgb[0], alpha[:1]])
        shape = (rgb.shape[0], rgb.shape[1] + 1)
        if np.all(row == row[0]) and np.all(np.signbit(row) == np.signbit(row[0])):
            return np.broadcast_to(row[0], shape)       # one value, bit for bit: strides all 0
        return np.broadcast_to(row, shape)
    base = rgb.base
    if (base is not None and base is alpha.base and isinstance(base, np.ndarray) and base.ndim == 2
            and base.shape == (rgb.shape[0], 4) and base.dtype == rgb.dtype == alpha.dtype
            and rgb.shape == (base.shape[0], 3) and rgb.strides == base.strides
            and rgb.__array_interface__["data"][0] == base.__array_interface__["data"][0]
            and alpha.strides == (base.strides[0],)
            and alpha.__array_interface__["data"][0] == base.__array_interface__["data"][0] + 3 * base.itemsize):
        return base
    return np.concatenate([rgb, alpha[:, None]], axis=1)
