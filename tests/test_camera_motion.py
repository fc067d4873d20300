"""A camera moving during an effect window: each effect's Motion Relative to (issue 19 item 2).

Camera: every sample of the object is placed where the camera saw it at that time (C(f) C(t)^-1 p(t)),
as Cycles' motion blur; the default of Motion Blur.  World: the object's motion in the world seen
from the current camera (camera motion ignored, the paper's trails); the default of the others.
"""
from __future__ import annotations

import numpy as np
import pytest

import bpy
from blender_util import (add_camera, add_effect, add_square, addon, emission_material, empty_scene,  # noqa: F401
                          key_location, render_to_exr, scene_frame_set)

from motion_effects.engine import depsgraph as dg
from motion_effects.engine.sampling import SampleCache

W, H = 64, 48          # 0.125 units per pixel under an orthographic camera of scale 8
PAST = 4.0
FRAME = 6


def read(scene, **kw):
    return dg.read_scene(bpy.context.evaluated_depsgraph_get(), scene_frame_set(scene), **kw)


def _setup(scene):
    scene.render.resolution_x, scene.render.resolution_y = W, H
    scene.motion_effects.pixel_samples = 1         # the analytic oracles are at pixel centres
    scene.motion_effects.filter_type = "BOX"
    scene.motion_effects.emission_only = True
    scene.render.film_transparent = True


def _square(scene, name="Square"):
    sq = add_square(scene, name=name)
    sq.data.materials.append(emission_material(f"White{name}"))
    return sq


def panning_camera_scene(scene, moving_camera=True, relative_to=None, effect="MOTION_BLUR", **params):
    """A unit emissive square, world-static at the origin, under an orthographic camera trucking
    along x from +2 (frame 1) to -2 (frame 11): relative to the camera the square slides from x = -2
    to +2, as the sliding square of test_blender_engine does in the world.  With moving_camera=False
    the camera stands still where it is at frame 6 (x = 0)."""
    _setup(scene)
    cam = add_camera(scene, location=(0.0, 0.0, 10.0), ortho_scale=8.0)
    if moving_camera:
        key_location(cam, [(1, (2.0, 0.0, 10.0)), (11, (-2.0, 0.0, 10.0))])
    sq = _square(scene)
    e = add_effect(sq, effect, past=PAST, **params)
    if relative_to is not None:
        e.relative_to = relative_to
    scene.frame_set(FRAME)
    return cam, sq, e


def sliding_square_scene(scene, relative_to=None):
    """The same relative motion made by the object: a still camera at x = 0, the square keyed from
    x = -2 (frame 1) to +2 (frame 11)."""
    _setup(scene)
    add_camera(scene, location=(0.0, 0.0, 10.0), ortho_scale=8.0)
    sq = _square(scene)
    key_location(sq, [(1, (-2.0, 0.0, 0.0)), (11, (2.0, 0.0, 0.0))])
    e = add_effect(sq, "MOTION_BLUR", past=PAST)
    if relative_to is not None:
        e.relative_to = relative_to
    scene.frame_set(FRAME)
    return sq


def analytic_box_blur():
    """(H, W) coverage at the pixel centres of the unit square whose centre slides c(t) = -2 + 0.4 (t - 1)
    (camera coordinates), averaged over the window [6 - 4, 6]."""
    xs = -4.0 + (np.arange(W) + 0.5) * 0.125
    ys = -3.0 + (np.arange(H) + 0.5) * 0.125
    t0, t1 = FRAME - PAST, float(FRAME)
    lo = np.maximum(t0, 1.0 + (xs - 0.5 + 2.0) / 0.4)
    hi = np.minimum(t1, 1.0 + (xs + 0.5 + 2.0) / 0.4)
    frac = np.clip(hi - lo, 0.0, None) / (t1 - t0)
    return (np.abs(ys) < 0.5)[:, None] * frac[None, :]


def _render(scene, tmp_path, name):
    return render_to_exr(scene, tmp_path / f"{name}.exr")


def test_world_static_object_blurred_by_panning_camera(empty_scene, tmp_path):
    """Motion Blur's default (Camera): the still square seen by the trucking camera is blurred exactly
    as the square moving by the same amount under a still camera (and as the analytic smear)."""
    _, _, e = panning_camera_scene(empty_scene)
    assert e.relative_to == "AUTO"
    snap, _, _ = read(empty_scene)
    assert snap.camera_motion is not None and snap.camera_motion.times.size > 2
    pan = _render(empty_scene, tmp_path, "pan")
    assert (empty_scene.frame_current, empty_scene.frame_subframe) == (FRAME, 0.0)
    cov = analytic_box_blur()
    assert np.abs(pan["MotionBlur"][:, :, 3] - cov).max() < 1e-6
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "MOTION_EFFECTS"
    sliding_square_scene(scene)
    slide = _render(scene, tmp_path, "slide")
    for name in ("Combined", "MotionBlur"):
        assert np.abs(pan[name] - slide[name]).max() < 1e-6, name


