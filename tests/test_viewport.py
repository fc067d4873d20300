"""The viewport (Rendered shading): the frame producer's job logic without a GPU, the view camera,
and the Blender side's reading (engine/view_render.py) on a headless scene.

What cannot be tested headless: the gpu module (GPUTexture, Buffer, the IMAGE shader, even
gpu.types.Buffer) raises "GPU functions for drawing are not available in background mode" in the bpy
module, and bpy.app.timers never fire without Blender's event loop.  So the draw call itself
(engine/view_render._draw) is not run here; what it draws is tested (viewport.texture_pixels), and
the timer callback (ViewState._read) is called directly.
"""
from __future__ import annotations

import dataclasses
import threading
import time
import types

import numpy as np
import pytest

import bpy
from blender_util import (addon, add_camera, add_effect, add_square, emission_material, empty_scene,  # noqa: F401
                          key_location, render_to_exr)

from motion_effects.engine import depsgraph as dg
from motion_effects.engine.camera import read_camera
from motion_effects.engine import view_render, viewport
from motion_effects.effects.scene import RenderSettings, SceneSnapshot
from motion_effects.tao.camera import Camera, look_at, perspective_frame


def _snapshot(w=37, h=23, samples=4):
    cam = Camera(look_at((0, -5, 0), (0, 0, 0)), w, h, perspective_frame(w, h), samples=samples)
    return SceneSnapshot(camera=cam, objects=[], settings=RenderSettings(frame=1.0))


def _fake_render(snapshot, should_cancel):
    """An image that says which camera rendered it: the pixel-centre directions' u, v."""
    c = snapshot.camera
    d = c.sample_directions().reshape(c.height, c.width, c.samples, 3).mean(axis=2)
    return np.concatenate([d[..., :2], np.full((c.height, c.width, 1), c.samples),
                           np.ones((c.height, c.width, 1))], axis=2).astype(np.float32)


# -- the producer, pure ----------------------------------------------------------------------------

def test_coarse_to_fine_ends_in_the_full_render():
    snap = _snapshot()
    seen = []
    p = viewport.FrameProducer(lambda reason: snap, _fake_render, on_image=seen.append)
    try:
        gen = p.request("update")
        assert p.wait(30)
        assert [(im.scale, im.samples) for im in seen] == [(16, 1), (1, 1), (1, 4)]
        assert [(im.pixels.shape[1], im.pixels.shape[0]) for im in seen] == [(3, 2), (37, 23), (37, 23)]
        assert all(im.generation == gen and im.reason == "update" for im in seen)
        assert [im.final for im in seen] == [False] * 2 + [True]
        assert np.array_equal(p.latest().pixels, _fake_render(snap, None))
        # the steps use one pixel sample, the last the snapshot's own
        assert [float(im.pixels[0, 0, 2]) for im in seen] == [1.0, 1.0, 4.0]
        assert not p.pending and p.error is None
    finally:
        p.close()


def test_preview_steps_lower_the_shadow_samples_and_the_last_step_is_the_snapshot():
    snap = _snapshot()
    snap = dataclasses.replace(snap, settings=dataclasses.replace(snap.settings, shadow_samples=9))
    seen = []
    p = viewport.FrameProducer(lambda reason: snap, lambda sn, _: seen.append(sn) or _fake_render(sn, None))
    try:
        p.request("update")
        assert p.wait(30)
    finally:
        p.close()
    assert [(sn.settings.shadows, sn.settings.shadow_samples) for sn in seen] == \
        [(False, 1)] + [(True, viewport.PREVIEW_SHADOW_SAMPLES)] + [(True, 9)]
    assert seen[-1] is snap and snap.settings.shadow_samples == 9        # the snapshot itself unchanged
    assert all(sn.objects is snap.objects for sn in seen)
    # settings without those fields (a test double): only the camera changes
    plain = types.SimpleNamespace()
    cam = viewport.scaled_camera(snap.camera, 4)
    other = viewport.coarse_snapshot(dataclasses.replace(snap, settings=plain), cam, first=True)
    assert other.settings is plain and other.camera is cam


def _shadowed_scene():
    """A plane under a moving occluder (TAO samples at 0 and 1, the frame at 0.5), lit by a soft sun
    and a point light with a radius (soft shadows, 16 rays each)."""
    from motion_effects.effects.scene import Light, Material, ObjectSnapshot
    from motion_effects.tao.motion import MotionData

    def grid(name, x0, x1, z, n, dx=(0.0, 0.0)):
        xs = np.linspace(x0, x1, n + 1)
        X, Y = np.meshgrid(xs, np.linspace(-2, 2, n + 1), indexing="ij")
        pts = np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], axis=1)
        faces = [(i * (n + 1) + j, (i + 1) * (n + 1) + j, (i + 1) * (n + 1) + j + 1) for i in range(n)
                 for j in range(n)] + [(i * (n + 1) + j, (i + 1) * (n + 1) + j + 1, i * (n + 1) + j + 1)
                                       for i in range(n) for j in range(n)]
        pos = np.repeat(pts[None], 2, axis=0)
        pos[:, :, 0] += np.asarray(dx)[:, None]
        return MotionData(name, np.array(faces, np.int32), np.array([0.0, 1.0]), pos,
                          normals=np.tile(np.array([0.0, 0.0, 1.0]), (2, pts.shape[0], 1)))

    grey = Material(shader="DIFFUSE", base_color=(0.5, 0.5, 0.5))
    plane = ObjectSnapshot("plane", grid("plane", -2, 2, 0.0, 6), material=grey)
    occ = ObjectSnapshot("occluder", grid("occluder", -3, 0, 1.0, 2, dx=(0.0, 0.5)), material=grey)
    m = np.eye(4)
    m[2, 3] = 0.5
    cam = Camera(m, 24, 20, (-1.2, -1.0, 1.2, 1.0), projection="ORTHO", clip_start=0.1, samples=2)
    lights = [Light("SUN", direction=(0.2, 0.0, -1.0), energy=3.0, angle=0.2),
              Light("POINT", position=(0.5, 0.3, 3.0), energy=60.0, radius=0.3)]
    return SceneSnapshot(camera=cam, objects=[plane, occ], lights=lights,
                         settings=RenderSettings(frame=0.5, world_color=(0.0, 0.0, 0.0), shadow_samples=16))


