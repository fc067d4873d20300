"""The pieces the built-in effect programs share: parameter declarations (opacity, colour mode),
fragment selection by time (fragments_at, the one time tolerance), parameter indexing, SHADE colours,
the Emitted constructor, and the `reads` / `emits` rules of more than one program.
"""
from __future__ import annotations

import numpy as np

from ...tao.soa import Fragments, take_rows
from ..api import EffectContext, EffectDecl, Emitted, Param

# ---------------------------------------------------------------------------------------------
# Shared parameter pieces.  Enum identifiers are stable: they are stored in .blend files.

_COLOR_MODE_ITEMS = (
    ("SHADE", "Shade", "Color from the object's material and lights (SHADE)"),
    ("COLOR", "Color", "A flat color"),
)


def _opacity(doc="Overall opacity multiplied into every emitted fragment's coverage"):
    return Param("opacity", "FLOAT", 1.0, doc, min=0.0, max=1.0, unit="FACTOR")


def _color_params():
    return (
        Param("color_mode", "ENUM", "SHADE", "Where the emitted color comes from", items=_COLOR_MODE_ITEMS,
              label="Color Mode"),
        Param("color", "COLOR", (1.0, 1.0, 1.0), "Flat scene-linear color used when Color Mode is Color",
              min=0.0, max=1.0e6),
    )


# ---------------------------------------------------------------------------------------------
# Helpers shared by the programs.

# Fragment ends are recomputed as time -+ duration/2 from the stored midpoint and length; that
# differs from the generator's exact ends by a few ulp of the time, so containment of an instant q
# is tested with a tolerance far above that rounding (1e-12 relative is ~4500 ulp) and far below
# any meaningful time (a 1e-12 frame).  A q on the boundary of two abutting fragments then finds
# both, and the nearest-per-sample rule picks one: never neither.
_TIME_TOL = 1.0e-12


def _tol(q) -> float:
    return _TIME_TOL * max(1.0, float(np.max(np.abs(q))) if np.size(q) else 1.0)


def _ends(frags: Fragments):
    half = 0.5 * frags.duration
    return frags.time - half, frags.time + half


def _in_window(frags: Fragments, window) -> np.ndarray:
    lo, hi = float(window[0]), float(window[1])
    return (frags.time >= lo) & (frags.time <= hi)


def _first_per_group(keys: np.ndarray, order_keys: tuple) -> np.ndarray:
    """Positions (into keys) of the first element of each key group under lexsort(order_keys...)."""
    if keys.shape[0] == 0:
        return np.zeros(0, np.int64)
    order = np.lexsort(order_keys + (keys,))
    k = keys[order]
    first = np.ones(k.shape[0], bool)
    first[1:] = k[1:] != k[:-1]
    return order[first]


def fragments_at(frags: Fragments, q: float, candidates=None) -> np.ndarray:
    """Indices of the surface seen at instant q: per pixel sample, the nearest fragment whose part
    [time - duration/2, time + duration/2] contains q.  This is exact at q whatever dt is: a fragment
    is a piece of a trace segment, and segments have exact end times (DESIGN.md §3)."""
    a, b = _ends(frags)
    tol = _tol(q)
    mask = (a <= q + tol) & (b >= q - tol)
    if candidates is not None:
        mask &= candidates
    idx = np.nonzero(mask)[0]
    pick = _first_per_group(frags.sample[idx], (idx, frags.depth[idx]))
    return np.sort(idx[pick])


def _at(v, idx):
    """A parameter value for the selected fragments idx: a per-fragment array indexed by them, a
    single value unchanged (it broadcasts)."""
    return v[idx] if isinstance(v, np.ndarray) and v.ndim >= 1 else v


def _full(v, idx) -> np.ndarray:
    """(len(idx),) float64 of a FLOAT parameter over the selected fragments."""
    return np.array(v[idx], dtype=np.float64) if isinstance(v, np.ndarray) and v.ndim >= 1 \
        else np.full(idx.shape[0], float(v))


