"""Writing render layers to files with OpenImageIO.

write_exr: one multi-layer OpenEXR, channels named '<Layer>.<channel>' ('Combined.R', 'Depth.Z',
'SpeedLines.A'), layers in pass-list order.  Layers are (H, W, C) with row 0 = bottom (Blender's
order); files store the top scanline first, so rows are flipped on write.
write_png: the Combined layer through a simple sRGB view transform (clip to [0, 1], sRGB encode,
straight alpha), 8 bit: for documentation pictures, not for grading.
"""
from __future__ import annotations

import os

import numpy as np

from .passes import list_passes
from .textures import linear_to_srgb


def _channel_letters(name: str, channels: int) -> str:
    for spec in list_passes():
        if spec.name == name and len(spec.chan_id) == channels:
            return spec.chan_id
    return {1: "V", 3: "RGB", 4: "RGBA"}.get(channels) or "".join(f"C{i}" for i in range(channels))


def _ordered(layers: dict) -> list:
    known = [s.name for s in list_passes()]
    names = [n for n in known if n in layers]
    return names + sorted(n for n in layers if n not in known)


def write_exr(layers: dict, path, half: bool = False) -> None:
    """Write every layer into one multi-layer EXR (float32, or half for colour layers when half=True;
    single-channel layers such as Depth stay float32)."""
    import OpenImageIO as oiio

    if not layers:
        raise ValueError("write_exr: no layers to write")
    path = os.fspath(path)
    names = _ordered(layers)
    shape = None
    planes, chan_names, chan_formats = [], [], []
    for name in names:
        a = np.asarray(layers[name], dtype=np.float32)
        if a.ndim == 2:
            a = a[:, :, None]
        if a.ndim != 3:
            raise ValueError(f"write_exr: layer '{name}' must be (H, W, C), got shape {a.shape}")
        if shape is None:
            shape = a.shape[:2]
        elif a.shape[:2] != shape:
            raise ValueError(f"write_exr: layer '{name}' is {a.shape[:2]}, others are {shape}; all must match")
        letters = _channel_letters(name, a.shape[2])
        for c in range(a.shape[2]):
            planes.append(a[:, :, c])
            chan_names.append(f"{name}.{letters[c]}")
            chan_formats.append(oiio.TypeHalf if (half and a.shape[2] > 1) else oiio.TypeFloat)
    h, w = shape
    data = np.ascontiguousarray(np.stack(planes, axis=-1)[::-1])
    spec = oiio.ImageSpec(w, h, len(planes), oiio.TypeFloat)
    spec.channelnames = tuple(chan_names)
    if half:
        spec.channelformats = tuple(chan_formats)
    spec.attribute("compression", "zip")
    _write_image(oiio, path, spec, data, "write_exr")


def to_display(rgba: np.ndarray) -> np.ndarray:
    """Premultiplied scene-linear (H, W, 4) -> straight-alpha sRGB in [0, 1], row 0 = top."""
    a = np.asarray(rgba, dtype=np.float64)
    if a.ndim != 3 or a.shape[2] not in (3, 4):
        raise ValueError(f"to_display: expected (H, W, 3 or 4), got {a.shape}")
    rgb = a[:, :, :3]
    if a.shape[2] == 4:
        alpha = np.clip(a[:, :, 3], 0.0, 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            rgb = np.where(alpha[:, :, None] > 0, rgb / np.where(alpha > 0, alpha, 1.0)[:, :, None], 0.0)
    else:
        alpha = np.ones(a.shape[:2])
    out = np.concatenate([linear_to_srgb(np.clip(rgb, 0.0, 1.0)), alpha[:, :, None]], axis=2)
    return out[::-1]


def write_png(rgba: np.ndarray, path) -> None:
    """Combined (H, W, 4) premultiplied scene-linear, row 0 = bottom -> 8-bit sRGB PNG."""
    import OpenImageIO as oiio

    path = os.fspath(path)
    disp = to_display(rgba)
    data = np.ascontiguousarray(np.round(disp * 255.0).astype(np.uint8))
    h, w = data.shape[:2]
    spec = oiio.ImageSpec(w, h, 4, oiio.TypeUInt8)
    spec.attribute("oiio:ColorSpace", "sRGB")
    # the data is straight alpha already: without this OIIO would un-premultiply it a second time
    spec.attribute("oiio:UnassociatedAlpha", 1)
    _write_image(oiio, path, spec, data, "write_png")


def _write_image(oiio, path: str, spec, data: np.ndarray, what: str) -> None:
    """One image through OIIO's ImageOutput; every failure is an OSError naming the file."""
    out = oiio.ImageOutput.create(path)
    if out is None:
        raise OSError(f"{what}: cannot create '{path}': {oiio.geterror()}")
    try:
        if not out.open(path, spec):
            raise OSError(f"{what}: cannot open '{path}' for writing: {out.geterror()}")
        if not out.write_image(data):
            raise OSError(f"{what}: writing '{path}' failed: {out.geterror()}")
    finally:
        out.close()
