"""The viewport's frame producer (Rendered shading): pure job logic, no bpy (DESIGN.md §7).

engine/view_render.py is the Blender side: it reads the scene on the main thread and draws with the
`gpu` module.  This module holds what can be tested without Blender's UI or a GPU:

- FrameProducer: one background thread renders the latest request coarse to fine (1/16 and full
  resolution with one pixel sample each, a 1/4 step between for a large region, then full
  resolution with the scene's pixel samples when it has more; every step a finished image, and a
  full-resolution step's bands of pixel rows shown over the step before it as they finish); a new
  request cancels the running one (the renderer polls should_cancel), so only the newest scene
  state is ever worked on, except that while requests come faster than a first step takes
  (scrubbing, playback) the first step of a job is let finish once the newest request has waited
  STARVE_SECONDS for an image.  The steps before the last are
  previews (coarse_snapshot): one shadow ray per light and fragment (hard shadows), the first step
  unshadowed; the last step is the snapshot exactly as given, F12's image.
- view_camera: an engine Camera from a 3D view's matrices (view matrix, window matrix, region size).
- scaled_camera: the camera of one coarse step (pixels a multiple of the region's, the same view).
- texture_pixels: a finished image as the flat float32 RGBA a GPU texture is filled from;
  texture_key: when that texture is filled again.
- exclusive(): F12 and the viewport share one renderer; a final render waits for the viewport's
  current step to stop (it is cancelled) and runs alone.
"""
from __future__ import annotations

import dataclasses
import math
import threading
import time
import traceback
from contextlib import contextmanager
from typing import Callable, Optional

import numpy as np

from ..tao.camera import Camera

# Coarse to fine: every 16th pixel, then the region's full resolution, whose bands of pixel rows
# replace the coarse image's as they finish.  Each step delays the full image by its own time: on the
# demo after a frame change (bench/bench_viewport.py) the 1/8 and 1/2 steps of the plan (16, 8, 4, 2,
# 1) cost 0.9 s and 4.2 s of the 17 s to the full image; the 1/4 step of (16, 4, 1) 1.0 s of 5.8 s,
# where the full step's first band comes about 0.5 s after the first image (docs/PERFORMANCE.md).
SCALES = (16, 1)
# A region of at least LARGE_REGION_PIXELS (a maximised view on a 1080p screen and up) gets a 1/4
# step between: its 1/16 image is still coarse and its full step long, and the 1/4 step costs a
# tenth of it instead of a fifth (the demo at 1920x1080: 1/4 at 1.9 s, full at 18.1 s).
LARGE_SCALES = (16, 4, 1)
LARGE_REGION_PIXELS = 1_500_000
# While requests come faster than a first step takes (scrubbing the timeline, playback), every one
# would cancel the last before it shows anything: once the newest request has waited this long for
# an image, the first step of a job runs to its end even when a newer request comes (seconds).
STARVE_SECONDS = 0.5
# Shadow rays per fragment and light of the preview steps (all but the last; the first has none):
# shadows cost about half of a step's time at the default 16 (bench/bench_viewport.py).
PREVIEW_SHADOW_SAMPLES = 1

# -- one renderer for F12 and the viewport ----------------------------------------------------------

_RENDER_LOCK = threading.Lock()
_FINAL_WAITING = [0]


@contextmanager
def exclusive():
    """Held by a final render around the pure renderer: viewport steps see final_waiting() and stop,
    and no viewport step starts until the final render has finished."""
    _FINAL_WAITING[0] += 1
    try:
        with _RENDER_LOCK:
            yield
    finally:
        _FINAL_WAITING[0] -= 1


def final_waiting() -> bool:
    return _FINAL_WAITING[0] > 0


class Cancelled(Exception):
    """A viewport step stopped because a newer request (or a final render) came."""


# -- the producer -------------------------------------------------------------------------------------

@dataclasses.dataclass
class Image:
    """A finished step: pixels (H, W, 4) float32 premultiplied RGBA, row 0 = bottom; scale (1 = the
    requested resolution); generation of the request it belongs to; reason of that request."""
    pixels: np.ndarray
    scale: int
    generation: int
    reason: str
    seconds: float          # from the request to this image
    width: int              # the requested resolution (the full step)
    height: int
    samples: int = 1        # pixel samples of this step
    final: bool = True      # the last step of its request (the snapshot exactly as requested)
    done: float = 1.0       # the fraction of the step's pixel rows rendered (< 1: the rest are the
    part: int = 0           # step before it, enlarged); part: the bands shown so far (a texture each)


