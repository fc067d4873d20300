"""Shader nodes feeding a material's colour inputs, evaluated per fragment (DESIGN.md §5).

engine/shading.py reads what is linked into a Principled, Diffuse or Emission colour input (Base
Color, Emission Color, Color) into a tree of the nodes here; effects.shade evaluates the tree at the
fragments (Material.inputs).  Each node computes what Blender's shader node computes in Cycles:

- Value (an unlinked socket's value), Convert (Blender's implicit socket conversions: colour to float
  is its luminance with Rec. 709 weights, vector to float the mean of x, y, z, float to colour grey),
- Corner (per-corner mesh data: a UV map, a Color Attribute, as (F, 3, C) arrays over the object's
  triangles, interpolated with each fragment's face and barycentrics, as the kernel interpolates uv),
- ImageTexture (a file by a UV map, filtered with the footprint of that map),
- Mix (every blend mode of the Mix node on colours, as Cycles' svm_mix; the ones the effect node
  graph also has come from effects.nodegraph.library.MIX_BLEND),
- ColorRamp (effects.nodegraph.library.eval_color_ramp), Math (effects.nodegraph.library.MATH_OPS),
- HueSaturation (Hue/Saturation/Value), Separate / Combine (Separate and Combine Color in RGB, HSV
  or HSL, Separate and Combine XYZ), NormalMap (tangent space) and Bump (for the Normal input);
  the Attribute node is a Corner of the attribute's Cycles outputs (engine.meshes.read_corners).

Values are float64: FLOAT (n,), COLOR and VECTOR (n, 3).  `constant()` folds a tree without
per-fragment leaves to its value (engine/shading.py uses it for the inputs taken as one value).
"""
from __future__ import annotations

import copy

import numpy as np

from .nodegraph.library import MATH_OPS, MIX_BLEND, eval_color_ramp

LUMINANCE = np.array([0.2126, 0.7152, 0.0722])   # Blender's default OCIO config (Rec. 709)


class Env:
    """What the nodes read at n fragments: face and barycentrics (always there), the texture cache,
    and the object's motion and the camera for filtered lookups (the UV footprint)."""

    def __init__(self, frags, textures=None, motion=None, camera=None):
        self.frags, self.textures, self.motion, self.camera = frags, textures, motion, camera
        self.n = len(frags) if frags is not None else 1
        self._footprints = {}

    def corner(self, data: np.ndarray) -> np.ndarray:
        """(n, C) per-corner data (F, 3, C) interpolated at the fragments: sum_k bary_k data[face, k]."""
        fr = self.frags
        face = np.clip(np.asarray(fr.face, dtype=np.int64), 0, data.shape[0] - 1)
        b = np.asarray(fr.bary, dtype=np.float64)
        d = data[face]
        return b[:, 0, None] * d[:, 0] + b[:, 1, None] * d[:, 1] + b[:, 2, None] * d[:, 2]

    def footprint(self, uvs: np.ndarray):
        """The (n, 4) UV footprint of the fragments for the UV map uvs (F, 3, 2), or None."""
        key = id(uvs)
        if key not in self._footprints:
            from .footprint import uv_footprint   # here, not at import: numba stays out of add-on start-up
            m = None
            if self.motion is not None and self.camera is not None:
                m = copy.copy(self.motion)
                m.uvs = uvs
            self._footprints[key] = uv_footprint(self.frags, m, self.camera) if m is not None else None
        return self._footprints[key]


def _rows(v, n, kind) -> np.ndarray:
    return np.broadcast_to(np.asarray(v, dtype=np.float64), (n,) if kind == "FLOAT" else (n, 3)).copy()


class Node:
    """A shader node's output: kind 'FLOAT', 'COLOR' or 'VECTOR'; evaluate(env) -> its rows."""

    kind = "COLOR"

    def inputs(self) -> tuple:
        return ()

    def varying(self) -> bool:
        return any(i.varying() for i in self.inputs())

    def constant(self):
        """The value (a float or an RGB tuple) when no input depends on the fragment, else None."""
        if self.varying():
            return None
        v = self.evaluate(Env(None))
        return float(v[0]) if self.kind == "FLOAT" else tuple(float(x) for x in v[0])

    def evaluate(self, env: Env) -> np.ndarray:
        raise NotImplementedError


