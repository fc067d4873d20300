"""Compiled per-fragment passes of the Principled BSDF's dielectric case (effects/bsdf.py, DESIGN.md §5).

When every parameter of a Principled BSDF is one value (roughness, metallic 0, IOR, Specular IOR
Level, tint; the base colour may vary per fragment, as from a texture), effects.bsdf.Principled
evaluates its set-up, `direct` and `ambient_parts` with these three passes instead of numpy's chain
of whole-array temporaries.  Each repeats the numpy formula's floating-point operations in the same
order (np.clip, np.maximum and np.minimum with their NaN rules, Cycles' linear table reads), so the
results are the same numbers (tests/test_shade.py compares both paths on random input).  Kept apart
from bsdf.py, which stays plain Python, so that the numba cache digest (tao/_numba.py
compiled_sources) does not change when the surface model does.
"""
from __future__ import annotations

import numpy as np

from ..tao._numba import njit, prange

_INV_PI = 1.0 / np.pi


@njit(cache=True, inline="always")
def _clip01(x):
    """np.clip(x, 0.0, 1.0): NaN stays NaN, -0.0 becomes 0.0."""
    if x != x:
        return x
    y = x if x > 0.0 else 0.0
    return y if y < 1.0 else 1.0


@njit(cache=True, inline="always")
def _lerp(curve, x):
    """effects.bsdf.lookup_1d(curve, x) for x already in [0, 1] (its clip changes nothing there)."""
    size = curve.shape[0]
    xs = x * (size - 1)
    i = min(int(xs), size - 1)
    j = min(i + 1, size - 1)
    t = xs - i
    return (1 - t) * curve[i] + t * curve[j]


@njit(cache=True, inline="always")
def _lambda(a2, cos_n):
    """effects.bsdf.ggx_lambda."""
    t2 = 1.0 / (cos_n * cos_n) - 1.0
    if t2 < 0.0:        # np.maximum(t2, 0.0): NaN kept
        t2 = 0.0
    return 0.5 * (np.sqrt(1.0 + a2 * t2) - 1.0)


@njit(cache=True, parallel=True, nogil=True)
def dielectric_setup(mu_in, base, curve_e, curve_s, fms, multiscatter, spec_f0, spec_w, w, mu, e, gain, diffuse):
    """Principled.__init__'s per-fragment part for a dielectric: mu = clip(mu_in), e = E(mu), the
    specular gain (n, 3) and the diffuse colour under the specular layer (n, 3); base (n, 3) or
    (1, 3).  Returns False (nothing to trust) when some mu is NaN: numpy's table index fails there
    and the caller takes that path."""
    n = mu_in.shape[0]
    stride = 1 if base.shape[0] == n else 0       # a colour per fragment, or one for all
    bad = 0
    for r in prange(n):
        m = _clip01(mu_in[r])
        if m != m:
            bad += 1
            continue
        mu[r] = m
        er = _lerp(curve_e, m)
        e[r] = er
        s = _lerp(curve_s, m)
        missing = (1.0 - er) / (er if er > 1e-6 else 1e-6)
        big = 0.0
        for c in range(3):
            g = 1.0 + fms[c] * missing if multiscatter else 1.0
            gain[r, c] = g * spec_w
            dark = g * er if multiscatter else 1.0
            alb = dark * (spec_f0[c] + (1.0 - spec_f0[c]) * s)
            if c == 0:
                big = alb
            elif big == big and (alb > big or alb != alb):      # np.max over the row: NaN kept
                big = alb
        dw = w * _clip01(1.0 - big)
        for c in range(3):
            diffuse[r, c] = base[r * stride, c] * dw
    return bad == 0


@njit(cache=True, parallel=True, nogil=True)
def dielectric_direct(cos_nl, cos_nh, cos_hv, mu, diffuse, gain, spec_f0, a2, glossy, eta2m1, f0_real, inv_f0, out):
    """Principled.direct for a dielectric (out (n, 3)); glossy: a2 above Cycles' mirror limit;
    eta2m1 = eta * eta - 1 and inv_f0 = 1 / (1 - f0_real) as numpy computes them (Python floats)."""
    for r in prange(cos_nl.shape[0]):
        cl = cos_nl[r]
        cp = cl if (cl > 0.0 or cl != cl) else 0.0          # np.maximum(cos_nl, 0.0)
        lam = cp * _INV_PI
        for c in range(3):
            out[r, c] = diffuse[r, c] * lam
        if not glossy:
            continue
        ok = cl > 0.0 and mu[r] > 0.0
        m = mu[r] if ok else 1.0
        cn = cos_nh[r]
        c2 = cn * cn
        if not c2 <= 1.0 and c2 == c2:                    # np.minimum(c2, 1.0): NaN kept
            c2 = 1.0
        q = 1.0 - c2 + a2 * c2
        d = a2 / (np.pi * (q * q))
        common = d / (4.0 * m) / (1.0 + _lambda(a2, m) + _lambda(a2, cl if ok else 1.0))
        if not ok:
            common = 0.0
        # fresnel_dielectric(cos_hv, eta)
        ch = abs(cos_hv[r])
        g2 = eta2m1 + ch * ch
        if g2 > 0.0:
            g = np.sqrt(g2)
            a = (g - ch) / (g + ch)
            b = (ch * (g + ch) - 1.0) / (ch * (g - ch) + 1.0)
            fr = 0.5 * a * a * (1.0 + b * b)
        else:
            fr = 1.0
        s = _clip01((fr - f0_real) * inv_f0)
        for c in range(3):
            out[r, c] = out[r, c] + gain[r, c] * (spec_f0[c] + (1.0 - spec_f0[c]) * s) * common


@njit(cache=True, parallel=True, nogil=True)
def dielectric_ambient(mu, e, curve_es, gain, spec_f0, out):
    """Principled.ambient_parts' glossy part for a dielectric (out (n, 3))."""
    for r in prange(mu.shape[0]):
        es = _lerp(curve_es, mu[r])
        er = e[r]
        for c in range(3):
            out[r, c] = 0.0 + gain[r, c] * (spec_f0[c] * er + (1.0 - spec_f0[c]) * es)
