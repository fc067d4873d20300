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

from ..tao._numba import njit, prange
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


@njit(parallel=True, cache=True)
def _footprint(face, i, w, cam_pos, faces, uvs, ortho, u0, v0, u1, v1, width, height, scale, out):
    """Per fragment: the screen -> UV Jacobian of its face posed at lerp(sample i, i + 1, w), in
    camera space (the camera map is affine, so posing there equals posing in the world and mapping),
    projected to pixels; 0 where the face is edge-on or behind the eye.  One pass, no temporaries."""
    n_t = cam_pos.shape[0]
    for r in prange(face.shape[0]):
        f = face[r]
        k0 = i[r]
        k1 = k0 + 1 if n_t > 1 else k0
        wr = w[r]
        px = np.empty(3)
        py = np.empty(3)
        bad = False
        for c in range(3):
            v = faces[f, c]
            x = cam_pos[k0, v, 0] + wr * (cam_pos[k1, v, 0] - cam_pos[k0, v, 0])
            y = cam_pos[k0, v, 1] + wr * (cam_pos[k1, v, 1] - cam_pos[k0, v, 1])
            if not ortho:
                z = -(cam_pos[k0, v, 2] + wr * (cam_pos[k1, v, 2] - cam_pos[k0, v, 2]))
                if not z > 0.0:
                    bad = True
                    break
                x = x / z
                y = y / z
            px[c] = (x - u0) / (u1 - u0) * width
            py[c] = (y - v0) / (v1 - v0) * height
        out[r, 0] = 0.0
        out[r, 1] = 0.0
        out[r, 2] = 0.0
        out[r, 3] = 0.0
        if bad:
            continue
        a00 = px[1] - px[0]
        a01 = px[2] - px[0]
        a10 = py[1] - py[0]
        a11 = py[2] - py[0]
        det = a00 * a11 - a01 * a10
        if not (np.isfinite(det) and abs(det) > 1e-12):
            continue
        i00 = a11 / det
        i01 = -a01 / det
        i10 = -a10 / det
        i11 = a00 / det
        du0 = uvs[f, 1, 0] - uvs[f, 0, 0]
        du1 = uvs[f, 2, 0] - uvs[f, 0, 0]
        dv0 = uvs[f, 1, 1] - uvs[f, 0, 1]
        dv1 = uvs[f, 2, 1] - uvs[f, 0, 1]
        out[r, 0] = (du0 * i00 + du1 * i10) / scale     # du/dx
        out[r, 1] = (dv0 * i00 + dv1 * i10) / scale     # dv/dx
        out[r, 2] = (du0 * i01 + du1 * i11) / scale     # du/dy
        out[r, 3] = (dv0 * i01 + dv1 * i11) / scale     # dv/dy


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
    times = motion.times
    t = np.asarray(frags.time, dtype=np.float64)
    if times.shape[0] == 1:
        i = np.zeros(face.shape[0], np.int64)
        w = np.zeros(face.shape[0])
    else:
        i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, times.shape[0] - 2)
        w = np.clip((t - times[i]) / (times[i + 1] - times[i]), 0.0, 1.0)
    cam_pos = camera.to_camera(motion.positions)
    u0, v0, u1, v1 = (float(x) for x in camera.frame)
    out = np.empty((face.shape[0], 4))
    _footprint(face, i, w, cam_pos, np.asarray(motion.faces, dtype=np.int64),
               np.asarray(motion.uvs, dtype=np.float64), bool(camera.is_ortho), u0, v0, u1, v1,
               float(camera.width), float(camera.height), float(np.sqrt(camera.samples)), out)
    return out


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