class Value(Node):
    """An unlinked socket's value (or a constant a reader folded)."""

    def __init__(self, value, kind=None):
        v = np.asarray(value, dtype=np.float64).ravel()
        self.kind = kind or ("FLOAT" if v.size == 1 else "COLOR")
        self.value = float(v[0]) if self.kind == "FLOAT" else tuple(float(x) for x in (list(v[:3]) + [0.0] * 3)[:3])

    def evaluate(self, env):
        return _rows(self.value, env.n, self.kind)

    def __repr__(self):
        return f"Value({self.value!r})"


class Convert(Node):
    """Blender's implicit conversion of a socket value to another socket type."""

    def __init__(self, node: Node, kind: str):
        self.node, self.kind = node, kind

    def inputs(self):
        return (self.node,)

    def evaluate(self, env):
        v = self.node.evaluate(env)
        src = self.node.kind
        if src == self.kind or (src != "FLOAT" and self.kind != "FLOAT"):
            return v
        if self.kind == "FLOAT":
            return v @ LUMINANCE if src == "COLOR" else v.mean(axis=1)
        return np.repeat(v[:, None], 3, axis=1)


def as_kind(node: Node, kind: str) -> Node:
    return node if node.kind == kind else Convert(node, kind)


class Corner(Node):
    """Per-corner mesh data (F, 3, C) of the object's triangles at the fragments: channels `channels`
    of it as a COLOR / VECTOR (padded with 0 to 3) or a FLOAT.  name: what it is, for messages."""

    def __init__(self, data: np.ndarray, kind: str, channels: slice, name: str = ""):
        self.data, self.kind, self.channels, self.name = np.asarray(data, dtype=np.float64), kind, channels, name

    def varying(self):
        return True

    def evaluate(self, env):
        v = env.corner(self.data[..., self.channels])
        if self.kind == "FLOAT":
            return v[:, 0].copy()
        if v.shape[1] < 3:
            v = np.concatenate([v, np.zeros((v.shape[0], 3 - v.shape[1]))], axis=1)
        return v[:, :3]

    def __repr__(self):
        return f"Corner({self.name!r}, {self.kind})"


class ImageTexture(Node):
    """An Image Texture node's Color (COLOR) or Alpha (FLOAT) output: the file `path` looked up at
    vector's (u, v), filtered by the footprint of the UV map `uvs` (F, 3, 2) when vector is that map
    itself (else unfiltered, the finest level)."""

    def __init__(self, path: str, vector: Node, output: str = "COLOR", uvs=None):
        self.path, self.vector, self.kind, self.uvs = path, vector, ("FLOAT" if output == "ALPHA" else "COLOR"), uvs

    def inputs(self):
        return (self.vector,)

    def varying(self):
        return True

    def evaluate(self, env):
        from .textures import TextureCache   # here, not at import: numba stays out of add-on start-up
        tex = env.textures if env.textures is not None else TextureCache()
        uv = self.vector.evaluate(env)[:, :2]
        duv = env.footprint(self.uvs) if self.uvs is not None else None
        if self.kind == "COLOR":
            return tex.rgb(self.path, uv, duv=duv)
        ch, _ = tex.info(self.path)
        if ch < 4:
            return np.ones(env.n)
        return tex.lookup(self.path, uv, nchannels=4, duv=duv)[:, 3]

    def __repr__(self):
        return f"ImageTexture({self.path!r}, {self.kind})"


# Cycles' colour blends beyond effects.nodegraph.library.MIX_BLEND (those are lerp(a, blend(a, b), t)):
# each (a, b, t) -> result, as svm_mix / color_blend in Cycles.
def _divide(a, b, t):
    safe = np.where(b != 0.0, b, 1.0)
    return np.where(b != 0.0, (1.0 - t) * a + t * a / safe, a)


