"""Viewport (Rendered shading): the Blender side of engine/viewport.py (DESIGN.md §7).

What runs where:
- view_update (main thread, called by Blender from inside the depsgraph update): notes what changed
  (a frame change, or an edit, which drops the samples of the viewport's sample cache it may have
  changed: edit_scope) and schedules a read.
- the read (main thread, a bpy.app.timers callback, outside any depsgraph evaluation and drawing):
  engine/depsgraph.read_scene with Scene.frame_set, the same reader F12 uses, into the viewport's
  own SampleCache (a frame change reuses the samples of the previous frame); then
  FrameProducer.request hands the snapshot to the worker.
- the worker thread (engine/viewport.FrameProducer): effects.render.render, the F12 renderer,
  coarse to fine; never touches bpy.
- view_draw (main thread, drawing): a view change (orbit, zoom, region resize) re-requests with the
  last snapshot and a new camera (no depsgraph read); draws the newest finished image with the gpu
  module; a poll timer tags the 3D views for redraw while work is pending.

Scene.frame_set evaluates the view layer's depsgraph, which Blender flushes back to the original
data: an animated property changed without a keyframe would be reset to its keyed value, as any
frame change does.  The reader records such values before it moves the frame and writes them back
afterwards (unkeyed_values / restore_unkeyed), so the user's un-keyed edit stays.  Our own frame_set
calls cause depsgraph updates; view_update ignores those (_READING).
"""
from __future__ import annotations

import dataclasses
import time
import weakref

import bpy
import numpy as np

from . import depsgraph as dg
from . import viewport
from .sampling import SampleCache

_READING = [False]          # a viewport read is moving the frame: its depsgraph updates are ours
_STATES = weakref.WeakSet()  # live ViewStates (the poll timer tags redraws for them)
POLL_SECONDS = 0.05
# freed memory the viewport's renders keep between bands (effects.render.render keep_free): twice
# the Memory Budget, this with an unbounded one (bytes).  On the demo's full 1-spp step (two band
# workers) 768 MiB still trimmed in most frames: the bands' temporaries beside the arrays the budget
# counts, in three heaps (docs/PERFORMANCE.md)
VIEW_KEEP_FREE = 1536 << 20
LAST_VIEW_STATS = {}        # the last viewport read: what bench/bench_viewport.py prints


def _id_values(idb):
    """{(data_path, index): value} of the properties the ID's action animates (its assigned slot)."""
    ad = getattr(idb, "animation_data", None)
    if ad is None or ad.action is None:
        return {}
    try:
        from bpy_extras.anim_utils import action_get_channelbag_for_slot
        bag = action_get_channelbag_for_slot(ad.action, ad.action_slot)
        fcurves = bag.fcurves if bag is not None else []
    except (ImportError, AttributeError):      # Blender < 4.4: legacy actions
        fcurves = getattr(ad.action, "fcurves", [])
    out = {}
    for fc in fcurves:
        if fc.mute:
            continue
        try:
            value = idb.path_resolve(fc.data_path)
        except ValueError:
            continue
        try:
            out[(fc.data_path, fc.array_index)] = float(value[fc.array_index])
        except TypeError:
            out[(fc.data_path, -1)] = value if isinstance(value, (bool, int, float)) else None
        except (IndexError, ValueError):
            continue
    return out


def unkeyed_values(scene):
    """The current values of every animated property of the scene's objects and their data."""
    ids = []
    for ob in scene.objects:
        ids.append(ob)
        if ob.data is not None:
            ids.append(ob.data)
    return [(idb, _id_values(idb)) for idb in ids]


def restore_unkeyed(saved) -> int:
    """Write back the values that frame_set changed (un-keyed edits); the number written."""
    n = 0
    for idb, values in saved:
        try:
            now = _id_values(idb)
        except ReferenceError:
            continue
        for (path, index), before in values.items():
            if before is None or now.get((path, index)) == before:
                continue
            prop = idb.path_resolve(path)
            if index >= 0:
                prop[index] = before
            else:
                owner, _, attr = path.rpartition(".")
                setattr(idb.path_resolve(owner) if owner else idb, attr, before)
            n += 1
    return n


