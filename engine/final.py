"""A final render (F12 / bpy.ops.render.render): read the scene, call the pure renderer, write passes
(band by band, as the renderer finishes each band of pixel rows: passes.BandWriter).

A still of at least PREVIEW_MIN_PIXEL_SAMPLES pixel samples first shows a preview: the viewport's
coarse step (engine/viewport.coarse_snapshot) at 1/PREVIEW_SCALE of the resolution with one pixel
sample, each of its pixels written over PREVIEW_SCALE x PREVIEW_SCALE pixels of Combined (the other
passes zero), so the shot shows within seconds; the bands of the render proper then overwrite every
row of every pass, so the final image and passes are the same as without it.  The preview and the
render share the texture images and shadow occluders (effects.render's reuse), so the preview costs
little more than its own tracing.  An animation (render -a) has no preview.

One error boundary: any error reaches the user through report({'ERROR'}, ...) with the traceback
printed to the console; a cancel (test_break) stops quietly; the frame is restored in every case
(engine/depsgraph.read_scene) and the result is always ended.
"""
from __future__ import annotations

import time
import traceback

import bpy
from bpy.app.handlers import persistent

from . import depsgraph as dg
from . import passes, viewport
from .sampling import JOB_CACHE, ReadCancelled

# Filled by the last render: what the benchmark and the tests read (read_scene stats + timings).
LAST_STATS = {}
# The preview before a still (see the module doc): its scale, and the fewest pixel samples
# (width x height x pixel samples) a render must have to get one.
PREVIEW_SCALE = 8
PREVIEW_MIN_PIXEL_SAMPLES = 200_000
# One entry per frame of the current render job: (frame, depsgraph evaluations, cache hits, seconds).
JOB_LOG = []


def _cancelled_types():
    types = [ReadCancelled, passes.WriteCancelled]
    try:
        from ..tao.kernel import TraceCancelled
        types.append(TraceCancelled)
    except ImportError:
        pass   # the kernel is not importable: only the read can be cancelled
    return tuple(types)


def engine_test_break(engine) -> bool:
    """The user pressed Esc (RenderEngine.test_break); one seam, so tests can simulate a cancel."""
    return bool(engine.test_break())


def register_passes(engine, scene, view_layer):
    passes.register_passes(engine, scene, view_layer)