class FrameProducer:
    """Renders the newest request coarse to fine in one background thread.

    snapshot_fn(reason) -> snapshot is called by request() on the caller's thread (Blender's main
    thread: the only one that may read the depsgraph); render_fn(snapshot, should_cancel) -> (H, W, 4)
    float32 runs on the worker thread and must poll should_cancel (raising any exception when it is
    true ends the step quietly).  snapshot.camera is the full-resolution camera; the steps (plan())
    render dataclasses.replace(snapshot, camera=scaled_camera(snapshot.camera, s, samples=n)) for each
    scale s with n = coarse_samples pixel samples, and last the snapshot exactly as given (its own
    pixel samples: F12's image for that camera).  on_image(image), when given, is called on the worker
    thread after each finished step (the Blender side only sets a flag there).
    rows: render_fn takes on_rows= too, for the full-resolution steps after the first step:
    on_rows(r0, r1, rows) with rows r0..r1-1 of the step's image as each band of rows is done (a band
    may come again; the image render_fn returns is the step's); each is shown at once (an Image of
    done < 1 and its own part, on_image called) over the step before it, enlarged.
    """

    def __init__(self, snapshot_fn: Callable, render_fn: Callable, scales=None,
                 on_image: Optional[Callable] = None, coarse_samples: int = 1, rows: bool = False):
        # scales: the steps' scales for every region (default: SCALES, LARGE_SCALES for a large one)
        for sc in ((scales,) if scales is not None else (SCALES, LARGE_SCALES)):
            if not sc or sc[-1] != 1 or any(int(s) < 1 for s in sc):
                raise ValueError(f"viewport scales must be positive and end with 1, got {sc!r}")
        self.snapshot_fn, self.render_fn = snapshot_fn, render_fn
        self.scales = tuple(int(s) for s in (SCALES if scales is None else scales))
        self.large_scales = tuple(int(s) for s in (LARGE_SCALES if scales is None else scales))
        self.coarse_samples = int(coarse_samples)
        self.on_image = on_image
        self.rows = bool(rows)
        self._unanswered = None     # perf_counter of the oldest request no image has answered yet
        self._keeping = False       # a kept first step is rendering (_starved)
        self._cond = threading.Condition()
        self._generation = 0
        self._job = None            # (generation, snapshot, reason, t0) waiting for the worker
        self._busy = False          # the worker is on a job
        self._latest: Optional[Image] = None
        self._closed = False
        self.error: Optional[str] = None      # the last step's error (None after a good step)
        self._requested = None      # the snapshot of the newest job
        self.skipped = 0            # requests whose snapshot equalled the newest job's
        self.log = []               # (generation, scale, 'done' | 'cancelled' | 'error', seconds)
        self._thread = threading.Thread(target=self._run, name="motion-effects-viewport", daemon=True)
        self._thread.start()

    # -- main thread --------------------------------------------------------------------------------
    def request(self, reason: str = "update"):
        """Read the scene now (snapshot_fn, this thread) and make it the one job: a step of an older
        request still running is cancelled.  A snapshot_fn error is kept in .error (no job); a
        snapshot equal to the last one requested (same_snapshot: a depsgraph update that changed
        nothing the renderer reads, e.g. a selection) leaves the current job alone.  Returns the
        generation of the job that now stands for the scene."""
        t0 = time.perf_counter()
        try:
            snapshot = self.snapshot_fn(reason)
        except Exception as e:   # noqa: BLE001  (shown in the viewport; the next request retries)
            with self._cond:
                self._generation += 1          # what was rendered no longer stands for the scene
                self._job = None
                self.error = str(e) or type(e).__name__
                self._cond.notify_all()
            return self._generation
        with self._cond:
            if self._requested is not None and self.error is None and same_snapshot(snapshot, self._requested):
                self.skipped += 1
                return self._generation
            self._generation += 1
            gen = self._generation
            self._requested = snapshot
            if self._unanswered is None:
                self._unanswered = t0
            if not self._closed:
                self._job = (gen, snapshot, reason, t0)
                self._cond.notify_all()
        return gen

    def latest(self) -> Optional[Image]:
        """The newest finished step (of the newest request that finished one)."""
        with self._cond:
            return self._latest

    @property
    def generation(self) -> int:
        return self._generation

    @property
    def keeping(self) -> bool:
        """A kept first step is rendering: it ends whatever is requested meanwhile, so a caller can
        leave its scene read until then (the Blender side does, to spare the main thread during
        playback)."""
        return self._keeping

    @property
    def pending(self) -> bool:
        """A request is not finished at full resolution yet."""
        with self._cond:
            return self._job is not None or self._busy

    def wait(self, timeout: float = 60.0) -> bool:
        """Block until no work is pending (tests, benchmarks); False on timeout."""
        end = time.monotonic() + timeout
        with self._cond:
            while self._job is not None or self._busy:
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True

    def close(self, timeout: float = 5.0):
        """Cancel the work and end the thread (the viewport closed or changed engine)."""
        with self._cond:
            self._closed = True
            self._generation += 1
            self._job = None
            self._cond.notify_all()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout)

    # -- worker thread ------------------------------------------------------------------------------
    def plan(self, samples: int, pixels: int = 0):
        """[(scale, pixel samples)] of one request for a region of `pixels` pixels: every scale
        (large_scales from LARGE_REGION_PIXELS on) with coarse_samples (at most the snapshot's
        samples), then, when the snapshot has more, the full resolution with its own."""
        n = min(self.coarse_samples, int(samples))
        out = [(s, n) for s in (self.large_scales if pixels >= LARGE_REGION_PIXELS else self.scales)]
        if n != samples:
            out.append((1, int(samples)))
        return out

    def _superseded(self, gen) -> bool:
        return self._closed or gen != self._generation

    def _stale(self, gen, kept=False) -> bool:
        """What the renderer polls: a newer request (unless the step is kept: _starved), close, or a
        final render waiting."""
        if kept:
            return self._closed or final_waiting()
        return self._superseded(gen) or final_waiting()

    def _starved(self) -> bool:
        """The newest request has waited STARVE_SECONDS and no image came: requests come faster than a
        first step takes, each cancelling the last (the first step of a job then runs to its end)."""
        with self._cond:
            return self._unanswered is not None and time.perf_counter() - self._unanswered >= STARVE_SECONDS

    def _show(self, image, kept=False) -> bool:
        """Make image the newest (worker thread); False when its request was superseded meanwhile and
        it is not a kept first step.  An image of the newest request answers it; a kept step's image
        of an older one leaves the newest waiting (its first step is kept too, while requests go on
        coming faster: an image per first step)."""
        with self._cond:
            if self._closed or (self._superseded(image.generation) and not kept):
                return False
            self._latest = image
            if image.generation == self._generation:
                self._unanswered = None
            self.error = None
        if self.on_image is not None:
            self.on_image(image)
        return True

    def _run(self):
        while True:
            with self._cond:
                while self._job is None and not self._closed:
                    self._cond.wait()
                if self._closed:
                    return
                gen, snapshot, reason, t0 = self._job
                self._job = None
                self._busy = True
            try:
                self._steps(gen, snapshot, reason, t0)
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()

    def _steps(self, gen, snapshot, reason, t0):
        """The steps of one request.  A step stopped by a final render (exclusive) is not lost: it
        runs again once the final render has released the renderer; one stopped by a newer request
        (or close) ends the job."""
        full = snapshot.camera
        plan = self.plan(full.samples, full.width * full.height)
        k = 0
        shown = None            # the last image of this request
        while k < len(plan):
            s, n = plan[k]
            last = k == len(plan) - 1
            snap = snapshot if last else coarse_snapshot(snapshot, scaled_camera(full, s, samples=n), first=k == 0)
            while final_waiting() and not self._superseded(gen):
                time.sleep(0.02)      # a final render has (or is about to take) the renderer
            with _RENDER_LOCK:        # (a Lock is not fair: the wait above lets F12 take it first)
                if self._superseded(gen):
                    self.log.append((gen, s, "cancelled", time.perf_counter() - t0))
                    return
                kept = k == 0 and self._starved()
                kwargs = {}
                if self.rows and s == 1 and shown is not None:
                    kwargs["on_rows"] = _RowsShown(self, shown, gen, reason, t0, full, n, last).rows
                self._keeping = kept
                try:
                    pixels = self.render_fn(snap, lambda: self._stale(gen, kept), **kwargs)
                except Exception as e:   # noqa: BLE001
                    if self._superseded(gen) and not kept:   # the renderer's own cancel exception (or one it caused)
                        self.log.append((gen, s, "cancelled", time.perf_counter() - t0))
                        return
                    if final_waiting():         # F12 took over: this step again after it
                        self.log.append((gen, s, "paused", time.perf_counter() - t0))
                        continue
                    traceback.print_exc()
                    with self._cond:
                        self.error = str(e) or type(e).__name__
                    self.log.append((gen, s, "error", time.perf_counter() - t0))
                    return
                finally:
                    self._keeping = False
            image = Image(np.ascontiguousarray(pixels, dtype=np.float32), s, gen, reason,
                          time.perf_counter() - t0, full.width, full.height, n, last)
            if not self._show(image, kept):
                self.log.append((gen, s, "cancelled", time.perf_counter() - t0))
                return
            shown = image
            self.log.append((gen, s, "kept" if kept and self._superseded(gen) else "done", image.seconds))
            k += 1