def test_steps_sharing_textures_and_occluders_give_the_fresh_render_bit_for_bit():
    from motion_effects.effects import builtin  # noqa: F401  (registers the built-in effects)
    from motion_effects.effects.render import render

    snap = _shadowed_scene()
    fresh_stats, coarse_stats, reused_stats = {}, {}, {}
    fresh = render(snap, dtype=np.float64, stats=fresh_stats)
    reuse = {}
    coarse = viewport.coarse_snapshot(snap, viewport.scaled_camera(snap.camera, 4, samples=1))
    render(coarse, dtype=np.float64, stats=coarse_stats, reuse=reuse)
    reused = render(snap, dtype=np.float64, stats=reused_stats, reuse=reuse)
    assert set(reused) == set(fresh)
    for name in fresh:
        assert np.array_equal(reused[name], fresh[name]), name
    assert fresh_stats["n_shadow_scenes"] == coarse_stats["n_shadow_scenes"] == 1      # the frame's
    assert reused_stats["n_shadow_scenes"] == 0                        # the preview's occluders, again
    assert reused_stats["n_shadow_rays"] == fresh_stats["n_shadow_rays"] > coarse_stats["n_shadow_rays"] > 0
    assert reuse["shadows"][2].samples == 16
    # another objects list (a new read) or another camera position: new occluders
    new_list, new_origin = {}, {}
    render(dataclasses.replace(snap, objects=list(snap.objects)), stats=new_list, reuse=reuse)
    assert new_list["n_shadow_scenes"] == 1
    moved = snap.camera.matrix_world.copy()
    moved[0, 3] = 0.25
    render(dataclasses.replace(snap, camera=dataclasses.replace(snap.camera, matrix_world=moved)),
           stats=new_origin, reuse=reuse)
    assert new_origin["n_shadow_scenes"] == 1


def test_scaled_camera_pixels_cover_the_full_pixels_exactly():
    cam = _snapshot(37, 23).camera
    c8 = viewport.scaled_camera(cam, 8, samples=1)
    assert (c8.width, c8.height) == (5, 3)
    # coarse pixel (i, j) has its centre at full-resolution pixel coordinate ((i + 0.5) 8, (j + 0.5) 8)
    u0, v0, u1, v1 = cam.frame
    ij = np.array([(i, j) for j in range(3) for i in range(5)], dtype=np.float64)
    want_u = u0 + (ij[:, 0] + 0.5) * 8 / 37 * (u1 - u0)
    want_v = v0 + (ij[:, 1] + 0.5) * 8 / 23 * (v1 - v0)
    d = c8.sample_directions()
    assert np.allclose(d[:, 0], want_u, rtol=0, atol=1e-14)
    assert np.allclose(d[:, 1], want_v, rtol=0, atol=1e-14)
    assert viewport.scaled_camera(cam, 1) is cam


def test_texture_pixels_size_and_order():
    px = np.arange(3 * 5 * 4, dtype=np.float32).reshape(3, 5, 4)
    im = viewport.Image(px, 8, 1, "update", 0.0, 37, 23)
    flat, tw, th, dw, dh = viewport.texture_pixels(im)
    assert (tw, th, dw, dh) == (5, 3, 40, 24)
    assert flat.dtype == np.float32 and np.array_equal(flat, px.ravel())   # row 0 = bottom, as GPU textures
    with pytest.raises(ValueError, match=r"\(H, W, 4\)"):
        viewport.texture_pixels(viewport.Image(px[..., :3], 1, 1, "", 0.0, 5, 3))


def test_the_default_plan_is_two_scales_then_the_scene_samples():
    """1/16 (the first image), full resolution at one pixel sample, then the snapshot's own samples
    (F12's image); a scene of one pixel sample ends with the full 1-sample step; a large region has
    a 1/4 step between."""
    p = viewport.FrameProducer(lambda reason: _snapshot(), _fake_render)
    try:
        assert viewport.SCALES == (16, 1)
        assert p.plan(4) == [(16, 1), (1, 1), (1, 4)]
        assert p.plan(1) == [(16, 1), (1, 1)]
        assert p.plan(4, 960 * 540) == [(16, 1), (1, 1), (1, 4)]
        # a large region (a maximised view on a 1080p screen) has a 1/4 step between
        assert p.plan(4, 1920 * 1080) == [(16, 1), (4, 1), (1, 1), (1, 4)]
        assert p.plan(1, viewport.LARGE_REGION_PIXELS) == [(16, 1), (4, 1), (1, 1)]
        assert p.plan(1, viewport.LARGE_REGION_PIXELS - 1) == [(16, 1), (1, 1)]
    finally:
        p.close()
    # scales given: for every region
    p = viewport.FrameProducer(lambda reason: _snapshot(), _fake_render, scales=(8, 1))
    try:
        assert p.plan(1, 10 ** 7) == p.plan(1) == [(8, 1), (1, 1)]
        with pytest.raises(ValueError, match="end with 1"):
            viewport.FrameProducer(lambda reason: _snapshot(), _fake_render, scales=(4, 2))
    finally:
        p.close()