def render(engine, depsgraph):
    from ..effects.render import render as render_snapshot

    scene = depsgraph.scene
    view_layer = depsgraph.view_layer
    t0 = time.perf_counter()
    stats = {}
    LAST_STATS.clear()

    def should_cancel():
        return engine_test_break(engine)

    try:
        engine.update_stats("", "Motion Effects: reading the scene")
        engine.update_progress(0.0)

        def read_progress(f):
            engine.update_progress(0.2 * f)

        snapshot, warnings, read_stats = dg.read_scene(
            depsgraph, engine.frame_set, camera_override=engine.camera_override, cache=JOB_CACHE,
            should_cancel=should_cancel, progress=read_progress)
        for w in warnings:
            engine.report({"WARNING"}, w)
        LAST_STATS.update(read_stats)
        LAST_STATS["warnings"] = list(warnings)
        LAST_STATS["read_seconds"] = time.perf_counter() - t0
        n_tao = sum(1 for o in snapshot.objects if o.motion.n_samples > 1)
        engine.update_stats("", f"Motion Effects: {len(snapshot.objects)} objects, {n_tao} TAOs, "
                                f"{read_stats['frame_sets']} depsgraph evaluations")
        engine.update_progress(0.2)
        if should_cancel():
            LAST_STATS["cancelled"] = True
            return

        def progress(fraction, message=""):
            engine.update_progress(0.2 + 0.75 * float(fraction))
            # counts only (segments, fragments, emitted ...): the renderer's float entries are timings
            counts = ", ".join(f"{k} {v}" for k, v in stats.items() if isinstance(v, int) and not isinstance(v, bool))
            engine.update_stats("", f"Motion Effects: {message or 'tracing'} | {n_tao} TAOs"
                                    + (f", {counts}" if counts else ""))

        # each band of pixel rows goes into Blender's result as soon as it is rendered
        passes.add_passes(engine, view_layer)
        cam = snapshot.camera
        writer = passes.BandWriter(engine, view_layer, cam.width, cam.height,
                                   passes.border_rect(scene.render, cam.width, cam.height), should_cancel=should_cancel)
        reuse = {}
        with viewport.exclusive():     # a Rendered viewport's step stops and waits (one renderer)
            if wants_preview(engine, cam):
                engine.update_stats("", "Motion Effects: preview")
                preview(snapshot, writer, should_cancel, reuse)
                LAST_STATS["preview_clock"] = time.perf_counter()
                LAST_STATS["preview_seconds"] = LAST_STATS["preview_clock"] - t0
            render_snapshot(snapshot, progress=progress, should_cancel=should_cancel, stats=stats,
                            on_band=writer.write, reuse=reuse)
        LAST_STATS["render"] = dict(stats)
        for w in stats.get("warnings", []):    # the renderer's own (an object rendered without effects ...)
            engine.report({"WARNING"}, w)
            LAST_STATS["warnings"].append(w)
        engine.update_progress(1.0)
        LAST_STATS["seconds"] = time.perf_counter() - t0
        JOB_LOG.append((snapshot.settings.frame, read_stats["frame_sets"], read_stats["cache_hits"],
                        LAST_STATS["seconds"]))
    except _cancelled_types():
        LAST_STATS["cancelled"] = True
    except Exception as e:   # the one error boundary: tell the user, keep Blender alive
        traceback.print_exc()
        LAST_STATS["error"] = str(e)
        engine.report({"ERROR"}, f"Motion Effects: {e}")
    finally:
        engine.update_stats("", "")


def wants_preview(engine, camera) -> bool:
    """A still large enough that its preview is worth its cost (about 1/64 of the tracing)."""
    if bool(getattr(engine, "is_animation", False)):
        return False
    return camera.width * camera.height * camera.samples >= PREVIEW_MIN_PIXEL_SAMPLES


def preview(snapshot, writer, should_cancel, reuse):
    """Render the coarse step of snapshot and write it, enlarged, into Combined (writer: the
    render's BandWriter).  A cancel propagates; any other error is left to the render proper,
    which meets and reports it."""
    from ..effects.render import render as render_snapshot

    cam = snapshot.camera
    s = int(PREVIEW_SCALE)
    coarse = viewport.coarse_snapshot(snapshot, viewport.scaled_camera(cam, s, samples=1))
    try:
        layers = render_snapshot(coarse, should_cancel=should_cancel, reuse=reuse)
    except _cancelled_types():
        raise
    except Exception:   # noqa: BLE001  (the render proper reports it)
        return False
    px = layers["Combined"]      # row 0 = bottom; the step's sliver lies right of and above the frame
    writer.write(0, cam.height, {"Combined": viewport.enlarge(px, s, cam.width, cam.height)})
    return True


# -- the sample cache lives for one render job (a still or a whole animation) -------------------

@persistent
def _job_start(*_):
    JOB_CACHE.clear()
    JOB_LOG.clear()


@persistent
def _job_end(*_):
    JOB_CACHE.clear()


_HANDLERS = (("render_init", _job_start), ("render_complete", _job_end), ("render_cancel", _job_end))


def register_handlers():
    for name, fn in _HANDLERS:
        lst = getattr(bpy.app.handlers, name)
        if fn not in lst:
            lst.append(fn)


def unregister_handlers():
    for name, fn in _HANDLERS:
        lst = getattr(bpy.app.handlers, name)
        while fn in lst:
            lst.remove(fn)
    JOB_CACHE.clear()
