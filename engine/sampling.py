"""Which times to evaluate the depsgraph at, the frame_set/restore guard, and the sample cache.

The TAO sample times of an object cover the union of the windows its effects need (DESIGN.md §2).
Uniform times lie on a grid of spacing 1/k frames aligned to whole frames, so the samples of frame f
and frame f+1 coincide where their windows overlap: an animation render then evaluates each time once
(the cache), not once per frame that needs it.
"""
from __future__ import annotations

import math
from contextlib import contextmanager

import numpy as np

from ..effects.limits import MAX_TAO_SAMPLES, tao_sample_count
from ..tao.sampling import merge_windows as _merge

# Times are compared by their value rounded to this many decimals: grid times are m/k with k <= 256,
# computed as m/k in float64 (error < 1e-13 for |m/k| < 1e6), far inside 1e-9.
_KEY_DECIMALS = 9


class ReadCancelled(Exception):
    """The user cancelled while the depsgraph was being sampled."""


def time_key(t: float) -> float:
    return round(float(t), _KEY_DECIMALS)


def split_frame(t: float):
    """A time in frames -> (integer frame, subframe in [0, 1)) for frame_set."""
    t = float(t)
    f = math.floor(t)
    sub = t - f
    if sub >= 1.0:   # t just below an integer: t - floor(t) can round to 1.0
        f, sub = f + 1, 0.0
    return int(f), float(sub)


def merge_windows(windows):
    """Sorted, overlapping/touching (lo, hi) windows merged; empty windows (hi < lo) dropped
    (tao.sampling.merge_windows)."""
    return _merge(windows, what="TAO sample windows", empty="drop")


def grid_times(windows, per_frame: int) -> np.ndarray:
    """Uniform TAO sample times: every grid time m/per_frame inside a window, plus each window's ends
    (so the window is covered exactly even when it is not grid-aligned).  A zero-length window is a
    single time."""
    k = int(per_frame)
    if k < 1:
        raise ValueError(f"TAO samples per frame must be >= 1, got {per_frame}")
    if not all(math.isfinite(lo) and math.isfinite(hi) for lo, hi in windows):
        raise ValueError(f"TAO sample windows must be finite, got {list(windows)}")
    n = tao_sample_count(windows, k)
    if n > MAX_TAO_SAMPLES:   # the callers check this first with a message naming the effect
        raise ValueError(f"TAO sample windows {merge_windows(windows)} at {k} per frame need {n} samples, "
                         f"more than {MAX_TAO_SAMPLES}")
    times = set()
    for lo, hi in merge_windows(windows):
        times.add(time_key(lo))
        times.add(time_key(hi))
        m0, m1 = math.ceil(lo * k - 1e-9), math.floor(hi * k + 1e-9)
        for m in range(m0, m1 + 1):
            t = m / k
            if lo - 1e-9 <= t <= hi + 1e-9:
                times.add(time_key(min(max(t, lo), hi)))
    out = np.array(sorted(times), dtype=np.float64)
    if out.size > 1:
        # drop near-duplicates (an end lying within 1e-6 frames of a grid time): the TAO needs
        # strictly increasing times and such a sliver interval adds nothing but cancellation
        keep = np.concatenate([[True], np.diff(out) > 1e-6])
        out = out[keep]
    return out


@contextmanager
def restored_frame(scene, frame_set):
    """Run the body, then put scene's frame and subframe back with frame_set, also on error and cancel.
    frame_set(frame:int, subframe:float) is RenderEngine.frame_set during a render, Scene.frame_set
    otherwise."""
    frame0, sub0 = int(scene.frame_current), float(scene.frame_subframe)
    state = {"moved": False}
    try:
        yield state
    finally:
        if state["moved"] or scene.frame_current != frame0 or scene.frame_subframe != sub0:
            frame_set(frame0, sub0)
            state["calls"] = state.get("calls", 0) + 1


class SampleCache:
    """Evaluated per-object samples keyed by (scene, object, time), kept for one render job.

    The engine clears it when a render job starts and ends (render_init / render_complete /
    render_cancel handlers), so edits between renders are always seen; within one animation job the
    scene does not change, so an (object, time) sample read for frame f is valid for frame f+1.
    """

    def __init__(self):
        self.data = {}
        self.frame_sets = 0       # depsgraph evaluations (frame_set calls) made through this cache
        self.hits = 0
        self.misses = 0

    def clear(self):
        self.data.clear()

    def get(self, scene_name, obj_name, t):
        v = self.data.get((scene_name, obj_name, time_key(t)))
        if v is None:
            self.misses += 1
        else:
            self.hits += 1
        return v

    def put(self, scene_name, obj_name, t, sample):
        self.data[(scene_name, obj_name, time_key(t))] = sample

    def has(self, scene_name, obj_name, t):
        return (scene_name, obj_name, time_key(t)) in self.data

    def drop_objects(self, scene_name, keys) -> int:
        """Drop every sample of the objects (cache keys: object names, camera_key) in `keys`; the
        number dropped."""
        keys = set(keys)
        gone = [k for k in self.data if k[0] == scene_name and k[1] in keys]
        for k in gone:
            del self.data[k]
        return len(gone)

    def evict_before(self, scene_name, t_min):
        """Drop samples older than t_min (an animation renders forward; memory stays bounded by the
        widest window)."""
        k = time_key(t_min)
        for key in [key for key in self.data if key[0] == scene_name and key[2] < k]:
            del self.data[key]


# The cache shared by the render jobs of this Blender session (see SampleCache).
JOB_CACHE = SampleCache()