def _sharp(scene, tmp_path, name):
    """The image of the square still in the middle of a still camera (no motion at all)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "MOTION_EFFECTS"
    panning_camera_scene(scene, moving_camera=False)
    return _render(scene, tmp_path, name)


def test_object_carried_by_the_camera_is_sharp(empty_scene, tmp_path):
    """A square parented to the trucking camera, in the middle of its view: sharp with Camera
    (Motion Blur's default), smeared over its world path with World."""
    cam, sq, e = panning_camera_scene(empty_scene)
    sq.parent = cam
    sq.matrix_parent_inverse = cam.matrix_world.inverted()   # at frame 6: the square stays at the view centre
    empty_scene.frame_set(FRAME)
    carried = _render(empty_scene, tmp_path, "carried")
    e.relative_to = "WORLD"
    world = _render(empty_scene, tmp_path, "carried_world")
    sharp = _sharp(empty_scene, tmp_path, "sharp")
    assert sharp["MotionBlur"][:, :, 3].max() == pytest.approx(1.0)
    for name in ("Combined", "MotionBlur"):
        assert np.abs(carried[name] - sharp[name]).max() < 1e-6, name
    # World: in the world the square moved with the camera, from x = +2 to -2 (frames 1 .. 11)
    smear = analytic_box_blur()[:, ::-1]
    assert np.abs(world["MotionBlur"][:, :, 3] - smear).max() < 1e-6


def test_world_mode_ignores_camera_motion(empty_scene, tmp_path):
    """World: the moving camera changes nothing; the image is the one the current camera gives with
    no camera motion at all (bit for bit), for a still square and for a sliding one."""
    panning_camera_scene(empty_scene, relative_to="WORLD")
    world = _render(empty_scene, tmp_path, "world")
    sharp = _sharp(empty_scene, tmp_path, "still")
    for name in sharp:
        assert np.array_equal(world[name], sharp[name]), name
    assert world["MotionBlur"][:, :, 3].max() == pytest.approx(1.0)
    # a sliding square, World, seen by the trucking camera = the sliding square under a still camera
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "MOTION_EFFECTS"
    sq = sliding_square_scene(scene, relative_to="WORLD")
    still = _render(scene, tmp_path, "slide_still")
    cam = scene.camera
    key_location(cam, [(1, (2.0, 0.0, 10.0)), (11, (-2.0, 0.0, 10.0))])
    scene.frame_set(FRAME)
    moving = _render(scene, tmp_path, "slide_moving")
    for name in still:
        assert np.array_equal(moving[name], still[name]), name
    assert np.abs(still["MotionBlur"][:, :, 3] - analytic_box_blur()).max() < 1e-6
    assert sq.motion_effects.effects[0].relative_to == "WORLD"


def test_occlusion_among_objects_relative_to_the_camera(empty_scene, tmp_path):
    """Two blurred squares, one carried by the trucking camera in front of one standing still: the
    image equals the same relative motion with a still camera (the front square still, the back one
    sliding), occlusion between them included."""
    def front_square(scene, name="Front"):
        sq = add_square(scene, name=name, size=1.5, z=1.0)
        sq.data.materials.append(emission_material("Red", color=(1.0, 0.0, 0.0)))
        add_effect(sq, "MOTION_BLUR", past=PAST)
        return sq

    cam, _, _ = panning_camera_scene(empty_scene)
    front = front_square(empty_scene)
    front.parent = cam
    front.matrix_parent_inverse = cam.matrix_world.inverted()
    empty_scene.frame_set(FRAME)
    pan = _render(empty_scene, tmp_path, "pan2")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "MOTION_EFFECTS"
    sliding_square_scene(scene)
    front_square(scene)
    scene.frame_set(FRAME)
    slide = _render(scene, tmp_path, "slide2")
    assert slide["Combined"][:, :, 0].max() > 0.99 and 0.0 < slide["Combined"][:, :, 1].max() < 1.0
    for name in ("Combined", "MotionBlur"):
        assert np.abs(pan[name] - slide[name]).max() < 1e-6, name


def test_defaults_per_effect_type(empty_scene):
    """AUTO: Camera for Motion Blur, World for every other built-in effect; node effects and Python
    EffectInstances default to AUTO too."""
    from motion_effects.effects.api import relative_to
    from motion_effects.effects.scene import EffectInstance

    _, sq, _ = panning_camera_scene(empty_scene)
    for type_id in ("INSTANT", "SPEED_LINES", "STROBOSCOPIC", "TIME_SHIFT", "SCRIPTED"):
        add_effect(sq, type_id, past=2.0)
    got = {e.type_id: relative_to(e) for e in dg.read_effects(sq)}
    assert got == {"MOTION_BLUR": "CAMERA", "INSTANT": "WORLD", "SPEED_LINES": "WORLD", "STROBOSCOPIC": "WORLD",
                   "TIME_SHIFT": "WORLD", "SCRIPTED": "WORLD"}
    assert relative_to(EffectInstance("MOTION_BLUR")) == "CAMERA"
    assert relative_to(EffectInstance("SPEED_LINES")) == "WORLD"
    assert relative_to(EffectInstance("SPEED_LINES", relative_to="CAMERA")) == "CAMERA"
    desc = type(sq.motion_effects.effects[0]).bl_rna.properties["relative_to"].description
    assert "default for Motion Blur" in desc and "default for the other effects" in desc


def test_mixed_frames_trace_twice_and_agreeing_once(empty_scene, tmp_path):
    """A Motion Blur (Camera) and a Stroboscopic (World) on one object with a moving camera: the object
    is traced once per frame of reference, and each effect's layer is the one it gives alone.  When
    the effects agree, or the camera does not move, one trace."""
    from motion_effects.effects.render import render

    _, sq, blur = panning_camera_scene(empty_scene)
    strobe = add_effect(sq, "STROBOSCOPIC", past=PAST, spacing=2.0)
    snap, _, _ = read(empty_scene)
    stats = {}
    both = render(snap, stats=stats)
    assert stats["n_traces"] == 2 and stats["n_objects_traced"] == 1
    strobe.enabled = False
    blur_only = render(read(empty_scene)[0])
    strobe.enabled, blur.enabled = True, False
    strobe_only = render(read(empty_scene)[0])
    assert np.array_equal(both["MotionBlur"], blur_only["MotionBlur"])
    assert np.array_equal(both["Stroboscopic"], strobe_only["Stroboscopic"])
    # the strobe (World) shows the still square sharp; the blur (Camera) is smeared
    assert both["Stroboscopic"][:, :, 3].max() == pytest.approx(1.0)
    assert np.abs(both["MotionBlur"][:, :, 3] - analytic_box_blur()).max() < 1e-6
    blur.enabled = True
    strobe.relative_to = "CAMERA"
    stats = {}
    render(read(empty_scene)[0], stats=stats)
    assert stats["n_traces"] == 1
    strobe.relative_to = "AUTO"
    empty_scene.camera.animation_data_clear()
    empty_scene.frame_set(FRAME)
    stats = {}
    render(read(empty_scene)[0], stats=stats)
    assert stats["n_traces"] == 1


def test_camera_sampled_with_the_objects_and_cached(empty_scene):
    """The camera is read at every sample time in the same frame_set as the objects (no extra
    evaluation), cached with them, and only when an effect is relative to the camera."""
    _, sq, e = panning_camera_scene(empty_scene)
    empty_scene.motion_effects.tao_samples_per_frame = 2
    cache = SampleCache()
    snap, _, s1 = read(empty_scene, cache=cache)
    assert s1["frame_sets"] == 8 + 1           # 2, 2.5, ..., 5.5 (+ restore): as without the camera
    times = snap.objects[0].motion.times
    assert np.array_equal(snap.camera_motion.times, times)
    cam_x = snap.camera_motion.matrices[:, 0, 3]
    assert np.abs(cam_x - (2.0 - 0.4 * (times - 1.0))).max() < 1e-5
    empty_scene.frame_set(FRAME + 1)
    snap, _, s2 = read(empty_scene, cache=cache)
    assert s2["frame_sets"] == 1 + 1           # only 6.5 is new, for the square and the camera together
    assert np.array_equal(snap.camera_motion.times, snap.objects[0].motion.times)
    e.relative_to = "WORLD"
    snap, _, _ = read(empty_scene, cache=SampleCache())
    assert snap.camera_motion is None


def test_adaptive_sampling_follows_the_camera(empty_scene, tmp_path):
    """Adaptive TAO times see the motion relative to the camera: a still square under a camera that
    swings back and forth gets refined samples (it would get two, its ends, from its world motion)
    and is blurred."""
    cam, sq, _ = panning_camera_scene(empty_scene)
    key_location(cam, [(2, (2.0, 0.0, 10.0)), (4, (-2.0, 0.0, 10.0)), (6, (2.0, 0.0, 10.0))])
    empty_scene.motion_effects.tao_sampling = "ADAPTIVE"
    empty_scene.frame_set(FRAME)
    snap, _, _ = read(empty_scene)
    times = snap.objects[0].motion.times
    assert 4.0 in times and times.size >= 3
    assert np.array_equal(snap.camera_motion.times, times)
    out = _render(empty_scene, tmp_path, "adaptive")
    cov = out["MotionBlur"][:, :, 3]
    assert 0.0 < cov.max() < 1.0


def test_lens_change_over_the_window_warns(empty_scene):
    cam, _, _ = panning_camera_scene(empty_scene)
    cam.data.ortho_scale = 8.0
    cam.data.keyframe_insert("ortho_scale", frame=1)
    cam.data.ortho_scale = 6.0
    cam.data.keyframe_insert("ortho_scale", frame=11)
    empty_scene.frame_set(FRAME)
    _, warnings, _ = read(empty_scene)
    assert any(f"camera '{cam.name}'" in w and "lens" in w and "projection of frame 6" in w for w in warnings)


# -- pure snapshots (no Blender): the renderer's side --------------------------------------------

def _pure_scene(camera_motion, effects):
    from motion_effects.effects.scene import ObjectSnapshot, RenderSettings, SceneSnapshot
    from motion_effects.tao.camera import Camera, look_at, ortho_frame
    from motion_effects.tao.motion import MotionData

    times = np.array([2.0, 4.0, 6.0])
    base = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0]], float)
    md = MotionData("Sq", np.array([[0, 1, 2], [0, 2, 3]]), times, np.stack([base] * 3))
    cam = Camera(look_at((0, 0, 10), (0, 0, 0), up=(0, 1, 0)), 16, 12, ortho_frame(16, 12, 8.0), projection="ORTHO")
    settings = RenderSettings(frame=6.0, dt=0.1, world_color=(0, 0, 0), transparent=True)
    return SceneSnapshot(cam, [ObjectSnapshot("Sq", md, effects=effects)], settings=settings,
                         camera_motion=camera_motion)


