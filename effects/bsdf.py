"""Blender's Principled BSDF for direct light, as Cycles evaluates it (DESIGN.md §5), in numpy.

Plain Python (no compiled code), so editing it does not invalidate the numba cache; the compiled
passes of its commonest case, the dielectric with single-valued parameters, are in
effects/bsdf_kernels.py.

What Cycles does (read from intern/cycles/kernel/svm/closure.h, closure/bsdf_microfacet.h and
closure/bsdf_util.h of Blender 4.x/5.0; re-derived here, not copied), for a Principled BSDF without
coat, sheen, subsurface or transmission, weight w = 1:

- alpha = roughness^2 (isotropic).  GGX distribution D = a2 / (pi (1 - c^2 + a2 c^2)^2), c = n.h;
  height-correlated Smith G2 = 1 / (1 + Lambda(v) + Lambda(l)), Lambda = (sqrt(1 + a2 tan^2) - 1) / 2.
  The lobe times cos(n.l) is F D G2 / (4 n.v).  Below a2 <= 2e-10 (roughness < 0.0038) Cycles
  treats the lobe as a perfect mirror, which a point or sun light cannot reach: no highlight at all.
  We do the same (documented in shade.py).
- Metallic lobe (weight metallic): F82-tint Fresnel with F0 = base colour (clamped to 1) and
  F82 tint = Specular Tint; the rest, w (1 - metallic), goes on.
- Transmission (weight transmission of the rest): the rest becomes w (1 - transmission).
- Dielectric specular: F0 = ((ior - 1) / (ior + 1))^2 scaled by 2 x Specular IOR Level (the IOR is
  re-derived from that F0), times Specular Tint; Fresnel is the real dielectric curve remapped from
  its own F0..1 onto F0..1.  No lobe when that F0 is 0 (level 0).
- "Multiscatter GGX" (the default distribution) multiplies each lobe by 1 + Fms (1 - E) / E with
  E = E(roughness, n.v) the directional albedo of the lobe with F = 1, Fms = Fss Eavg / (1 - Fss
  (1 - Eavg)) and Fss the lobe's cosine-weighted mean Fresnel (Kulla-Conty, as Cycles).
- Diffuse under the specular layer: weight w (1 - max_rgb(albedo)), albedo the specular layer's
  estimated directional albedo: darkening x lerp(F0, 1, s(roughness, n.v, ior)), darkening =
  (1 + Fms (1 - E) / E) / (1 / E), s the VNDF-averaged Fresnel interpolation factor.  Lambert
  (Cycles' Oren-Nayar with Diffuse Roughness 0), colour = base colour.

The tables E, Eavg and s are the same integrals Cycles tabulates (cycles_precompute.cpp: ggx_E 32x32,
ggx_Eavg 32, ggx_gen_schlick_ior_s 16x16x16, read with Cycles' linear lookups at the same grid
points), computed here by deterministic quadrature over the visible-normal distribution instead of
Monte Carlo; for the uniform world the lobes' exact directional albedos come from the same quadrature.
"""
from __future__ import annotations

import functools
import os

import numpy as np

from . import bsdf_kernels as _kernels

# Cycles: alpha_x * alpha_y below this is a singular (mirror) lobe, not evaluated for lights
ROUGHNESS_SQ_THRESH = 2e-10
# the dielectric with single-valued parameters through effects/bsdf_kernels.py (the same numbers as
# the numpy below; tests/test_shade.py compares the two with this set to False)
COMPILED = True


# -- Fresnel -------------------------------------------------------------------------------------

def f0_from_ior(ior):
    return ((ior - 1.0) / (ior + 1.0)) ** 2


def ior_from_f0(f0):
    s = np.sqrt(np.clip(f0, 0.0, 0.99))
    return (1.0 + s) / (1.0 - s)


def fresnel_dielectric(cos_i, eta):
    """Unpolarised Fresnel reflectance of a dielectric of relative IOR eta at incidence cosine cos_i
    (1 on total internal reflection)."""
    c = np.abs(cos_i)
    g2 = eta * eta - 1.0 + c * c
    ok = g2 > 0.0
    g = np.sqrt(np.where(ok, g2, 1.0))
    a = (g - c) / (g + c)
    b = (c * (g + c) - 1.0) / (c * (g - c) + 1.0)
    return np.where(ok, 0.5 * a * a * (1.0 + b * b), 1.0)