# ID types whose updates change no evaluated geometry (what SampleCache holds): a material, shader
# node or world edit, a light's settings, a collection's contents (samples are per object), the
# effect node trees (what they change is read anew each time); an Image's update also drops the
# texture images.  A mesh's update without a geometry change (a material slot's shading) and a
# Scene's without a transform or geometry change (a selection, the active object, a setting) change
# no sample either.  An Object's update drops its own samples when its transform or geometry
# changed.  Any other update (mesh geometry, curve or armature data, shape keys, an action, a
# geometry node tree ...) may change what several objects evaluate to: everything is read again.
_SAMPLE_FREE_TYPES = frozenset(("Material", "ShaderNodeTree", "MotionEffectNodeTree", "Image", "World",
                                "Light", "Texture", "Collection"))
_UNMOVED_FREE_TYPES = frozenset(("Scene", "Mesh"))


def edit_scope(updates):
    """What a depsgraph update (view_update's depsgraph.updates, not a frame change) invalidates:
    (original objects whose samples to drop, whether the texture images go), or None for everything
    (no updates given: an update Blender did not describe, or an ID type or change not known to
    leave the samples alone)."""
    if not updates:
        return None
    objects, images = [], False
    for u in updates:
        idb = getattr(u.id, "original", None) or u.id
        kinds = {c.__name__ for c in type(idb).__mro__}      # (a PointLight is a Light)
        moved = bool(u.is_updated_geometry or u.is_updated_transform)
        if isinstance(idb, bpy.types.Object):
            if moved:
                objects.append(idb)
        elif kinds & _SAMPLE_FREE_TYPES:
            images = images or "Image" in kinds
        elif kinds & _UNMOVED_FREE_TYPES and not moved:
            continue
        else:
            return None
    return objects, images


class ViewportSource:
    """The snapshot and render functions of one viewport: reads its scene with the viewport's own
    sample cache, traces with the view's camera (camera_fn() -> tao Camera, full region resolution)."""

    def __init__(self, scene_name: str, view_layer_name: str, camera_fn):
        self.scene_name, self.view_layer_name = scene_name, view_layer_name
        self.camera_fn = camera_fn
        self.cache = SampleCache()
        self.base = None              # the last snapshot read from the depsgraph
        self.warnings = []
        self.render_warnings = []
        self.last_stats = {}          # effects.render.render's stats of the last step (bench/)
        self.frame = None
        self._reuse = (None, None)    # (objects list, effects.render reuse dict): the steps of one snapshot
        self.textures = None          # texture images kept across frame changes (None: read them again)

    def edited(self, updates=None):
        """Main thread, on an edit: drop what it may have changed (the worker keeps the old objects
        until its job ends: they are replaced, not cleared in place).  updates: the depsgraph's
        updates (edit_scope); None or unknown ones: every sample and image."""
        scope = edit_scope(updates)
        if scope is None:
            self.cache.clear()
            self.textures = None
            return None
        objects, images = scope
        if objects:
            from .camera import camera_key
            names = [n for o in objects for n in (o.name, camera_key(o))]
            self.cache.drop_objects(self.scene_name, names)
        if images:
            self.textures = None
        return scope

    def depsgraph(self):
        scene = bpy.data.scenes.get(self.scene_name)
        if scene is None:
            raise dg.SceneReadError(f"scene '{self.scene_name}' no longer exists")
        layer = scene.view_layers.get(self.view_layer_name)
        return scene, (layer or scene.view_layers[0]).depsgraph

    def snapshot(self, reason: str):
        camera = self.camera_fn()
        if reason == "view" and self.base is not None:
            return dataclasses.replace(self.base, camera=camera)
        scene, depsgraph = self.depsgraph()
        t0 = time.perf_counter()
        saved = unkeyed_values(scene)
        _READING[0] = True
        try:
            snapshot, warnings, stats = dg.read_scene(depsgraph, lambda f, sub: scene.frame_set(f, subframe=sub),
                                                      cache=self.cache,
                                                      view_camera=camera)
        finally:
            try:
                if restore_unkeyed(saved):
                    depsgraph.update()       # evaluated now, while its updates are known to be ours
            finally:
                _READING[0] = False
        LAST_VIEW_STATS.clear()
        LAST_VIEW_STATS.update(stats, read_seconds=time.perf_counter() - t0, reason=reason)
        self.base, self.warnings = snapshot, list(warnings)
        self.frame = snapshot.settings.frame
        return snapshot

    def render(self, snapshot, should_cancel, on_rows=None):
        """The renderer's Combined (H, W, 4); on_rows(r0, r1, rows), when given, gets each band's rows
        of it as they are done (engine/viewport.FrameProducer shows them)."""
        from ..effects.render import render
        stats = {}
        # the steps of one snapshot (the same objects list) share the texture images and shadow
        # occluders; a new read starts a new dict, with the images of the last one unless an edit
        # came between (a frame change reads the same files)
        if self._reuse[0] is not snapshot.objects:
            from ..effects.textures import TextureCache
            if self.textures is None:
                self.textures = TextureCache()
            self._reuse = (snapshot.objects, {"textures": self.textures})
        # (the memory a step's bands free kept for the next band and step, up to twice the budget)
        budget = getattr(snapshot.settings, "memory_budget", None)
        keep_free = VIEW_KEEP_FREE if budget is None else 2 * int(budget)
        if on_rows is None:
            layers = render(snapshot, should_cancel=should_cancel, stats=stats, reuse=self._reuse[1],
                            keep_free=keep_free)
            combined = layers["Combined"]
        else:
            cam = snapshot.camera
            combined = np.empty((cam.height, cam.width, 4), np.float32)

            def band(r0, r1, layers):
                combined[r0:r1] = layers["Combined"]
                on_rows(r0, r1, combined[r0:r1])

            render(snapshot, should_cancel=should_cancel, stats=stats, reuse=self._reuse[1],
                   keep_free=keep_free, on_band=band)
        self.render_warnings = list(stats.get("warnings", []))
        self.last_stats = stats
        return combined


