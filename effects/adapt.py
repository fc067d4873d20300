"""Adaptive fragments: how fast an object's shading can change along a trace (DESIGN.md §4).

A fragment is shaded once, at its time, and stands for its whole duration.  An effect that
integrates its weights in closed form (EffectDecl.spans) takes any cut of a surface's time, so a
fragment only has to be short where what SHADE reads changes along it: the texture under the pixel
sample (the surface slides under it) and the shading normal.  tao.fragments.make_fragments(adapt=)
cuts each piece into the fewest equal parts that keep, along every part,

- the travel of every image texture the shading reads under the pixel sample at most
  TEXEL_TOLERANCE texels (exact for the TAO's linear motion: the UV at the part's ends from its
  barycentrics there; texel_uvs gives each map's corner UVs in texels),
- the turn of the shading normal between the part's ends at most NORMAL_TOLERANCE, and
- where shadows are cast and something moves, the part no longer than the occluders' time sampling
  (they are posed at snapped sample times, effects/shadows.py),

and never more parts than the piece has time bins of dt (there it keeps the grid).  Both are bounds
of a midpoint rule: a fragment's colour is its midpoint's, exact for a colour linear in time, and the
error of a smooth change falls with the square of the part's length.  What cannot be bounded this way
(procedural textures, Math and Color Ramp nodes that can make edges of any frequency, Bump, a
Geometry or Texture Coordinate input) keeps the grid: texel_uvs returns False.
"""
from __future__ import annotations

import math

import numpy as np

# texels of an image texture the surface may slide under a pixel sample along one fragment
TEXEL_TOLERANCE = 1.0
# the shading normal's largest turn along one fragment
NORMAL_TOLERANCE = math.radians(5.0)


class _Unbounded(Exception):
    """The shading reads something whose change along a trace texel_uvs cannot bound."""


def _image_size(textures, path) -> tuple:
    """(width, height) of an image file through the texture cache; an unreadable one (its lookup
    falls back to a constant colour) counts as 1 x 1."""
    try:
        level = textures.levels(path)[0]
    except Exception:   # noqa: BLE001 - the lookup reports the file; a constant changes nothing
        return 1, 1
    return int(level.shape[1]), int(level.shape[0])


def _in_texels(uvs, textures, path, n_faces: int) -> np.ndarray:
    uvs = np.asarray(uvs, dtype=np.float64)
    if uvs.shape != (n_faces, 3, 2):
        raise _Unbounded("an Image Texture whose UV map does not match the mesh")
    w, h = _image_size(textures, path)
    return uvs * np.array([float(w), float(h)])


def _node_maps(node, textures, n_faces: int, out: list, faces=None):
    """Append the texel UVs of every Image Texture of one shader-node tree (effects.shadernodes)
    to out (rows `faces` only, the others zero); raises _Unbounded."""
    from . import shadernodes as sn
    stack = [node]
    seen = set()
    while stack:
        nd = stack.pop()
        if id(nd) in seen:
            continue
        seen.add(id(nd))
        if isinstance(nd, sn.ImageTexture):
            if nd.uvs is None or not isinstance(nd.vector, sn.Corner):
                raise _Unbounded(f"an Image Texture looked up by {type(nd.vector).__name__}")
            out.append(_only(_in_texels(nd.uvs, textures, nd.path, n_faces), faces))
        elif not isinstance(nd, (sn.Value, sn.Convert, sn.Corner, sn.Mix, sn.FloatMix, sn.HueSaturation,
                                 sn.Separate, sn.Combine, sn.NormalMap)):
            raise _Unbounded(f"a {type(nd).__name__} node")
        stack.extend(nd.inputs())


def _only(texels: np.ndarray, faces) -> np.ndarray:
    if faces is None:
        return texels
    out = np.zeros_like(texels)
    out[faces] = texels[faces]
    return out


def _material_maps(material, motion, textures, n_faces: int, out: list, faces=None):
    from .scene import MaterialSlots, MixMaterial
    if isinstance(material, MaterialSlots):
        slots = material.slots_of(np.arange(n_faces))
        for k, m in enumerate(material.materials):
            sel = np.flatnonzero(slots == k)
            if sel.size:
                _material_maps(m, motion, textures, n_faces, out, sel if faces is None else np.intersect1d(sel, faces))
        return
    if isinstance(material, MixMaterial):
        _material_maps(material.a, motion, textures, n_faces, out, faces)
        _material_maps(material.b, motion, textures, n_faces, out, faces)
        return
    if material.base_color_texture and "base_color" not in material.inputs and not material.emission_only \
            and motion.uvs is not None:
        out.append(_only(_in_texels(motion.uvs, textures, material.base_color_texture, n_faces), faces))
    for node in material.inputs.values():
        _node_maps(node, textures, n_faces, out, faces)


def texel_uvs(material, motion, textures):
    """(M, F, 3, 2): per image texture the material reads, the corner UVs of its map on each face of
    `motion` in texels of that image over TEXEL_TOLERANCE (M = 0: no texture); False when the
    shading reads something whose change along a trace this cannot bound (the object keeps the
    grid)."""
    from .textures import TextureCache
    tex = textures if textures is not None else TextureCache()
    n_faces = int(motion.n_faces)
    maps: list = []
    try:
        _material_maps(material, motion, tex, n_faces, maps)
    except _Unbounded:
        return False
    if not maps:
        return np.zeros((0, n_faces, 3, 2))
    return np.stack(maps) / TEXEL_TOLERANCE