def test_every_step_of_a_request_gets_its_own_texture_key():
    """The full-resolution 1-sample step and the last step (the scene's samples) have one request and
    one scale: the drawn texture must still be filled again with the last one."""
    snap = _snapshot()
    seen = []
    p = viewport.FrameProducer(lambda reason: snap, _fake_render, on_image=seen.append)
    try:
        p.request("update")
        assert p.wait(30)
    finally:
        p.close()
    keys = [viewport.texture_key(im) for im in seen]
    assert [(im.scale, im.samples) for im in seen][-2:] == [(1, 1), (1, 4)]
    assert len(set(keys)) == len(keys) == 3


def test_a_new_request_cancels_the_stale_job():
    snaps = {"a": _snapshot(samples=1), "b": dataclasses.replace(_snapshot(samples=1), objects=[None])}
    started, polled = threading.Event(), []
    which = {"now": "a"}

    def render(snapshot, should_cancel):
        if snapshot.objects == [] and snapshot.camera.width == 3:     # job 'a', first step: hold it
            started.set()
            while not should_cancel():
                threading.Event().wait(0.01)
            polled.append(True)
            raise RuntimeError("cancelled by the test's renderer")
        return _fake_render(snapshot, should_cancel) + (10.0 if snapshot.objects else 0.0)

    p = viewport.FrameProducer(lambda reason: snaps[which["now"]], render)
    try:
        p.request("update")
        assert started.wait(10)
        which["now"] = "b"
        gen_b = p.request("frame")
        assert p.wait(30)
        assert polled == [True]
        assert p.error is None                       # the stale job's exception is a cancel, not an error
        assert p.latest().generation == gen_b and p.latest().scale == 1
        assert np.array_equal(p.latest().pixels, _fake_render(snaps["b"], None) + 10.0)
        states = [(g, s, what) for g, s, what, _ in p.log]
        assert (gen_b - 1, 16, "cancelled") in states and not any(g == gen_b - 1 and w == "done" for g, _, w in states)
        assert [s for g, s, w in states if g == gen_b and w == "done"] == [16, 1]   # (1 sample: no 3rd)
    finally:
        p.close()


def _banded_render(bands=3):
    """_fake_render that hands on_rows its rows in `bands` bands, top band first, before returning."""
    def render(snapshot, should_cancel, on_rows=None):
        img = _fake_render(snapshot, should_cancel)
        if on_rows is not None:
            edges = np.linspace(0, img.shape[0], bands + 1).astype(int)
            for r0, r1 in list(zip(edges[:-1], edges[1:]))[::-1]:
                on_rows(int(r0), int(r1), img[r0:r1])
        return img
    return render


def test_full_resolution_bands_are_shown_over_the_step_before_as_they_finish():
    snap = _snapshot()
    seen = []
    # (a band's Image shares the step's canvas, which later bands fill: what it showed is copied here,
    # as the drawing fills its texture when it draws)
    p = viewport.FrameProducer(lambda reason: snap, _banded_render(3), rows=True,
                               on_image=lambda im: seen.append(dataclasses.replace(im, pixels=im.pixels.copy())))
    try:
        p.request("update")
        assert p.wait(30)
    finally:
        p.close()
    # the 1/16 step; the full 1-spp step's three bands, then its image; the same for 4 spp
    assert [(im.scale, im.samples, im.part) for im in seen] == \
        [(16, 1, 0)] + [(1, 1, k) for k in (1, 2, 3, 0)] + [(1, 4, k) for k in (1, 2, 3, 0)]
    assert [round(im.done, 3) for im in seen] == [1.0, 0.348, 0.696, 1.0, 1.0, 0.348, 0.696, 1.0, 1.0]
    assert [im.final for im in seen] == [False] * 5 + [True] * 4
    coarse, one, four = (_fake_render(viewport.coarse_snapshot(snap, viewport.scaled_camera(snap.camera, 16, 1)), None),
                         _fake_render(dataclasses.replace(snap, camera=viewport.scaled_camera(snap.camera, 1, 1)), None),
                         _fake_render(snap, None))
    big = np.repeat(np.repeat(coarse, 16, axis=0), 16, axis=1)[:23, :37]
    first = seen[1].pixels                      # rows 15..22 rendered, the rest the 1/16 image enlarged
    assert np.array_equal(first[15:], one[15:]) and np.array_equal(first[:15], big[:15])
    assert np.array_equal(seen[3].pixels, one) and np.array_equal(seen[4].pixels, one)
    second = seen[5].pixels                     # over the 1-spp full image
    assert np.array_equal(second[15:], four[15:]) and np.array_equal(second[:15], one[:15])
    assert np.array_equal(seen[-1].pixels, four)
    keys = [viewport.texture_key(im) for im in seen]
    assert len(set(keys)) == len(keys)          # every band fills the texture again


