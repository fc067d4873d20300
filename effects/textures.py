"""Image textures for SHADE and for effect programs (DESIGN.md §5).

Lookups go through OpenImageIO's TextureSystem: filtered, mip-mapped (when the file has MIP levels or
OIIO builds them on demand), tile-cached, one cache per TextureCache and one handle per path.

UV convention.  Blender's UV origin is the image's bottom-left corner with v pointing up; OIIO's
texture coordinate t runs from the top scanline down.  So s = u and t = 1 - v.  Texel (i, j) counted
from the bottom-left then has its centre at u = (i + 0.5) / W, v = (j + 0.5) / H, where bilinear
filtering returns the texel itself.  Wrap is periodic (Blender's 'REPEAT' extension) and the
interpolation bilinear (Blender's 'Linear').

Colour.  8- and 16-bit integer images are sRGB-encoded unless the file says otherwise (Blender's
default for such images); float images are scene-linear.  Decoding happens after filtering, which is
exact at texel centres and a small bias between them (filtering in encoded space).
"""
from __future__ import annotations

import os

import numpy as np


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


class TextureCache:
    """One OIIO TextureSystem with per-path metadata.  lookup(path, uv) -> (n, C) float64."""

    def __init__(self, interp: str = "BILINEAR", colorspace: str = "AUTO"):
        import OpenImageIO as oiio  # imported here: only texture users need it

        self._oiio = oiio
        # shared=False: a private cache, so tests and concurrent renders do not see each other's files
        self._ts = oiio.TextureSystem(False)
        self._ts.attribute("automip", 1)
        self._opt = oiio.TextureOpt()
        self._opt.interpmode = {"CLOSEST": oiio.InterpMode.Closest, "BILINEAR": oiio.InterpMode.Bilinear,
                                "BICUBIC": oiio.InterpMode.Bicubic}[interp]
        self._opt.swrap = oiio.Wrap.Periodic
        self._opt.twrap = oiio.Wrap.Periodic
        if colorspace not in ("AUTO", "SRGB", "LINEAR"):
            raise ValueError(f"texture colorspace must be 'AUTO', 'SRGB' or 'LINEAR', got {colorspace!r}")
        self._colorspace = colorspace
        self._info: dict = {}

    def info(self, path: str) -> tuple:
        """(channels, is_srgb) of the file, read once; raises TextureError naming the file."""
        path = os.fspath(path)
        if path in self._info:
            return self._info[path]
        if not os.path.isfile(path):
            raise TextureError(f"image texture '{path}' does not exist; fix the image path or pack the image")
        spec = self._ts.imagespec(path)
        if spec is None:
            msg = self._ts.geterror()
            raise TextureError(f"image texture '{path}' cannot be read by OpenImageIO: {msg}")
        if self._colorspace == "AUTO":
            cs = (spec.get_string_attribute("oiio:ColorSpace") or "").lower()
            is_int = str(spec.format) in ("uint8", "int8", "uint16", "int16")
            srgb = ("srgb" in cs) or (is_int and "lin" not in cs)
        else:
            srgb = self._colorspace == "SRGB"
        self._info[path] = (int(spec.nchannels), bool(srgb))
        return self._info[path]

    def lookup(self, path: str, uv: np.ndarray, nchannels: int | None = None,
               duv: np.ndarray | None = None) -> np.ndarray:
        """Filtered lookup at Blender UVs (n, 2) -> (n, C) float64 scene-linear (alpha left as is).

        duv: optional (n, 4) screen derivatives (du/dx, dv/dx, du/dy, dv/dy) of the UV per pixel
        sample; they choose the MIP level and filter footprint.  None: magnification lookups at the
        finest level."""
        path = os.fspath(path)
        ch, srgb = self.info(path)
        nc = ch if nchannels is None else int(nchannels)
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        out = np.empty((uv.shape[0], nc), dtype=np.float64)
        tex = self._ts.texture
        opt = self._opt
        s = uv[:, 0].tolist()
        t = (1.0 - uv[:, 1]).tolist()
        # OIIO's Python binding has no batched call; ~1.5 us per lookup, measured, is small next to
        # tracing.
        if duv is None:
            for k in range(uv.shape[0]):
                out[k] = tex(path, opt, s[k], t[k], 0.0, 0.0, 0.0, 0.0, nc)
        else:
            d = np.asarray(duv, dtype=np.float64).reshape(-1, 4)
            d = np.where(np.isfinite(d), np.clip(d, -1.0, 1.0), 0.0)
            # t = 1 - v: the v derivatives change sign
            dsdx, dtdx, dsdy, dtdy = d[:, 0].tolist(), (-d[:, 1]).tolist(), d[:, 2].tolist(), (-d[:, 3]).tolist()
            for k in range(uv.shape[0]):
                out[k] = tex(path, opt, s[k], t[k], dsdx[k], dtdx[k], dsdy[k], dtdy[k], nc)
        if self._ts.has_error():
            raise TextureError(f"image texture '{path}': {self._ts.geterror()}")
        if srgb:
            c = min(nc, 3)
            out[:, :c] = srgb_to_linear(out[:, :c])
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
