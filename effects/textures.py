"""Image textures for SHADE and for effect programs (DESIGN.md §5).

Each image is read once with OpenImageIO (ImageInput, level 0 of the first subimage) and its MIP
pyramid built once, both cached per path in the TextureCache; the lookups are one compiled pass
over all points (OIIO's Python binding has no batched texture call, and one call per point cost
2-5 us).  CLOSEST interpolation, and the reference for the compiled path, is numpy.

UV convention.  Blender's UV origin is the image's bottom-left corner with v pointing up; file row 0
is the TOP scanline, so the rows are stored flipped (row 0 = bottom) and u, v address them directly
(the same as OIIO's s = u, t = 1 - v).  Texel (i, j) counted from the bottom-left has its centre at
u = (i + 0.5) / W, v = (j + 0.5) / H, where bilinear filtering returns the texel itself.  Wrap is
periodic (Blender's 'REPEAT' extension) and the interpolation bilinear (Blender's 'Linear').

MIP pyramid.  Level l + 1 is level l box-filtered to max(1, floor(size / 2)) in each axis, with
periodic boundaries: a plain 2 x 2 mean for even sizes (exact), the exact box integral over each
output texel's span (from prefix sums) for odd sizes.  A lookup with screen derivatives duv picks
lod = log2(footprint in level-0 texels), footprint = the longer of the two screen axes' UV steps,
and mixes the bilinear values of levels floor(lod) and floor(lod) + 1 linearly (trilinear), lod
clamped to [0, last level]; without duv (or a footprint <= 1 texel) it is bilinear on level 0.

Colour.  8- and 16-bit integer images are sRGB-encoded unless the file says otherwise (Blender's
default for such images); float images are scene-linear.  Decoding happens after filtering, which is
exact at texel centres and a small bias between them (filtering in encoded space).
"""
from __future__ import annotations

import os

import numpy as np

from ..tao._numba import njit, prange
from .sorting import srgb_to_linear_inplace