def _trucking(times):
    from motion_effects.effects.scene import CameraMotion
    from motion_effects.tao.camera import look_at

    mats = [np.array(look_at((x, 0, 10), (x, 0, 0), up=(0, 1, 0)), float) for x in 2.0 - 0.4 * (times - 1.0)]
    return CameraMotion(np.asarray(times, float), np.stack(mats))


def test_unusable_camera_motion_warns_and_uses_world():
    """A camera motion lacking one of the object's times, or singular at one, gives a warning naming
    the object and the World frame (the same image as no camera motion), not a failed frame."""
    from motion_effects.effects.render import render
    from motion_effects.effects.scene import EffectInstance

    fx = [EffectInstance("MOTION_BLUR", window_past=4.0)]
    world = render(_pure_scene(None, fx))
    good = _trucking(np.array([2.0, 4.0, 6.0]))
    assert not np.array_equal(render(_pure_scene(good, fx))["MotionBlur"], world["MotionBlur"])
    singular = _trucking(np.array([2.0, 4.0, 6.0]))
    singular.matrices[0, :3, :3] = 0.0
    for cm, why in ((_trucking(np.array([2.0, 6.0])), "has none at frame 4"), (singular, "singular")):
        stats = {}
        out = render(_pure_scene(cm, fx), stats=stats)
        assert any(w.startswith("object 'Sq':") and why in w and "World" in w for w in stats["warnings"]), why
        for name in world:
            assert np.array_equal(out[name], world[name]), (why, name)