def _overlay(a, b, t):
    tm = 1.0 - t
    return np.where(a < 0.5, a * (tm + 2.0 * t * b), 1.0 - (tm + 2.0 * t * (1.0 - b)) * (1.0 - a))


def _exclusion(a, b, t):
    return np.maximum(a + t * ((a + b - 2.0 * a * b) - a), 0.0)


def _linear_light(a, b, t):
    return a + t * (2.0 * b - 1.0)


def _soft_light(a, b, t):
    scr = 1.0 - (1.0 - b) * (1.0 - a)
    return (1.0 - t) * a + t * ((1.0 - a) * b * a + a * scr)


def _dodge(a, b, t):
    tmp = 1.0 - t * b
    q = np.minimum(a / np.where(tmp > 0.0, tmp, 1.0), 1.0)
    return np.where(a != 0.0, np.where(tmp <= 0.0, 1.0, q), a)


def _burn(a, b, t):
    tmp = (1.0 - t) + t * b
    q = np.clip(1.0 - (1.0 - a) / np.where(tmp > 0.0, tmp, 1.0), 0.0, 1.0)
    return np.where(tmp <= 0.0, 0.0, q)


def _hsv_blend(a, b, t, take_hue, take_sat, take_val, needs):
    # Cycles' svm_mix_hue / _sat / _val / _color: a's HSV with some of b's; `needs` says whose
    # saturation must be non-zero for the blend to apply (else a is kept)
    ha, hb = rgb_to_hsv(a), rgb_to_hsv(b)
    tt = t[:, 0]
    h = ha.copy()
    if take_hue:
        h[:, 0] = hb[:, 0]
    if take_sat == "TAKE":
        h[:, 1] = hb[:, 1]
    elif take_sat == "LERP":
        h[:, 1] = (1.0 - tt) * ha[:, 1] + tt * hb[:, 1]
    if take_val:
        h[:, 2] = (1.0 - tt) * ha[:, 2] + tt * hb[:, 2]
    rgb = hsv_to_rgb(h)
    if needs is None:
        return rgb
    ok = ((hb if needs == "B" else ha)[:, 1] != 0.0)[:, None]
    out = rgb if needs == "A" else a + t * (rgb - a)
    return np.where(ok, out, a)


EXTRA_BLEND = {
    "DIVIDE": _divide, "OVERLAY": _overlay, "EXCLUSION": _exclusion, "LINEAR_LIGHT": _linear_light,
    "SOFT_LIGHT": _soft_light, "DODGE": _dodge, "BURN": _burn,
    "HUE": lambda a, b, t: _hsv_blend(a, b, t, True, None, False, "B"),
    "SATURATION": lambda a, b, t: _hsv_blend(a, b, t, False, "LERP", False, "A"),
    "VALUE": lambda a, b, t: _hsv_blend(a, b, t, False, None, True, None),
    "COLOR": lambda a, b, t: _hsv_blend(a, b, t, True, "TAKE", False, "B"),
}
BLEND_TYPES = tuple(MIX_BLEND) + tuple(EXTRA_BLEND)


class _Mixing(Node):
    """What the Mix nodes share: inputs factor, a, b, and the factor optionally clamped to [0, 1]."""

    def inputs(self):
        return (self.factor, self.a, self.b)

    def _factor(self, env):
        t = self.factor.evaluate(env)
        return np.clip(t, 0.0, 1.0) if self.clamp_factor else t