def _col(v):
    """A FLOAT parameter as a column, to scale (m, k) rows: (m, 1) for an array, unchanged for a scalar."""
    return v[:, None] if np.ndim(v) == 1 else v


def _fade(num, k):
    """clip(num / k, 0, 1) where k > 0, else 1 (no fade), for a scalar or per-fragment k.  Multiplying
    by the 1 is exact, so a fragment with k = 0 keeps the coverage it would have had with the fade off."""
    k = np.asarray(k, dtype=np.float64)
    f = np.clip(num / np.where(k > 0, k, 1.0), 0.0, 1.0)
    return np.where(k > 0, f, 1.0)


def _any_pos(v) -> bool:
    return bool(np.any(np.asarray(v) > 0))


def _every_row(idx: np.ndarray, n: int) -> bool:
    """True when the integer index array idx is 0, 1, ..., n - 1 (taking it would copy every field of
    the fragments for nothing)."""
    idx = np.asarray(idx)
    if idx.dtype.kind not in "iu" or idx.ndim != 1 or idx.shape[0] != n:
        return False
    return n == 0 or (int(idx[0]) == 0 and int(idx[-1]) == n - 1 and bool(np.all(idx[1:] > idx[:-1])))


def _colors(frags: Fragments, idx: np.ndarray, p: dict, ctx: EffectContext, sub: Fragments = None):
    n = idx.shape[0]
    if p.get("color_mode", "SHADE") == "COLOR":
        col = p["color"]
        if isinstance(col, np.ndarray) and col.ndim == 2:
            return np.array(col[idx], dtype=np.float64)
        return np.tile(np.asarray(col, dtype=np.float64), (n, 1))
    if n == 0:
        return np.zeros((0, 3))
    if sub is None:
        sub = frags if _every_row(idx, len(frags)) else take_rows(frags, idx)
    c = np.asarray(ctx.shade(sub), dtype=np.float64)
    if c.shape != (n, 3):
        raise ValueError(f"SHADE returned shape {c.shape} for {n} fragments; it must return (n, 3) RGB")
    return c


def _emit(frags, idx, color, coverage) -> Emitted:
    idx = np.asarray(idx, dtype=np.int64)
    coverage = np.clip(np.asarray(coverage, dtype=np.float64), 0.0, 1.0)
    keep = coverage > 0.0
    idx, color, coverage = idx[keep], np.asarray(color, dtype=np.float64)[keep], coverage[keep]
    if idx.shape[0] > 1 and np.any(idx[1:] < idx[:-1]):
        # in index order (stable): already so when idx came from np.nonzero (the blur's)
        order = np.argsort(idx, kind="stable")
        idx, color, coverage = idx[order], color[order], coverage[order]
    return Emitted(index=idx, color=color, coverage=coverage, depth=frags.depth[idx])


def _resolved(decl: EffectDecl, ctx: EffectContext, n: int) -> dict:
    # Resolving is idempotent, so a factory may pass raw or already-resolved values; per-fragment
    # arrays must have one row per input fragment (n).
    return decl.resolve(ctx.params, n)


# ---------------------------------------------------------------------------------------------
# What the programs read of the optional fragment attributes (EffectDecl.reads), so the renderer
# computes no others.  Each is read off the program's code below; a read that is left out raises
# tao.fragments.SkippedAttributeError, and tests render every built-in with these sets and with all
# attributes and compare the bits.


def shade_reads(material) -> frozenset:
    """The optional fragment attributes effects.shade.shade reads for `material`: none when it is
    emission-only (the emission alone); else position (lights, view direction) and normal, and uv
    for a base-colour texture (its footprint comes from face and time, always there)."""
    if material.emission_only:
        return frozenset()
    return frozenset(("position", "normal", "uv") if material.base_color_texture else ("position", "normal"))


