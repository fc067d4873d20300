"""Need-driven tracing: trace an object only at the pixel samples and times some effect can use.

Each effect declares where it can emit (EffectDecl.emits): a list of needs (t_lo, t_hi, rects),
rects an (m, 4) array of half-open pixel rectangles (x0, y0, x1, y1) or None for anywhere.
INSTANT and MOTION_BLUR need their window, STROBOSCOPIC its strobe instants, each where its own object
is per TAO interval (effects.builtin.common.footprint_needs), SPEED_LINES thin boxes along its seeds'
screen paths (effects.builtin).  An object whose effects do
not all declare (a node or scripted program, an effect type without `emits`), whose list has a time
modifier (TIME_SHIFT: the effects after it see shifted times), or that is static, needs everything:
its windows anywhere (object_needs returns None).

Visibility is decided per pixel sample over time across all objects (tao.visibility: the nearest
surface at each instant), so a need holds for every object: object A must be traced at (sample, t)
wherever any object's effect may emit at (sample, t), or A would no longer hide what is behind it
there.  Every need is widened to the whole bins of the dt grid it touches (pad_to_bins): a fragment's
part lies in one bin, and a trace cut at bin edges gives those bins' fragments exactly, so every
fragment an effect can read, and the visibility among them (which at an instant depends only on the
pieces under the ray at that instant), is the same as a full trace's.

required_windows (effects.windows) stays the union of the windows: it decides the TAO sampling.
needed_segments then keeps, of what was traced, the segments some effect can read: those that
touch a need on a finer grid (tiles of FINE_TILE pixels, single bins), so fragments are made only
for them.  A segment dropped lies wholly outside every need at its pixel sample, so every segment
under the ray at a needed instant is kept and the visibility there is the same; an effect emits
only at needed (sample, time), where its fragments are those of a full trace.

tile_windows answers, for one pixel rectangle, the windows an object must be traced over there;
trace_plan turns the needs into a few kernel passes for the whole image (one everywhere, one per
time block over the rectangles the block's needs cover), disjoint in time at every pixel sample.
"""
from __future__ import annotations

import math

import numpy as np

from .api import EmitInputs, get_effect
from .seeds import SeedError
from .windows import effect_window, merge_ranges

# time blocks of trace_plan, in frames (rounded to whole bins): a pixel sample near a seed path is
# traced over the blocks its needs touch, so shorter blocks trace less time but make more regions;
# and needs are merged on a grid of TILE pixels: smaller tiles trace fewer samples in more
# rectangles, and each rectangle costs a kernel call (numba argument dispatch).  The values below
# were the fastest of those measured (docs/PERFORMANCE.md).
BLOCK_FRAMES = 0.5
TILE = 8
# the grid of needed_segments: tiles of FINE_TILE pixels and single time bins (no kernel calls: a
# mask per band of rows); at most FINE_CELLS cells over the image, else a coarser tile
FINE_TILE = 4
FINE_CELLS = 1 << 25
# the largest tile mask of one object's TAO intervals (tiles x intervals bytes; interval_mask): an
# object sampled more densely than that gets the plan's regions instead
MASK_BYTES = 1 << 26


class NeedError(ValueError):
    """A declaration that returned something unusable; the message names object, effect and fix."""


def pad_to_bins(lo: float, hi: float, dt: float) -> tuple:
    """[lo, hi] widened to the whole bins of the grid k*dt it touches (at least one); the ends are the
    products float(k) * dt, the bin edges tao.fragments computes (with its correction of a division
    that rounds across an edge), so a trace cut there gives the bins' fragments bit for bit."""
    k0 = float(math.floor(lo / dt))
    if k0 * dt > lo:
        k0 -= 1.0
    k1 = float(math.ceil(hi / dt))
    if k1 * dt < hi:
        k1 += 1.0
    k1 = max(k1, k0 + 1.0)
    return (k0 * dt, k1 * dt)