class ViewState:
    """One Rendered viewport (one RenderEngine instance): its producer, its view, what is pending."""

    def __init__(self, scene, view_layer):
        self.view = None              # (width, height, view matrix, window matrix) as tuples
        self.samples, self.seed = 1, 0
        self.source = ViewportSource(scene.name, view_layer.name, self.camera)
        self.producer = viewport.FrameProducer(self.source.snapshot, self.source.render,
                                               on_image=self._on_image, rows=True)
        self.dirty = "update"         # a read is wanted (reason), None when not
        self.scheduled = False
        self.new_image = False
        self.texture = None
        self.texture_key = None
        self.closed = False
        # one bound method for the timer: bpy.app.timers knows a callback by identity, and every
        # `self._read` is a new bound-method object
        self._read_cb = self._read
        _STATES.add(self)

    def _on_image(self, _image):
        self.new_image = True         # worker thread: a flag only; the poll timer redraws

    def camera(self):
        if self.view is None:
            raise dg.SceneReadError("the 3D view has not been drawn yet")
        w, h, vm, wm = self.view
        return viewport.view_camera(vm, wm, w, h, samples=self.samples, seed=self.seed)

    def set_view(self, context) -> bool:
        """Take the region's size and matrices; True when they changed."""
        region, rv3d = context.region, context.region_data
        if region is None or rv3d is None:
            return False
        view = (int(region.width), int(region.height), tuple(tuple(r) for r in rv3d.view_matrix),
                tuple(tuple(r) for r in rv3d.window_matrix))
        if view[0] < 1 or view[1] < 1 or view == self.view:
            return False
        self.view = view
        return True

    def mark(self, reason):
        rank = {None: 0, "view": 1, "frame": 2, "update": 3}
        if rank[reason] > rank[self.dirty]:
            self.dirty = reason
        if not self.scheduled:
            self.scheduled = True
            bpy.app.timers.register(self._read_cb, first_interval=0.0)

    def _read(self):
        """Timer (main thread): read the scene if something changed, then hand it to the producer."""
        self.scheduled = False
        if self.closed or self.dirty is None or self.view is None:
            return None
        if bpy.app.is_job_running("RENDER"):       # a final render owns the frame: try again later
            self.scheduled = True
            return 0.2
        if self.producer.keeping:
            # frames change faster than a first step takes (playback): the running one is kept to
            # its end whatever is requested, so the read waits for it instead of evaluating the
            # scene on the main thread at every frame for snapshots no step would start from
            self.scheduled = True
            return POLL_SECONDS
        try:
            _, depsgraph = self.source.depsgraph()
            depsgraph.update()        # pending edits reach view_update (and drop the cache) first
        except dg.SceneReadError:
            pass
        reason, self.dirty = self.dirty, None
        self.producer.request(reason)
        _ensure_poll()
        return None

    def close(self):
        self.closed = True
        if bpy.app.timers.is_registered(self._read_cb):
            bpy.app.timers.unregister(self._read_cb)
        self.producer.close(timeout=1.0)
        self.texture = None
        _STATES.discard(self)


