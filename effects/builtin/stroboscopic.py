"""STROBOSCOPIC: copies of the object at regular times, fading with age (paper §5.1)."""
from __future__ import annotations

import numpy as np

from ...tao.soa import Fragments
from ..api import EffectContext, EffectDecl, EffectParamError, Emitted, Param, register_effect
from .common import (
    _opacity, _color_params, _TIME_TOL, _tol, _ends, _in_window, _first_per_group, _at, _any_pos,
    _colors, _resolved, _colors_reads, _normalized, footprint_needs
)

STROBOSCOPIC_PARAMS = (
    Param("spacing", "FLOAT", 2.0, "Time between copies; copies sit at the current frame plus multiples of it",
          min=1.0e-3, max=1.0e5, unit="FRAMES", label="Spacing", per_fragment=False),
    Param("include_current", "BOOL", True, "Also draw the copy at the current frame", label="Include Current"),
    Param("max_copies", "INT", 0, "At most this many copies besides the current one, nearest first (0: all)",
          min=0, max=100000, label="Max Copies"),
    Param("time_falloff", "FLOAT", 0.8, "Opacity the oldest copy loses (linear in age over the window)",
          min=0.0, max=1.0, unit="FACTOR", label="Time Falloff"),
    Param("angle_falloff", "FLOAT", 0.0,
          "Fade by the angle between motion and normal: surfaces facing away from the motion fade out",
          min=0.0, max=1.0, unit="FACTOR", label="Angle Falloff"),
    Param("angle_invert", "BOOL", False, "Fade the surfaces facing the motion instead", label="Invert Angle"),
    Param("texture", "IMAGE", "", "Optional image whose luminance (by UV) attenuates the copies",
          label="Texture"),
    Param("texture_falloff", "FLOAT", 1.0, "How strongly the texture attenuates", min=0.0, max=1.0,
          unit="FACTOR", label="Texture Falloff"),
    _opacity(),
) + _color_params()


def _stroboscopic_reads(p: dict, shade: frozenset) -> frozenset:
    r = set(_colors_reads(p, shade))
    if _any_pos(p["angle_falloff"]):
        r |= {"normal", "velocity"}
    if p["texture"]:
        r.add("uv")
    return frozenset(r)


def _stroboscopic_emits(p: dict, inp) -> list:
    # copy k is the fragment holding T_k (to _TIME_TOL); effects.need pads each instant to whole
    # bins, so the fragments holding it and the visibility of their bins are traced
    c = float(inp.current_time)
    ks = strobe_numbers(c, inp.window, p["spacing"], p["include_current"], p["max_copies"])
    ranges = []
    for k in ks.tolist():
        t = c + k * p["spacing"]
        tq = 4.0 * _TIME_TOL * max(1.0, abs(t))
        ranges.append((t - tq, t + tq))
    return footprint_needs(inp, ranges)


def _stroboscopic_faces(p: dict, inp) -> tuple:
    """EffectDecl.faces: any face, hidden fragments too (the nearest holding T_k is taken by depth),
    but only the fragments holding a strobe time T_k."""
    c = float(inp.current_time)
    ks = strobe_numbers(c, inp.window, p["spacing"], p["include_current"], p["max_copies"])
    return None, False, c + ks.astype(np.float64) * float(p["spacing"])


def strobe_numbers(current: float, window, spacing: float, include_current: bool = True,
                   max_copies: int = 0) -> np.ndarray:
    """The integers k with strobe time current + k * spacing inside the window: 0 first (if
    included), then the others nearest first, past before future at equal distance, at most
    max_copies of them when max_copies > 0."""
    lo, hi = float(window[0]), float(window[1])
    tol = _tol(np.array([lo, hi, current]))
    k0 = int(np.ceil((lo - current - tol) / spacing))
    k1 = int(np.floor((hi - current + tol) / spacing))
    ks = np.arange(k0, k1 + 1, dtype=np.int64)
    if not include_current:
        ks = ks[ks != 0]
    others = ks[ks != 0]
    others = others[np.lexsort((others, np.abs(others)))]
    if max_copies > 0:
        others = others[:max_copies]
    ks = np.concatenate([ks[ks == 0], others])
    return ks