def _intersect(a: list, b: list) -> list:
    """Intersection of two merged lists of closed ranges (instants kept)."""
    out = []
    i = j = 0
    while i < len(a) and j < len(b):
        lo, hi = max(a[i][0], b[j][0]), min(a[i][1], b[j][1])
        if lo <= hi:
            out.append((lo, hi))
        if a[i][1] < b[j][1]:
            i += 1
        else:
            j += 1
    return merge_ranges(out)


def _subtract(a: list, b: list) -> list:
    """a minus b (merged closed ranges; the cut ends are kept, so pieces abut b)."""
    out = []
    for lo, hi in a:
        cur = lo
        for blo, bhi in b:
            if bhi < cur or blo > hi:
                continue
            if blo > cur:
                out.append((cur, blo))
            cur = max(cur, bhi)
        if cur < hi:
            out.append((cur, hi))
    return out


def _check_need(need, what: str):
    try:
        lo, hi, rects = need
        lo, hi = float(lo), float(hi)
    except (TypeError, ValueError):
        raise NeedError(f"{what}: each need must be (t_lo, t_hi, rects), got {need!r}")
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise NeedError(f"{what}: need times must be finite with t_lo <= t_hi, got ({lo}, {hi})")
    if rects is not None:
        r = np.asarray(rects)
        if r.ndim != 2 or r.shape[1] != 4 or not np.issubdtype(r.dtype, np.number) \
                or not np.all(np.isfinite(r)):
            raise NeedError(f"{what}: need rects must be an (m, 4) array of pixel rectangles "
                            f"(x0, y0, x1, y1), or None for anywhere; got shape {r.shape}")
        rects = np.floor(r).astype(np.int64)
    return lo, hi, rects


def object_needs(name: str, effects, frame: float, dt: float, camera, motion, seeds_for=None,
                 warnings=None):
    """The needs of one object's enabled effects, (t_lo, t_hi, rects) each padded to bins, or None
    when the object needs everything (see the module doc).  seeds_for(inst, params) -> the effect's
    seeds (effects.seeds.SeedFn) for an effect with a seed_mode parameter.  A declaration that fails
    or returns something unusable gives None (full tracing, which is always right) and a sentence in
    `warnings`."""
    if motion is None or motion.n_samples < 2:
        return None
    out = []
    for inst in effects:
        if not getattr(inst, "enabled", True):
            continue
        decl = get_effect(inst.type_id)
        if getattr(inst, "program", None) is not None or decl.modifies_time or decl.emits is None:
            return None
        what = f"object '{name}', effect '{inst.name or inst.type_id}'"
        try:
            params = decl.resolve(inst.params)
            seeds = seeds_for(inst, params) if (seeds_for is not None and "seed_mode" in params) else None
            inp = EmitInputs(current_time=float(frame), window=effect_window(inst, frame, dt), camera=camera,
                             dt=float(dt), motion=motion, seeds=seeds)
            needs = decl.emits(params, inp)
            if needs is None:
                return None
            for need in needs:
                lo, hi, rects = _check_need(need, what)
                out.append(pad_to_bins(lo, hi, dt) + (rects,))
        except Exception as err:   # noqa: BLE001 - any failure falls back to full tracing
            # no seeds on this object's surface: its effect program meets the same error and the
            # renderer reports it once (the object then renders without effects), so no warning here
            if warnings is not None and not isinstance(err, SeedError):
                warnings.append(f"{what}: its emit region could not be used ({err}); the object is traced "
                                f"everywhere over its windows instead (slower, same image)")
            return None
    return out


def scene_needs(per_object: list, windows: list, dt: float) -> list:
    """All objects' needs together (what every object must be traced for): per_object[i] the needs of
    object i (None: everything, i.e. its windows anywhere), windows[i] its required windows (None:
    not traced)."""
    out = []
    for needs, w in zip(per_object, windows):
        if w is None:
            continue
        if needs is None:
            out.extend(pad_to_bins(lo, hi, dt) + (None,) for lo, hi in w)
        else:
            out.extend(needs)
    return out


def _hits(rects, rect) -> bool:
    x0, y0, x1, y1 = rect
    r = rects
    return bool(np.any((r[:, 0] < x1) & (r[:, 2] > x0) & (r[:, 1] < y1) & (r[:, 3] > y0)))