def _poll():
    """Tag the 3D views for redraw while a viewport has work pending or an image not drawn yet."""
    states = list(_STATES)
    fresh = [s for s in states if s.new_image]
    for s in fresh:
        s.new_image = False       # tagged once; view_draw draws the newest image whenever it runs
    if fresh:
        for window in bpy.context.window_manager.windows:
            for area in window.screen.areas:
                if area.type == "VIEW_3D":
                    area.tag_redraw()
    return POLL_SECONDS if fresh or any(s.producer.pending for s in states) else None


def _ensure_poll():
    if not bpy.app.timers.is_registered(_poll):
        bpy.app.timers.register(_poll, first_interval=POLL_SECONDS)


# -- the RenderEngine callbacks ----------------------------------------------------------------------

def view_update(engine, context, depsgraph):
    if _READING[0]:
        return                        # our own frame_set
    scene = depsgraph.scene
    state = getattr(engine, "_motion_view", None)
    if state is None:
        state = engine._motion_view = ViewState(scene, depsgraph.view_layer)
    st = scene.motion_effects
    state.samples, state.seed = int(st.pixel_samples), int(st.seed)
    state.set_view(context)
    frame = float(scene.frame_current) + float(scene.frame_subframe)
    if state.source.frame is not None and frame != state.source.frame and state.dirty != "update":
        state.mark("frame")           # samples at other times stay valid: keep the cache
    else:
        # an edit: what it changed is read again (edit_scope; all of it when Blender gave no updates)
        state.source.edited(list(getattr(depsgraph, "updates", None) or []))
        state.mark("update")


def view_draw(engine, context, depsgraph):
    state = getattr(engine, "_motion_view", None)
    if state is None:
        view_update(engine, context, depsgraph)
        state = engine._motion_view
    if state.set_view(context):
        if state.source.base is not None and state.dirty is None:
            state.producer.request("view")     # the last snapshot, the new camera: no depsgraph read
            _ensure_poll()
        else:
            state.mark(state.dirty or "update")
    state.new_image = False
    image = state.producer.latest()
    _status(engine, state, image)
    if image is not None:
        _draw(engine, state, image, depsgraph.scene)


def _status(engine, state, image):
    p = state.producer
    if p.error:
        text = f"Motion Effects: {p.error}"
    elif image is None:
        text = "Motion Effects: rendering" + ("" if _kernels_ready() else " (loading the kernels)")
    else:
        step = (f"1/{image.scale} resolution" if image.scale > 1 else "full resolution") + \
            f", {image.samples} pixel sample{'s' if image.samples > 1 else ''}" + \
            ("" if image.done >= 1.0 else f", {100 * image.done:.0f} % of the rows")
        text = f"Motion Effects: {step}, {image.seconds:.2f} s" + (", refining" if p.pending else "")
    n = len(state.source.warnings) + len(state.source.render_warnings)
    if n:
        first = (state.source.warnings + state.source.render_warnings)[0]
        text += f" | {n} warning{'s' if n > 1 else ''}: {first}"
    engine.update_stats("", text)


def _kernels_ready() -> bool:
    """Without importing the kernel module here (the main thread would wait for the worker's import)."""
    import sys
    kernel = sys.modules.get(f"{__package__.rpartition('.')[0]}.tao.kernel")
    return kernel is not None and bool(getattr(kernel, "kernels_ready", lambda: False)())


def _draw(engine, state, image, scene):
    import gpu
    from gpu_extras.presets import draw_texture_2d

    flat, tw, th, dw, dh = viewport.texture_pixels(image)
    key = viewport.texture_key(image)
    if state.texture_key != key:
        buf = gpu.types.Buffer("FLOAT", flat.size, flat)
        state.texture = gpu.types.GPUTexture((tw, th), format="RGBA16F", data=buf)
        state.texture_key = key
    gpu.state.blend_set("ALPHA_PREMULT")
    engine.bind_display_space_shader(scene)
    draw_texture_2d(state.texture, (0, 0), dw, dh)
    engine.unbind_display_space_shader()
    gpu.state.blend_set("NONE")


def free(engine):
    """Stop the engine's viewport worker (RenderEngine.__del__).  Blender may remove the engine's RNA
    before Python collects it: then nothing of it can be read, and its state, if it had one, is
    closed with the others by close_all (it stays in _STATES); no 'Exception ignored' is printed."""
    try:
        state = getattr(engine, "_motion_view", None)
    except ReferenceError:
        return
    if state is not None:
        state.close()


def close_all():
    """Unregister: stop every viewport's worker and the timers."""
    for state in list(_STATES):
        state.close()
    for fn in (_poll,):
        if bpy.app.timers.is_registered(fn):
            bpy.app.timers.unregister(fn)
