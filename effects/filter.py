"""The pixel filter: pixel samples -> pixels (DESIGN.md §6).

BOX: the plain average of each pixel's own samples (Blender's box filter of width 1).
BLACKMAN_HARRIS: each sample is splatted to every pixel whose centre lies within width / 2 in x and
in y, with the separable weight bh(dx) * bh(dy), where bh is the 4-term Blackman-Harris window of
full width `width` pixels (Cycles' filter_func_blackman_harris, centred: bh(0) = 1, bh(+-w/2) ~ 6e-5);
each pixel is then divided by the sum of the weights it received, so the weights are normalised and a
constant image stays constant, also at the borders.  A pixel that received no weight (a filter
narrower than the sample spacing) falls back to the box average of its own samples.
"""
from __future__ import annotations

import numpy as np

from ..tao._numba import njit, prange, serial_below

_BH = (0.35875, 0.48829, 0.14128, 0.01168)


def blackman_harris(x: np.ndarray, width: float) -> np.ndarray:
    """Centred Blackman-Harris window of full width `width`, zero for |x| >= width / 2."""
    x = np.asarray(x, dtype=np.float64)
    c = np.cos(2.0 * np.pi * x / width)
    c2 = 2.0 * c * c - 1.0
    w = _BH[0] + _BH[1] * c + _BH[2] * c2 + _BH[3] * (c * (2.0 * c2 - 1.0))     # as _bh: one cosine
    return np.where(np.abs(x) < 0.5 * width, w, 0.0)


def box_filter(values: np.ndarray, camera, rows: int | None = None) -> np.ndarray:
    """(P, C) sample values -> (H, W, C) per-pixel mean (row 0 = bottom); rows: the number of pixel
    rows the values cover (default the camera's height)."""
    h, w, s = camera.height if rows is None else int(rows), camera.width, camera.samples
    v = np.asarray(values, dtype=np.float64).reshape(h, w, s, -1)
    return v.sum(axis=2) / s


@njit(cache=True, nogil=True)
def _bh(x, width):
    if abs(x) >= 0.5 * width:
        return 0.0
    # cos 2a and cos 3a from cos a (Chebyshev: 2c^2 - 1 and c (2 cos 2a - 1)): one cosine, not three
    c = np.cos(2.0 * np.pi * x / width)
    c2 = 2.0 * c * c - 1.0
    return 0.35875 + 0.48829 * c + 0.14128 * c2 + 0.01168 * (c * (2.0 * c2 - 1.0))


def _splat(vals, pos, yoff, h, w, width, reach, o0, o1, gstart):
    """(out, has) of _splat_into for the output rows o0..o1-1, its arrays allocated here."""
    n, k, ng = vals.shape[0], 2 * reach + 1, gstart.shape[0] - 1
    out = np.empty((o1 - o0, w, vals.shape[1]))
    has = np.empty((o1 - o0, w), np.bool_)
    _splat_into(vals, pos, yoff, h, w, width, reach, o0, o1, gstart,
                np.empty(n, np.int64), np.empty(n, np.int64), np.empty((n, k)), np.empty((n, k)),
                np.empty((n, ng), np.bool_), out, has)
    return out, has


