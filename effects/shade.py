"""SHADE: the object's surface evaluated at fragments (DESIGN.md §5, paper §4.5).

Output is scene-linear RGB radiance toward the camera; Blender's colour management applies later.

Light units (Blender's, documented here because every number in a comparison depends on them):
- POINT and SPOT: power P in watts is spread uniformly over the sphere, radiant intensity
  I = P / (4 pi) W/sr, so irradiance at distance d and incidence angle theta is I cos(theta) / d^2.
  SPOT multiplies by its cone mask: 0 outside the half angle spot_size / 2, smoothstep over the
  inner fraction spot_blend of (1 - cos(half angle)) as in Cycles; the cone does not change I.
- SUN: strength is irradiance in W/m^2 on a surface facing it: E = S cos(theta).
- AREA: a one-sided emitter facing `direction`, at distances large against its size; radiance
  P / (4 A) over its area A, hence I(phi) = P cos(phi) / 4 at angle phi off its axis.
  (A small-source approximation; no Cycles comparison has been made for area lights.)
Lights are unshadowed (no occlusion rays), and all are small sources: the radius of point and spot
lights and the size of area lights do not soften anything.

Surface: Lambert with albedo = base colour (or image texture by UV), BRDF albedo / pi, plus a simple
specular lobe: normalised Blinn-Phong, specular * (k + 8) / (8 pi) * (n.h)^k with k = 2 / r^4 - 2
(r = roughness, the usual alpha = r^2 mapping), uncoloured; plus the world colour as a uniform,
unoccluded environment of radiance W, whose diffuse reflection is exactly albedo * W; plus
emission * emission_strength.

Emission-only (material.emission_only): exactly emission * emission_strength, like a pure Emission
shader in Cycles, for comparisons with Cycles.

Shading is two-sided: on back faces (facing < 0) the normal is flipped, as Blender does.
"""
from __future__ import annotations

import numpy as np

from .textures import TextureCache, TextureError

_FOUR_PI = 4.0 * np.pi


def _unit(v: np.ndarray) -> tuple:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where(n > 0, v / np.where(n > 0, n, 1.0), 0.0)
    return u, n[..., 0]


def view_directions(positions: np.ndarray, camera) -> np.ndarray:
    """Unit vectors from surface points toward the eye (perspective) or along +view axis (ortho)."""
    if camera is None:
        raise ValueError("shade: a camera is needed for view-dependent shading")
    if camera.is_ortho:
        return np.broadcast_to(camera.rotation[:, 2], positions.shape).copy()
    v, _ = _unit(camera.origin - positions)
    return v


def uv_footprint(frags, motion, camera) -> np.ndarray | None:
    """(n, 4) (du/dx, dv/dx, du/dy, dv/dy) per pixel sample at each fragment, for filtered texture
    lookups: the affine map from screen to UV of the fragment's face, posed at the fragment's time
    (linear between TAO samples) and projected; divided by sqrt(samples per pixel), the spacing of
    the samples.  Faces seen edge-on get 0 (a finest-level lookup).  None without UVs."""
    if motion is None or motion.uvs is None or len(frags) == 0:
        return None
    face = np.asarray(frags.face, dtype=np.int64)
    if face.min() < 0 or face.max() >= motion.n_faces:
        return None  # synthetic fragments not on the object's faces: no footprint
    tri = motion.faces[face]
    times = motion.times
    t = np.asarray(frags.time, dtype=np.float64)
    if times.shape[0] == 1:
        corners = motion.positions[0][tri]
    else:
        i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, times.shape[0] - 2)
        w = np.clip((t - times[i]) / (times[i + 1] - times[i]), 0.0, 1.0)[:, None, None]
        a = motion.positions[i[:, None], tri]
        corners = a + w * (motion.positions[i[:, None] + 1, tri] - a)
    px = camera.project(camera.to_camera(corners))            # (n, 3, 2)
    uvc = motion.uvs[face]                                      # (n, 3, 2)
    dp = np.stack([px[:, 1] - px[:, 0], px[:, 2] - px[:, 0]], axis=2)    # columns: screen edges
    du = np.stack([uvc[:, 1] - uvc[:, 0], uvc[:, 2] - uvc[:, 0]], axis=2)
    det = dp[:, 0, 0] * dp[:, 1, 1] - dp[:, 0, 1] * dp[:, 1, 0]
    ok = np.isfinite(det) & (np.abs(det) > 1e-12)
    inv = np.zeros_like(dp)
    d = np.where(ok, det, 1.0)
    inv[:, 0, 0], inv[:, 0, 1] = dp[:, 1, 1] / d, -dp[:, 0, 1] / d
    inv[:, 1, 0], inv[:, 1, 1] = -dp[:, 1, 0] / d, dp[:, 0, 0] / d
    jac = np.einsum("nij,njk->nik", du, inv)                   # d(u, v) / d(x, y)
    jac[~ok] = 0.0
    jac /= np.sqrt(camera.samples)
    return np.stack([jac[:, 0, 0], jac[:, 1, 0], jac[:, 0, 1], jac[:, 1, 1]], axis=1)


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


