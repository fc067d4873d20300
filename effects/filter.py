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


def blackman_harris_filter(values: np.ndarray, camera, width: float, positions: np.ndarray | None = None) -> np.ndarray:
    """(P, C) sample values -> (H, W, C), splatting with normalised Blackman-Harris weights."""
    if not (width > 0 and np.isfinite(width)):
        raise ValueError(f"pixel filter width must be a positive number of pixels, got {width}")
    h, w = camera.height, camera.width
    vals = np.asarray(values, dtype=np.float64).reshape(h * w * camera.samples, -1)
    pos = camera.sample_positions() if positions is None else positions
    base = np.floor(pos).astype(np.int64)
    reach = int(np.ceil(0.5 * width))
    num = np.zeros((h * w, vals.shape[1]))
    den = np.zeros(h * w)
    for oy in range(-reach, reach + 1):
        py = base[:, 1] + oy
        wy = blackman_harris(py + 0.5 - pos[:, 1], width)
        for ox in range(-reach, reach + 1):
            px = base[:, 0] + ox
            wx = blackman_harris(px + 0.5 - pos[:, 0], width)
            wt = wx * wy
            ok = (wt > 0) & (px >= 0) & (px < w) & (py >= 0) & (py < h)
            if not ok.any():
                continue
            pix = py[ok] * w + px[ok]
            wk = wt[ok]
            den += np.bincount(pix, weights=wk, minlength=h * w)
            for c in range(vals.shape[1]):
                num[:, c] += np.bincount(pix, weights=wk * vals[ok, c], minlength=h * w)
    out = np.empty_like(num)
    has = den > 0
    out[has] = num[has] / den[has, None]
    if not has.all():
        box = box_filter(vals, camera).reshape(h * w, -1)
        out[~has] = box[~has]
    return out.reshape(h, w, -1)


def pixel_filter(values: np.ndarray, camera, kind: str = "BOX", width: float = 1.5) -> np.ndarray:
    """Filter (P, C) pixel-sample values into an (H, W, C) image (row 0 = bottom)."""
    if kind == "BOX":
        return box_filter(values, camera)
    if kind in ("BLACKMAN_HARRIS", "BLACKMAN-HARRIS"):
        return blackman_harris_filter(values, camera, width)
    raise ValueError(f"render settings: pixel filter must be 'BOX' or 'BLACKMAN_HARRIS', got {kind!r}")