@njit(cache=True, parallel=True, nogil=True)
def _splat_into(vals, pos, yoff, h, w, width, reach, o0, o1, gstart, bx, by, wx, wy, busy, out, has):
    # Each sample's weights first (in parallel), then gathered by output pixel row, the rows o0..o1-1
    # in parallel: row py takes, in sample order, every sample whose splat reaches it, and is
    # normalised as soon as it is complete.  Each pixel's sums are accumulated in sample order, as
    # one sequential pass over the samples would (the same bits on every run and for any number of
    # threads).  The channels come in groups (gstart: a layer's columns): a sample's group whose
    # channels are all zero adds nothing to the sums (adding the +0.0 products changes no bit) and
    # is skipped.  Sample positions are taken yoff rows down (a band's rows counted from its first).
    # Writes the rows' normalised values into out (o1 - o0, w, nc) and whether each pixel received
    # weight into has; bx, by (n,), wx, wy (n, 2 reach + 1) and busy (n, groups) are its scratch.  The
    # caller allocates all of them with numpy: an array numba allocates is faulted in 4 KiB page by
    # page, numpy's large ones come on transparent huge pages where the system offers them.
    nc = vals.shape[1]
    n = vals.shape[0]
    k = 2 * reach + 1
    ng = gstart.shape[0] - 1
    per_row = n // h if h > 0 else 0
    for p in prange(n):
        y = pos[p, 1] - yoff
        bx[p] = int(np.floor(pos[p, 0]))
        by[p] = int(np.floor(y))
        for j in range(k):
            wx[p, j] = _bh(bx[p] + (j - reach) + 0.5 - pos[p, 0], width)
            wy[p, j] = _bh(by[p] + (j - reach) + 0.5 - y, width)
        for g in range(ng):
            busy[p, g] = False
            for c in range(gstart[g], gstart[g + 1]):
                if vals[p, c] != 0.0:       # NaN too
                    busy[p, g] = True
                    break
    # samples are stored row by row; `dev` bounds how far a sample's pixel row is from its block's
    dev = 0
    for p in range(n):
        d = abs(by[p] - p // per_row)
        if d > dev:
            dev = d
    # the rows in blocks, one pair of sum rows per block (allocated once, zeroed per row: a fresh
    # pair per row was an allocation, and its page faults, per output row)
    n_rows = o1 - o0
    n_blk = min(n_rows, 64)
    for blk in prange(n_blk):
        num = np.empty((w, nc))
        den = np.empty(w)
        for py in range(o0 + blk * n_rows // n_blk, o0 + (blk + 1) * n_rows // n_blk):
            num[:, :] = 0.0
            den[:] = 0.0
            r0 = max(0, py - reach - dev)
            r1 = min(h, py + reach + dev + 1)
            for p in range(r0 * per_row, r1 * per_row):
                ky = py - by[p] + reach
                if ky < 0 or ky >= k:
                    continue
                wyk = wy[p, ky]
                if wyk == 0.0:
                    continue
                for kx in range(k):
                    px = bx[p] + kx - reach
                    if px < 0 or px >= w or wx[p, kx] == 0.0:
                        continue
                    wt = wx[p, kx] * wyk
                    den[px] += wt
                    for g in range(ng):
                        if busy[p, g]:
                            for c in range(gstart[g], gstart[g + 1]):
                                num[px, c] += wt * vals[p, c]
            r = py - o0
            for px in range(w):
                has[r, px] = den[px] > 0.0
                for c in range(nc):
                    out[r, px, c] = num[px, c] / den[px] if den[px] > 0.0 else 0.0


def splat_bytes(reach: int) -> int:
    """Bytes per pixel sample the Blackman-Harris splat holds besides its input and output: each
    sample's pixel, its 2 x (2 reach + 1) weights and which of its column groups (up to 8 layers
    counted) hold something."""
    return 24 + 16 * (2 * int(reach) + 1)


def filter_reach(kind: str, width: float) -> int:
    """Pixel rows a sample reaches beyond its own row: the rows of samples pixel_filter needs above
    and below the rows it writes (0 for BOX)."""
    return int(np.ceil(0.5 * width)) if kind in ("BLACKMAN_HARRIS", "BLACKMAN-HARRIS") else 0


def blackman_harris_filter(values: np.ndarray, camera, width: float, positions: np.ndarray | None = None,
                           sample_rows=None, out_rows=None, groups=None) -> np.ndarray:
    """(P, C) sample values -> (H, W, C), splatting with normalised Blackman-Harris weights.
    sample_rows=(s0, s1): the values (and positions) are those of the pixel rows s0..s1-1 only; the
    result is then the pixel rows out_rows=(o0, o1) (default sample_rows), which need s0 <= o0 - reach
    and o1 + reach <= s1 (filter_reach; clipped to the image): the same bits as those rows of the
    whole image's filter, since a pixel's sums are accumulated in sample order either way.
    groups: the first column of each group of columns and then the number of columns (a layer's
    RGBA side by side with others', filter_planes): a sample's group that holds only zeros is not
    splatted (the same bits); default one group."""
    if not (width > 0 and np.isfinite(width)):
        raise ValueError(f"pixel filter width must be a positive number of pixels, got {width}")
    w = camera.width
    reach = int(np.ceil(0.5 * width))
    s0, s1 = (0, camera.height) if sample_rows is None else (int(sample_rows[0]), int(sample_rows[1]))
    o0, o1 = (s0, s1) if out_rows is None else (int(out_rows[0]), int(out_rows[1]))
    if not (s0 <= o0 <= o1 <= s1 and (s0 == 0 or s0 <= o0 - reach) and (s1 == camera.height or o1 + reach <= s1)):
        raise ValueError(f"pixel filter: output rows {o0}..{o1} need the sample rows {max(o0 - reach, 0)}.."
                         f"{min(o1 + reach, camera.height)} (filter reach {reach}), got {s0}..{s1}")
    h = s1 - s0
    vals = np.ascontiguousarray(np.asarray(values, dtype=np.float64).reshape(h * w * camera.samples, -1))
    if positions is None:
        positions = camera.sample_positions(rows=(s0, s1))
    # rows counted from s0 (in the splat: subtracting a whole number of rows is exact, and so is
    # every weight)
    pos = np.ascontiguousarray(positions, dtype=np.float64)
    gstart = np.array([0, vals.shape[1]] if groups is None else groups, dtype=np.int64)
    with serial_below(vals.shape[0]):
        out, has = _splat(vals, pos, float(s0), h, w, float(width), reach, o0 - s0, o1 - s0, gstart)
    if not has.all():
        box = box_filter(vals, camera, rows=h)[o0 - s0:o1 - s0]
        out[~has] = box[~has]
    return out


def pixel_filter(values: np.ndarray, camera, kind: str = "BOX", width: float = 1.5,
                 positions: np.ndarray | None = None, sample_rows=None, out_rows=None, groups=None) -> np.ndarray:
    """Filter (P, C) pixel-sample values into an (H, W, C) image (row 0 = bottom).  Each channel is
    filtered on its own, so filtering channel groups apart gives the same bits; positions (the
    camera's sample_positions(), for BLACKMAN_HARRIS) may be passed to reuse them across calls.
    sample_rows=(s0, s1): values and positions of those pixel rows only; the result is the pixel
    rows out_rows=(o0, o1) (default sample_rows), bit-identical to those rows of the whole image's
    filter when the sample rows reach filter_reach rows beyond them (see blackman_harris_filter;
    groups: its column groups, the same bits whatever they are)."""
    if kind == "BOX":
        s0, s1 = (0, camera.height) if sample_rows is None else (int(sample_rows[0]), int(sample_rows[1]))
        o0, o1 = (s0, s1) if out_rows is None else (int(out_rows[0]), int(out_rows[1]))
        if not s0 <= o0 <= o1 <= s1:
            raise ValueError(f"pixel filter: output rows {o0}..{o1} outside the sample rows {s0}..{s1}")
        n = camera.width * camera.samples
        v = np.asarray(values)
        return box_filter(v.reshape(v.shape[0], -1)[(o0 - s0) * n:(o1 - s0) * n], camera, rows=o1 - o0)
    if kind in ("BLACKMAN_HARRIS", "BLACKMAN-HARRIS"):
        return blackman_harris_filter(values, camera, width, positions, sample_rows, out_rows, groups)
    raise ValueError(f"render settings: pixel filter must be 'BOX' or 'BLACKMAN_HARRIS', got {kind!r}")


def filter_planes(planes: list, camera, kind: str = "BOX", width: float = 1.5, positions: np.ndarray | None = None,
                  sample_rows=None, out_rows=None) -> list:
    """pixel_filter of each (P, C_k) plane in `planes` (the same arguments), in one pass over the
    samples: the planes that hold a non-zero value are filtered side by side as the channels of one
    array (each channel is filtered on its own, so the same bits as one call per plane, at one
    weight computation per sample instead of one per plane), and an all-zero plane (an effect layer
    nothing was emitted to) is the zeros its filter gives, without a pass."""
    s0, s1 = (0, camera.height) if sample_rows is None else (int(sample_rows[0]), int(sample_rows[1]))
    o0, o1 = (s0, s1) if out_rows is None else (int(out_rows[0]), int(out_rows[1]))
    flat = [np.asarray(v).reshape(np.asarray(v).shape[0], -1) for v in planes]
    busy = [k for k, v in enumerate(flat) if v.any()]
    out = [np.zeros((o1 - o0, camera.width, v.shape[1])) for v in flat]
    if busy:
        widths = [flat[k].shape[1] for k in busy]
        both = flat[busy[0]] if len(busy) == 1 else np.concatenate([flat[k] for k in busy], axis=1)
        res = pixel_filter(both, camera, kind, width, positions=positions, sample_rows=sample_rows,
                           out_rows=out_rows, groups=np.concatenate([[0], np.cumsum(widths)]))
        c = 0
        for k, n in zip(busy, widths):
            out[k] = res[..., c:c + n]
            c += n
    return out