class Mix(_Mixing):
    """The Mix node on colours (or the legacy MixRGB): blend a with b by factor."""

    def __init__(self, blend: str, factor: Node, a: Node, b: Node, clamp_factor=True, clamp_result=False):
        if blend not in BLEND_TYPES:
            raise ValueError(f"Mix blend type {blend!r} is not one of {', '.join(BLEND_TYPES)}")
        self.blend, self.factor, self.a, self.b = blend, as_kind(factor, "FLOAT"), as_kind(a, "COLOR"), as_kind(b, "COLOR")
        self.clamp_factor, self.clamp_result = bool(clamp_factor), bool(clamp_result)

    def evaluate(self, env):
        t = self._factor(env)[:, None]
        a, b = self.a.evaluate(env), self.b.evaluate(env)
        if self.blend in MIX_BLEND:
            r = a + t * (MIX_BLEND[self.blend][1](a, b) - a)
        else:
            r = EXTRA_BLEND[self.blend](a, b, t)
        return np.clip(r, 0.0, 1.0) if self.clamp_result else r


class FloatMix(_Mixing):
    """The Mix node on floats: a + factor (b - a), the factor optionally clamped to [0, 1]."""

    kind = "FLOAT"

    def __init__(self, factor: Node, a: Node, b: Node, clamp_factor=True):
        self.factor, self.a, self.b = (as_kind(x, "FLOAT") for x in (factor, a, b))
        self.clamp_factor = bool(clamp_factor)

    def evaluate(self, env):
        t = self._factor(env)
        a = self.a.evaluate(env)
        return a + t * (self.b.evaluate(env) - a)


class ColorRamp(Node):
    """The Color Ramp node: its Color (COLOR) or Alpha (FLOAT) at factor."""

    def __init__(self, elements, interpolation: str, factor: Node, output: str = "COLOR"):
        if interpolation not in ("LINEAR", "CONSTANT", "EASE"):
            raise ValueError(f"Color Ramp interpolation {interpolation!r} is not LINEAR, CONSTANT or EASE")
        self.elements, self.interpolation = tuple(elements), interpolation
        self.factor, self.kind = as_kind(factor, "FLOAT"), ("FLOAT" if output == "ALPHA" else "COLOR")

    def inputs(self):
        return (self.factor,)

    def evaluate(self, env):
        c, a = eval_color_ramp(self.elements, self.interpolation, self.factor.evaluate(env))
        return np.asarray(a if self.kind == "FLOAT" else c, dtype=np.float64)


class Math(Node):
    """The Math node: operation on a, b, c (effects.nodegraph.library.MATH_OPS), optionally clamped to
    [0, 1]."""

    kind = "FLOAT"

    def __init__(self, operation: str, a: Node, b: Node, c: Node, clamp=False):
        if operation not in MATH_OPS:
            raise ValueError(f"Math operation {operation!r} is not one of {', '.join(MATH_OPS)}")
        self.operation, self.clamp = operation, bool(clamp)
        self.a, self.b, self.c = (as_kind(x, "FLOAT") for x in (a, b, c))

    def inputs(self):
        return (self.a, self.b, self.c)

    def evaluate(self, env):
        r = MATH_OPS[self.operation][2](self.a.evaluate(env), self.b.evaluate(env), self.c.evaluate(env))
        r = np.broadcast_to(np.asarray(r, dtype=np.float64), (env.n,)).copy()
        return np.clip(r, 0.0, 1.0) if self.clamp else r


def rgb_to_hsv(rgb: np.ndarray) -> np.ndarray:
    """Cycles' rgb_to_hsv, per row: h in [0, 1), s, v = max."""
    cmax, cmin = rgb.max(axis=1), rgb.min(axis=1)
    delta = cmax - cmin
    s = np.where(cmax != 0.0, delta / np.where(cmax != 0.0, cmax, 1.0), 0.0)
    c = (cmax[:, None] - rgb) / np.where(delta > 0.0, delta, 1.0)[:, None]
    r, g = rgb[:, 0], rgb[:, 1]
    h = np.where(r == cmax, c[:, 2] - c[:, 1], np.where(g == cmax, 2.0 + c[:, 0] - c[:, 2], 4.0 + c[:, 1] - c[:, 0]))
    h = h / 6.0
    h = np.where(h < 0.0, h + 1.0, h)
    h = np.where(s != 0.0, h, 0.0)
    return np.stack([h, s, cmax], axis=1)


