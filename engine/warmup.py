"""The first image without waiting for the compiler: the kernels are made ready in a background thread.

numba compiles each kernel at its first call (or loads it from the on-disk cache, tao/_numba.py): after
installing or updating the extension, the first render waits minutes for that on 2 cores.  warm_up()
starts a thread that renders a tiny scene through the real renderer (effects.render.render: an 8x6
image of a moving, textured square with every built-in effect, Blackman-Harris filtered), so every
kernel a render uses is compiled or loaded with the argument types a render gives it, while the user
is still setting the scene up.  A render that starts meanwhile waits for numba's compiler lock where
it needs a kernel being compiled and never compiles one twice.

It is started (engine/__init__.py) when a file whose scene uses this engine is opened and when the
engine is chosen (a message-bus subscription on the render engine setting), from a timer, so
registering the add-on at Blender's start stays light (tests/test_startup.py).  The status bar says
what it is doing.
"""
from __future__ import annotations

import os
import tempfile
import threading
import time

import bpy
import numpy as np
from bpy.app.handlers import persistent

STATE = {"thread": None, "done": False, "error": None, "started": None, "seconds": None}
_LOCK = threading.Lock()


def tiny_scene(texture_path: str):
    """The warm-up SceneSnapshot (pure): a textured unit square moving +x with every built-in effect,
    in front of a still traced square (the visibility sweep) and a still instant one."""
    from ..effects.scene import EffectInstance as E
    from ..effects.scene import Light, Material, ObjectSnapshot, RenderSettings, SceneSnapshot
    from ..tao.camera import Camera, look_at, perspective_frame
    from ..tao.motion import MotionData

    local = np.array([[-0.5, -0.5, 0.0], [0.5, -0.5, 0.0], [0.5, 0.5, 0.0], [-0.5, 0.5, 0.0]])
    faces = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64)
    uvs = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], dtype=np.float64)
    times = np.arange(0.0, 4.0 + 1e-9, 0.5)
    pos = np.stack([local + np.array([0.25 * t - 0.5, 0.0, 0.0]) for t in times])
    normals = np.broadcast_to(np.array([0.0, 0.0, 1.0]), pos.shape).copy()
    motion = MotionData("WarmUp", faces, times, pos, uvs=uvs, normals=normals)
    w, h = 8, 6
    cam = Camera(look_at((0.0, 0.0, 4.0), (0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0)), w, h,
                 perspective_frame(w, h), samples=2, seed=1)
    effects = [E("TIME_SHIFT", params={"magnitude": -0.5, "max_shift": 0.5}, name="Shift"),
               E("MOTION_BLUR", window_past=1.0, name="Blur"),
               E("SPEED_LINES", window_past=3.0, params={"length": 2.0, "width": 0.05, "seed_count": 3},
                 name="Lines"),
               E("STROBOSCOPIC", window_past=3.0, params={"spacing": 1.0}, name="Strobe"),
               E("INSTANT", name="Square")]
    mat = Material(base_color_texture=texture_path, roughness=0.4, specular=0.3)
    still = MotionData("Ground", faces, times[:1], (local * 3.0 + np.array([0.0, 0.0, -0.5]))[None])
    settings = RenderSettings(frame=4.0, dt=0.25, filter="BLACKMAN_HARRIS", filter_width=1.5,
                              world_color=(0.1, 0.1, 0.1), transparent=False)
    # a still object with an effect, behind the moving square's path: traced too, so per pixel sample
    # the square hides part of its segment and the visibility sweep cuts it (tao/visibility.py)
    behind = MotionData("Behind", faces, times[:1], (local * 1.5 + np.array([0.0, 0.0, -0.25]))[None])
    # speed lines on an object without a time shift: their declaration's face test runs (a time
    # shift reads every fragment, effects/render.py _piece_readers)
    lines = MotionData("WarmUpLines", faces, times, pos + np.array([0.0, 0.6, 0.1]), uvs=uvs, normals=normals)
    lines_fx = [E("SPEED_LINES", window_past=3.0, params={"length": 2.0, "width": 0.05, "seed_count": 3},
                  name="Lines")]
    return SceneSnapshot(cam, [ObjectSnapshot("WarmUp", motion, material=mat, effects=effects),
                               ObjectSnapshot("WarmUpLines", lines, material=mat, effects=lines_fx),
                               ObjectSnapshot("Behind", behind, material=Material(),
                                              effects=[E("MOTION_BLUR", window_past=1.0, name="Blur")]),
                               ObjectSnapshot("Ground", still, material=Material(), effects=[])],
                         # a sun with an angle (Blender's default sun has one): the soft shadows'
                         # strata shares and compiled rays (effects/shadowrays.py) are warmed too
                         lights=[Light("SUN", direction=(0.3, 0.2, -1.0), energy=2.0, angle=0.05)],
                         settings=settings)