def fresnel_dielectric_fss(eta):
    """Cosine-weighted mean of the dielectric Fresnel over the hemisphere (Kulla-Conty's fit, the
    one Cycles uses)."""
    if eta < 1.0:
        return 0.997118 + eta * (0.1014 - eta * (0.965241 + eta * 0.130607))
    return (eta - 1.0) / (4.08567 + 1.00071 * eta)


def f82_tint_b(f0, tint):
    """The B term of the F82-tint metal model: F(cos) = Schlick(F0, cos) - B cos (1 - cos)^6 with
    F(acos(1/7)) = Schlick there x tint."""
    f = 6.0 / 7.0
    f5 = f ** 5
    schlick = f0 + (1.0 - f0) * f5
    return schlick * (7.0 / (f5 * f)) * (1.0 - tint)


def fresnel_f82(cos_i, f0, b):
    """(n,) cos, (n|1, 3) f0 and b -> (n, 3)."""
    s = np.clip(1.0 - cos_i, 0.0, 1.0)[:, None]
    s5 = s ** 5
    return np.clip(f0 + (1.0 - f0) * s5 - b * cos_i[:, None] * s5 * s, 0.0, 1.0)


def f82_fss(f0, b):
    return f0 + (1.0 - f0) / 21.0 - b / 126.0


# -- GGX -----------------------------------------------------------------------------------------

def ggx_d(a2, cos_nh):
    c2 = np.minimum(cos_nh * cos_nh, 1.0)
    return a2 / (np.pi * (1.0 - c2 + a2 * c2) ** 2)


def ggx_lambda(a2, cos_n):
    with np.errstate(divide="ignore", invalid="ignore"):
        t2 = np.maximum(1.0 / (cos_n * cos_n) - 1.0, 0.0)
    return 0.5 * (np.sqrt(1.0 + a2 * t2) - 1.0)


# -- tables ---------------------------------------------------------------------------------------

_QUAD = 48   # quadrature points per axis of the visible-normal disk


def _vndf_half_vectors(rough, mu, n=None):
    """Half vectors of the GGX visible-normal distribution for view (sqrt(1 - mu^2), 0, mu) at
    roughness `rough` (alpha = rough^2): (..., n*n, 3) on a midpoint grid of the unit disk (equal
    weights: the disk's uniform measure is the VNDF's), for broadcastable rough and mu."""
    n = n or _QUAD
    alpha = (np.asarray(rough, dtype=np.float64) ** 2)[..., None]
    mu = np.asarray(mu, dtype=np.float64)[..., None]
    u = (np.arange(n) + 0.5) / n
    r = np.sqrt(u)[:, None]
    phi = 2.0 * np.pi * u[None, :]
    t1 = (r * np.cos(phi)).ravel()
    t2 = (r * np.sin(phi)).ravel()
    vx = np.sqrt(np.maximum(1.0 - mu * mu, 0.0))
    # stretched view; the basis (0, 1, 0), (-vz, 0, vx) x view is one of many valid ones
    hx, hz = alpha * vx, mu
    ln = np.sqrt(hx * hx + hz * hz)
    hx, hz = hx / ln, hz / ln
    s = 0.5 * (1.0 + hz)
    t2 = (1.0 - s) * np.sqrt(np.maximum(1.0 - t1 * t1, 0.0)) + s * t2
    w = np.sqrt(np.maximum(1.0 - t1 * t1 - t2 * t2, 0.0))
    nx = t2 * (-hz) + w * hx
    ny = t1 + 0.0 * hx
    nz = t2 * hx + w * hz
    h = np.stack(np.broadcast_arrays(alpha * nx, alpha * ny, np.maximum(nz, 0.0)), axis=-1)
    h /= np.linalg.norm(h, axis=-1, keepdims=True)
    v = np.stack(np.broadcast_arrays(vx, 0.0 * vx, mu), axis=-1)
    return h, v


