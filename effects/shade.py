"""SHADE: the object's surface evaluated at fragments (DESIGN.md §5, paper §4.5).

Output is scene-linear RGB radiance toward the camera; Blender's colour management applies later.

Light units (Blender's, documented here because every number in a comparison depends on them):
- POINT and SPOT: power P in watts is spread uniformly over the sphere, radiant intensity
  I = P / (4 pi) W/sr, so irradiance at distance d and incidence angle theta is I cos(theta) / d^2.
  SPOT multiplies by its cone mask: 0 outside the half angle spot_size / 2, smoothstep over the
  inner fraction spot_blend of (1 - cos(half angle)) as in Cycles; the cone does not change I.
  A spot with a radius and soft shadows takes the cone per shadow ray, from each sampled point of
  its sphere (as Cycles evaluates it per light sample: a softer edge); with shadows off, or one
  shadow sample, from its centre.  A point or spot light with a radius and Soft Falloff (Blender's
  default) is a disk facing the point for Cycles: irradiance x d^2 / (d^2 + r^2).
- SUN: strength is irradiance in W/m^2 on a surface facing it: E = S cos(theta).
- AREA: a one-sided Lambertian emitter facing `direction`, at distances large against its size;
  radiance P / (pi A) over its area A (its power P leaves through the hemisphere), hence
  I(phi) = P cos(phi) / pi at angle phi off its axis (a small-source approximation; against
  Cycles see tests/test_cycles_shadows.py).
Shadows (effects/shadows.py, when shade() is given a ShadowScene): each light's contribution is
multiplied by the fraction of it that reaches the point through the scene as it was at the
fragment's time; the sizes of lights (sun angle, point and spot radius, area size) soften those
shadows.  The unshadowed contribution itself treats every light as a small source; with shadows
on, an area light with a size gets its near-field irradiance from the same samples.

Surface (effects/bsdf.py, DESIGN.md §5): Blender's Principled BSDF for direct light as Cycles
evaluates it -- GGX specular (alpha = roughness^2, height-correlated Smith G2) with the Principled
v2 Fresnel (IOR, Specular IOR Level, Specular Tint), the F82-tint metal weighted by Metallic, the
Multiscatter GGX energy gain, and Lambert diffuse with the weight the specular layer leaves, base
colour from the value, an image texture by UV, or the shader nodes linked into Base Color
(effects/shadernodes.py, Material.inputs; Emission Color likewise).  Roughness below 0.0038 is Cycles' mirror limit:
its lobes then add nothing for lights (a delta lobe cannot meet a point or sun light).  A Diffuse
BSDF is Lambert; an Emission shader only emits; a MixMaterial blends its two surfaces per fragment;
MaterialSlots shades each fragment with its face's material.  World (effects/world.py): uniform
radiance W reflects W x (diffuse weight + lobe albedos), an environment image through its
spherical harmonics.  Plus emission * emission_strength.

Emission-only (material.emission_only): exactly emission * emission_strength, like a pure Emission
shader in Cycles, for comparisons with Cycles.

Shading is two-sided: on back faces (facing < 0) the normal is flipped, as Blender does.  Where
the nodes replace the normal (Normal Map, Bump), each light is weighted by Cycles' bump shadowing
term (bump_shadowing) against the smooth normal.

Alpha (coverage_alpha): Principled Alpha scales a fragment's coverage in the composite, so what is
behind shows through by 1 - alpha, as Cycles mixes in a transparent BSDF.
"""
from __future__ import annotations

import numpy as np

from . import shade_kernels as _k
from .bsdf import Principled
from .footprint import uv_footprint
from .scene import MaterialSlots, MixMaterial
from .shadernodes import Env
from .world import World
from .textures import TextureCache, TextureError
from ..tao.soa import take_rows

_FOUR_PI = 4.0 * np.pi
# SHADE's compiled passes (effects/shade_kernels.py) where the rows allow them; False: numpy's chain
# through _unit everywhere (a test swaps _unit for Cycles' float32 one)
_COMPILED = True


def _unit(v: np.ndarray) -> tuple:
    if _COMPILED and _k.contiguous_rows(v):   # one compiled pass, the same bits (effects/shade_kernels.py)
        return _k.unit_rows(v)
    n = np.sqrt(np.einsum("...i,...i->...", v, v))
    with np.errstate(divide="ignore"):
        inv = np.where(n > 0, 1.0 / n, 0.0)
    return v * inv[..., None], n