def _texture(directory: str) -> str:
    import OpenImageIO as oiio
    path = os.path.join(directory, "warmup.png")
    data = np.zeros((4, 4, 3), dtype=np.uint8)
    data[::2, ::2] = 255
    out = oiio.ImageOutput.create(path)
    if out is None or not out.open(path, oiio.ImageSpec(4, 4, 3, oiio.TypeUInt8)):
        raise OSError(f"cannot write the warm-up texture '{path}': {oiio.geterror()}")
    out.write_image(data)
    out.close()
    return path


def run():
    """Render the tiny scene (on this thread), then once more with one shadow ray per light as
    the previews take them (engine/viewport.py's steps, F12's preview: the hard-shadow passes of
    effects/shadowrays.py); the seconds it took."""
    import dataclasses
    from ..effects.render import render
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="motion_effects_warmup_") as d:
        snap = tiny_scene(_texture(d))
        render(snap)
        render(dataclasses.replace(snap, settings=dataclasses.replace(snap.settings, shadow_samples=1)))
    return time.perf_counter() - t0


def _work():
    try:
        STATE["seconds"] = run()
    except Exception as e:   # noqa: BLE001  (a render reports any real problem itself)
        STATE["error"] = f"{type(e).__name__}: {e}"
    finally:
        STATE["done"] = True


def warm_up() -> bool:
    """Start the warm-up thread once per session; True when this call started it."""
    with _LOCK:
        if STATE["thread"] is not None:
            return False
        STATE["started"] = time.perf_counter()
        STATE["thread"] = threading.Thread(target=_work, name="motion-effects-warm-up", daemon=True)
        STATE["thread"].start()
        return True


def status_text():
    """The status bar's text while the warm-up runs (None once it is done)."""
    if STATE["thread"] is None or STATE["done"]:
        return None
    seconds = time.perf_counter() - STATE["started"]
    return (f"Motion Effects: preparing the renderer, {seconds:.0f} s (after installing, numba compiles the "
            "kernels once: a few minutes on 2 cores; later starts load them in seconds)")


# -- Blender side: when to start, the status bar ------------------------------------------------------

_OWNER = object()


def _uses_engine() -> bool:
    try:
        return any(s.render.engine == "MOTION_EFFECTS" for s in bpy.data.scenes)
    except AttributeError:       # bpy.data not readable yet (add-ons registering at start-up)
        return False


def _status():
    """Timer: the status bar text of every window while the warm-up runs; cleared when it is done."""
    text = status_text()
    for window in bpy.context.window_manager.windows:
        workspace = window.workspace
        if workspace is not None:
            workspace.status_text_set(text)
    return None if text is None else 1.0


def maybe_start(*_):
    """Start the warm-up when a scene uses this engine (a timer after registering, load_post, and the
    render engine setting changing).  Never in background mode (blender -b, the bpy module): there a
    render starts at once and loads what it needs itself."""
    if bpy.app.background or STATE["thread"] is not None or not _uses_engine():
        return None
    if warm_up() and not bpy.app.timers.is_registered(_status):
        bpy.app.timers.register(_status, first_interval=0.5)
    return None


def _subscribe():
    bpy.msgbus.clear_by_owner(_OWNER)
    try:
        bpy.msgbus.subscribe_rna(key=(bpy.types.RenderSettings, "engine"), owner=_OWNER, args=(),
                                 notify=maybe_start)
    except (RuntimeError, ValueError, TypeError):
        pass    # no message bus yet (Blender starting): load_post subscribes


@persistent
def _file_loaded(*_):
    _subscribe()              # Blender clears the message bus when it opens a file
    maybe_start()


def register_handlers():
    if _file_loaded not in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.append(_file_loaded)
    _subscribe()
    # not now: registering stays light; the event loop runs this once Blender is up
    if not bpy.app.background and not bpy.app.timers.is_registered(maybe_start):
        bpy.app.timers.register(maybe_start, first_interval=1.0)


def unregister_handlers():
    while _file_loaded in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(_file_loaded)
    bpy.msgbus.clear_by_owner(_OWNER)
    for fn in (maybe_start, _status):
        if bpy.app.timers.is_registered(fn):
            bpy.app.timers.unregister(fn)