def _lobe_terms(rough, mu, n=None):
    """Per VNDF quadrature point: cos(h, v), the F = 1 estimator (1 + Li) / (1 + Li + Lo) of the
    directional albedo, and validity (reflection above the surface)."""
    h, v = _vndf_half_vectors(rough, mu, n)
    cos_hv = np.sum(h * v, axis=-1)
    lz = 2.0 * cos_hv * h[..., 2] - v[..., 2]
    a2 = (np.asarray(rough, dtype=np.float64) ** 4)[..., None]
    li = ggx_lambda(a2, v[..., 2])
    lo = ggx_lambda(a2, np.where(lz > 0, lz, 1.0))
    valid = (lz > 0.0) & (cos_hv > 0.0)
    g = np.where(valid, (1.0 + li) / (1.0 + li + lo), 0.0)
    return cos_hv, g, valid


def _grid(size):
    return np.clip(np.arange(size) / (size - 1), 1e-4, 1.0)


TABLES_FILE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "bsdf_tables.npz")
TABLES_VERSION = 1     # bump with any change to compute_tables or _QUAD


@functools.lru_cache(maxsize=None)
def tables() -> dict:
    """The lookup tables: the shipped effects/bsdf_tables.npz when it holds this version, else
    computed (compute_tables, a few seconds).  tests/test_shade.py checks the file against a fresh
    computation; `python effects/bsdf.py` rewrites it."""
    try:
        with np.load(TABLES_FILE) as z:
            if int(z["version"]) == TABLES_VERSION and int(z["quad"]) == _QUAD:
                return {k: z[k] for k in z.files if k not in ("version", "quad")}
    except (OSError, KeyError, ValueError):
        pass
    return compute_tables()


def compute_tables() -> dict:
    """The lookup tables, by quadrature.

    E[mu, r]        directional albedo of the GGX lobe with F = 1 (32 x 32)
    Eavg[r]         its cosine-weighted mean over mu (32)
    s_ior[z, mu, r] Cycles' ggx_gen_schlick_ior_s: VNDF mean of the remapped dielectric Fresnel
                    factor (0 for reflections below the surface), ior = ior_from_f0(z^4) (16^3)
    Es_ior[z,mu,r]  the same factor weighted like E (exact albedo part, for uniform light)
    Es5[mu, r], Eb[mu, r]  E-weighted means of (1 - c)^5 and c (1 - c)^6 (the F82 metal's terms)
    s5[mu, r]       Cycles' ggx_gen_schlick_s read at z = 0.5 (mean of its slices 7 and 8)
    """
    e, es5, eb, eavg = (np.empty((32, 32)), np.empty((32, 32)), np.empty((32, 32)), np.empty(32))
    mu_q = (np.arange(128) + 0.5) / 128
    for j, r in enumerate(_grid(32)):           # one roughness at a time: bounded memory
        cos_hv, g, _ = _lobe_terms(r, _grid(32))
        c = np.clip(cos_hv, 0.0, 1.0)
        e[:, j] = g.mean(axis=-1)
        es5[:, j] = (g * (1.0 - c) ** 5).mean(axis=-1)
        eb[:, j] = (g * c * (1.0 - c) ** 6).mean(axis=-1)
        _, g_avg, _ = _lobe_terms(r, mu_q)
        eavg[j] = (2.0 * mu_q * g_avg.mean(axis=-1)).mean()

    z = np.clip(np.arange(16) / 15.0, 1e-4, 0.99)
    iors = [float(ior_from_f0(zk ** 4)) for zk in z]
    s_ior, es_ior, s5 = np.empty((16, 16, 16)), np.empty((16, 16, 16)), np.zeros((16, 16))
    for j, r in enumerate(_grid(16)):
        cos16, g16, valid16 = _lobe_terms(r, _grid(16))
        for k, ior in enumerate(iors):
            f0r = f0_from_ior(ior)
            s = np.clip((fresnel_dielectric(cos16, ior) - f0r) / (1.0 - f0r), 0.0, 1.0)
            s_ior[k, :, j] = np.where(valid16, s, 0.0).mean(axis=-1)
            es_ior[k, :, j] = (g16 * s).mean(axis=-1)
        c16 = np.clip(cos16, 0.0, 1.0)
        for zk in (7.0 / 15.0, 8.0 / 15.0):
            expo = 5.0 * (1.0 - zk) / zk
            s5[:, j] += 0.5 * np.where(valid16, (1.0 - c16) ** expo, 0.0).mean(axis=-1)
    out = dict(E=e, Eavg=eavg, s_ior=s_ior, Es_ior=es_ior, Es5=es5, Eb=eb, s5=s5)
    return {k: np.clip(v, 0.0, 1.0) for k, v in out.items()}