def test_time_shift_follows_the_effects_after_it():
    """A Time Shift joins the frame of reference of every effect after it: with a Camera blur and a
    World strobe after it, the object is traced twice and the shift is run in both; with only a
    blur before it, the shift has no follower and is left out."""
    from motion_effects.effects.render import _by_reference
    from motion_effects.effects.scene import EffectInstance

    cm = _trucking(np.array([2.0, 4.0, 6.0]))
    scene = _pure_scene(cm, [])
    obj = scene.objects[0]
    shift = EffectInstance("TIME_SHIFT", window_past=2.0, params={"magnitude": -1.0, "max_shift": 2.0})
    blur = EffectInstance("MOTION_BLUR", window_past=4.0)
    strobe = EffectInstance("STROBOSCOPIC", window_past=4.0)
    groups = _by_reference(obj, [shift, blur, strobe], scene.camera, cm, [])
    assert [(ref, [e.type_id for e in effs]) for ref, _, effs in groups] == [
        ("CAMERA", ["TIME_SHIFT", "MOTION_BLUR"]), ("WORLD", ["TIME_SHIFT", "STROBOSCOPIC"])]
    cam_obj = groups[0][1]
    # relative to the camera the still square slides as the camera trucks the other way
    np.testing.assert_allclose(cam_obj.motion.positions[:, :, 0].mean(axis=1), [-1.6, -0.8, 0.0], atol=1e-12)
    assert groups[1][1] is obj
    groups = _by_reference(obj, [blur, shift, strobe], scene.camera, cm, [])
    assert [(ref, [e.type_id for e in effs]) for ref, _, effs in groups] == [
        ("CAMERA", ["MOTION_BLUR"]), ("WORLD", ["TIME_SHIFT", "STROBOSCOPIC"])]