def tile_windows(needs: list, rect, windows: list) -> list:
    """The windows an object with required windows `windows` must be traced over in the pixel
    rectangle rect = (x0, y0, x1, y1) (half-open): its windows cut to the needs (scene_needs) that
    are anywhere or have a rectangle meeting rect."""
    times = [(lo, hi) for lo, hi, rects in needs if rects is None or _hits(rects, rect)]
    return _intersect(merge_ranges(windows), merge_ranges(times))


def _mask_rects(mask: np.ndarray, tile: int, width: int, height: int) -> list:
    """Disjoint pixel rectangles covering the True tiles: runs along each tile row, merged with the
    rows above while the runs are the same."""
    r, c = np.nonzero(mask)
    return _tile_rects(r, c, tile, width, height)


def _tile_rects(r: np.ndarray, c: np.ndarray, tile: int, width: int, height: int) -> list:
    """_mask_rects of the tiles (r[i], c[i]) (row-major order, as np.nonzero gives them): the runs
    of each tile row found at once, and only the rows where runs start or end visited."""
    out = []
    if r.shape[0] == 0:
        return out
    brk = np.ones(r.shape[0], bool)
    brk[1:] = (r[1:] != r[:-1]) | (c[1:] != c[:-1] + 1)
    st = np.flatnonzero(brk)
    en = np.append(st[1:], r.shape[0])
    run_r = r[st].tolist()
    run_c = list(zip(c[st].tolist(), (c[en - 1] + 1).tolist()))
    by_row: dict = {}
    for row, run in zip(run_r, run_c):
        by_row.setdefault(row, []).append(run)
    rows = sorted(set(by_row) | {row + 1 for row in by_row})
    open_runs: dict = {}    # (c0, c1) -> first tile row
    for row in rows:
        runs = set(by_row.get(row, ()))
        for run in list(open_runs):
            if run not in runs:
                r0 = open_runs.pop(run)
                out.append((run[0] * tile, r0 * tile, min(run[1] * tile, width), min(row * tile, height)))
        for run in runs:
            open_runs.setdefault(run, row)
    return out