class TextureError(RuntimeError):
    """An image texture that cannot be read; the message names the file."""


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    """The IEC 61966-2-1 sRGB decoding curve."""
    x = np.asarray(x, dtype=np.float64)
    return np.where(x <= 0.04045, x / 12.92, ((np.maximum(x, 0.04045) + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    """The IEC 61966-2-1 sRGB encoding curve (inverse of srgb_to_linear)."""
    x = np.asarray(x, dtype=np.float64)
    return np.where(x <= 0.0031308, x * 12.92, 1.055 * np.maximum(x, 0.0031308) ** (1.0 / 2.4) - 0.055)


def _half_axis(a: np.ndarray, axis: int) -> np.ndarray:
    """Box-downsample axis `axis` of a to max(1, n // 2) texels, periodic."""
    n = a.shape[axis]
    if n == 1:
        return a
    if n % 2 == 0:
        a0 = np.take(a, np.arange(0, n, 2), axis=axis).astype(np.float64)
        a1 = np.take(a, np.arange(1, n, 2), axis=axis)
        return (0.5 * (a0 + a1)).astype(np.float32)
    # odd n: output texel k is the mean over [k r, (k + 1) r), r = n / m, of the piecewise-constant
    # image; the prefix sum S(x) is exact at integers and linear in between
    m = n // 2
    am = np.moveaxis(a, axis, 0).astype(np.float64)
    s = np.concatenate([np.zeros((1,) + am.shape[1:]), np.cumsum(am, axis=0)], axis=0)
    x = np.arange(m + 1) * (n / m)
    x[-1] = n
    i = np.minimum(np.floor(x).astype(np.int64), n - 1)
    f = (x - i).reshape((-1,) + (1,) * (am.ndim - 1))
    sx = s[i] + f * am[i]
    out = (sx[1:] - sx[:-1]) / (n / m)
    return np.moveaxis(out, 0, axis).astype(np.float32)


def build_pyramid(image: np.ndarray) -> list:
    """[level 0, level 1, ...] float32 (h, w, C) arrays down to 1 x 1 (see the module doc)."""
    levels = [np.ascontiguousarray(image, dtype=np.float32)]
    while levels[-1].shape[0] > 1 or levels[-1].shape[1] > 1:
        lv = _half_axis(_half_axis(levels[-1], 0), 1)
        levels.append(np.ascontiguousarray(lv))
    return levels


def _bilinear(level: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(n, C) float64 periodic bilinear values of one level (rows bottom-up) at u, v."""
    h, w, c = level.shape
    flat = level.reshape(h * w, c)
    x = u * w - 0.5
    y = v * h - 0.5
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    i0 = np.mod(x0, w).astype(np.int64)
    j0 = np.mod(y0, h).astype(np.int64)
    i1 = i0 + 1
    i1[i1 == w] = 0
    j1 = (j0 + 1) * w
    j1[j1 == h * w] = 0
    j0 *= w
    a = flat[j0 + i0].astype(np.float64)
    a += fx * (flat[j0 + i1] - a)
    b = flat[j1 + i0].astype(np.float64)
    b += fx * (flat[j1 + i1] - b)
    a += fy * (b - a)
    return a


@njit(cache=True, inline="always")
def _texel_bilinear(flat, off, w, h, u, v, c):
    """Periodic bilinear value of channel c of one level (rows bottom-up, at flat[off:]) at u, v in
    [0, 1); the same operations in the same order as _bilinear."""
    x = u * w - 0.5
    y = v * h - 0.5
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = x - x0
    fy = y - y0
    i0 = int(x0) % w
    j0 = int(y0) % h
    i1 = i0 + 1
    if i1 == w:
        i1 = 0
    j1 = j0 + 1
    if j1 == h:
        j1 = 0
    r0 = off + j0 * w
    r1 = off + j1 * w
    a = np.float64(flat[r0 + i0, c])
    a += fx * (flat[r0 + i1, c] - a)
    b = np.float64(flat[r1 + i0, c])
    b += fx * (flat[r1 + i1, c] - b)
    return a + fy * (b - a)


@njit(parallel=True, cache=True, nogil=True)
def _trilinear(flat, offs, ws, hs, uv, duv, has_duv, out):
    """Per point: lod from the footprint (module doc), bilinear on levels floor(lod) and the next,
    mixed linearly; one compiled pass over the points."""
    top = offs.shape[0] - 1
    w0 = ws[0]
    h0 = hs[0]
    nc = out.shape[1]
    for r in prange(uv.shape[0]):
        u = uv[r, 0]
        v = uv[r, 1]
        if not np.isfinite(u):
            u = 0.0
        if not np.isfinite(v):
            v = 0.0
        # wrap into [0, 1) first: int() of u * w stays in range for any finite u
        if u < 0.0 or u >= 1.0:
            u = u - np.floor(u)
            if u >= 1.0:
                u = 0.0
        if v < 0.0 or v >= 1.0:
            v = v - np.floor(v)
            if v >= 1.0:
                v = 0.0
        lod = 0.0
        if has_duv and top > 0:
            d0 = duv[r, 0]
            d1 = duv[r, 1]
            d2 = duv[r, 2]
            d3 = duv[r, 3]
            d0 = min(max(d0, -1.0), 1.0) if np.isfinite(d0) else 0.0
            d1 = min(max(d1, -1.0), 1.0) if np.isfinite(d1) else 0.0
            d2 = min(max(d2, -1.0), 1.0) if np.isfinite(d2) else 0.0
            d3 = min(max(d3, -1.0), 1.0) if np.isfinite(d3) else 0.0
            fx2 = (d0 * w0) ** 2 + (d1 * h0) ** 2
            fy2 = (d2 * w0) ** 2 + (d3 * h0) ** 2
            width2 = max(fx2, fy2)
            if width2 > 1.0:
                lod = min(0.5 * np.log2(width2), top * 1.0)
        lo = int(np.floor(lod))
        frac = lod - lo
        for c in range(nc):
            val = _texel_bilinear(flat, offs[lo], ws[lo], hs[lo], u, v, c)
            if lo < top and frac > 0.0:
                nxt = _texel_bilinear(flat, offs[lo + 1], ws[lo + 1], hs[lo + 1], u, v, c)
                val += frac * (nxt - val)
            out[r, c] = val


def _closest(level: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    h, w, c = level.shape
    i = np.mod(np.floor(u * w), w).astype(np.int64)
    j = np.mod(np.floor(v * h), h).astype(np.int64)
    return level.reshape(h * w, c)[j * w + i].astype(np.float64)


class TextureCache:
    """Images read once per path with their MIP pyramids.  lookup(path, uv) -> (n, C) float64."""

    def __init__(self, interp: str = "BILINEAR", colorspace: str = "AUTO"):
        if interp not in ("CLOSEST", "BILINEAR"):
            raise ValueError(f"texture interpolation must be 'CLOSEST' or 'BILINEAR', got {interp!r}")
        if colorspace not in ("AUTO", "SRGB", "LINEAR"):
            raise ValueError(f"texture colorspace must be 'AUTO', 'SRGB' or 'LINEAR', got {colorspace!r}")
        self._interp = interp
        self._colorspace = colorspace
        self._info: dict = {}
        self._levels: dict = {}
        self._flat: dict = {}

    def _load(self, path: str):
        import OpenImageIO as oiio  # imported here: only texture users need it

        if not os.path.isfile(path):
            raise TextureError(f"image texture '{path}' does not exist; fix the image path or pack the image")
        inp = oiio.ImageInput.open(path)
        if inp is None:
            raise TextureError(f"image texture '{path}' cannot be read by OpenImageIO: {oiio.geterror()}")
        try:
            spec = inp.spec()
            pixels = inp.read_image(0, 0, 0, spec.nchannels, "float")
            if pixels is None:
                raise TextureError(f"image texture '{path}' cannot be read by OpenImageIO: {inp.geterror()}")
        finally:
            inp.close()
        if self._colorspace == "AUTO":
            cs = (spec.get_string_attribute("oiio:ColorSpace") or "").lower()
            is_int = str(spec.format) in ("uint8", "int8", "uint16", "int16")
            srgb = ("srgb" in cs) or (is_int and "lin" not in cs)
        else:
            srgb = self._colorspace == "SRGB"
        img = np.asarray(pixels, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels)
        levels = build_pyramid(img[::-1])   # rows bottom-up: v addresses them directly
        # all levels in one (texels, C) array for the compiled lookup; the levels become views of it
        flat = np.concatenate([lv.reshape(-1, lv.shape[2]) for lv in levels])
        sizes = [lv.shape[0] * lv.shape[1] for lv in levels]
        offs = np.cumsum([0] + sizes[:-1]).astype(np.int64)
        self._levels[path] = [flat[o:o + k].reshape(lv.shape) for o, k, lv in zip(offs, sizes, levels)]
        self._flat[path] = (flat, offs, np.array([lv.shape[1] for lv in levels], np.int64),
                            np.array([lv.shape[0] for lv in levels], np.int64))
        del levels
        self._info[path] = (int(spec.nchannels), bool(srgb))

    def info(self, path: str) -> tuple:
        """(channels, is_srgb) of the file, read once; raises TextureError naming the file."""
        path = os.fspath(path)
        if path not in self._info:
            self._load(path)
        return self._info[path]

    def levels(self, path: str) -> list:
        """The MIP pyramid of the file: float32 (h, w, C) arrays, rows bottom-up, still encoded."""
        path = os.fspath(path)
        self.info(path)
        return self._levels[path]

    def lookup(self, path: str, uv: np.ndarray, nchannels: int | None = None,
               duv: np.ndarray | None = None) -> np.ndarray:
        """Filtered lookup at Blender UVs (n, 2) -> (n, C) float64 scene-linear (alpha left as is).

        duv: optional (n, 4) screen derivatives (du/dx, dv/dx, du/dy, dv/dy) of the UV per pixel
        sample; they choose the MIP levels (trilinear).  None: bilinear at the finest level."""
        path = os.fspath(path)
        ch, srgb = self.info(path)
        levels = self._levels[path]
        nc = ch if nchannels is None else int(nchannels)
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        n = uv.shape[0]
        if self._interp == "BILINEAR":
            flat, offs, ws, hs = self._flat[path]
            out = np.empty((n, flat.shape[1]))
            if duv is None:
                _trilinear(flat, offs, ws, hs, uv, np.zeros((1, 4)), False, out)
            else:
                d = np.asarray(duv, dtype=np.float64).reshape(-1, 4)
                if d.shape[0] != n:
                    raise ValueError(f"texture lookup: duv has {d.shape[0]} rows for {n} UVs")
                _trilinear(flat, offs, ws, hs, uv, d, True, out)
        else:
            out = self._lookup_numpy(levels, uv, duv)
        if out.shape[1] < nc:
            raise TextureError(f"image texture '{path}' has {out.shape[1]} channels, {nc} were asked for")
        if srgb:
            c = min(nc, 3)
            if out.dtype == np.float64 and out.flags.c_contiguous:
                srgb_to_linear_inplace(out, c)      # the same bits, one compiled pass
            else:
                out[:, :c] = srgb_to_linear(out[:, :c])
        return out[:, :nc]

    def _lookup_numpy(self, levels: list, uv: np.ndarray, duv) -> np.ndarray:
        """The lookup in numpy (CLOSEST, and the reference the compiled BILINEAR path follows)."""
        n = uv.shape[0]
        u = np.where(np.isfinite(uv[:, 0]), uv[:, 0], 0.0)
        v = np.where(np.isfinite(uv[:, 1]), uv[:, 1], 0.0)
        sample = _closest if self._interp == "CLOSEST" else _bilinear
        h0, w0 = levels[0].shape[:2]
        lod = None
        if duv is not None and len(levels) > 1 and n:
            d = np.asarray(duv, dtype=np.float64).reshape(-1, 4)
            d = np.where(np.isfinite(d), np.clip(d, -1.0, 1.0), 0.0)
            fx2 = (d[:, 0] * w0) ** 2 + (d[:, 1] * h0) ** 2
            fy2 = (d[:, 2] * w0) ** 2 + (d[:, 3] * h0) ** 2
            width2 = np.maximum(fx2, fy2)
            if np.any(width2 > 1.0):
                with np.errstate(divide="ignore"):
                    lod = np.clip(0.5 * np.log2(width2), 0.0, len(levels) - 1.0)
        if lod is None:
            return sample(levels[0], u, v)
        lo = np.floor(lod).astype(np.int64)
        frac = lod - lo
        top = len(levels) - 1
        out = np.zeros((n, levels[0].shape[2]))
        for lv in np.unique(lo):
            # points whose lower level is lv get (1 - frac) of it, those one below get frac
            sel = np.flatnonzero(lo == lv)
            val = sample(levels[lv], u[sel], v[sel])
            if lv < top:
                f = frac[sel][:, None]
                nxt = sample(levels[lv + 1], u[sel], v[sel])
                val += f * (nxt - val)
            out[sel] = val
        return out

    def rgb(self, path: str, uv: np.ndarray, duv: np.ndarray | None = None) -> np.ndarray:
        """(n, 3) colour: grey images are broadcast, alpha is dropped."""
        ch, _ = self.info(path)
        v = self.lookup(path, uv, nchannels=min(max(ch, 1), 3), duv=duv)
        if v.shape[1] == 1:
            v = np.repeat(v, 3, axis=1)
        elif v.shape[1] == 2:
            v = np.concatenate([v[:, :1]] * 3, axis=1)
        return v

    def __call__(self, name: str, uv: np.ndarray) -> np.ndarray:
        """The EffectContext.textures callable: name is the image path."""
        return self.lookup(name, uv)
