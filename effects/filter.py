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
from numba import njit

_BH = (0.35875, 0.48829, 0.14128, 0.01168)


def blackman_harris(x: np.ndarray, width: float) -> np.ndarray:
    """Centred Blackman-Harris window of full width `width`, zero for |x| >= width / 2."""
    x = np.asarray(x, dtype=np.float64)
    a = 2.0 * np.pi * x / width
    w = _BH[0] + _BH[1] * np.cos(a) + _BH[2] * np.cos(2.0 * a) + _BH[3] * np.cos(3.0 * a)
    return np.where(np.abs(x) < 0.5 * width, w, 0.0)


def box_filter(values: np.ndarray, camera) -> np.ndarray:
    """(P, C) sample values -> (H, W, C) per-pixel mean (row 0 = bottom)."""
    h, w, s = camera.height, camera.width, camera.samples
    v = np.asarray(values, dtype=np.float64).reshape(h, w, s, -1)
    return v.sum(axis=2) / s


@njit(cache=True)
def _bh(x, width):
    if abs(x) >= 0.5 * width:
        return 0.0
    a = 2.0 * np.pi * x / width
    return 0.35875 + 0.48829 * np.cos(a) + 0.14128 * np.cos(2.0 * a) + 0.01168 * np.cos(3.0 * a)


@njit(cache=True)
def _splat(vals, pos, h, w, width, reach):
    nc = vals.shape[1]
    num = np.zeros((h * w, nc))
    den = np.zeros(h * w)
    wx = np.empty(2 * reach + 1)
    wy = np.empty(2 * reach + 1)
    # one sequential pass in sample order: every pixel's sums are accumulated in the same order on
    # every run (deterministic), at the cost of the 2 cores a parallel splat could use
    for p in range(vals.shape[0]):
        bx = int(np.floor(pos[p, 0]))
        by = int(np.floor(pos[p, 1]))
        for k in range(2 * reach + 1):
            wx[k] = _bh(bx + (k - reach) + 0.5 - pos[p, 0], width)
            wy[k] = _bh(by + (k - reach) + 0.5 - pos[p, 1], width)
        for ky in range(2 * reach + 1):
            py = by + ky - reach
            if py < 0 or py >= h or wy[ky] == 0.0:
                continue
            for kx in range(2 * reach + 1):
                px = bx + kx - reach
                if px < 0 or px >= w or wx[kx] == 0.0:
                    continue
                wt = wx[kx] * wy[ky]
                q = py * w + px
                den[q] += wt
                for c in range(nc):
                    num[q, c] += wt * vals[p, c]
    return num, den


def blackman_harris_filter(values: np.ndarray, camera, width: float, positions: np.ndarray | None = None) -> np.ndarray:
    """(P, C) sample values -> (H, W, C), splatting with normalised Blackman-Harris weights."""
    if not (width > 0 and np.isfinite(width)):
        raise ValueError(f"pixel filter width must be a positive number of pixels, got {width}")
    h, w = camera.height, camera.width
    vals = np.ascontiguousarray(np.asarray(values, dtype=np.float64).reshape(h * w * camera.samples, -1))
    pos = np.ascontiguousarray(camera.sample_positions() if positions is None else positions, dtype=np.float64)
    reach = int(np.ceil(0.5 * width))
    num, den = _splat(vals, pos, h, w, float(width), reach)
    out = np.empty_like(num)
    has = den > 0
    out[has] = num[has] / den[has, None]
    if not has.all():
        box = box_filter(vals, camera).reshape(h * w, -1)
        out[~has] = box[~has]
    return out.reshape(h, w, -1)


def pixel_filter(values: np.ndarray, camera, kind: str = "BOX", width: float = 1.5,
                 positions: np.ndarray | None = None) -> np.ndarray:
    """Filter (P, C) pixel-sample values into an (H, W, C) image (row 0 = bottom).  Each channel is
    filtered on its own, so filtering channel groups apart gives the same bits; positions (the
    camera's sample_positions(), for BLACKMAN_HARRIS) may be passed to reuse them across calls."""
    if kind == "BOX":
        return box_filter(values, camera)
    if kind in ("BLACKMAN_HARRIS", "BLACKMAN-HARRIS"):
        return blackman_harris_filter(values, camera, width, positions)
    raise ValueError(f"render settings: pixel filter must be 'BOX' or 'BLACKMAN_HARRIS', got {kind!r}")