def stroboscopic_program(frags: Fragments, ctx: EffectContext) -> Emitted:
    """Stroboscopic images (paper §5.1): copies of the object at T_k = current + k * spacing inside
    the window.  Copy k is the surface seen at T_k (per pixel sample, the nearest fragment holding
    T_k: the INSTANT selection at T_k).  Its coverage is opacity times

      time:    1 - time_falloff * |T_k - current| / (largest window extent)
      angle:   1 - angle_falloff * (1 - (1 + n.v^) / 2): surfaces whose normal n points along the
               motion v^ keep full opacity, those facing backwards (the trailing side) fade out
               (angle_invert swaps the sides); a fragment at rest is not attenuated
      texture: 1 - texture_falloff * (1 - luminance of ctx.textures(texture, uv))
    """
    p = _resolved(STROBOSCOPIC, ctx, len(frags))
    c = float(ctx.current_time)
    lo, hi = float(ctx.window[0]), float(ctx.window[1])
    sp = p["spacing"]
    ks = strobe_numbers(c, (lo, hi), sp, p["include_current"], p["max_copies"])
    if ks.size == 0 or len(frags) == 0:
        return Emitted.empty()
    if p["texture"] and ctx.textures is None:
        raise EffectParamError(f"effect 'STROBOSCOPIC', parameter 'texture': image {p['texture']!r} is set but "
                               f"no texture lookup is available; clear the texture or load the image")
    a, b = _ends(frags)
    tol = _tol(np.array([lo, hi, c]))
    # Strobe numbers each fragment may hold, then the exact containment test per (fragment, k).
    klo = np.maximum(np.ceil((a - c - tol) / sp), ks.min()).astype(np.int64)
    khi = np.minimum(np.floor((b - c + tol) / sp), ks.max()).astype(np.int64)
    count = np.maximum(khi - klo + 1, 0)
    fi = np.repeat(np.arange(len(frags)), count)
    kk = np.repeat(klo, count) + (np.arange(fi.shape[0]) - np.repeat(np.cumsum(count) - count, count))
    T = c + kk * sp
    tq = _TIME_TOL * np.maximum(1.0, np.abs(T))
    ok = (a[fi] <= T + tq) & (b[fi] >= T - tq) & np.isin(kk, ks) & _in_window(frags, (lo, hi))[fi]
    fi, kk = fi[ok], kk[ok]
    # Per (pixel sample, strobe), the nearest surface.
    kmin = int(ks.min())
    key = frags.sample[fi].astype(np.int64) * (int(ks.max()) - kmin + 1) + (kk - kmin)
    pick = _first_per_group(key, (fi, frags.depth[fi]))
    fi, kk = fi[pick], kk[pick]
    order = np.lexsort((kk, fi))
    fi, kk = fi[order], kk[order]

    extent = max(c - lo, hi - c)
    age = np.abs(kk * sp) / extent if extent > 0 else np.zeros(fi.shape[0])
    # Per-fragment parameters are indexed by the copy's fragment (a fragment holding two strobe times
    # gets its own value in both copies).
    cov = _at(p["opacity"], fi) * (1.0 - _at(p["time_falloff"], fi) * np.clip(age, 0.0, 1.0))
    if _any_pos(p["angle_falloff"]):
        vhat = _normalized(frags.velocity[fi])
        cosang = np.einsum("nd,nd->n", frags.normal[fi], vhat)
        if p["angle_invert"]:
            cosang = -cosang
        moving = np.linalg.norm(frags.velocity[fi], axis=1) > 0
        f = np.where(moving, 0.5 * (1.0 + cosang), 1.0)
        # A fragment with angle_falloff 0 gets a factor of exactly 1.
        cov *= 1.0 - _at(p["angle_falloff"], fi) * (1.0 - f)
    if p["texture"]:
        tex = np.asarray(ctx.textures(p["texture"], frags.uv[fi]), dtype=np.float64)
        if tex.ndim != 2 or tex.shape[0] != fi.shape[0] or tex.shape[1] not in (3, 4):
            raise ValueError(f"texture lookup returned shape {tex.shape}; it must be (n, 3) or (n, 4)")
        lum = tex[:, :3] @ np.array([0.2126, 0.7152, 0.0722])
        if tex.shape[1] == 4:
            lum = lum * tex[:, 3]
        cov *= 1.0 - _at(p["texture_falloff"], fi) * (1.0 - np.clip(lum, 0.0, 1.0))
    colors = _colors(frags, fi, p, ctx)
    cov = np.clip(cov, 0.0, 1.0)
    keep = cov > 0
    fi, colors, cov = fi[keep], colors[keep], cov[keep]
    # Already ordered by fragment index (then strobe); a fragment holding two strobe times (longer
    # than the spacing) is emitted once per copy.
    return Emitted(index=fi.astype(np.int64), color=colors, coverage=cov, depth=frags.depth[fi].copy())


STROBOSCOPIC = register_effect(EffectDecl(
    "STROBOSCOPIC", "Stroboscopic", "Copies of the object at regular times, fading with age",
    STROBOSCOPIC_PARAMS, stroboscopic_program, "Stroboscopic", reads=_stroboscopic_reads,
    emits=_stroboscopic_emits, faces=_stroboscopic_faces))