def view_directions(positions: np.ndarray, camera) -> np.ndarray:
    """Unit vectors from surface points toward the eye (perspective) or along +view axis (ortho)."""
    if camera is None:
        raise ValueError("shade: a camera is needed for view-dependent shading")
    if camera.is_ortho:
        return np.broadcast_to(camera.rotation[:, 2], positions.shape).copy()
    origin = np.asarray(camera.origin)
    if (_COMPILED and isinstance(positions, np.ndarray) and positions.dtype == np.float64 and positions.ndim == 2
            and positions.shape[1] == 3 and origin.shape == (3,) and origin.dtype.kind == "f"):
        return _k.view_dirs(origin, positions)      # _unit(origin - positions), one pass
    v, _ = _unit(camera.origin - positions)
    return v


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.einsum("ij,ij->i", a, b), in one compiled pass for contiguous rows (the same bits)."""
    if _COMPILED and _k.contiguous_rows(a) and _k.contiguous_rows(b):
        return _k.dot_rows(a, b)
    return np.einsum("ij,ij->i", a, b)


def _light_terms(nrm: np.ndarray, l: np.ndarray, v: np.ndarray):
    """(n.l, n.h, h.v) with h the unit half vector of l and v: one compiled pass where the rows
    allow it (effects/shade_kernels.py, the same bits), else numpy's."""
    row = isinstance(l, np.ndarray) and l.ndim == 2 and l.shape == nrm.shape and l.dtype == np.float64
    if _COMPILED and row and _k.contiguous_rows(nrm) and _k.contiguous_rows(v) and (
            _k.contiguous_rows(l) or (l.strides == (0, 8) and l.shape[0] > 0)):
        return _k.light_terms(nrm, l, v)
    cos_nl = np.einsum("ij,ij->i", nrm, l)
    h, _ = _unit(l + v)
    return cos_nl, np.einsum("ij,ij->i", nrm, h), np.einsum("ij,ij->i", h, v)


def base_colors(frags, material, textures: TextureCache | None = None, warnings: list | None = None,
                duv: np.ndarray | None = None) -> np.ndarray:
    """(n, 3) albedo: the image texture by UV when set and readable, else the constant base colour.

    An unreadable texture falls back to the base colour and appends a message naming the file to
    `warnings` (or raises TextureError when warnings is None)."""
    n = len(frags)
    base = np.broadcast_to(np.asarray(material.base_color, dtype=np.float64), (n, 3)).copy()
    path = material.base_color_texture
    if path and n:
        tex = textures if textures is not None else TextureCache()
        try:
            base = tex.rgb(path, frags.uv, duv=duv)
        except TextureError as err:
            if warnings is None:
                raise
            warnings.append(f"{err}; using the material's base colour instead")
    return base


def spot_mask(light, l_to_surface: np.ndarray) -> np.ndarray:
    """Cycles' spot cone: smoothstep over the blend region inside the cone of full angle spot_size."""
    axis, _ = _unit(np.asarray(light.direction, dtype=np.float64))
    cos_a = l_to_surface @ axis
    cos_half = np.cos(0.5 * float(light.spot_size))
    smooth = (1.0 - cos_half) * float(light.spot_blend)
    t = cos_a - cos_half
    if smooth > 0:
        x = np.clip(t / smooth, 0.0, 1.0)
        m = x * x * (3.0 - 2.0 * x)
    else:
        m = np.ones_like(t)
    return np.where(t > 0, m, 0.0)