def _lerp_index(x, size):
    x = np.clip(x, 0.0, 1.0) * (size - 1)
    i = np.minimum(x.astype(np.int64), size - 1)
    j = np.minimum(i + 1, size - 1)
    return i, j, x - i


def lookup_2d(table, x, y):
    """Cycles' lookup_table_read_2D: x along the fast axis (roughness), y the slow one (mu)."""
    ny, nx = table.shape
    x0, x1, tx = _lerp_index(np.asarray(x, dtype=np.float64), nx)
    y0, y1, ty = _lerp_index(np.asarray(y, dtype=np.float64), ny)
    a = (1 - tx) * table[y0, x0] + tx * table[y0, x1]
    b = (1 - tx) * table[y1, x0] + tx * table[y1, x1]
    return (1 - ty) * a + ty * b


def lookup_3d(table, x, y, z):
    nz = table.shape[0]
    z0, z1, tz = _lerp_index(np.asarray(z, dtype=np.float64), nz)
    return (1 - tz) * lookup_2d(table[z0], x, y) + tz * lookup_2d(table[z1], x, y)


def lookup_1d(table, x):
    i, j, t = _lerp_index(np.asarray(x, dtype=np.float64), table.shape[0])
    return (1 - t) * table[i] + t * table[j]


# -- the Principled BSDF -----------------------------------------------------------------------

@functools.lru_cache(maxsize=4096)
def _mu_curve(name: str, rough: float, z: float = -1.0) -> np.ndarray:
    """Table `name` read at one roughness (and z for the 3D ones) with Cycles' linear lookup: the
    curve over its mu grid, so that per fragment only mu is interpolated (lookup_1d on it gives
    exactly lookup_2d / lookup_3d)."""
    t = tables()[name]
    if t.ndim == 3:
        z0, z1, tz = _lerp_index(np.asarray(z), t.shape[0])
        t = (1 - tz) * t[int(z0)] + tz * t[int(z1)]
    x0, x1, tx = _lerp_index(np.asarray(rough), t.shape[1])
    return (1 - tx) * t[:, int(x0)] + tx * t[:, int(x1)]


def _lookup_3d_rows(table, x, y, z):
    """lookup_3d with one (x, y, z) per row: x, y, z (n,) (Cycles' trilinear read)."""
    nz, ny, nx = table.shape
    x0, x1, tx = _lerp_index(np.asarray(x, dtype=np.float64), nx)
    y0, y1, ty = _lerp_index(np.asarray(y, dtype=np.float64), ny)
    z0, z1, tz = _lerp_index(np.asarray(z, dtype=np.float64), nz)

    def plane(k):
        a = (1 - tx) * table[k, y0, x0] + tx * table[k, y0, x1]
        b = (1 - tx) * table[k, y1, x0] + tx * table[k, y1, x1]
        return (1 - ty) * a + ty * b
    return (1 - tz) * plane(z0) + tz * plane(z1)


def _curve(name, rough, mu, z=None):
    """Table `name` at roughness `rough` (a float, or one per fragment) and view cosines mu (n,)
    (and z for the 3D tables, a float or per fragment): one curve per material when the
    parameters are single values, else one lookup per fragment."""
    if np.ndim(rough) == 0 and np.ndim(z) == 0:
        return lookup_1d(_mu_curve(name, float(rough), -1.0 if z is None else float(z)), mu)
    t = tables()[name]
    if t.ndim == 2:
        return lookup_2d(t, rough, mu)
    n = mu.shape[0]
    return _lookup_3d_rows(t, np.broadcast_to(rough, (n,)), mu, np.broadcast_to(z, (n,)))


def _col(x):
    """A per-fragment (n,) parameter as a column (n, 1) against (n, 3) colours; a float as it is."""
    return x[:, None] if np.ndim(x) == 1 else x


def _fss_dielectric(eta):
    """fresnel_dielectric_fss for a float or one eta per fragment."""
    if np.ndim(eta) == 0:
        return fresnel_dielectric_fss(float(eta))
    lo = 0.997118 + eta * (0.1014 - eta * (0.965241 + eta * 0.130607))
    return np.where(eta < 1.0, lo, (eta - 1.0) / (4.08567 + 1.00071 * eta))