def test_the_rows_of_a_stale_request_are_not_shown():
    snaps = {"a": _snapshot(samples=1), "b": dataclasses.replace(_snapshot(samples=1), objects=[None])}
    which = {"now": "a"}
    p = None

    def render(snapshot, should_cancel, on_rows=None):
        img = _fake_render(snapshot, should_cancel)
        if on_rows is not None and snapshot.objects == []:       # job 'a', full step: superseded mid-way
            on_rows(0, 10, img[:10])
            which["now"] = "b"
            p.request("frame")
            on_rows(10, 23, img[10:])
            raise RuntimeError("cancelled")
        return img

    p = viewport.FrameProducer(lambda reason: snaps[which["now"]], render, rows=True)
    try:
        p.request("update")
        assert p.wait(30)
        shown = [(g, s, w) for g, s, w, _ in p.log]
        assert shown == [(1, 16, "done"), (1, 1, "cancelled"), (2, 16, "done"), (2, 1, "done")]
        assert p.latest().generation == 2 and p.latest().done == 1.0
    finally:
        p.close()


def test_requests_faster_than_a_first_step_still_show_images():
    """Scrubbing or playback: a request every 20 ms and a first step of 150 ms.  Cancelling each step
    for the next would show nothing until the requests stop; once the newest has waited
    STARVE_SECONDS, a job's first step runs to its end."""
    frame = {"n": 0}

    def snapshot(reason):
        frame["n"] += 1
        return dataclasses.replace(_snapshot(samples=1), settings=RenderSettings(frame=float(frame["n"])))

    keeping = []

    def render(snap, should_cancel):
        if snap.camera.width == 3:              # the first step
            keeping.append(p.keeping)
            end = time.perf_counter() + 0.15
            while time.perf_counter() < end:
                if should_cancel():
                    raise RuntimeError("cancelled")
                time.sleep(0.005)
        return _fake_render(snap, should_cancel)

    seen = []
    p = viewport.FrameProducer(snapshot, render, on_image=seen.append)
    try:
        t_end = time.perf_counter() + 2.0
        while time.perf_counter() < t_end:
            p.request("frame")
            time.sleep(0.02)
        during = list(seen)
        assert p.wait(30)
        # about one image per first step after the first STARVE_SECONDS (1.5 s / 0.15 s): at least 3
        assert len(during) >= 3
        kept = [g for g, s, w, _ in p.log if w == "kept"]
        assert len(kept) >= 3 and all(g < p.generation for g in kept)
        # the last request is rendered to its end
        assert p.latest().generation == p.generation and p.latest().final
        # (keeping says so while a kept step renders: the first steps before STARVE_SECONDS are not)
        assert keeping[0] is False and sum(keeping) >= 3 and not p.keeping
    finally:
        p.close()


def test_a_read_waits_while_a_kept_first_step_runs(empty_scene):
    """The Blender side: during playback a kept first step ends whatever is requested, so the read
    timer leaves the scene unread (no frame_set on the main thread) until it has ended."""
    _square_scene(empty_scene)
    engine, ctx = _fake_view(empty_scene)
    state = _update(engine, ctx, empty_scene)
    real = state.producer
    calls = []
    stub = types.SimpleNamespace(keeping=True, pending=False, request=calls.append)
    try:
        state.producer = stub
        empty_scene.frame_set(8)
        view_render.view_update(engine, ctx, bpy.context.evaluated_depsgraph_get())
        assert state.dirty == "frame"
        assert state._read() == view_render.POLL_SECONDS          # the timer comes again
        assert calls == [] and state.dirty == "frame" and state.scheduled
        stub.keeping = False
        assert state._read() is None and calls == ["frame"] and state.dirty is None
    finally:
        state.producer = real
        state.close()


def test_a_single_change_cancels_a_first_step_at_once():
    """A frame change that comes while the first step of the last one runs (within STARVE_SECONDS)
    cancels it: that first step is not kept."""
    started = threading.Event()
    frame = {"n": 0}

    def snapshot(reason):
        frame["n"] += 1
        return dataclasses.replace(_snapshot(samples=1), settings=RenderSettings(frame=float(frame["n"])))

    def render(snap, should_cancel):
        if snap.settings.frame == 1.0:
            started.set()
            while not should_cancel():
                time.sleep(0.005)
            raise RuntimeError("cancelled")
        return _fake_render(snap, should_cancel)

    p = viewport.FrameProducer(snapshot, render)
    try:
        p.request("frame")
        assert started.wait(10)
        p.request("frame")
        assert p.wait(30)
        assert [(g, w) for g, _, w, _ in p.log] == [(1, "cancelled"), (2, "done"), (2, "done")]
    finally:
        p.close()


def test_an_unchanged_snapshot_leaves_the_running_job_alone():
    started, release = threading.Event(), threading.Event()

    def render(snapshot, should_cancel):
        if snapshot.camera.width == 37 and snapshot.camera.samples == 1 and not release.is_set():  # full, 1 spp
            started.set()
            while not release.is_set():
                if should_cancel():
                    raise RuntimeError("cancelled")
                threading.Event().wait(0.01)
        return _fake_render(snapshot, should_cancel)

    p = viewport.FrameProducer(lambda reason: _snapshot(), render)     # a new, equal snapshot each time
    try:
        gen = p.request("update")
        assert started.wait(10)
        assert p.request("update") == gen and p.skipped == 1             # e.g. a selection change
        release.set()
        assert p.wait(30) and p.latest().generation == gen and p.latest().final
        assert not any(w == "cancelled" for _, _, w, _ in p.log)
    finally:
        p.close()