def _colors_reads(p: dict, shade: frozenset) -> frozenset:
    # _colors: SHADE unless a flat colour is asked for (INSTANT and MOTION_BLUR always shade)
    return frozenset() if p.get("color_mode", "SHADE") == "COLOR" else shade


# ---------------------------------------------------------------------------------------------
# Where the programs can emit (EffectDecl.emits, effects.need), read off the programs below like
# `reads`: INSTANT and MOTION_BLUR over their window (the fragments they emit have their times in
# it), STROBOSCOPIC only at its strobe instants, each only where the object's own surface is then
# (footprint_needs); SPEED_LINES only near its seeds' screen paths.  tests/test_need.py checks each
# against what a full render emits.


def footprint_needs(inp, ranges) -> list:
    """Needs (t_lo, t_hi, rects) of an effect that emits only fragments of its own object at times in
    `ranges` [(lo, hi)]: each range cut at the object's TAO sample times, and per TAO interval the
    pixel rectangle its surface covers then.  Between two samples every vertex moves on a line (the
    TAO's motion), which projects to a line in front of the camera, and a point of a face is a
    convex combination of its vertices: so the surface over an interval lies in the hull of the
    vertices' projections at its two ends, and a fragment there has its pixel sample in their
    bounding box (plus a pixel, as the speed lines' rectangles).  An end with a vertex at or behind
    the near plane, or not finite, gives the whole image; a static or unknown motion, every range
    anywhere.  Times outside the samples hold no surface of the object: no need."""
    m = inp.motion
    n = int(getattr(m, "n_samples", 0) or 0) if m is not None else 0
    if n < 2:
        return [(float(lo), float(hi), None) for lo, hi in ranges]
    t = np.asarray(m.times, dtype=np.float64)
    cam = inp.camera
    W, H = int(cam.width), int(cam.height)
    whole = np.array([0, 0, W, H], np.int64)
    boxes = {}
    positions = []          # m.positions read once (a rigid TAO computes them on each read)

    def box(k):
        if k not in boxes:
            if not positions:
                positions.append(m.positions)
            cc = cam.to_camera(np.asarray(positions[0][k], dtype=np.float64))
            px = cam.project(cc)
            if px.shape[0] == 0 or not np.all(np.isfinite(px)) or (
                    not cam.is_ortho and float((-cc[:, 2]).min()) <= max(float(cam.clip_start), 0.0)):
                boxes[k] = whole
            else:
                lo_, hi_ = px.min(axis=0), px.max(axis=0)
                r = np.array([np.floor(lo_[0]) - 1, np.floor(lo_[1]) - 1, np.floor(hi_[0]) + 2,
                              np.floor(hi_[1]) + 2])
                boxes[k] = np.clip(r, 0, [W, H, W, H]).astype(np.int64)
        return boxes[k]

    out = []
    for lo, hi in ranges:
        lo, hi = float(lo), float(hi)
        if hi < t[0] or lo > t[-1]:
            continue
        i0 = min(max(int(np.searchsorted(t, lo, side="right")) - 1, 0), n - 2)
        i1 = min(max(int(np.searchsorted(t, hi, side="left")), i0 + 1), n - 1)
        for i in range(i0, i1):
            a, b = max(lo, t[i]), min(hi, t[i + 1])
            if a > b:
                continue
            r0, r1 = box(i), box(i + 1)
            r = np.array([[min(r0[0], r1[0]), min(r0[1], r1[1]), max(r0[2], r1[2]), max(r0[3], r1[3])]], np.int64)
            if r[0, 2] > r[0, 0] and r[0, 3] > r[0, 1]:
                out.append((a, b, r))
    return out


def _visible_faces(p: dict, inp) -> tuple:
    """EffectDecl.faces of a program that reads only visible fragments, of any face."""
    return None, True


def _window_emits(p: dict, inp) -> list:
    return footprint_needs(inp, [inp.window])


def _normalized(v):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(n > 0, v / np.where(n > 0, n, 1.0), 0.0)
