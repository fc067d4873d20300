"""The world as ambient light for SHADE (DESIGN.md §5): a uniform colour, or an environment image
reduced to its low-order spherical harmonics (plain numpy; no occlusion: the world is seen by every
fragment over its whole hemisphere).

Uniform world of radiance W: the reflected radiance is W x (the diffuse weight + each glossy lobe's
exact directional albedo), which is what Cycles converges to on an unoccluded surface.

Environment Texture (equirectangular, Blender's mapping: direction d -> u = 0.5 - atan2(d.y, d.x) /
2 pi, v = 0.5 + asin(d.z) / pi): the image (times the Background strength) is projected onto the
9 real spherical harmonics of bands 0-2 (every texel weighted by its solid angle).  Diffuse: the
irradiance of that projection (Ramamoorthi and Hanrahan's convolution: band l scaled by pi, 2 pi / 3,
pi / 4) / pi x the diffuse weight, exact for environments of bands <= 2 and within a few percent
of the full irradiance for typical skies.  Glossy: the lobe's directional albedo x the projection
evaluated in the lobe's dominant direction (the mirror direction leaned toward the normal as
roughness grows) with band l scaled by lerp(1, A_l / pi, alpha) (alpha = roughness squared: a mirror
sees the projection itself, roughness 1 about a cosine-blurred one) -- an approximation that does not
resolve anything sharper than bands <= 2 (no sun disc in a reflection); on a band-1 sky against
Cycles (tests/test_cycles_materials.py) a dielectric or a metal of roughness <= 0.4 is within 0.6 %
RMSE, a metal of roughness 0.5-1 within about 5 %.
"""
from __future__ import annotations

import numpy as np

_A = (np.pi, 2.0 * np.pi / 3.0, np.pi / 4.0)     # cosine-lobe convolution per band


def sh9(d: np.ndarray) -> np.ndarray:
    """(n, 9) real spherical harmonics of bands 0..2 at unit directions d (n, 3)."""
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    return np.stack([np.full_like(x, 0.282094791773878),
                     0.488602511902920 * y, 0.488602511902920 * z, 0.488602511902920 * x,
                     1.092548430592079 * x * y, 1.092548430592079 * y * z,
                     0.315391565252520 * (3.0 * z * z - 1.0),
                     1.092548430592079 * x * z, 0.546274215296040 * (x * x - y * y)], axis=1)


_BAND = np.array([0, 1, 1, 1, 2, 2, 2, 2, 2])


def equirect_directions(width: int, height: int) -> tuple:
    """Unit directions (H, W, 3) of texel centres (row 0 = bottom, v up) and their solid angles (H, W)."""
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    phi = (0.5 - u) * 2.0 * np.pi                  # atan2(y, x)
    theta = (v - 0.5) * np.pi                      # elevation
    ct, st = np.cos(theta)[:, None], np.sin(theta)[:, None]
    d = np.stack(np.broadcast_arrays(ct * np.cos(phi)[None, :], ct * np.sin(phi)[None, :], st), axis=-1)
    dw = (2.0 * np.pi / width) * (np.pi / height) * np.broadcast_to(ct, (height, width))
    return d, dw


def project_equirect(image: np.ndarray) -> np.ndarray:
    """(9, 3) SH coefficients of an equirectangular radiance image (H, W, >=3), row 0 = bottom."""
    img = np.asarray(image, dtype=np.float64)[:, :, :3]
    h, w = img.shape[:2]
    d, dw = equirect_directions(w, h)
    y = sh9(d.reshape(-1, 3))
    return y.T @ (img.reshape(-1, 3) * dw.reshape(-1, 1))


class World:
    """The world's light: color (uniform radiance, linear RGB), or sh (9, 3) coefficients of an
    environment's radiance (then color is its mean, for the background)."""

    def __init__(self, color=(0.0, 0.0, 0.0), sh=None, name: str = ""):
        self.sh = None if sh is None else np.asarray(sh, dtype=np.float64).reshape(9, 3)
        if self.sh is not None:
            color = tuple(float(c) for c in self.sh[0] * 0.282094791773878)   # mean radiance
        self.color = tuple(float(c) for c in color)
        self.name = name

    @classmethod
    def from_equirect(cls, image: np.ndarray, strength: float = 1.0, name: str = "") -> "World":
        return cls(sh=project_equirect(image) * float(strength), name=name)

    def radiance(self, d: np.ndarray, band_scale=(1.0, 1.0, 1.0)) -> np.ndarray:
        """(n, 3) radiance of the projection toward unit directions d, band l scaled by band_scale[l]."""
        if self.sh is None:
            return np.broadcast_to(np.asarray(self.color, dtype=np.float64), (d.shape[0], 3)).copy()
        scale = np.asarray(band_scale, dtype=np.float64)[_BAND]
        return sh9(d) @ (self.sh * scale[:, None])

    def irradiance(self, n: np.ndarray) -> np.ndarray:
        """(n, 3) irradiance on surfaces with unit normals n (unoccluded hemisphere)."""
        return self.radiance(n, _A)

    def reflected(self, bsdf, normals: np.ndarray, view: np.ndarray) -> np.ndarray:
        """(n, 3) radiance a bsdf.Principled at the fragments reflects toward the eye."""
        diffuse, glossy = bsdf.ambient_parts()
        if self.sh is None:
            return (diffuse + glossy) * np.asarray(self.color, dtype=np.float64)
        out = diffuse * self.irradiance(normals) / np.pi
        if np.any(glossy):
            mirror = 2.0 * np.einsum("ij,ij->i", normals, view)[:, None] * normals - view
            a = bsdf.rough ** 2          # a float, or one per fragment (a texture into Roughness)
            # a rough lobe's bulk leans from the mirror direction toward the normal (the "dominant
            # direction" fit of Lagarde and de Rousiers, Frostbite 2014)
            f = (1.0 - a) * (np.sqrt(1.0 - a) + a)
            mirror = normals + (f[:, None] if np.ndim(f) else f) * (mirror - normals)
            mirror /= np.maximum(np.linalg.norm(mirror, axis=1, keepdims=True), 1e-300)
            if np.ndim(a) == 0:
                scale = [1.0 + a * (_A[l] / np.pi - 1.0) for l in range(3)]
                rad = self.radiance(mirror, scale)
            else:
                scale = 1.0 + a[:, None] * (np.asarray(_A)[_BAND][None, :] / np.pi - 1.0)   # (n, 9)
                rad = (sh9(mirror) * scale) @ self.sh
            out = out + glossy * np.maximum(rad, 0.0)
        return out