def trace_plan(needs: list, windows: list, camera, dt: float, block: float = BLOCK_FRAMES,
               tile: int = TILE):
    """The kernel regions of one object (tao.kernel.trace_object(regions=...)): a list of
    (windows, rects) (rects None: the whole image), or None when its windows everywhere are needed
    (one ordinary trace).

    The first region traces the times needed anywhere (E) over the whole image.  The rest of the
    object's windows is cut into blocks of `block` frames on the bin grid; each tile of tile x tile
    pixels gets the blocks whose time some rectangle need meeting the tile overlaps, and the tiles
    with the same blocks form one region (their merged rectangles, over those blocks).  So every pixel
    sample is traced over disjoint times that together cover tile_windows there."""
    windows = merge_ranges(windows)
    if not windows:
        return None
    every = _intersect(windows, merge_ranges([(lo, hi) for lo, hi, r in needs if r is None]))
    if every == windows:
        return None
    regions = [(every, None)] if every else []
    regional = [(lo, hi, r) for lo, hi, r in needs if r is not None and r.shape[0]]
    rest = _subtract(windows, every)
    if not rest or not regional:
        return regions
    nb = max(1, int(round(block / dt)))
    blocks = []
    for lo, hi in rest:
        k = math.floor(lo / (nb * dt))
        while float(k * nb) * dt < hi:
            b0, b1 = max(lo, float(k * nb) * dt), min(hi, float((k + 1) * nb) * dt)
            k += 1
            if b1 > b0:
                blocks.append((b0, b1))
    if not blocks:
        return regions
    b_lo = np.array([b[0] for b in blocks])
    b_hi = np.array([b[1] for b in blocks])
    W, H = camera.width, camera.height
    ty, tx = -(-H // tile), -(-W // tile)
    mask = np.zeros((ty, tx, len(blocks)), bool)
    for nlo, nhi, rects in regional:
        # the blocks with time in common (a need padded to bins and a block share no bin when
        # they only touch)
        j0 = int(np.searchsorted(b_hi, nlo, side="right"))
        j1 = int(np.searchsorted(b_lo, nhi, side="left"))
        if j1 <= j0:
            continue
        r = rects.copy()
        np.clip(r[:, 0::2], 0, W, out=r[:, 0::2])
        np.clip(r[:, 1::2], 0, H, out=r[:, 1::2])
        r = r[(r[:, 2] > r[:, 0]) & (r[:, 3] > r[:, 1])]
        for x0, y0, x1, y1 in r.tolist():
            mask[y0 // tile:(y1 - 1) // tile + 1, x0 // tile:(x1 - 1) // tile + 1, j0:j1] = True
    flat = mask.reshape(ty * tx, len(blocks))
    touched = np.flatnonzero(flat.any(axis=1))
    if touched.shape[0] == 0:
        return regions
    keys, group = np.unique(np.packbits(flat[touched], axis=1), axis=0, return_inverse=True)
    group = np.asarray(group).ravel()
    # the tiles of each group, in increasing (row-major) order
    by_group = np.argsort(group, kind="stable")
    bounds = np.searchsorted(group[by_group], np.arange(keys.shape[0] + 1))
    for g in range(keys.shape[0]):
        tiles = touched[by_group[bounds[g]:bounds[g + 1]]]
        sel = flat[tiles[0]]
        win = merge_ranges([blocks[j] for j in np.flatnonzero(sel).tolist()])
        regions.append((win, _tile_rects(tiles // tx, tiles % tx, tile, W, H)))
    return regions


class NeedGrid:
    """A frame's needs (scene_needs) rasterised once over the whole image: tiles of `tile` pixels
    (counted from the image's corner) times single time bins, as cumulative counts over the bins of
    each tile, for needed_segments (every band reads its own rows) and interval_mask (the kernel's
    tile mask).  usable is False when the cells would exceed FINE_CELLS even at the coarsest tile
    (then needed_segments keeps everything and the plan's regions do the tracing)."""

    def __init__(self, needs: list, camera, dt: float, tile: int = FINE_TILE):
        self.dt = float(dt)
        self.width, self.height, self.spp = camera.width, camera.height, camera.samples
        self.every = merge_ranges([(lo, hi) for lo, hi, r in needs if r is None])
        regional = [(lo, hi, r) for lo, hi, r in needs if r is not None and r.shape[0]]
        self.regional = bool(regional)
        self.usable = True
        self.cum = None
        self.tile = tile
        if not regional:
            return
        W, H = self.width, self.height
        k_lo = np.array([round(lo / dt) for lo, _, _ in regional], np.int64)
        k_hi = np.array([max(round(hi / dt), round(lo / dt) + 1) for lo, hi, _ in regional], np.int64)
        self.kmin, self.nb = int(k_lo.min()), int(k_hi.max() - k_lo.min())
        nb = self.nb
        while -(-H // tile) * -(-W // tile) * nb > FINE_CELLS and tile < max(W, H):
            tile *= 2
        self.tile = tile
        if -(-H // tile) * -(-W // tile) * nb > FINE_CELLS:
            self.usable = False
            return
        ty, tx = -(-H // tile), -(-W // tile)
        self.tx, self.ty = tx, ty
        mask = np.zeros((ty, tx, nb), bool)
        for (lo, hi, rects), a, b in zip(regional, (k_lo - self.kmin).tolist(), (k_hi - self.kmin).tolist()):
            r = np.asarray(rects, np.int64).copy()
            np.clip(r[:, 0::2], 0, W, out=r[:, 0::2])
            np.clip(r[:, 1::2], 0, H, out=r[:, 1::2])
            r = r[(r[:, 2] > r[:, 0]) & (r[:, 3] > r[:, 1])]
            for x0, y0, x1, y1 in r.tolist():
                mask[y0 // tile:(y1 - 1) // tile + 1, x0 // tile:(x1 - 1) // tile + 1, a:b] = True
        self.cum = np.zeros((ty * tx, nb + 1), np.uint16 if nb < 2 ** 16 else np.int32)
        np.cumsum(mask.reshape(-1, nb), axis=1, out=self.cum[:, 1:])

    @property
    def nbytes(self) -> int:
        return 0 if self.cum is None else int(self.cum.nbytes)

    def mask_bytes(self, n_intervals: int) -> int:
        """Bytes of an interval_mask over n_intervals TAO intervals."""
        return 0 if self.cum is None else self.tx * self.ty * int(n_intervals)


def needed_segments(needs: list, camera, dt: float, rows, sample: np.ndarray, t0: np.ndarray, t1: np.ndarray,
                    tile: int = FINE_TILE, grid: NeedGrid | None = None):
    """Which of the segments (pixel sample, times [t0, t1]) of the pixel rows rows = (r0, r1) touch a
    need (scene_needs: (lo, hi, rects) padded to bins, rects None for anywhere): a bool mask, or None
    when all do.  Rectangle needs are rasterised onto tiles of `tile` pixels (counted from the image's
    corner, so the answer for a segment does not depend on the band) and single time bins; a
    segment touching a needed bin of its tile, or a need anywhere, is kept, with a margin of a part
    in 1e9 of its times (keeping more is always right: it is what the trace gave).  grid: the same
    needs' NeedGrid, made once for every band (else made here)."""
    n = int(sample.shape[0])
    if n == 0:
        return None
    if grid is None:
        grid = NeedGrid(needs, camera, dt, tile)
    tol = 1e-9 * max(1.0, float(np.max(np.abs(t1))), float(np.max(np.abs(t0))))
    keep = np.zeros(n, bool)
    for lo, hi in grid.every:
        keep |= (t0 <= hi + tol) & (t1 >= lo - tol)
    if not grid.regional or keep.all():
        return None if keep.all() else keep
    if not grid.usable:
        return None
    W, tile, tx, nb = grid.width, grid.tile, grid.tx, grid.nb
    # only the segments no need anywhere kept
    rest = np.flatnonzero(~keep)
    pix = sample[rest] // camera.samples
    at = ((pix // W // tile) * tx + (pix % W) // tile) * (nb + 1)
    del pix
    flat = grid.cum.reshape(-1)
    b0 = np.clip(np.floor((t0[rest] - tol) / dt).astype(np.int64) - grid.kmin, 0, nb)
    b1 = np.clip(np.floor((t1[rest] + tol) / dt).astype(np.int64) - grid.kmin + 1, 0, nb)
    keep[rest] = flat[at + b1] > flat[at + b0]
    return None if keep.all() else keep


def interval_mask(grid: NeedGrid, times: np.ndarray):
    """The kernel's tile mask (tao.kernel.trace_object(mask=)) of an object whose TAO samples are at
    `times`: (M, tile), M[tile, g] = 1 where interval g = [times[g], times[g + 1]] (widened by a part in
    1e9) touches a needed bin of that tile or a need anywhere, so that every segment needed_segments
    keeps lies in needed intervals of its tile (a segment lies inside its intervals); None when the
    grid is not usable, has no rectangle needs (then the windows are needed everywhere) or the mask
    would take more than MASK_BYTES."""
    if not grid.usable or grid.cum is None or grid.mask_bytes(np.shape(times)[0] - 1) > MASK_BYTES:
        return None
    t = np.asarray(times, np.float64)
    tol = 1e-9 * max(1.0, float(np.max(np.abs(t))))
    a, b = t[:-1], t[1:]
    dt, nb = grid.dt, grid.nb
    b0 = np.clip(np.floor((a - tol) / dt).astype(np.int64) - grid.kmin, 0, nb)
    b1 = np.clip(np.floor((b + tol) / dt).astype(np.int64) - grid.kmin + 1, 0, nb)
    M = (grid.cum[:, b1] > grid.cum[:, b0]).view(np.uint8)
    for lo, hi in grid.every:
        M[:, (a <= hi + tol) & (b >= lo - tol)] = 1
    return np.ascontiguousarray(M), grid.tile