class Principled:
    """One Principled BSDF at n fragments with view cosines mu = n.v (n,); base colour (3,) or
    (n, 3); metallic, roughness, ior and specular_level each a float or one value per fragment
    (n,) (an input driven by a texture or a node chain), specular_tint (3,) or (n, 3).
    `direct(cos_nl, cos_nh, cos_hv)` gives the lobes' BRDF x cos(n.l) for one light direction per
    fragment; `ambient_parts()` the diffuse and glossy directional albedos under uniform white
    light.  Emission is the caller's.  Inputs are clamped as Cycles clamps them (roughness and
    metallic to [0, 1], IOR to >= 1e-5, Specular IOR Level and colours to >= 0)."""

    def __init__(self, mu, base, metallic=0.0, roughness=0.5, ior=1.5, specular_level=0.5,
                 specular_tint=(1.0, 1.0, 1.0), transmission=0.0, multiscatter=True):
        n = mu.shape[0]
        self.n = n

        def param(x, lo, hi):
            a = np.asarray(x, dtype=np.float64)
            if a.ndim == 0:
                return float(np.clip(a, lo, hi))
            return np.clip(np.broadcast_to(a.ravel() if a.size == n else a, (n,)), lo, hi).astype(np.float64)
        base = np.maximum(np.asarray(base, dtype=np.float64), 0.0)
        tint = np.maximum(np.asarray(specular_tint, dtype=np.float64), 0.0)
        self.rough = param(roughness, 0.0, 1.0)
        self.a2 = self.rough ** 4
        self.metallic = param(metallic, 0.0, 1.0)
        ior = param(ior, 1e-5, np.inf)
        specular_level = param(specular_level, 0.0, np.inf)
        self.multiscatter = multiscatter
        transmission = float(np.clip(transmission, 0.0, 1.0))
        self._fast = False
        if COMPILED and self._dielectric(mu, base, tint, ior, specular_level, transmission):
            return
        self.mu = np.clip(mu, 0.0, 1.0)
        mu_c = self.mu
        lobes = bool(np.any(self.metallic > 0) or np.any(specular_level > 0))
        if lobes:
            e = _curve("E", self.rough, mu_c)
        else:
            e = np.ones(n)
        self._e = e
        if multiscatter and lobes:
            eavg = _col(lookup_1d(tables()["Eavg"], self.rough))
            if np.ndim(eavg) == 0:
                eavg = float(eavg)
            missing = ((1.0 - e) / np.maximum(e, 1e-6))[:, None]
        else:
            eavg, missing = 1.0, None

        def gain(fss):      # (1 + Fms (1 - E) / E): the multiscatter gain on the single-scatter lobe
            if missing is None:
                return np.ones((1, 3))
            fms = fss * eavg / (1.0 - fss * (1.0 - eavg))
            return 1.0 + fms * missing

        w = 1.0
        # metallic lobe
        self.metal_w = w * self.metallic
        if np.any(self.metal_w > 0):
            self.metal_f0 = np.minimum(base, 1.0)
            f82 = np.minimum(tint, 1.0)
            self.metal_b = np.zeros_like(self.metal_f0) if np.all(f82 == 1.0) else f82_tint_b(self.metal_f0, f82)
            self.metal_gain = gain(np.clip(f82_fss(self.metal_f0, self.metal_b), 0.0, 1.0)) * _col(self.metal_w)
        w *= 1.0 - self.metallic
        w *= 1.0 - transmission
        # dielectric specular layer
        f0 = f0_from_ior(ior)
        eta = ior
        if np.ndim(specular_level) == 0 and np.ndim(ior) == 0:
            if specular_level != 0.5:
                f0 *= 2.0 * specular_level
                eta = float(ior_from_f0(f0))
                if ior < 1.0:
                    eta = 1.0 / eta
            self.spec_w = w if eta != 1.0 else 0.0
        else:
            adjust = np.broadcast_to(specular_level != 0.5, (n,))
            f0 = np.where(adjust, f0 * 2.0 * specular_level, f0)
            eta_adj = ior_from_f0(f0)
            eta = np.where(adjust, np.where(ior < 1.0, 1.0 / eta_adj, eta_adj), ior)
            self.spec_w = np.where(eta != 1.0, w, 0.0)
        if np.any(self.spec_w > 0):
            self.eta = eta
            self.spec_f0 = np.clip(_col(f0) * tint, 0.0, 1.0)
            self.f0_real = f0_from_ior(eta)
            fss_s = np.clip((_fss_dielectric(eta) - self.f0_real) / (1.0 - self.f0_real), 0.0, 1.0)
            fss = self.spec_f0 + (1.0 - self.spec_f0) * _col(fss_s)
            g = gain(fss)
            self.spec_gain = g * _col(self.spec_w)
            self._z = np.sqrt(np.abs((eta - 1.0) / (eta + 1.0)))
            if np.ndim(self._z) == 0:
                self._z = float(self._z)
            s = _curve("s_ior", self.rough, mu_c, self._z)[:, None]
            darkening = g * e[:, None] if missing is not None else 1.0
            albedo = darkening * (self.spec_f0 + (1.0 - self.spec_f0) * s)
            diffuse_w = w * np.clip(1.0 - albedo.max(axis=1), 0.0, 1.0)
            if np.ndim(self.spec_w) == 1:      # no specular layer where eta is 1: nothing taken
                diffuse_w = np.where(self.spec_w > 0, diffuse_w, w)
            self.diffuse = base * diffuse_w[:, None]
        else:
            self.diffuse = np.empty((n, 3))
            self.diffuse[:] = base * _col(w)

    def _dielectric(self, mu, base, tint, ior, specular_level, transmission) -> bool:
        """The set-up of __init__ by effects/bsdf_kernels.py's compiled pass, for the dielectric with
        single-valued parameters (base colour per fragment or not): the scalars as __init__ computes
        them, then the per-fragment arrays in one pass, the same numbers.  False (nothing set) for
        any other case, and where some view cosine is NaN, which __init__'s numpy handles."""
        n = self.n
        mu = np.asarray(mu)
        if (n == 0 or mu.dtype != np.float64 or mu.ndim != 1 or np.ndim(self.rough) or np.ndim(self.metallic)
                or np.ndim(ior) or np.ndim(specular_level) or self.metallic != 0.0 or tint.shape != (3,)
                or base.shape not in ((3,), (n, 3))):
            return False
        lobes = specular_level > 0
        w = 1.0
        w *= 1.0 - self.metallic
        w *= 1.0 - transmission
        f0 = f0_from_ior(ior)
        eta = ior
        if specular_level != 0.5:
            f0 *= 2.0 * specular_level
            eta = float(ior_from_f0(f0))
            if ior < 1.0:
                eta = 1.0 / eta
        spec_w = w if eta != 1.0 else 0.0
        if not spec_w > 0:
            return False
        ms = bool(self.multiscatter and lobes)
        eavg = float(lookup_1d(tables()["Eavg"], self.rough)) if ms else 1.0
        spec_f0 = np.clip(f0 * tint, 0.0, 1.0)
        f0_real = f0_from_ior(eta)
        fss_s = np.clip((_fss_dielectric(eta) - f0_real) / (1.0 - f0_real), 0.0, 1.0)
        fss = spec_f0 + (1.0 - spec_f0) * fss_s
        fms = fss * eavg / (1.0 - fss * (1.0 - eavg)) if ms else np.zeros(3)
        z = float(np.sqrt(np.abs((eta - 1.0) / (eta + 1.0))))
        mu_c, e, gain, diffuse = np.empty(n), np.empty(n), np.empty((n, 3)), np.empty((n, 3))
        if not _kernels.dielectric_setup(np.ascontiguousarray(mu), np.ascontiguousarray(base.reshape(-1, 3)),
                                         _mu_curve("E", float(self.rough), -1.0),
                                         _mu_curve("s_ior", float(self.rough), z), np.asarray(fms, dtype=np.float64),
                                         ms, np.ascontiguousarray(spec_f0, dtype=np.float64), float(spec_w),
                                         float(w), mu_c, e, gain, diffuse):
            return False
        self.mu, self._e = mu_c, e
        self.metal_w = 1.0 * self.metallic        # as __init__: w (still 1) x metallic
        self.spec_w, self.eta, self.spec_f0, self.f0_real = spec_w, eta, spec_f0, f0_real
        self.spec_gain, self._z, self.diffuse = gain, z, diffuse
        self._fast = True
        return True

    def direct(self, cos_nl, cos_nh, cos_hv):
        """(n, 3) BRDF x cos(n.l) for unit light directions with the given cosines (the caller
        multiplies by the light's irradiance / cos(n.l), i.e. its radiance integral); 0 where
        cos_nl <= 0."""
        if self._fast and all(isinstance(x, np.ndarray) and x.dtype == np.float64 and x.shape == (self.n,)
                              for x in (cos_nl, cos_nh, cos_hv)):
            out = np.empty((self.n, 3))
            _kernels.dielectric_direct(np.ascontiguousarray(cos_nl), np.ascontiguousarray(cos_nh),
                                       np.ascontiguousarray(cos_hv), self.mu, self.diffuse, self.spec_gain,
                                       self.spec_f0, float(self.a2), bool(self.a2 > ROUGHNESS_SQ_THRESH),
                                       self.eta * self.eta - 1.0, float(self.f0_real),
                                       1.0 / (1.0 - self.f0_real), out)
            return out
        out = self.diffuse * (np.maximum(cos_nl, 0.0) * (1.0 / np.pi))[:, None]
        glossy = self.a2 > ROUGHNESS_SQ_THRESH
        if np.any(glossy) and (np.any(self.metal_w > 0) or np.any(self.spec_w > 0)):
            ok = (cos_nl > 0.0) & (self.mu > 0.0) & glossy
            mu = np.where(ok, self.mu, 1.0)
            a2 = np.where(ok, self.a2, 1.0) if np.ndim(self.a2) == 1 else self.a2
            common = ggx_d(a2, cos_nh) / (4.0 * mu) / (1.0 + ggx_lambda(a2, mu)
                                                       + ggx_lambda(a2, np.where(ok, cos_nl, 1.0)))
            common = np.where(ok, common, 0.0)[:, None]
            if np.any(self.metal_w > 0):
                out = out + self.metal_gain * fresnel_f82(cos_hv, self.metal_f0, self.metal_b) * common
            if np.any(self.spec_w > 0):
                fr = fresnel_dielectric(cos_hv, self.eta)
                s = _col(np.clip((fr - self.f0_real) * (1.0 / (1.0 - self.f0_real)), 0.0, 1.0))
                out = out + self.spec_gain * (self.spec_f0 + (1.0 - self.spec_f0) * s) * common
        return out

    def ambient(self):
        """(n, 3) reflected radiance under a uniform white environment of radiance 1."""
        d, g = self.ambient_parts()
        return d + g

    def ambient_parts(self):
        """(diffuse, glossy), each (n, 3): the diffuse weight, and each lobe's exact directional
        albedo (quadrature tables) x its gain."""
        if self._fast:
            out = np.empty((self.n, 3))
            _kernels.dielectric_ambient(self.mu, self._e, _mu_curve("Es_ior", float(self.rough), float(self._z)),
                                        self.spec_gain, self.spec_f0, out)
            return self.diffuse, out
        out = np.zeros((self.n, 3))
        mu = self.mu
        if np.any(self.metal_w > 0) or np.any(self.spec_w > 0):
            e = self._e[:, None]
        if np.any(self.metal_w > 0):
            es5 = _curve("Es5", self.rough, mu)[:, None]
            eb = _curve("Eb", self.rough, mu)[:, None]
            f0, b = self.metal_f0, self.metal_b
            out += self.metal_gain * (f0 * e + (1.0 - f0) * es5 - b * eb)
        if np.any(self.spec_w > 0):
            es = _curve("Es_ior", self.rough, mu, self._z)[:, None]
            f0 = self.spec_f0
            out += self.spec_gain * (f0 * e + (1.0 - f0) * es)
        return self.diffuse, out


if __name__ == "__main__":      # regenerate the shipped tables
    t = compute_tables()
    np.savez_compressed(TABLES_FILE, version=TABLES_VERSION, quad=_QUAD, **t)
    print(f"wrote {TABLES_FILE}: " + ", ".join(f"{k} {v.shape}" for k, v in t.items()))