def hsv_to_rgb(hsv: np.ndarray) -> np.ndarray:
    """Cycles' hsv_to_rgb, per row."""
    h, s, v = hsv[:, 0], hsv[:, 1], hsv[:, 2]
    h = np.where(h == 1.0, 0.0, h) * 6.0
    i = np.floor(h)
    f = h - i
    p, q, t = v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f))
    i = i.astype(np.int64)
    table = np.stack([np.stack([v, t, p], 1), np.stack([q, v, p], 1), np.stack([p, v, t], 1),
                      np.stack([p, q, v], 1), np.stack([t, p, v], 1), np.stack([v, p, q], 1)])
    out = table[np.clip(i, 0, 5), np.arange(h.shape[0])]
    return np.where((s == 0.0)[:, None], v[:, None], out)


class HueSaturation(Node):
    """The Hue/Saturation/Value node (Cycles' svm_node_hsv): hue shifted by hue - 0.5 (wrapped),
    saturation scaled and clamped to [0, 1], value scaled, mixed with the input by factor, negative
    channels clamped to 0."""

    def __init__(self, hue: Node, saturation: Node, value: Node, factor: Node, color: Node):
        self.hue, self.saturation, self.value, self.factor = (as_kind(x, "FLOAT") for x in (hue, saturation, value, factor))
        self.color = as_kind(color, "COLOR")

    def inputs(self):
        return (self.hue, self.saturation, self.value, self.factor, self.color)

    def evaluate(self, env):
        c = self.color.evaluate(env)
        hsv = rgb_to_hsv(c)
        h = hsv[:, 0] + self.hue.evaluate(env) + 0.5
        hsv[:, 0] = h - np.floor(h)
        hsv[:, 1] = np.clip(hsv[:, 1] * self.saturation.evaluate(env), 0.0, 1.0)
        hsv[:, 2] = hsv[:, 2] * self.value.evaluate(env)
        f = self.factor.evaluate(env)[:, None]
        out = f * hsv_to_rgb(hsv) + (1.0 - f) * c
        return np.maximum(out, 0.0)


class NormalMap(Node):
    """The Normal Map node in tangent space (Cycles' svm_node_normal_map): the colour c as
    2 (c - 0.5), its x and y scaled by strength and z mixed from 1 by strength clamped to [0, 1],
    taken in the frame (tangent T, bitangent sign * n x T, normal n) and normalised.  tangents:
    (F, 3, 4) per-corner world tangents and bitangent signs (engine.meshes.read_corners), posed at
    the current frame; T is made orthogonal to each fragment's normal, which keeps the frame a
    frame on an object that has turned since.  The fragment's own normal where the result is 0."""

    kind = "VECTOR"

    def __init__(self, strength: Node, color: Node, tangents: np.ndarray):
        self.strength, self.color = as_kind(strength, "FLOAT"), as_kind(color, "COLOR")
        self.tangents = np.asarray(tangents, dtype=np.float64)

    def inputs(self):
        return (self.strength, self.color)

    def varying(self):
        return True

    def evaluate(self, env):
        c = 2.0 * (self.color.evaluate(env) - 0.5)
        s = self.strength.evaluate(env)
        c[:, 0] *= s
        c[:, 1] *= s
        c[:, 2] = 1.0 + (c[:, 2] - 1.0) * np.clip(s, 0.0, 1.0)
        n = np.asarray(env.frags.normal, dtype=np.float64)
        ln = np.linalg.norm(n, axis=1, keepdims=True)
        nh = n / np.where(ln > 0, ln, 1.0)
        td = env.corner(self.tangents)
        t = td[:, :3] - np.einsum("ij,ij->i", td[:, :3], nh)[:, None] * nh
        b = td[:, 3:4] * np.cross(n, t)
        out = c[:, :1] * t + c[:, 1:2] * b + c[:, 2:3] * n
        lo = np.linalg.norm(out, axis=1, keepdims=True)
        ok = (lo > 0) & np.isfinite(lo)
        return np.where(ok, out / np.where(ok, lo, 1.0), nh)