def spot_reach(light, positions: np.ndarray) -> np.ndarray:
    """(n,) bool: where some point of a spot light's sphere of `radius` sees the point inside its
    cone (the centre's angle off the axis below the half angle plus the sphere's angular radius)."""
    axis, _ = _unit(np.asarray(light.direction, dtype=np.float64))
    d, dist = _unit(positions - np.asarray(light.position, dtype=np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        spread = np.arcsin(np.clip(float(light.radius) / np.where(dist > 0, dist, 1.0), 0.0, 1.0))
    return np.arccos(np.clip(d @ axis, -1.0, 1.0)) < 0.5 * float(light.spot_size) + spread + 1e-9


def sun_direction(light) -> np.ndarray:
    """(3,) the unit direction toward a sun."""
    l, _ = _unit(-np.asarray(light.direction, dtype=np.float64))
    return l


def light_irradiance(light, positions: np.ndarray, normals: np.ndarray, cone: bool = True):
    """Per point: (E (n, 3) irradiance on the surface incl. cos theta, l (n, 3) unit direction to light).
    cone=False leaves a spot light's cone out (the shadow rays apply it per ray)."""
    typ = light.type
    color = np.asarray(light.color, dtype=np.float64) * float(light.energy)
    if typ == "SUN":
        l = np.broadcast_to(sun_direction(light), positions.shape)
        cos = np.maximum(np.einsum("ij,ij->i", normals, l), 0.0)
        return cos[:, None] * color, l
    if typ not in ("POINT", "SPOT", "AREA"):
        raise ValueError(f"light type must be 'POINT', 'SUN', 'SPOT' or 'AREA', got {typ!r}")
    to_light = np.asarray(light.position, dtype=np.float64) - positions
    l, dist = _unit(to_light)
    d2 = dist * dist
    cos = np.maximum(np.einsum("ij,ij->i", normals, l), 0.0)
    if typ == "AREA":
        axis, _ = _unit(np.asarray(light.direction, dtype=np.float64))
        intensity = np.maximum(-(l @ axis), 0.0) / np.pi
    else:
        intensity = np.full(positions.shape[0], 1.0 / _FOUR_PI)
        if typ == "SPOT" and cone:
            intensity = intensity * spot_mask(light, -l)
    r = float(getattr(light, "radius", 0.0)) if typ != "AREA" else 0.0
    if r > 0.0 and getattr(light, "soft_falloff", False):
        # Cycles' soft falloff samples a disk of the radius facing the point: its irradiance is
        # the small source's x d^2 / (d^2 + r^2) (the disk's cone, pi sin^2 x cos over pi r^2)
        intensity = intensity * (d2 / (d2 + r * r))
    with np.errstate(divide="ignore", invalid="ignore"):
        e = np.where(d2 > 0, intensity * cos / np.where(d2 > 0, d2, 1.0), 0.0)
    return e[:, None] * color, l



def shade(frags, material, lights, world_color, camera, textures: TextureCache | None = None,
          warnings: list | None = None, motion=None, shadows=None) -> np.ndarray:
    """(n, 3) scene-linear radiance of fragments (tao.soa.Fragments or anything with position,
    normal, uv, facing; `face` for a MaterialSlots) under `lights` with the world as ambient light.
    material: a Material, a MixMaterial (two shaded and blended per fragment) or MaterialSlots (each
    fragment shaded with its face's material).  world_color: an RGB tuple (uniform world) or a
    World.  See the module doc for units.  motion: the object's MotionData, which gives texture
    lookups their filter footprint.  shadows: an effects.shadows.ShadowScene (None: lights are
    unshadowed); it needs the fragments' obj, face, bary, time and sample."""
    n = len(frags)
    if isinstance(material, MaterialSlots):
        out = np.zeros((n, 3))
        if n == 0:
            return out
        slot = material.slots_of(np.asarray(frags.face, dtype=np.int64))
        for k in np.unique(slot):
            idx = np.flatnonzero(slot == k)
            sub = take_rows(frags, idx) if len(idx) < n else frags
            out[idx] = shade(sub, material.materials[int(k)], lights, world_color, camera, textures,
                             warnings, motion, shadows)
        return out
    if isinstance(material, MixMaterial):
        fac = float(np.clip(material.factor, 0.0, 1.0))
        a = shade(frags, material.a, lights, world_color, camera, textures, warnings, motion, shadows) \
            if fac < 1 else 0.0
        b = shade(frags, material.b, lights, world_color, camera, textures, warnings, motion, shadows) \
            if fac > 0 else 0.0
        return (1.0 - fac) * a + fac * b + np.zeros((n, 3))
    inputs = getattr(material, "inputs", None) or {}
    env = Env(frags, textures, motion, camera) if inputs and n else None
    strength = inputs["emission_strength"].evaluate(env)[:, None] if "emission_strength" in inputs and n else \
        float(material.emission_strength)
    if "emission" in inputs and n:
        emission = inputs["emission"].evaluate(env) * strength
    else:
        emission = np.asarray(material.emission, dtype=np.float64) * strength
    if material.emission_only or material.shader == "EMISSION":
        return np.broadcast_to(emission, (n, 3)).copy()
    if n == 0:
        return np.zeros((0, 3))
    if "base_color" in inputs:
        albedo = inputs["base_color"].evaluate(env)
    elif material.base_color_texture:
        duv = uv_footprint(frags, motion, camera)
        albedo = base_colors(frags, material, textures, warnings, duv=duv)
    else:
        albedo = np.asarray(material.base_color, dtype=np.float64)[:3]     # one colour: kept (3,)
    p = np.asarray(frags.position, dtype=np.float64)
    nrm, _ = _unit(np.asarray(inputs["normal"].evaluate(env) if "normal" in inputs else frags.normal,
                              dtype=np.float64))
    v = view_directions(p, camera)
    # back faces (geometric facing, not the interpolated normal, which may dip away from the eye at
    # silhouettes of front faces) are shaded with the flipped normal, as Blender does
    flip = np.asarray(frags.facing) < 0
    nrm[flip] *= -1.0
    smooth = None
    if "normal" in inputs:              # the nodes replaced the normal: Cycles' bump shadowing applies
        smooth, _ = _unit(np.asarray(frags.normal, dtype=np.float64))
        smooth[flip] *= -1.0
    mu = _dot(nrm, v)
    if material.shader == "DIFFUSE":
        bsdf = Principled(mu, albedo, specular_level=0.0, roughness=1.0, multiscatter=False)
    else:
        # an input linked to a texture or node chain is evaluated per fragment like Base Color
        par = {k: (inputs[k].evaluate(env) if k in inputs else getattr(material, k))
               for k in ("roughness", "metallic", "ior", "specular", "specular_tint")}
        bsdf = Principled(mu, albedo, metallic=par["metallic"], roughness=par["roughness"],
                          ior=par["ior"], specular_level=par["specular"],
                          specular_tint=par["specular_tint"], transmission=material.transmission,
                          multiscatter=material.multiscatter)
    world = world_color if isinstance(world_color, World) else World(color=tuple(world_color))
    out = world.reflected(bsdf, nrm, v)
    for k, light in enumerate(lights):
        # a spot light with a radius and soft shadows: its cone is applied per shadow ray, from each
        # sampled point of the light, which softens the cone's edge as Cycles does
        per_ray = shadows is not None and shadows.cone_per_ray(light)
        if light.type == "SUN":
            # light_irradiance's, from the n.l of the light's terms (the same einsum, computed once)
            l = np.broadcast_to(sun_direction(light), p.shape)
            cos_nl, cos_nh, cos_hv = _light_terms(nrm, l, v)
            e = np.maximum(cos_nl, 0.0)[:, None] * (np.asarray(light.color, dtype=np.float64) * float(light.energy))
        else:
            e, l = light_irradiance(light, p, nrm, cone=not per_ray)
            cos_nl, cos_nh, cos_hv = _light_terms(nrm, l, v)
        lit = cos_nl > 0.0
        if shadows is not None:
            # no rays where the light adds nothing: e.max(axis=1) > 0 (NaN propagating alike), by
            # columns
            lit &= np.maximum(np.maximum(e[:, 0], e[:, 1]), e[:, 2]) > 0.0
            if per_ray:
                lit &= spot_reach(light, p)
        if not lit.any():
            continue
        if shadows is not None:
            e = e * shadows.visibility(frags, k, light, lit, normals=nrm)[:, None]
        f = bsdf.direct(cos_nl, cos_nh, cos_hv)
        if smooth is not None:
            every, diffuse = bump_shadowing(smooth, nrm, l, material.bump_model, material.bump_correction)
            f = (f - (1.0 - diffuse)[:, None] * bsdf.diffuse * (np.maximum(cos_nl, 0.0) / np.pi)[:, None]) \
                * every[:, None]
        # light_irradiance gives E = I cos(n.l) / d^2; the lobes already hold cos(n.l)
        if (isinstance(out, np.ndarray) and out.shape == (n, 3) and out.dtype == np.float64
                and out.flags.writeable and np.shape(e) == (n, 3) and np.shape(f) == (n, 3)):
            _k.add_lobes(out, lit, e, cos_nl, f)        # the same sum in one compiled pass
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                out += np.where(lit[:, None], e / np.where(lit, cos_nl, 1.0)[:, None] * f, 0.0)
    return out + emission


def bump_shadowing(smooth: np.ndarray, normal: np.ndarray, l: np.ndarray, model: str = "4.5",
                   correction: bool = True) -> tuple:
    """Cycles' bump_shadowing_term for light directions l at fragments whose shading normal the
    nodes replaced (`normal`, unit) on the smooth normal `smooth` (unit): (every, diffuse), each
    (n,), the factors on all lobes and on the diffuse lobe alone.

    model '4.5' (Blender 4.5 and later): a light on the other side of the smooth surface than the
    normal is rejected for every lobe (dot(Ns, l) dot(Ns, N) dot(N, l) < 0); with Bump Map
    Correction the diffuse lobe is further scaled by the GGX masking G1(alpha^2, |Ns.l|) with
    alpha^2 = clamp(tan^2(angle between N and Ns) / 8, 0, 1), and by 0 where |Ns.l| < 1e-6.
    model '4.2' (before 4.5): only the diffuse lobe, by g = (Ns.l) / ((N.l)(Ns.N)) (Ns flipped where
    N.l < 0): 1 for g >= 1, 0 for g < 0, else (with Bump Map Correction) g + g^2 - g^3."""
    from .bsdf import ggx_lambda
    cos_si = np.einsum("ij,ij->i", smooth, l)
    cos_sn = np.einsum("ij,ij->i", smooth, normal)
    cos_ni = np.einsum("ij,ij->i", normal, l)
    one = np.ones(l.shape[0])
    same = np.all(smooth == normal, axis=1)          # Cycles: isequal(sc->N, sd->N) -> no term
    if model == "4.2":
        s = np.where(cos_ni < 0.0, -1.0, 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            den = cos_ni * (s * cos_sn)
            g = np.where(den != 0.0, (s * cos_si) / np.where(den != 0.0, den, 1.0), 0.0)
        d = np.where(g >= 1.0, 1.0, np.where(g < 0.0, 0.0, (g + g * g - g * g * g) if correction else 1.0))
        return one, np.where(same, 1.0, d)
    every = np.where(same | ~(cos_si * cos_sn * cos_ni < 0.0), 1.0, 0.0)
    d = one
    if correction:
        cos_i, cos_d = np.abs(cos_si), np.abs(cos_sn)
        with np.errstate(divide="ignore", invalid="ignore"):
            tan2 = np.where(cos_d > 0.0, 1.0 / (cos_d * cos_d) - 1.0, np.inf)
            a2 = np.clip(0.125 * tan2, 0.0, 1.0)
            g1 = 1.0 / (1.0 + ggx_lambda(a2, np.where(cos_i > 0.0, cos_i, 1.0)))
        d = np.where((cos_d >= 1.0) | (cos_i >= 1.0), 1.0, np.where(cos_i < 1e-6, 0.0, g1))
    return every, np.where(same, 1.0, d)


def has_alpha(material) -> bool:
    """True when some fragment of `material` may have alpha below 1 (coverage_alpha is not None)."""
    if isinstance(material, MaterialSlots):
        return any(has_alpha(m) for m in material.materials)
    if isinstance(material, MixMaterial):
        return has_alpha(material.a) or has_alpha(material.b)
    return "alpha" in (getattr(material, "inputs", None) or {}) or float(getattr(material, "alpha", 1.0)) < 1.0


def coverage_alpha(frags, material, textures: TextureCache | None = None, motion=None, camera=None):
    """(n,) the material's Alpha at the fragments, in [0, 1], which scales their coverage in the
    composite (Cycles mixes the surface with what is behind it by alpha: a transparent BSDF of
    weight 1 - alpha); None when the material is opaque everywhere.  A MixMaterial blends its two
    alphas by its factor, MaterialSlots takes each face's material."""
    if not has_alpha(material):
        return None
    n = len(frags)
    if isinstance(material, MaterialSlots):
        out = np.ones(n)
        slot = material.slots_of(np.asarray(frags.face, dtype=np.int64))
        for k in np.unique(slot):
            idx = np.flatnonzero(slot == k)
            a = coverage_alpha(take_rows(frags, idx) if len(idx) < n else frags, material.materials[int(k)], textures,
                               motion, camera)
            if a is not None:
                out[idx] = a
        return out
    if isinstance(material, MixMaterial):
        fac = float(np.clip(material.factor, 0.0, 1.0))
        a = coverage_alpha(frags, material.a, textures, motion, camera)
        b = coverage_alpha(frags, material.b, textures, motion, camera)
        return (1.0 - fac) * (1.0 if a is None else a) + fac * (1.0 if b is None else b) + np.zeros(n)
    node = material.inputs.get("alpha")
    if node is None:
        return np.full(n, float(np.clip(material.alpha, 0.0, 1.0)))
    return np.clip(node.evaluate(Env(frags, textures, motion, camera)), 0.0, 1.0)
