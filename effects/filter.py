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
    a = 2.0 * np.pi * x / width
    w = _BH[0] + _BH[1] * np.cos(a) + _BH[2] * np.cos(2.0 * a) + _BH[3] * np.cos(3.0 * a)
    return np.where(np.abs(x) < 0.5 * width, w, 0.0)


def box_filter(values: np.ndarray, camera, rows: int | None = None) -> np.ndarray:
    """(P, C) sample values -> (H, W, C) per-pixel mean (row 0 = bottom); rows: the number of pixel
    rows the values cover (default the camera's height)."""
    h, w, s = camera.height if rows is None else int(rows), camera.width, camera.samples
    v = np.asarray(values, dtype=np.float64).reshape(h, w, s, -1)
    return v.sum(axis=2) / s


@njit(cache=True)
def _bh(x, width):
    if abs(x) >= 0.5 * width:
        return 0.0
    a = 2.0 * np.pi * x / width
    return 0.35875 + 0.48829 * np.cos(a) + 0.14128 * np.cos(2.0 * a) + 0.01168 * np.cos(3.0 * a)


@njit(cache=True, parallel=True)
def _splat(vals, pos, h, w, width, reach):
    # Each sample's weights first (in parallel), then gathered by output pixel row, the rows in
    # parallel: row py takes, in sample order, every sample whose splat reaches it.  Each pixel's
    # sums are accumulated in sample order, as one sequential pass over the samples would (the same
    # bits on every run and for any number of threads).
    nc = vals.shape[1]
    n = vals.shape[0]
    k = 2 * reach + 1
    num = np.zeros((h * w, nc))
    den = np.zeros(h * w)
    per_row = n // h if h > 0 else 0
    bx = np.empty(n, np.int64)
    by = np.empty(n, np.int64)
    wx = np.empty((n, k))
    wy = np.empty((n, k))
    for p in prange(n):
        bx[p] = int(np.floor(pos[p, 0]))
        by[p] = int(np.floor(pos[p, 1]))
        for j in range(k):
            wx[p, j] = _bh(bx[p] + (j - reach) + 0.5 - pos[p, 0], width)
            wy[p, j] = _bh(by[p] + (j - reach) + 0.5 - pos[p, 1], width)
    # samples are stored row by row; `dev` bounds how far a sample's pixel row is from its block's
    dev = 0
    for p in range(n):
        d = abs(by[p] - p // per_row)
        if d > dev:
            dev = d
    for py in prange(h):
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
                q = py * w + px
                den[q] += wt
                for c in range(nc):
                    num[q, c] += wt * vals[p, c]
    return num, den


def splat_bytes(reach: int) -> int:
    """Bytes per pixel sample the Blackman-Harris splat holds besides its input and output: each
    sample's pixel and its 2 x (2 reach + 1) weights."""
    return 16 + 16 * (2 * int(reach) + 1)


def filter_reach(kind: str, width: float) -> int:
    """Pixel rows a sample reaches beyond its own row: the rows of samples pixel_filter needs above
    and below the rows it writes (0 for BOX)."""
    return int(np.ceil(0.5 * width)) if kind in ("BLACKMAN_HARRIS", "BLACKMAN-HARRIS") else 0


def blackman_harris_filter(values: np.ndarray, camera, width: float, positions: np.ndarray | None = None,
                           sample_rows=None, out_rows=None) -> np.ndarray:
    """(P, C) sample values -> (H, W, C), splatting with normalised Blackman-Harris weights.
    sample_rows=(s0, s1): the values (and positions) are those of the pixel rows s0..s1-1 only; the
    result is then the pixel rows out_rows=(o0, o1) (default sample_rows), which need s0 <= o0 - reach
    and o1 + reach <= s1 (filter_reach; clipped to the image): the same bits as those rows of the
    whole image's filter, since a pixel's sums are accumulated in sample order either way."""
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
    pos = np.ascontiguousarray(positions, dtype=np.float64)
    if s0:
        # rows counted from s0: subtracting a whole number of rows is exact, and so is every weight
        pos = pos - np.array([0.0, float(s0)])
    with serial_below(vals.shape[0]):
        num, den = _splat(vals, pos, h, w, float(width), reach)
    num, den = num[(o0 - s0) * w:(o1 - s0) * w], den[(o0 - s0) * w:(o1 - s0) * w]
    out = np.empty_like(num)
    has = den > 0
    out[has] = num[has] / den[has, None]
    if not has.all():
        box = box_filter(vals, camera, rows=h).reshape(h * w, -1)[(o0 - s0) * w:(o1 - s0) * w]
        out[~has] = box[~has]
    return out.reshape(o1 - o0, w, -1)


def pixel_filter(values: np.ndarray, camera, kind: str = "BOX", width: float = 1.5,
                 positions: np.ndarray | None = None, sample_rows=None, out_rows=None) -> np.ndarray:
    """Filter (P, C) pixel-sample values into an (H, W, C) image (row 0 = bottom).  Each channel is
    filtered on its own, so filtering channel groups apart gives the same bits; positions (the
    camera's sample_positions(), for BLACKMAN_HARRIS) may be passed to reuse them across calls.
    sample_rows=(s0, s1): values and positions of those pixel rows only; the result is the pixel
    rows out_rows=(o0, o1) (default sample_rows), bit-identical to those rows of the whole image's
    filter when the sample rows reach filter_reach rows beyond them (see blackman_harris_filter)."""
    if kind == "BOX":
        s0, s1 = (0, camera.height) if sample_rows is None else (int(sample_rows[0]), int(sample_rows[1]))
        o0, o1 = (s0, s1) if out_rows is None else (int(out_rows[0]), int(out_rows[1]))
        if not s0 <= o0 <= o1 <= s1:
            raise ValueError(f"pixel filter: output rows {o0}..{o1} outside the sample rows {s0}..{s1}")
        n = camera.width * camera.samples
        v = np.asarray(values)
        return box_filter(v.reshape(v.shape[0], -1)[(o0 - s0) * n:(o1 - s0) * n], camera, rows=o1 - o0)
    if kind in ("BLACKMAN_HARRIS", "BLACKMAN-HARRIS"):
        return blackman_harris_filter(values, camera, width, positions, sample_rows, out_rows)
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
                           out_rows=out_rows)
        c = 0
        for k, n in zip(busy, widths):
            out[k] = res[..., c:c + n]
            c += n
    return out