def rgb_to_hsl(rgb: np.ndarray) -> np.ndarray:
    """Cycles' rgb_to_hsl, per row: h in [0, 1), s, l = min(1, (max + min) / 2)."""
    cmax, cmin = rgb.max(axis=1), rgb.min(axis=1)
    l = np.minimum(1.0, 0.5 * (cmax + cmin))
    d = cmax - cmin
    chroma = d != 0.0
    dd = np.where(chroma, d, 1.0)
    s = np.where(l > 0.5, d / np.where(chroma, 2.0 - cmax - cmin, 1.0), d / np.where(chroma, cmax + cmin, 1.0))
    r, g, b = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    h = np.where(r == cmax, (g - b) / dd + np.where(g < b, 6.0, 0.0),
                 np.where(g == cmax, (b - r) / dd + 2.0, (r - g) / dd + 4.0))
    return np.stack([np.where(chroma, h, 0.0) / 6.0, np.where(chroma, s, 0.0), l], axis=1)


def hsl_to_rgb(hsl: np.ndarray) -> np.ndarray:
    """Cycles' hsl_to_rgb, per row."""
    h, s, l = hsl[:, 0], hsl[:, 1], hsl[:, 2]
    nr = np.clip(np.abs(h * 6.0 - 3.0) - 1.0, 0.0, 1.0)
    ng = np.clip(2.0 - np.abs(h * 6.0 - 2.0), 0.0, 1.0)
    nb = np.clip(2.0 - np.abs(h * 6.0 - 4.0), 0.0, 1.0)
    chroma = (1.0 - np.abs(2.0 * l - 1.0)) * s
    return np.stack([(nr - 0.5) * chroma + l, (ng - 0.5) * chroma + l, (nb - 0.5) * chroma + l], axis=1)


_TO_MODE = {"RGB": lambda c: c, "HSV": rgb_to_hsv, "HSL": rgb_to_hsl}
_FROM_MODE = {"RGB": lambda c: c, "HSV": hsv_to_rgb, "HSL": hsl_to_rgb}


class Separate(Node):
    """Separate Color (mode RGB, HSV or HSL, as Cycles' svm_separate_color) or Separate XYZ (mode
    RGB on a vector): channel `index` (0, 1, 2) of the input, a FLOAT."""

    kind = "FLOAT"

    def __init__(self, mode: str, source: Node, index: int):
        if mode not in _TO_MODE:
            raise ValueError(f"Separate mode {mode!r} is not RGB, HSV or HSL")
        self.mode, self.source, self.index = mode, source, int(index)

    def inputs(self):
        return (self.source,)

    def evaluate(self, env):
        return _TO_MODE[self.mode](self.source.evaluate(env))[:, self.index].copy()


class Combine(Node):
    """Combine Color (mode RGB, HSV or HSL: Cycles' svm_combine_color, no clamping) or Combine XYZ
    (kind VECTOR, mode RGB) of three floats."""

    def __init__(self, mode: str, a: Node, b: Node, c: Node, kind: str = "COLOR"):
        if mode not in _FROM_MODE:
            raise ValueError(f"Combine mode {mode!r} is not RGB, HSV or HSL")
        self.mode, self.kind = mode, kind
        self.a, self.b, self.c = (as_kind(x, "FLOAT") for x in (a, b, c))

    def inputs(self):
        return (self.a, self.b, self.c)

    def evaluate(self, env):
        v = np.stack([self.a.evaluate(env), self.b.evaluate(env), self.c.evaluate(env)], axis=1)
        return _FROM_MODE[self.mode](v)


class _Shifted:
    """The fragments with their barycentrics moved (what the Bump node's height is evaluated at)."""

    def __init__(self, frags, bary):
        self._frags, self.bary = frags, bary

    def __len__(self):
        return len(self._frags)

    def __getattr__(self, name):
        return getattr(self._frags, name)


