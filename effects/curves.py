"""Control-point curves on the normalised domain x in [0, 1] (weight curves, falloffs).

A curve is a sequence of (x, y) control points sorted by x (repeated x makes a step).  Between
points it is piecewise linear (or smoothstep-eased with smooth=True); outside [x_first, x_last] it
holds the end values.  `integrate` is exact for the piecewise-linear curve, so a weighted motion
blur's coverage (∫ w over the time a fragment stands for) carries no quadrature error: for each
linear piece the integral is the trapezoid (x1 - x0)(y0 + y1)/2, exact up to rounding.
"""
from __future__ import annotations

import numpy as np

PRESETS = {
    # Constant weight: an open shutter over the whole window; integrates to 1.
    "BOX": ((0.0, 1.0), (1.0, 1.0)),
    # Rising from 0 at the past end to 2 at the future end; integrates to 1.
    "RAMP": ((0.0, 0.0), (1.0, 2.0)),
    "FADE_IN": ((0.0, 0.0), (1.0, 1.0)),
    "FADE_OUT": ((0.0, 1.0), (1.0, 0.0)),
}


def preset(name: str) -> np.ndarray:
    try:
        return as_points(PRESETS[name])
    except KeyError:
        raise KeyError(f"unknown curve preset '{name}'; known: {sorted(PRESETS)}") from None


def as_points(points) -> np.ndarray:
    """(n, 2) float64 control points, checked: n >= 1, finite, sorted by x."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 1:
        raise ValueError(f"curve: need a list of (x, y) control points, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("curve: control points must be finite")
    if np.any(np.diff(p[:, 0]) < 0):
        raise ValueError("curve: control points must be sorted by x")
    return p


def evaluate(points, x, smooth: bool = False) -> np.ndarray:
    """The curve at x (any shape).  At a step (repeated x) the value right of the step is taken."""
    p = as_points(points)
    x = np.asarray(x, dtype=np.float64)
    xs, ys = p[:, 0], p[:, 1]
    if p.shape[0] == 1:
        return np.full(x.shape, ys[0])
    # Piece i spans [xs[i], xs[i+1]]; 'right' puts x == xs[i] on the piece starting there.
    i = np.clip(np.searchsorted(xs, x, side="right") - 1, 0, len(xs) - 2)
    x0, x1, y0, y1 = xs[i], xs[i + 1], ys[i], ys[i + 1]
    width = x1 - x0
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(width > 0, (x - x0) / np.where(width > 0, width, 1.0), 1.0)
    s = np.clip(s, 0.0, 1.0)
    if smooth:
        s = s * s * (3.0 - 2.0 * s)
    out = y0 + (y1 - y0) * s
    out = np.where(x <= xs[0], ys[0], out)
    return np.where(x >= xs[-1], ys[-1], out)


def _cumulative(p: np.ndarray) -> np.ndarray:
    """Integral of the piecewise-linear curve from xs[0] to each control point."""
    xs, ys = p[:, 0], p[:, 1]
    pieces = np.diff(xs) * (ys[:-1] + ys[1:]) * 0.5
    return np.concatenate([[0.0], np.cumsum(pieces)])


def antiderivative(points, x) -> np.ndarray:
    """C(x) = ∫_{xs[0]}^{x} w (negative for x left of the first point, constant extension)."""
    p = as_points(points)
    x = np.asarray(x, dtype=np.float64)
    xs, ys = p[:, 0], p[:, 1]
    if p.shape[0] == 1:
        return (x - xs[0]) * ys[0]
    if p.shape[0] == 2:
        return _antiderivative_one_piece(p, x)
    return _antiderivative_pieces(p, x)


def _antiderivative_pieces(p: np.ndarray, x: np.ndarray) -> np.ndarray:
    xs, ys = p[:, 0], p[:, 1]
    cum = _cumulative(p)
    i = np.clip(np.searchsorted(xs, x, side="right") - 1, 0, len(xs) - 2)
    x0, x1, y0, y1 = xs[i], xs[i + 1], ys[i], ys[i + 1]
    width = x1 - x0
    xc = np.clip(x, x0, x1)
    with np.errstate(invalid="ignore", divide="ignore"):
        yx = np.where(width > 0, y0 + (y1 - y0) * (xc - x0) / np.where(width > 0, width, 1.0), y1)
    inside = cum[i] + (xc - x0) * (y0 + yx) * 0.5
    left = (x - xs[0]) * ys[0]
    right = cum[-1] + (x - xs[-1]) * ys[-1]
    return np.where(x < xs[0], left, np.where(x > xs[-1], right, inside))


def _antiderivative_one_piece(p: np.ndarray, x: np.ndarray) -> np.ndarray:
    """_antiderivative_pieces for a curve of two control points (the BOX, RAMP and FADE presets): every
    x lies on piece 0, so the piece's ends are scalars, not gathered per x; the same operations in the
    same order, so the same bits (tests/test_effects.py)."""
    x0, x1, y0, y1 = p[0, 0], p[1, 0], p[0, 1], p[1, 1]
    cum = _cumulative(p)
    width = x1 - x0
    xc = np.clip(x, x0, x1)
    if width > 0:
        yx = y0 + (y1 - y0) * (xc - x0) / width
    else:
        yx = np.full(np.shape(xc), y1)
    inside = cum[0] + (xc - x0) * (y0 + yx) * 0.5
    left = (x - x0) * y0
    right = cum[-1] + (x - x1) * y1
    return np.where(x < x0, left, np.where(x > x1, right, inside))


def integrate(points, x0, x1) -> np.ndarray:
    """∫_{x0}^{x1} w(x) dx of the piecewise-linear curve (elementwise; negative if x1 < x0)."""
    return antiderivative(points, x1) - antiderivative(points, x0)