def light_irradiance(light, positions: np.ndarray, normals: np.ndarray):
    """Per point: (E (n, 3) irradiance on the surface incl. cos theta, l (n, 3) unit direction to light)."""
    typ = light.type
    color = np.asarray(light.color, dtype=np.float64) * float(light.energy)
    if typ == "SUN":
        l, _ = _unit(-np.asarray(light.direction, dtype=np.float64))
        l = np.broadcast_to(l, positions.shape)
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
        intensity = 0.25 * np.maximum(-(l @ axis), 0.0)
    else:
        intensity = np.full(positions.shape[0], 1.0 / _FOUR_PI)
        if typ == "SPOT":
            intensity = intensity * spot_mask(light, -l)
    with np.errstate(divide="ignore", invalid="ignore"):
        e = np.where(d2 > 0, intensity * cos / np.where(d2 > 0, d2, 1.0), 0.0)
    return e[:, None] * color, l


def shade(frags, material, lights, world_color, camera, textures: TextureCache | None = None,
          warnings: list | None = None, motion=None) -> np.ndarray:
    """(n, 3) scene-linear radiance of fragments (tao.soa.Fragments or anything with position,
    normal, uv, facing) under `lights` with the world colour as ambient.  See the module doc for
    units.  motion: the object's MotionData, which gives texture lookups their filter footprint."""
    n = len(frags)
    emission = np.asarray(material.emission, dtype=np.float64) * float(material.emission_strength)
    if material.emission_only:
        return np.broadcast_to(emission, (n, 3)).copy()
    if n == 0:
        return np.zeros((0, 3))
    duv = uv_footprint(frags, motion, camera) if material.base_color_texture else None
    albedo = base_colors(frags, material, textures, warnings, duv=duv)
    p = np.asarray(frags.position, dtype=np.float64)
    nrm, _ = _unit(np.asarray(frags.normal, dtype=np.float64))
    v = view_directions(p, camera)
    # back faces (geometric facing, not the interpolated normal, which may dip away from the eye at
    # silhouettes of front faces) are shaded with the flipped normal, as Blender does
    flip = np.asarray(frags.facing) < 0
    nrm[flip] *= -1.0

    out = albedo * np.asarray(world_color, dtype=np.float64)
    diffuse = np.zeros((n, 3))
    specular = np.zeros((n, 3))
    ks = float(material.specular)
    r = max(float(material.roughness), 1e-3)
    k = 2.0 / r ** 4 - 2.0
    norm = (k + 8.0) / (8.0 * np.pi)
    for light in lights:
        e, l = light_irradiance(light, p, nrm)
        diffuse += e
        if ks > 0:
            h, _ = _unit(l + v)
            nh = np.maximum(np.einsum("ij,ij->i", nrm, h), 0.0)
            specular += e * (ks * norm * nh ** k)[:, None]
    out += albedo * diffuse / np.pi + specular + emission
    return out