def test_same_snapshot_compares_values():
    a, b = _snapshot(), _snapshot()
    assert a is not b and viewport.same_snapshot(a, b)
    c = _snapshot()
    c.camera.matrix_world[0, 3] += 1e-12
    assert not viewport.same_snapshot(a, c)
    assert not viewport.same_snapshot(a, dataclasses.replace(b, settings=RenderSettings(frame=2.0)))
    nan = np.array([np.nan, 1.0])
    assert viewport.same_snapshot({"x": nan}, {"x": nan.copy()})


def test_a_final_render_stops_the_viewport_which_resumes_after_it():
    started, calls, during = threading.Event(), [], []

    def render(snapshot, should_cancel):
        calls.append(snapshot.camera.width)
        if len(calls) == 1:                           # the first step runs until F12 stops it
            started.set()
            while not should_cancel():
                threading.Event().wait(0.01)
            raise RuntimeError("stopped")
        return _fake_render(snapshot, should_cancel)

    p = viewport.FrameProducer(lambda reason: _snapshot(), render)
    try:
        p.request("update")
        assert started.wait(10)
        with viewport.exclusive():                    # F12 (engine/final.py) takes the renderer
            assert viewport.final_waiting()
            threading.Event().wait(0.2)
            during.append(len(calls))                 # nothing of the viewport runs meanwhile
        assert during == [1]
        assert p.wait(10) and p.error is None
        assert calls == [3, 3, 37, 37]                # the stopped 1/16 step again, then the rest
        assert [w for _, _, w, _ in p.log] == ["paused"] + ["done"] * 3
        assert p.latest().scale == 1
    finally:
        p.close()


def test_a_snapshot_error_is_shown_not_raised():
    def bad(reason):
        raise dg.SceneReadError("scene 'X' has no active camera; set Scene > Camera")

    p = viewport.FrameProducer(bad, _fake_render)
    try:
        p.request("update")
        assert p.wait(5) and "no active camera" in p.error and p.latest() is None
    finally:
        p.close()


# -- the view camera --------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["PERSP", "ORTHO"])
def test_view_camera_from_the_camera_matrices_is_the_scene_camera(empty_scene, kind):
    cam = add_camera(empty_scene, location=(1, 2, 3), rotation=(0.3, 0.1, 0.2),
                     ortho_scale=5.0 if kind == "ORTHO" else None, lens=35.0)
    cam.data.shift_x = 0.1
    if kind == "ORTHO":
        cam.data.clip_start = 0.5
    add_square(empty_scene)
    w, h = 32, 24
    dgraph = bpy.context.evaluated_depsgraph_get()
    ref = read_camera(cam.evaluated_get(dgraph), empty_scene, 1, 0)
    proj = cam.calc_matrix_camera(dgraph, x=w, y=h)
    vc = viewport.view_camera(cam.matrix_world.inverted(), proj, w, h)
    assert vc.projection == kind and (vc.width, vc.height) == (w, h)
    assert np.allclose(vc.frame, ref.frame, rtol=0, atol=2e-6)            # float32 matrices
    assert np.allclose(vc.matrix_world, ref.matrix_world, rtol=0, atol=1e-6)
    assert vc.clip_start == pytest.approx(ref.clip_start, rel=1e-4)
    assert vc.clip_end == pytest.approx(ref.clip_end, rel=1e-4)


def test_view_camera_orthographic_near_plane_behind_the_eye():
    # Blender's orthographic views clip from -clip_end / 2: the eye moves back onto that plane
    n, f = -50.0, 50.0
    p = np.eye(4)
    p[0, 0], p[1, 1] = 2.0 / 8.0, 2.0 / 6.0
    p[2, 2], p[2, 3] = -2.0 / (f - n), -(f + n) / (f - n)
    c = viewport.view_camera(np.eye(4), p, 32, 24)
    assert c.projection == "ORTHO" and c.frame == (-4.0, -3.0, 4.0, 3.0)
    assert (c.clip_start, c.clip_end) == (0.0, 100.0)
    assert np.allclose(c.origin, (0.0, 0.0, 50.0))


# -- the Blender side: reading on the main thread, rendering on the worker ----------------------------

def _square_scene(scene):
    add_camera(scene, location=(0.0, 0.0, 10.0), ortho_scale=8.0)
    sq = add_square(scene)
    sq.data.materials.append(emission_material("White"))
    key_location(sq, [(1, (-2.0, 0.0, 0.0)), (11, (2.0, 0.0, 0.0))])
    add_effect(sq, "MOTION_BLUR", past=4.0)
    scene.motion_effects.emission_only = True
    scene.render.film_transparent = True
    scene.frame_set(6)
    return sq


def _fake_view(scene, w=32, h=24):
    """The engine, context and region the viewport callbacks read, as a camera view of the scene's
    camera (its matrices, as Blender's camera view gives them)."""
    dgraph = bpy.context.evaluated_depsgraph_get()
    cam = scene.camera
    rv3d = types.SimpleNamespace(view_matrix=cam.matrix_world.inverted(),
                                 window_matrix=cam.calc_matrix_camera(dgraph, x=w, y=h))
    ctx = types.SimpleNamespace(region=types.SimpleNamespace(width=w, height=h), region_data=rv3d)
    return types.SimpleNamespace(update_stats=lambda *a: None), ctx