class _RowsShown:
    """on_rows of one full-resolution step: its bands of rows shown over the step before it."""

    def __init__(self, producer, before, gen, reason, t0, full, samples, last):
        self.producer, self.gen, self.reason, self.t0 = producer, gen, reason, t0
        self.full, self.samples, self.last = full, samples, last
        self.canvas = enlarge(before.pixels, before.scale, full.width, full.height)
        self.filled = np.zeros(full.height, dtype=bool)
        self.part = 0

    def rows(self, r0, r1, rows):
        if self.producer._superseded(self.gen):
            return
        self.canvas[r0:r1] = rows
        self.filled[r0:r1] = True
        self.part += 1
        # (the canvas itself, not a copy: later bands write rows the drawn texture still shows
        # enlarged from the step before, and each band's Image has its own texture key)
        image = Image(self.canvas, 1, self.gen, self.reason, time.perf_counter() - self.t0,
                      self.full.width, self.full.height, self.samples, self.last,
                      done=float(self.filled.mean()), part=self.part)
        self.producer._show(image)


def enlarge(pixels, scale: int, width: int, height: int) -> np.ndarray:
    """A coarse step's pixels (row 0 = bottom) at width x height: each pixel as the scale x scale full
    pixels it covers (the sliver beyond the frame cut off), a new float32 (height, width, C) array."""
    px = np.asarray(pixels, dtype=np.float32)
    if scale > 1:
        px = np.repeat(np.repeat(px, scale, axis=0), scale, axis=1)
    return np.array(px[:height, :width], dtype=np.float32, order="C", copy=True)