def triangle_edges(frags, motion):
    """(e1, e2), each (n, 3): the edges P1 - P0 and P2 - P0 of each fragment's triangle posed at the
    fragment's time (linear between the MotionData samples, as the trace poses it)."""
    face = np.clip(np.asarray(frags.face, dtype=np.int64), 0, motion.faces.shape[0] - 1)
    tri = np.asarray(motion.faces, dtype=np.int64)[face]
    times = np.asarray(motion.times, dtype=np.float64)
    pos = np.asarray(motion.positions, dtype=np.float64)
    if times.shape[0] == 1:
        p = pos[0][tri]
    else:
        t = np.asarray(frags.time, dtype=np.float64)
        i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, times.shape[0] - 2)
        w = np.clip((t - times[i]) / (times[i + 1] - times[i]), 0.0, 1.0)[:, None, None]
        p0, p1 = pos[i[:, None], tri], pos[i[:, None] + 1, tri]
        p = p0 + w * (p1 - p0)
    return p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]


BUMP_STEP = 1.0e-3     # the barycentric step of the Bump node's finite differences without a camera


def _triangle_points(frags, motion):
    """(n, 3, 3) each fragment's triangle posed at its time (as triangle_edges)."""
    face = np.clip(np.asarray(frags.face, dtype=np.int64), 0, motion.faces.shape[0] - 1)
    tri = np.asarray(motion.faces, dtype=np.int64)[face]
    times = np.asarray(motion.times, dtype=np.float64)
    pos = np.asarray(motion.positions, dtype=np.float64)
    if times.shape[0] == 1:
        return pos[0][tri]
    t = np.asarray(frags.time, dtype=np.float64)
    i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, times.shape[0] - 2)
    w = np.clip((t - times[i]) / (times[i + 1] - times[i]), 0.0, 1.0)[:, None, None]
    p0, p1 = pos[i[:, None], tri], pos[i[:, None] + 1, tri]
    return p0 + w * (p1 - p0)


def pixel_bary_steps(points, camera):
    """(db_dx, db_dy, ok): the change of barycentrics (b1, b2) per pixel in x and y on each triangle
    (n, 3, 3) as the camera sees it (a camera ray's differential, per pixel as Cycles' is), each
    (n, 2); ok False where a triangle is edge-on or behind the eye."""
    c = camera.to_camera(points)
    x, y = c[..., 0], c[..., 1]
    ok = np.ones(points.shape[0], bool)
    if not camera.is_ortho:
        z = -c[..., 2]
        ok &= np.all(z > 0.0, axis=1)
        zs = np.where(z > 0.0, z, 1.0)
        x, y = x / zs, y / zs
    u0, v0, u1, v1 = (float(q) for q in camera.frame)
    px = (x - u0) / (u1 - u0) * float(camera.width)
    py = (y - v0) / (v1 - v0) * float(camera.height)
    a00, a01 = px[:, 1] - px[:, 0], px[:, 2] - px[:, 0]
    a10, a11 = py[:, 1] - py[:, 0], py[:, 2] - py[:, 0]
    det = a00 * a11 - a01 * a10
    ok &= np.isfinite(det) & (np.abs(det) > 1e-12)
    d = np.where(ok, det, 1.0)
    return np.stack([a11 / d, -a10 / d], axis=1), np.stack([-a01 / d, a00 / d], axis=1), ok