def _update(engine, ctx, scene):
    view_render.view_update(engine, ctx, bpy.context.evaluated_depsgraph_get())
    state = engine._motion_view
    state._read()                  # the timer callback (timers do not run headless)
    assert state.producer.wait(120)
    assert state.producer.error is None, state.producer.error
    return state


def test_viewport_rerenders_on_edits_and_frame_changes(empty_scene):
    sq = _square_scene(empty_scene)
    engine, ctx = _fake_view(empty_scene)
    state = _update(engine, ctx, empty_scene)
    try:
        first = state.producer.latest()
        assert first.scale == 1 and first.pixels.shape == (24, 32, 4)
        assert view_render.LAST_VIEW_STATS["reason"] == "update"
        assert (empty_scene.frame_current, empty_scene.frame_subframe) == (6, 0.0)     # restored
        assert first.pixels[..., 3].max() > 0.0

        # an update that changes nothing the renderer reads (a selection): no new image
        bpy.context.view_layer.objects.active = sq
        sq.select_set(True)
        view_render.view_update(engine, ctx, bpy.context.evaluated_depsgraph_get())
        state._read()
        assert state.producer.wait(120)
        assert state.producer.skipped == 1 and state.producer.latest() is first

        # a frame change: a new image, the samples of the previous frame reused
        empty_scene.frame_set(8)
        view_render.view_update(engine, ctx, bpy.context.evaluated_depsgraph_get())
        assert state.dirty == "frame" and len(state.source.cache.data) > 0
        state._read()
        assert state.producer.wait(120)
        second = state.producer.latest()
        assert second.generation > first.generation and view_render.LAST_VIEW_STATS["reason"] == "frame"
        assert view_render.LAST_VIEW_STATS["cache_hits"] > 0
        assert not np.array_equal(second.pixels, first.pixels)
        # a new read without an edit between (a frame change) keeps the texture images
        textures = state.source.textures
        assert textures is not None and state.source._reuse[1]["textures"] is textures
        state.source.render(dataclasses.replace(state.source.base, objects=list(state.source.base.objects)),
                            lambda: False)
        assert state.source.textures is textures and state.source._reuse[1]["textures"] is textures

        # an edit (the square's material made dark): the cache is dropped, a new image
        sq.data.materials[0].node_tree.nodes["Emission"].inputs["Strength"].default_value = 0.5
        view_render.view_update(engine, ctx, bpy.context.evaluated_depsgraph_get())
        assert state.dirty == "update" and len(state.source.cache.data) == 0 and state.source.textures is None
        state._read()
        assert state.producer.wait(120)
        third = state.producer.latest()
        assert third.generation > second.generation
        assert np.allclose(third.pixels[..., 0], 0.5 * second.pixels[..., 0], atol=1e-6)
    finally:
        state.close()


def _edit(engine, ctx, change):
    """Make an edit and hand view_update the depsgraph Blender's update gives (its .updates describe
    the edit only inside the update handlers: a handler stands in for Blender's view_update call)."""
    calls = []

    def handler(scene, depsgraph):
        calls.append([(type(u.id.original).__name__, u.is_updated_geometry, u.is_updated_transform)
                      for u in depsgraph.updates])
        view_render.view_update(engine, ctx, depsgraph)

    bpy.app.handlers.depsgraph_update_post.append(handler)
    try:
        change()
        bpy.context.evaluated_depsgraph_get()
    finally:
        bpy.app.handlers.depsgraph_update_post.remove(handler)
    assert calls, "the edit caused no depsgraph update"
    return calls


def _fresh_image(state, empty_scene):
    """The full image a new viewport (empty sample cache) renders for the same view."""
    src = view_render.ViewportSource(empty_scene.name, bpy.context.view_layer.name, state.camera)
    return src.render(src.snapshot("update"), lambda: False)


def test_an_edit_drops_only_the_samples_it_changed(empty_scene):
    sq = _square_scene(empty_scene)
    other = add_square(empty_scene, "Still", size=0.5, z=-0.5)     # a static object with no effects
    other.location = (0.0, 2.0, 0.0)
    other.data.materials.append(emission_material("Grey", strength=0.25))
    engine, ctx = _fake_view(empty_scene)
    state = _update(engine, ctx, empty_scene)
    try:
        first = state.producer.latest()
        cached = set(state.source.cache.data)
        assert {k[1] for k in cached} >= {"Square", "Still"}
        textures = state.source.textures

        # a material edit: no sample changed, none is read again; the image is the new material's
        calls = _edit(engine, ctx, lambda: setattr(
            sq.data.materials[0].node_tree.nodes["Emission"].inputs["Strength"], "default_value", 0.5))
        assert any(kind == "Material" for c in calls for kind, *_ in c)
        assert state.dirty == "update" and set(state.source.cache.data) == cached
        assert state.source.textures is textures
        state._read()
        assert state.producer.wait(120) and state.producer.error is None
        assert view_render.LAST_VIEW_STATS["frame_sets"] == 0          # every sample from the cache
        second = state.producer.latest()
        assert second.generation > first.generation
        assert np.array_equal(second.pixels, _fresh_image(state, empty_scene))
        assert not np.array_equal(second.pixels, first.pixels)

        # the animated square scaled (not keyed): its samples at every time go, the other square's
        # stay; the image is the scaled square's motion
        _edit(engine, ctx, lambda: setattr(sq, "scale", (1.5, 1.0, 1.0)))
        kept = set(state.source.cache.data)
        assert not any(k[1] == "Square" for k in kept) and any(k[1] == "Still" for k in kept)
        assert kept == {k for k in cached if k[1] != "Square"}
        state._read()
        assert state.producer.wait(120) and state.producer.error is None
        third = state.producer.latest()
        assert np.array_equal(third.pixels, _fresh_image(state, empty_scene))
        assert not np.array_equal(third.pixels, second.pixels)

        # a mesh edit (its vertices): every sample goes, the image is the new mesh's
        def move_vertex():
            sq.data.vertices[0].co.x -= 0.5
            sq.data.update()
        _edit(engine, ctx, move_vertex)
        assert len(state.source.cache.data) == 0 and state.source.textures is None
        state._read()
        assert state.producer.wait(120) and state.producer.error is None
        fourth = state.producer.latest()
        assert np.array_equal(fourth.pixels, _fresh_image(state, empty_scene))
        assert not np.array_equal(fourth.pixels, third.pixels)
    finally:
        state.close()