def coarse_snapshot(snapshot, camera, first: bool = False):
    """A preview step of snapshot with `camera`: its shadow samples lowered to PREVIEW_SHADOW_SAMPLES
    (a light's shadow from one ray to its centre) and, for the first step, shadows off, when its
    settings have them (effects.scene.RenderSettings); everything else as the snapshot has it."""
    settings = getattr(snapshot, "settings", None)
    changes = {}
    if dataclasses.is_dataclass(settings):
        names = {f.name for f in dataclasses.fields(settings)}
        if "shadow_samples" in names:
            changes["shadow_samples"] = min(int(settings.shadow_samples), PREVIEW_SHADOW_SAMPLES)
        if first and "shadows" in names:
            changes["shadows"] = False
    if changes:
        return dataclasses.replace(snapshot, camera=camera, settings=dataclasses.replace(settings, **changes))
    return dataclasses.replace(snapshot, camera=camera)


def same_snapshot(a, b) -> bool:
    """a and b hold the same values: dataclasses field by field, plain objects (MotionData) by their
    attributes, arrays by shape, dtype and bits (NaN equal to NaN), containers item by item, anything
    else by ==.  Conservative: a value that cannot be compared counts as different."""
    if a is b:
        return True
    if type(a) is not type(b):
        return False
    if isinstance(a, np.ndarray):
        return a.shape == b.shape and a.dtype == b.dtype and bool(
            np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"))
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(same_snapshot(x, y) for x, y in zip(a, b))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same_snapshot(a[k], b[k]) for k in a)
    if dataclasses.is_dataclass(a):
        return all(same_snapshot(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, (str, bytes, int, float, complex, bool, type(None))):
        return a == b or (isinstance(a, float) and a != a and b != b)
    if hasattr(a, "__dict__") and not callable(a):
        return same_snapshot(vars(a), vars(b))
    try:
        return bool(a == b)
    except Exception:   # noqa: BLE001
        return False


# -- cameras ------------------------------------------------------------------------------------------

def scaled_camera(camera: Camera, scale: int, samples: Optional[int] = None) -> Camera:
    """The camera of a coarse step: ceil(W / scale) x ceil(H / scale) pixels, each covering scale x
    scale pixels of the full image, with the frame widened so the step's pixels are exactly those
    (the step covers ceil(W / scale) * scale >= W full pixels; the extra sliver lies right of and
    above the region and is drawn outside it).  scale 1 returns the camera itself."""
    scale = int(scale)
    if scale == 1 and samples in (None, camera.samples):
        return camera
    w, h = math.ceil(camera.width / scale), math.ceil(camera.height / scale)
    u0, v0, u1, v1 = camera.frame
    fu = (u1 - u0) * (w * scale) / camera.width
    fv = (v1 - v0) * (h * scale) / camera.height
    return dataclasses.replace(camera, width=w, height=h, frame=(u0, v0, u0 + fu, v0 + fv),
                               samples=camera.samples if samples is None else int(samples))


def view_camera(view_matrix, window_matrix, width: int, height: int, samples: int = 1, seed: int = 0) -> Camera:
    """An engine Camera that sees what a 3D view shows: view_matrix (world -> view, 4x4), window_matrix
    (the view's OpenGL projection), the region's width x height in pixels.  Perspective and
    orthographic views (also a camera view: Blender builds its window matrix from the camera, its
    zoom and offset in the region).  An orthographic view's near plane may lie behind its eye
    (Blender clips from -clip_end / 2): the engine's eye is moved back onto that plane, so the same
    depth range is seen."""
    v = np.array(view_matrix, dtype=np.float64).reshape(4, 4)
    p = np.array(window_matrix, dtype=np.float64).reshape(4, 4)
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(p))):
        raise ValueError("viewport: the view or projection matrix is not finite")
    m = np.linalg.inv(v)
    if abs(p[3, 3]) < 0.5:      # perspective: the last row is (0, 0, -1, 0)
        near, far = p[2, 3] / (p[2, 2] - 1.0), p[2, 3] / (p[2, 2] + 1.0)
        frame = ((p[0, 2] - 1.0) / p[0, 0], (p[1, 2] - 1.0) / p[1, 1],
                 (p[0, 2] + 1.0) / p[0, 0], (p[1, 2] + 1.0) / p[1, 1])
        projection = "PERSP"
    else:                       # orthographic: the last row is (0, 0, 0, 1)
        near, far = (p[2, 3] + 1.0) / p[2, 2], (p[2, 3] - 1.0) / p[2, 2]
        frame = ((-p[0, 3] - 1.0) / p[0, 0], (-p[1, 3] - 1.0) / p[1, 1],
                 (-p[0, 3] + 1.0) / p[0, 0], (-p[1, 3] + 1.0) / p[1, 1])
        projection = "ORTHO"
        if near < 0.0:
            m = m.copy()
            m[:3, 3] = m[:3, 3] + m[:3, 2] / np.linalg.norm(m[:3, 2]) * (-near)
            far, near = far - near, 0.0
    near = max(float(near), 0.0)
    return Camera(matrix_world=m, width=int(width), height=int(height), frame=frame, projection=projection,
                  clip_start=near, clip_end=max(float(far), near + 1e-6), samples=samples, seed=seed)


# -- drawing ------------------------------------------------------------------------------------------

def texture_key(image: Image):
    """What tells one step's image from another's: the GPU texture is filled again when it changes
    (the full-resolution 1-sample step and the last step at the scene's pixel samples share their
    request and scale)."""
    return (image.generation, image.scale, image.samples, image.final, image.part)


def texture_pixels(image: Image):
    """(flat float32 RGBA in texture order, texture width, texture height, drawn width, drawn height)
    for an Image: the texture holds the step's pixels as they are (row 0 = bottom, as GPU textures
    and Blender's render result), drawn with the size of scale x its pixels from the region's
    lower-left corner (so a coarse step's sliver beyond the region falls outside it)."""
    px = np.ascontiguousarray(image.pixels, dtype=np.float32)
    if px.ndim != 3 or px.shape[2] != 4:
        raise ValueError(f"viewport: an image must be (H, W, 4), got {px.shape}")
    h, w = px.shape[:2]
    return px.reshape(-1), w, h, w * image.scale, h * image.scale