class Bump(Node):
    """The Bump node (Cycles' svm_node_set_bump): the height's surface gradient perturbs the normal,
    N' = normalize(|det| N - distance sign(det) (dh_x Rx + dh_y Ry)) with Rx = dPy x N, Ry = N x dPx,
    det = dPx . Rx (distance negated by Invert), mixed as normalize(strength N' + (1 - strength) N)
    with strength clamped to >= 0; N where N' is 0.  dPx, dPy are steps along the fragment's
    triangle edges (posed at its time, from the object's MotionData) and dh_x, dh_y the height's
    changes over them, the height evaluated at barycentrics moved by BUMP_STEP: for a height linear
    over the triangle (a Color Attribute, an attribute) this is exactly Cycles' result whatever the
    step (Cycles steps by the pixel's ray differential); for a texture, its derivative at the point.
    N is the Normal input (a Normal Map) or the fragment's normal, taken on the side the fragment is
    seen from (facing), as Cycles flips the normal of back faces before evaluating nodes.  With the
    camera the steps are Cycles': dPx, dPy one pixel in x and y on the triangle (pixel_bary_steps),
    the height evaluated filter_width of that step away and |det| scaled by filter_width (Blender
    4.5 and later: the node's Filter Width, default 0.1; before: a whole pixel, filter_width 1).
    Without the object's motion (no triangle to step on) the normal is N."""

    kind = "VECTOR"

    def __init__(self, strength: Node, distance: Node, height: Node, normal: Node | None = None, invert=False,
                 filter_width: float = 0.1):
        self.strength, self.distance, self.height = (as_kind(x, "FLOAT") for x in (strength, distance, height))
        self.normal, self.invert, self.filter_width = normal, bool(invert), float(filter_width)

    def inputs(self):
        return (self.strength, self.distance, self.height) + ((self.normal,) if self.normal is not None else ())

    def varying(self):
        return True

    def evaluate(self, env):
        fr = env.frags
        n = np.asarray(self.normal.evaluate(env) if self.normal is not None else fr.normal, dtype=np.float64)
        ln = np.linalg.norm(n, axis=1, keepdims=True)
        n = n / np.where(ln > 0, ln, 1.0)
        side = np.where(np.asarray(fr.facing) < 0, -1.0, 1.0)[:, None]
        if env.motion is None or getattr(env.motion, "positions", None) is None or not self.height.varying():
            return n
        n = n * side
        pts = _triangle_points(fr, env.motion)
        e1, e2 = pts[:, 1] - pts[:, 0], pts[:, 2] - pts[:, 0]
        b = np.asarray(fr.bary, dtype=np.float64)
        m = b.shape[0]
        # per row: the bary steps of dPx, dPy (b1, b2) and the filter width; without a camera (or on
        # an edge-on triangle) steps of BUMP_STEP along the edges with width 1 (the same for a
        # height linear over the triangle)
        sx = np.tile([BUMP_STEP, 0.0], (m, 1))
        sy = np.tile([0.0, BUMP_STEP], (m, 1))
        fw = np.ones(m)
        if env.camera is not None:
            dx, dy, ok = pixel_bary_steps(pts, env.camera)
            sx[ok], sy[ok], fw[ok] = dx[ok], dy[ok], self.filter_width
        h_c = self.height.evaluate(env)
        dh, dp = [], []
        for st in (sx, sy):
            moved = b + (fw[:, None] * np.stack([-(st[:, 0] + st[:, 1]), st[:, 0], st[:, 1]], axis=1))
            sub = Env(_Shifted(fr, moved), env.textures, env.motion, env.camera)
            sub._footprints = env._footprints       # the filter footprint of the point itself
            dh.append(self.height.evaluate(sub) - h_c)
            dp.append(st[:, :1] * e1 + st[:, 1:] * e2)
        rx = np.cross(dp[1], n)
        ry = np.cross(n, dp[0])
        det = np.einsum("ij,ij->i", dp[0], rx)
        surfgrad = dh[0][:, None] * rx + dh[1][:, None] * ry
        dist = self.distance.evaluate(env) * (-1.0 if self.invert else 1.0)
        out = (fw * np.abs(det))[:, None] * n - (dist * np.sign(det))[:, None] * surfgrad
        lo = np.linalg.norm(out, axis=1, keepdims=True)
        ok = (lo > 0) & np.isfinite(lo)
        out = np.where(ok, out / np.where(ok, lo, 1.0), n)
        s = np.maximum(self.strength.evaluate(env), 0.0)[:, None]
        mixed = s * out + (1.0 - s) * n
        lm = np.linalg.norm(mixed, axis=1, keepdims=True)
        mixed = np.where(ok & (lm > 0), mixed / np.where(lm > 0, lm, 1.0), n)
        return mixed * side       # in the fragment's own orientation: SHADE flips back faces
