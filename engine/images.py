"""Blender images as files OpenImageIO reads (DESIGN.md §5): an image's own file or packed bytes,
or its pixels baked once to Blender's temp directory, decoded as Blender decodes them."""
from __future__ import annotations

import math
import os
import re

import bpy
import numpy as np

from ..ui import properties as props
from .errors import SceneReadError


def sequence_frame(image_user, frame: float) -> int:
    """The image number an image sequence shows at scene frame `frame`, as Blender computes it
    (BKE_image_user_frame_get): counted from the user's Start Frame, cycled or held at the ends of
    its Frames, plus its Offset."""
    n = int(image_user.frame_duration)
    if n <= 0:
        return 0
    k = int(math.floor(frame)) - int(image_user.frame_start) + 1
    if image_user.use_cyclic:
        k %= n
        if k == 0:
            k = n
    k = min(max(k, 0), n)
    return k + int(image_user.frame_offset)


def sequence_file(path: str, number: int) -> str:
    """The file of image `number` of the sequence whose file `path` is one (Blender's rule: the last
    run of digits in the file name is the number, its width kept)."""
    folder, name = os.path.split(path)
    m = re.match(r"^(.*?)(\d+)(\D*)$", name)
    if m is None:
        return path
    head, digits, tail = m.groups()
    return os.path.join(folder, f"{head}{number:0{len(digits)}d}{tail}")


def image_path(img, image_user=None, frame=None):
    """A file OpenImageIO can read for a Blender image, decoded as Blender decodes it.

    An image sequence gives the file of its image at scene frame `frame` through `image_user` (the
    Image Texture node's, sequence_frame); a movie gives its frame of that number (movie_frame_file).

    Its own file or packed bytes (ui.properties.image_file) when those are what Blender shows; a
    generated image, or one painted and not saved, is read through Image.pixels and written once to
    Blender's temp directory as a scene-linear float EXR (byte images are decoded by their colour
    space first).  A 'Non-Color' image is data: its file is re-written as float with its values
    unchanged, since an 8- or 16-bit file is otherwise read as sRGB."""
    if img.source == "MOVIE":
        number = sequence_frame(image_user, frame) if image_user is not None and frame is not None else 1
        return movie_frame_file(img, number)
    cs = img.colorspace_settings.name
    if img.source == "GENERATED" or img.is_dirty or (img.source == "FILE" and not img.filepath
                                                     and img.packed_file is None):
        return _baked_pixels(img, decode=(not img.is_float) and cs != "Non-Color")
    try:
        path = props.image_file(img) or None
    except ValueError as e:
        raise SceneReadError(str(e)) from None
    if path and img.source == "SEQUENCE" and image_user is not None and frame is not None:
        path = sequence_file(path, sequence_frame(image_user, frame))
    if path and cs == "Non-Color" and not path.lower().endswith((".exr", ".hdr")):
        return _raw_copy(path)
    return path


def movie_frame_file(img, number: int) -> str:
    """Frame `number` of a movie image (1 its first; before it the first, past the end the last,
    as Blender's movie reader clamps) baked to a file like a generated image (_baked_pixels).

    Blender decodes the frame (its own FFmpeg reader, the frame Cycles reads): Image.scale to the
    image's own size at that frame makes it the image's buffer, which Image.pixels then reads.  That
    marks the buffer changed, so it is freed afterwards (Blender reloads it from the file when it is
    next shown): the image is left as it was.  A movie whose frame cannot be read (no file, a format
    Blender's FFmpeg does not decode) raises SceneReadError naming it."""
    if img.is_dirty:
        raise SceneReadError(f"image '{img.name}' is a movie with unsaved changes, which Motion Effects does "
                             "not read; save or reload it")
    w, h = int(img.size[0]), int(img.size[1])     # (loads the movie: its colour space is known after)
    if w * h == 0:
        raise SceneReadError(f"image '{img.name}' is a movie whose frames cannot be read (file "
                             f"'{img.filepath}'); check the file, or render its frames to an image sequence")
    try:
        img.scale(w, h, frame=max(int(number), 0))
        return _baked_pixels(img, decode=img.colorspace_settings.name != "Non-Color" and not img.is_float)
    finally:
        img.buffers_free()


def _write_exr(path, pixels):
    import OpenImageIO as oiio
    h, w, c = pixels.shape
    out = oiio.ImageOutput.create(path)
    if out is None or not out.open(path, oiio.ImageSpec(w, h, c, oiio.FLOAT)):
        raise SceneReadError(f"cannot write the image copy '{path}': {oiio.geterror()}")
    try:
        out.write_image(np.ascontiguousarray(pixels, dtype=np.float32))
    finally:
        out.close()


def _baked_pixels(img, decode: bool) -> str:
    """Image.pixels written once to Blender's temp directory: an sRGB byte image as an 8-bit PNG of
    its very bytes (decoded after filtering, like an sRGB file), anything else as float EXR of the
    scene-linear (or, for data, raw) values."""
    import hashlib
    import tempfile
    w, h = int(img.size[0]), int(img.size[1])
    c = int(img.channels)
    if w * h == 0 or c == 0:
        raise SceneReadError(f"image '{img.name}' has no pixels (size {w} x {h})")
    px = np.empty(w * h * c, dtype=np.float32)
    img.pixels.foreach_get(px)
    px = px.reshape(h, w, c)[::-1]            # Blender's rows run bottom up, a file's top down
    if c < 3:
        px = np.repeat(px[:, :, :1], 3, axis=2)
    px = np.ascontiguousarray(px[:, :, :3])
    srgb = decode and img.colorspace_settings.name != "Linear Rec.709"
    digest = hashlib.sha1(px.tobytes() + img.name.encode() + bytes([srgb])).hexdigest()[:16]
    path = os.path.join(bpy.app.tempdir or tempfile.gettempdir(),
                        f"motion_effects_px_{digest}" + (".png" if srgb else ".exr"))
    if not os.path.exists(path):
        if srgb:
            import OpenImageIO as oiio
            out = oiio.ImageOutput.create(path)
            if out is None or not out.open(path, oiio.ImageSpec(w, h, 3, oiio.UINT8)):
                raise SceneReadError(f"cannot write the image copy '{path}': {oiio.geterror()}")
            try:
                out.write_image(np.round(np.clip(px, 0.0, 1.0) * 255.0).astype(np.uint8))
            finally:
                out.close()
        else:
            _write_exr(path, px)
    return path


def _raw_copy(path: str) -> str:
    """The file's values as float, unchanged (a Non-Color image), once per file and modification."""
    import hashlib
    import tempfile
    import OpenImageIO as oiio
    st = os.stat(path)
    key = hashlib.sha1(f"{os.path.abspath(path)}:{st.st_mtime_ns}:{st.st_size}".encode()).hexdigest()[:16]
    out = os.path.join(bpy.app.tempdir or tempfile.gettempdir(), f"motion_effects_raw_{key}.exr")
    if not os.path.exists(out):
        buf = oiio.ImageBuf(path)
        px = buf.get_pixels(oiio.FLOAT)
        if px is None:
            raise SceneReadError(f"image '{path}' cannot be read: {oiio.geterror()}")
        px = np.asarray(px).reshape(buf.spec().height, buf.spec().width, -1)
        _write_exr(out, px)
    return out