def test_edit_scope_of_updates():
    upd = lambda idb, geometry=False, transform=False, shading=False: types.SimpleNamespace(  # noqa: E731
        id=idb, is_updated_geometry=geometry, is_updated_transform=transform, is_updated_shading=shading)
    mat, img = bpy.data.materials.new("M"), bpy.data.images.new("I", 2, 2)
    mesh = bpy.data.meshes.new("Me")
    ob = bpy.data.objects.new("Ob", mesh)
    light = bpy.data.lights.new("L", "POINT")
    try:
        assert view_render.edit_scope([]) is None and view_render.edit_scope(None) is None
        assert view_render.edit_scope([upd(mat, shading=True), upd(mesh, shading=True),
                                       upd(ob, shading=True)]) == ([], False)
        assert view_render.edit_scope([upd(ob, transform=True), upd(light)]) == ([ob], False)
        assert view_render.edit_scope([upd(img)]) == ([], True)
        assert view_render.edit_scope([upd(bpy.context.scene)]) == ([], False)      # a selection
        assert view_render.edit_scope([upd(mesh, geometry=True)]) is None
        assert view_render.edit_scope([upd(bpy.data.actions.new("A"))]) is None
        assert view_render.edit_scope([upd(bpy.context.scene, transform=True)]) is None
    finally:
        bpy.data.objects.remove(ob)
        for coll, idb in ((bpy.data.materials, mat), (bpy.data.images, img), (bpy.data.meshes, mesh),
                          (bpy.data.lights, light)):
            coll.remove(idb)


def test_viewport_full_step_is_the_f12_image(empty_scene, tmp_path):
    _square_scene(empty_scene)
    f12 = render_to_exr(empty_scene, tmp_path / "f12.exr")["Combined"]
    engine, ctx = _fake_view(empty_scene)
    # the same camera as F12: the scene camera read as F12 reads it
    view_render.view_update(engine, ctx, bpy.context.evaluated_depsgraph_get())
    state = engine._motion_view
    dgraph = bpy.context.evaluated_depsgraph_get()
    st = empty_scene.motion_effects
    state.source.camera_fn = lambda: read_camera(empty_scene.camera.evaluated_get(dgraph), empty_scene,
                                                    st.pixel_samples, st.seed)
    seen = []
    state.producer.on_image = seen.append
    state._read()
    try:
        assert state.producer.wait(120) and state.producer.error is None
        assert [s for _, s, w, _ in state.producer.log if w == "done"] == [16, 1]
        assert np.array_equal(state.producer.latest().pixels, f12)       # 32-bit EXR: bit-identical
        # the full step's band of rows was shown before its image (one band at this size)
        assert [(im.scale, im.part, im.done) for im in seen] == [(16, 0, 1.0), (1, 1, 1.0), (1, 0, 1.0)]
        assert np.array_equal(seen[1].pixels, f12)
        # and through the view's own matrices (camera view): the same image up to float32 matrices
        state.source.camera_fn = state.camera
        state.producer.request("view")
        assert state.producer.wait(120)
        assert np.abs(state.producer.latest().pixels - f12).max() < 1e-3
    finally:
        state.close()


def test_f12_preview_is_shown_first_and_leaves_the_final_image_and_passes_unchanged(empty_scene, tmp_path,
                                                                                  monkeypatch):
    from motion_effects.engine import final, passes

    _square_scene(empty_scene)
    empty_scene.render.resolution_x, empty_scene.render.resolution_y = 40, 24
    monkeypatch.setattr(final, "PREVIEW_MIN_PIXEL_SAMPLES", 10 ** 9)
    plain = render_to_exr(empty_scene, tmp_path / "plain.exr")
    assert "preview_seconds" not in final.LAST_STATS
    writes = []
    write = passes.BandWriter.write

    def spy(self, o0, o1, layers):
        writes.append((o0, o1, {k: np.array(v) for k, v in layers.items()}))
        return write(self, o0, o1, layers)

    monkeypatch.setattr(passes.BandWriter, "write", spy)
    monkeypatch.setattr(final, "PREVIEW_MIN_PIXEL_SAMPLES", 0)
    shown = render_to_exr(empty_scene, tmp_path / "preview.exr")
    assert final.LAST_STATS["preview_seconds"] > 0.0 and "error" not in final.LAST_STATS
    assert set(shown) == set(plain)
    for name in plain:
        assert np.array_equal(shown[name], plain[name]), name
    # the first write is the preview: all rows, Combined only, 8 x 8 blocks of one value (40 x 24
    # pixels: 5 x 3 blocks), and something of the square in it; then the bands
    o0, o1, layers = writes[0]
    assert (o0, o1) == (0, 24) and set(layers) == {"Combined"}
    big = layers["Combined"]
    assert big.shape == (24, 40, 4) and big[..., 3].max() > 0.0
    blocks = big.reshape(3, 8, 5, 8, 4)
    assert np.array_equal(blocks, np.broadcast_to(blocks[:, :1, :, :1], blocks.shape))
    assert "Depth" in writes[1][2] and writes[1][0] == 0
    # an animation has no preview
    assert not final.wants_preview(types.SimpleNamespace(is_animation=True), read_camera(
        empty_scene.camera, empty_scene, 4, 0))


def test_viewport_read_keeps_unkeyed_edits(empty_scene):
    sq = _square_scene(empty_scene)
    sq.location.y = 1.25            # not keyed: a frame change would reset it; the viewport must not
    engine, ctx = _fake_view(empty_scene)
    state = _update(engine, ctx, empty_scene)
    try:
        assert sq.location.y == 1.25
        assert sq.location.x == pytest.approx(0.0, abs=1e-6)     # keyed at frame 6
        assert view_render.LAST_VIEW_STATS["frame_sets"] > 1      # the frame did move
    finally:
        state.close()


def test_closing_a_viewport_stops_its_timer_and_thread(empty_scene):
    _square_scene(empty_scene)
    engine, ctx = _fake_view(empty_scene)
    view_render.view_update(engine, ctx, bpy.context.evaluated_depsgraph_get())
    state = engine._motion_view
    assert state.scheduled and bpy.app.timers.is_registered(state._read_cb)
    view_render.free(engine)                         # RenderEngine.__del__
    assert not bpy.app.timers.is_registered(state._read_cb)
    assert not state.producer._thread.is_alive() and state not in view_render._STATES


def test_a_free_view_keeps_camera_relative_motion_on_the_scene_camera(empty_scene):
    _square_scene(empty_scene)
    cam = empty_scene.camera
    cam.location = (0.0, 0.0, 10.0)
    cam.keyframe_insert("location", frame=1)
    cam.location = (1.0, 0.0, 10.0)
    cam.keyframe_insert("location", frame=11)
    empty_scene.frame_set(6)
    other = viewport.view_camera(np.linalg.inv(look_at((3.0, -8.0, 6.0), (0.0, 0.0, 0.0))),
                                 np.array(cam.calc_matrix_camera(bpy.context.evaluated_depsgraph_get(), x=32, y=24)),
                                 32, 24)
    snap, _, _ = dg.read_scene(bpy.context.evaluated_depsgraph_get(),
                               lambda f, sub: empty_scene.frame_set(f, subframe=sub), view_camera=other)
    assert snap.camera is other
    assert snap.camera_motion is not None                  # Motion Blur is relative to the camera
    want = np.array(cam.matrix_world)
    assert np.allclose(snap.camera_motion.reference, want, rtol=0, atol=1e-6)
    assert not np.allclose(snap.camera_motion.reference, other.matrix_world)


def test_a_view_renders_a_scene_without_camera(empty_scene):
    _square_scene(empty_scene)
    engine, ctx = _fake_view(empty_scene)
    empty_scene.camera = None                              # the view's own matrices need none
    state = _update(engine, ctx, empty_scene)
    try:
        assert state.producer.latest().pixels[..., 3].max() > 0.0
    finally:
        state.close()


def test_poll_timer_tags_once_per_image_and_stops_when_idle(empty_scene):
    _square_scene(empty_scene)
    engine, ctx = _fake_view(empty_scene)
    state = _update(engine, ctx, empty_scene)
    try:
        assert state.new_image                         # set by the worker after each step
        assert view_render._poll() == view_render.POLL_SECONDS and not state.new_image
        assert view_render._poll() is None             # nothing new, nothing pending: the timer ends
    finally:
        state.close()


def test_freeing_an_engine_whose_blender_data_is_gone_says_nothing():
    """RenderEngine.__del__ after Blender removed the engine's RNA: reading it raises ReferenceError;
    free() returns quietly (the state, if any, is closed by close_all at unregister)."""
    class Removed:
        def __getattr__(self, name):
            raise ReferenceError("StructRNA of type MotionEffectsRenderEngine has been removed")

    assert view_render.free(Removed()) is None
    closed = []
    state = types.SimpleNamespace(close=lambda: closed.append(True))
    view_render.free(types.SimpleNamespace(_motion_view=state))
    assert closed == [True]


def test_the_viewport_keeps_twice_its_budget_of_freed_memory(empty_scene, monkeypatch):
    # rendering step after step, the viewport's bands reuse freed pages instead of faulting fresh ones
    import motion_effects.effects.render as render_module
    _square_scene(empty_scene)
    empty_scene.motion_effects.memory_budget = 300
    asked = []
    real = render_module.render

    def spy(*a, **k):
        asked.append(k.get("keep_free"))
        return real(*a, **k)
    monkeypatch.setattr(render_module, "render", spy)
    src = view_render.ViewportSource(empty_scene.name, bpy.context.view_layer.name,
                                     lambda: None)
    src.render(src.snapshot("update"), lambda: False)
    assert asked == [2 * (300 << 20)]
