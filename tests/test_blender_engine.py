"""The Blender side through the bpy module: registration, reading the depsgraph into a snapshot,
the RenderEngine end to end (passes, compositor, frame restore, cancel, errors, fallbacks)."""
from __future__ import annotations

import math

import numpy as np
import pytest

import bpy
from blender_util import (add_camera, add_effect, add_square, addon, emission_material, fox_scene,  # noqa: F401,E501
                          compositor_tree, empty_scene, key_location, linearize, new_material, read_exr_layers,
                          render_to_exr, scene_frame_set, set_media_type)

from motion_effects.effects.textures import TextureCache, srgb_to_linear
from motion_effects.engine import depsgraph as dg, meshes
from motion_effects.engine.sampling import ReadCancelled, SampleCache, grid_times, split_frame
from motion_effects.ui import properties as props


def read(scene, **kw):
    return dg.read_scene(bpy.context.evaluated_depsgraph_get(), scene_frame_set(scene), **kw)


def moving_cube(scene, name="Cube"):
    """A 2x2x2 cube moving linearly x = t - 1 (frame 1 at x=0, frame 11 at x=10)."""
    bpy.ops.mesh.primitive_cube_add(size=2.0)
    ob = bpy.context.object
    ob.name = name
    key_location(ob, [(1, (0.0, 0.0, 0.0)), (11, (10.0, 0.0, 0.0))])
    return ob


# -- registration ------------------------------------------------------------------------------------

def _registered_state():
    from motion_effects.engine import COMPAT_PANELS
    from motion_effects.engine.render_engine import MotionEffectsRenderEngine
    return {
        "scene_prop": hasattr(bpy.types.Scene, "motion_effects"),
        "object_prop": hasattr(bpy.types.Object, "motion_effects"),
        "view_layer_prop": hasattr(bpy.types.ViewLayer, "motion_effects"),
        "engine": MotionEffectsRenderEngine.is_registered,
        "panels": sorted(n for n in COMPAT_PANELS if getattr(bpy.types, n, None) is not None
                         and "MOTION_EFFECTS" in getattr(bpy.types, n).COMPAT_ENGINES),
        "our_types": sorted(n for n in dir(bpy.types) if n.startswith(("MOTIONEFFECTS_", "MotionEffects"))),
        "ops": hasattr(bpy.ops.motion_effects, "effect_add") and "effect_add" in dir(bpy.ops.motion_effects),
        "handlers": {name: sum(1 for h in getattr(bpy.app.handlers, name) if h.__module__.startswith("motion_effects"))
                     for name in ("render_init", "render_complete", "load_post", "depsgraph_update_post")},
    }


def test_register_unregister_twice_is_clean(addon):
    on = _registered_state()
    assert on["scene_prop"] and on["object_prop"] and on["view_layer_prop"] and on["engine"]
    assert "RENDER_PT_format" in on["panels"] and "RENDER_PT_color_management" in on["panels"]
    assert "MOTIONEFFECTS_PT_object" in on["our_types"]
    # engine.final (the sample cache) and engine.trust (one trust question per job) each hold one;
    # engine.warmup a load_post (a file that uses the engine makes the kernels ready).
    assert on["handlers"] == {"render_init": 2, "render_complete": 2, "load_post": 2, "depsgraph_update_post": 1}
    for _ in range(2):
        addon.unregister()
        off = _registered_state()
        assert off == {"scene_prop": False, "object_prop": False, "view_layer_prop": False, "engine": False,
                       "panels": [], "our_types": [], "ops": False,
                       "handlers": dict.fromkeys(on["handlers"], 0)}, off
        addon.register()
        assert _registered_state() == on


def test_properties_generated_from_declarations(empty_scene):
    from motion_effects.effects.api import effect_types

    ob = add_square(empty_scene)
    e = ob.motion_effects.effects.add()
    ids = [it[0] for it in props.type_items()]
    assert ids[:5] == ["INSTANT", "MOTION_BLUR", "SPEED_LINES", "STROBOSCOPIC", "TIME_SHIFT"]
    for decl in effect_types():
        group = getattr(e, props.group_attr(decl.type_id))
        for p in decl.params:
            assert hasattr(group, props.param_attr(p)), (decl.type_id, p.name)
            rna = group.bl_rna.properties[props.param_attr(p)]
            if p.kind in ("FLOAT", "INT"):
                assert rna.default == pytest.approx(p.default, rel=1e-6)
                if p.min is not None:
                    assert rna.hard_min == pytest.approx(p.min, rel=1e-6)
            if p.kind == "ENUM":
                assert [it.identifier for it in rna.enum_items] == [it[0] for it in p.items]
        # every entry's params resolve to the declared defaults without edits
        e.type = decl.type_id
        got, want = decl.resolve(props.entry_params(e)), decl.resolve({})
        assert got.keys() == want.keys()
        for k in want:   # FloatProperty stores float32
            assert got[k] == (pytest.approx(want[k], rel=1e-7) if isinstance(want[k], float) else want[k]), k
    for spec_attr in ("use_pass_speed_lines", "use_pass_motion_blur", "use_pass_stroboscopic", "use_pass_time_shift",
                      "use_pass_depth"):
        assert hasattr(empty_scene.view_layers[0].motion_effects, spec_attr)


def test_curve_param_round_trip(empty_scene):
    ob = add_square(empty_scene)
    e = add_effect(ob, "MOTION_BLUR", past=2, weight="CUSTOM")
    assert props.get_curve(e, "MOTION_BLUR", "curve") == ((0.0, 1.0), (1.0, 1.0))   # default, no node yet
    pts = ((0.0, 0.0), (0.25, 1.0), (0.5, 0.5), (1.0, 2.0))
    props.set_curve(e, "MOTION_BLUR", "curve", pts)
    node = props.curve_node(e, "MOTION_BLUR", "curve")
    assert node is not None and node.bl_idname == "ShaderNodeFloatCurve"
    assert bpy.data.node_groups[props.CURVE_GROUP].use_fake_user
    got = props.get_curve(e, "MOTION_BLUR", "curve")
    assert np.allclose(got, pts, atol=1e-6)
    # smooth handles: exported as samples of Blender's own curve evaluation
    for pt in node.mapping.curves[0].points:
        pt.handle_type = "AUTO"
    node.mapping.update()
    smooth = props.get_curve(e, "MOTION_BLUR", "curve")
    assert len(smooth) == props.CURVE_EXPORT_SAMPLES
    node.mapping.initialize()
    for x, y in smooth[::16]:
        assert y == pytest.approx(node.mapping.evaluate(node.mapping.curves[0], x), abs=1e-6)


def test_int_list_param_error_names_object(empty_scene):
    add_camera(empty_scene)
    ob = add_square(empty_scene, name="Seeded")
    e = add_effect(ob, "SPEED_LINES", past=3, seed_mode="VERTICES")
    e.speed_lines.seed_vertices = "0, two"
    with pytest.raises(dg.SceneReadError, match="Seeded.*seed_vertices.*comma-separated"):
        read(empty_scene)


# -- sample times --------------------------------------------------------------------------------------

def test_grid_times_and_split_frame():
    assert np.array_equal(grid_times([(4.0, 7.0)], 4), np.arange(16, 29) / 4)
    # not grid aligned: the ends are kept exactly
    assert np.array_equal(grid_times([(4.1, 5.0)], 2), [4.1, 4.5, 5.0])
    assert np.array_equal(grid_times([(5.0, 5.0)], 4), [5.0])
    assert np.array_equal(grid_times([(1.0, 2.0), (1.5, 3.0)], 1), [1.0, 2.0, 3.0])
    assert split_frame(6.25) == (6, 0.25)
    assert split_frame(-0.5) == (-1, 0.5)
    assert split_frame(3.0) == (3, 0.0)


def test_snapshot_rigid_cube_exact_positions(empty_scene):
    add_camera(empty_scene)
    ob = moving_cube(empty_scene)
    add_effect(ob, "MOTION_BLUR", past=2.0, future=1.0)
    empty_scene.motion_effects.tao_samples_per_frame = 4
    empty_scene.frame_set(6)
    snap, warnings, stats = read(empty_scene)
    assert warnings == []
    (o,) = snap.objects
    times = np.arange(16, 29) / 4.0
    assert np.array_equal(o.motion.times, times)
    local = np.array([v.co for v in ob.data.vertices], dtype=np.float64)
    expected = local[None] + np.stack([times - 1.0, 0 * times, 0 * times], axis=1)[:, None, :]
    # float32 evaluation of the f-curve and matrix: |x| <= 10 gives errors below 1e-5
    assert np.abs(o.motion.positions - expected).max() < 1e-5
    assert stats["objects"]["Cube"] == "RIGID" and o.motion.matrices is not None
    # 12 times besides the current one, + 1 restore
    assert stats["frame_sets"] == 13
    assert (empty_scene.frame_current, empty_scene.frame_subframe) == (6, 0.0)
    assert o.effects[0].type_id == "MOTION_BLUR" and o.effects[0].window_past == 2.0
    assert o.motion.faces.shape == (12, 3) and o.motion.uvs.shape == (12, 3, 2)
    # stored by matrices only: 8 local vertices + 13 matrices, not 13 x 8 world positions
    assert o.motion.is_rigid and o.motion.local_positions.shape == (8, 3) and o.motion.matrices.shape == (13, 4, 4)
    # faces, times, local positions, matrices, uvs, and the (8, 3) rest-position attribute for seeds
    assert o.motion.nbytes() == 12 * 12 + 13 * 8 + 8 * 24 + 13 * 128 + 12 * 3 * 2 * 8 + 8 * 24


def test_snapshot_rigid_smooth_object_normals_follow_blender(empty_scene):
    """A smooth sphere keyed in rotation and non-uniform scale: the rigid form's positions and
    normals at each sample equal Blender's own evaluation there (world matrix times the vertex; the
    inverse transpose times the vertex normal, renormalised), to float32 accuracy."""
    add_camera(empty_scene)
    bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0, segments=12, ring_count=6)
    ob = bpy.context.object
    bpy.ops.object.shade_smooth()
    for f, loc, rot, scl in ((1, (0, 0, 0), (0, 0, 0), (1, 1, 1)), (9, (4, 1, 0), (1.0, 0.3, 2.0), (2.0, 0.5, 1.3))):
        ob.location, ob.rotation_euler, ob.scale = loc, rot, scl
        for prop in ("location", "rotation_euler", "scale"):
            ob.keyframe_insert(prop, frame=f)
    linearize(ob)
    add_effect(ob, "MOTION_BLUR", past=2.0)
    empty_scene.motion_effects.tao_samples_per_frame = 2
    empty_scene.frame_set(5)
    snap, warnings, stats = read(empty_scene)
    (o,) = snap.objects
    assert warnings == [] and stats["objects"]["Sphere"] == "RIGID" and o.motion.is_rigid
    np.testing.assert_array_equal(o.motion.times, [3.0, 3.5, 4.0, 4.5, 5.0])
    pos, nrm = o.motion.positions, o.motion.normals
    for s, t in enumerate(o.motion.times):
        empty_scene.frame_set(int(t), subframe=float(t % 1.0))
        mw = ob.matrix_world
        nt = mw.to_3x3().inverted().transposed()
        want_p = np.array([tuple(mw @ v.co) for v in ob.data.vertices])
        want_n = np.array([tuple((nt @ v.normal).normalized()) for v in ob.data.vertices])
        assert np.abs(pos[s] - want_p).max() < 2e-6 and np.abs(nrm[s] - want_n).max() < 2e-6
    # off the unit length only by rounding
    assert np.abs(np.linalg.norm(nrm, axis=2) - 1.0).max() < 1e-15


def test_one_frame_set_per_time_for_all_objects(empty_scene):
    add_camera(empty_scene)
    a = moving_cube(empty_scene, "A")
    b = moving_cube(empty_scene, "B")
    add_effect(a, "MOTION_BLUR", past=2.0)
    add_effect(b, "STROBOSCOPIC", past=1.0, future=1.0)
    c = add_square(empty_scene, name="Still")          # no effects: read once, current frame
    c.location = (0, 0, -3)
    empty_scene.motion_effects.tao_samples_per_frame = 2
    empty_scene.frame_set(5)
    calls = []
    snap, warnings, stats = dg.read_scene(bpy.context.evaluated_depsgraph_get(),
                                          lambda f, s: (calls.append(f + s), empty_scene.frame_set(f, subframe=s)))
    objs = {o.name: o for o in snap.objects}
    assert np.array_equal(objs["A"].motion.times, [3, 3.5, 4, 4.5, 5])
    assert np.array_equal(objs["B"].motion.times, [4, 4.5, 5, 5.5, 6])
    assert objs["Still"].motion.n_samples == 1 and objs["Still"].effects == []
    union = [3, 3.5, 4, 4.5, 5.5, 6]
    assert calls == union + [5.0]               # each time once, in order, then the restore
    assert stats["frame_sets"] == len(union) + 1


def test_snapshot_deforming_shape_key(empty_scene):
    add_camera(empty_scene)
    ob = add_square(empty_scene, name="Wobble")
    ob.shape_key_add(name="Basis")
    k = ob.shape_key_add(name="Up")
    k.data[2].co = (0.5, 0.5, 2.0)
    k.value = 0.0
    k.keyframe_insert("value", frame=1)
    k.value = 1.0
    k.keyframe_insert("value", frame=5)
    linearize(ob.data.shape_keys)
    add_effect(ob, "MOTION_BLUR", past=2.0)
    empty_scene.motion_effects.tao_samples_per_frame = 1
    empty_scene.frame_set(4)
    snap, warnings, stats = read(empty_scene)
    (o,) = snap.objects
    assert stats["objects"]["Wobble"] == "DEFORMING" and o.motion.matrices is None
    z = o.motion.positions[:, 2, 2]
    assert np.allclose(z, 2.0 * (o.motion.times - 1) / 4, atol=1e-6)
    assert np.allclose(o.motion.positions[:, 0], [-0.5, -0.5, 0.0], atol=1e-7)


def test_adaptive_linear_motion_keeps_ends(empty_scene):
    add_camera(empty_scene)
    ob = moving_cube(empty_scene)
    add_effect(ob, "MOTION_BLUR", past=3.0)
    st = empty_scene.motion_effects
    st.tao_sampling = "ADAPTIVE"
    st.tao_samples_per_frame = 4
    empty_scene.frame_set(7)
    snap, warnings, stats = read(empty_scene)
    (o,) = snap.objects
    # straight-line motion: every interior candidate has turning angle ~0 and is dropped
    assert np.array_equal(o.motion.times, [4.0, 7.0])
    assert stats["frame_sets"] == 13 - 1 + 1      # 13 candidates, the current one cached, + restore
    assert empty_scene.frame_current == 7
    st.tao_coarsen_angle = st.tao_refine_angle
    with pytest.raises(dg.SceneReadError, match="Coarsen Angle .* must be smaller than Refine Angle"):
        read(empty_scene)


def test_frame_and_subframe_restored_on_error_and_cancel(empty_scene):
    add_camera(empty_scene)
    ob = moving_cube(empty_scene)
    add_effect(ob, "MOTION_BLUR", past=2.0)
    empty_scene.frame_set(6, subframe=0.5)
    n = {"calls": 0}

    def failing(f, s):
        n["calls"] += 1
        if n["calls"] == 3:
            raise RuntimeError("boom")
        empty_scene.frame_set(f, subframe=s)

    with pytest.raises(RuntimeError, match="boom"):
        dg.read_scene(bpy.context.evaluated_depsgraph_get(), failing)
    assert (empty_scene.frame_current, empty_scene.frame_subframe) == (6, 0.5)
    k = {"n": 0}

    def cancel_after_two():
        k["n"] += 1
        return k["n"] > 2

    with pytest.raises(ReadCancelled):
        read(empty_scene, should_cancel=cancel_after_two)
    assert (empty_scene.frame_current, empty_scene.frame_subframe) == (6, 0.5)


def test_changing_topology_warns_and_falls_back(empty_scene):
    add_camera(empty_scene)
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=4, y_subdivisions=4, size=2.0)
    ob = bpy.context.object
    ob.name = "Growing"
    mod = ob.modifiers.new("Build", "BUILD")
    mod.frame_start = 1
    mod.frame_duration = 20
    add_effect(ob, "SPEED_LINES", past=3.0)
    still = moving_cube(empty_scene, "Fine")
    add_effect(still, "MOTION_BLUR", past=1.0)
    empty_scene.frame_set(10)
    snap, warnings, stats = read(empty_scene)
    objs = {o.name: o for o in snap.objects}
    assert len(warnings) == 1 and "'Growing'" in warnings[0] and "vertex/face count changes" in warnings[0]
    assert objs["Growing"].effects == [] and objs["Growing"].motion.n_samples == 1
    assert objs["Growing"].motion.times[0] == 10.0
    assert stats["objects"]["Growing"] == "INSTANT_FALLBACK"
    assert objs["Fine"].effects and objs["Fine"].motion.n_samples > 1


def test_sample_cache_reuse_across_frames(empty_scene):
    add_camera(empty_scene)
    ob = moving_cube(empty_scene)
    add_effect(ob, "MOTION_BLUR", past=2.0)
    empty_scene.motion_effects.tao_samples_per_frame = 2
    cache = SampleCache()
    empty_scene.frame_set(5)
    _, _, s1 = read(empty_scene, cache=cache)
    assert s1["frame_sets"] == 4 + 1           # 3, 3.5, 4, 4.5 (+ restore)
    empty_scene.frame_set(6)
    snap, _, s2 = read(empty_scene, cache=cache)
    assert s2["frame_sets"] == 1 + 1           # only 5.5 is new (4 .. 5 cached, 6 current)
    times = snap.objects[0].motion.times
    assert np.array_equal(times, [4, 4.5, 5, 5.5, 6])
    assert np.abs(snap.objects[0].motion.positions[:, :, 0].mean(axis=1) - (times - 1)).max() < 1e-5


# -- camera, lights, materials ---------------------------------------------------------------------

def _blender_view_frame(scene, cam_ob):
    """Blender's own view rectangle (u0, v0, u1, v1) on z = -1 (persp) or in camera units (ortho)."""
    corners = np.array([tuple(v) for v in cam_ob.data.view_frame(scene=scene)])
    if cam_ob.data.type == "PERSP":
        corners = corners[:, :2] / -corners[:, 2:3]
    else:
        corners = corners[:, :2]
    return (corners[:, 0].min(), corners[:, 1].min(), corners[:, 0].max(), corners[:, 1].max())


@pytest.mark.parametrize("kind,fit,shift,res", [
    ("PERSP", "AUTO", (0.0, 0.0), (32, 24)),
    ("PERSP", "VERTICAL", (0.1, -0.2), (32, 24)),
    ("PERSP", "HORIZONTAL", (0.0, 0.3), (24, 32)),
    ("ORTHO", "AUTO", (0.2, 0.0), (24, 32)),
])
def test_camera_matches_blender_view_frame(empty_scene, kind, fit, shift, res):
    cam = add_camera(empty_scene, location=(1, 2, 3), rotation=(0.3, 0.1, 0.2),
                     ortho_scale=5.0 if kind == "ORTHO" else None, lens=35.0)
    cam.data.sensor_fit = fit
    cam.data.sensor_width, cam.data.sensor_height = 36.0, 20.0
    cam.data.shift_x, cam.data.shift_y = shift
    empty_scene.render.resolution_x, empty_scene.render.resolution_y = res
    add_square(empty_scene)
    snap, _, _ = read(empty_scene)
    c = snap.camera
    assert c.projection == kind and (c.width, c.height) == res
    assert np.allclose(c.frame, _blender_view_frame(empty_scene, cam), atol=1e-6)
    assert np.allclose(c.matrix_world, np.array(cam.matrix_world), atol=1e-7)
    assert (c.clip_start, c.clip_end) == (pytest.approx(0.1), pytest.approx(100.0))


def test_lights_and_materials(empty_scene, tmp_path):
    add_camera(empty_scene)
    for t in ("POINT", "SUN", "SPOT", "AREA"):
        la = bpy.data.lights.new(t, t)
        la.energy = 7.0
        lo = bpy.data.objects.new(t, la)
        empty_scene.collection.objects.link(lo)
        lo.location = (1, 2, 3)
    bpy.data.lights["SPOT"].spot_size = 0.7
    bpy.data.lights["AREA"].size = 2.5
    bpy.data.lights["AREA"].shape = "RECTANGLE"
    bpy.data.lights["AREA"].size_y = 0.75
    bpy.data.objects["AREA"].scale = (2.0, 1.0, 1.0)
    bpy.data.lights["SUN"].angle = 0.05
    bpy.data.lights["POINT"].shadow_soft_size = 0.3
    a = add_square(empty_scene, "Emit")
    a.data.materials.append(emission_material("E", (0.2, 0.4, 0.6), 3.0))
    b = add_square(empty_scene, "Principled")
    mat = new_material("P")
    bsdf = mat.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (0.1, 0.2, 0.3, 1.0)
    bsdf.inputs["Roughness"].default_value = 0.25
    b.data.materials.append(mat)
    c = add_square(empty_scene, "Textured")
    mat2 = new_material("T")
    img = bpy.data.images.new("tex", 4, 4)
    img.filepath_raw = str(tmp_path / "tex.png")
    img.file_format = "PNG"
    img.save()
    tex = mat2.node_tree.nodes.new("ShaderNodeTexImage")
    tex.image = img
    mat2.node_tree.links.new(tex.outputs["Color"], mat2.node_tree.nodes["Principled BSDF"].inputs["Base Color"])
    c.data.materials.append(mat2)
    empty_scene.motion_effects.emission_only = True
    snap, _, _ = read(empty_scene)
    lights = {l.type: l for l in snap.lights}
    assert sorted(lights) == ["AREA", "POINT", "SPOT", "SUN"]
    assert lights["SPOT"].spot_size == pytest.approx(0.7) and lights["AREA"].size == pytest.approx(2.5)
    assert lights["POINT"].position == pytest.approx((1, 2, 3)) and lights["SUN"].energy == pytest.approx(7.0)
    assert lights["SUN"].direction == pytest.approx((0.0, 0.0, -1.0))
    # the sizes soft shadows use: the object's scale stretches an area light along its own axes
    assert lights["SUN"].angle == pytest.approx(0.05) and lights["POINT"].radius == pytest.approx(0.3)
    area = lights["AREA"]
    assert (area.shape, area.size_y) == ("RECTANGLE", pytest.approx(0.75))
    assert area.axis_x == pytest.approx((2.0, 0.0, 0.0)) and area.axis_y == pytest.approx((0.0, 1.0, 0.0))
    assert snap.settings.shadows is True and snap.settings.shadow_samples == 16
    empty_scene.motion_effects.shadows = False
    empty_scene.motion_effects.shadow_samples = 4
    snap2, _, _ = read(empty_scene)
    assert snap2.settings.shadows is False and snap2.settings.shadow_samples == 4
    m = {o.name: o.material for o in snap.objects}
    assert m["Emit"].emission == pytest.approx((0.2, 0.4, 0.6)) and m["Emit"].emission_strength == 3.0
    assert m["Emit"].base_color == (0.0, 0.0, 0.0)
    assert m["Principled"].base_color == pytest.approx((0.1, 0.2, 0.3)) and m["Principled"].roughness == 0.25
    assert m["Textured"].base_color_texture == str(tmp_path / "tex.png")
    assert all(x.emission_only for x in m.values())


# -- rendering through Blender (F12 path) -----------------------------------------------------------

def sliding_square_scene(scene, past=4.0):
    """A unit emissive square sliding in its own plane x = -2 .. 2 over frames 1 .. 11 under an
    orthographic camera looking straight down: 0.25 units per pixel, x in [-4, 4], y in [-3, 3]."""
    add_camera(scene, location=(0.0, 0.0, 10.0), ortho_scale=8.0)
    sq = add_square(scene)
    sq.data.materials.append(emission_material("White"))
    key_location(sq, [(1, (-2.0, 0.0, 0.0)), (11, (2.0, 0.0, 0.0))])
    add_effect(sq, "MOTION_BLUR", past=past)
    scene.motion_effects.emission_only = True
    scene.render.film_transparent = True
    scene.frame_set(6)
    return sq


def analytic_box_blur(past=4.0, frame=6.0):
    """(H, W) coverage of the sliding square: the time its unit extent covers each pixel centre inside
    the window [frame - past, frame], divided by the window length (DESIGN.md §8 oracle)."""
    xs = -4.0 + (np.arange(32) + 0.5) * 0.25
    ys = -3.0 + (np.arange(24) + 0.5) * 0.25
    t0, t1 = frame - past, frame
    # centre c(t) = -2 + 0.4 (t - 1); covered while |x - c(t)| < 0.5
    lo = np.maximum(t0, 1.0 + (xs - 0.5 + 2.0) / 0.4)
    hi = np.minimum(t1, 1.0 + (xs + 0.5 + 2.0) / 0.4)
    frac = np.clip(hi - lo, 0.0, None) / (t1 - t0)
    return (np.abs(ys) < 0.5)[:, None] * frac[None, :]


def test_f12_matches_pure_render_and_analytic_blur(empty_scene, tmp_path):
    from motion_effects.effects.render import render

    sliding_square_scene(empty_scene)
    empty_scene.view_layers[0].motion_effects.use_pass_depth = True
    layers = render_to_exr(empty_scene, tmp_path / "f12.exr")
    assert (empty_scene.frame_current, empty_scene.frame_subframe) == (6, 0.0)
    snap, _, _ = read(empty_scene)
    pure = render(snap)
    assert set(layers) == {"Combined", "Depth", "Instant", "MotionBlur", "SpeedLines", "Stroboscopic", "TimeShift"}
    for name, arr in pure.items():
        assert np.array_equal(layers[name], arr), name    # 32-bit EXR: bit-identical
    cov = analytic_box_blur()
    assert np.abs(layers["MotionBlur"][:, :, 3] - cov).max() < 1e-6
    assert np.abs(layers["Combined"][:, :, 3] - cov).max() < 1e-6
    # emission 1, premultiplied: colour equals coverage
    assert np.abs(layers["Combined"][:, :, 0] - cov).max() < 1e-6


def test_compositor_reads_effect_pass(empty_scene, tmp_path):
    import OpenImageIO as oiio

    sliding_square_scene(empty_scene)
    empty_scene.render.use_compositing = True
    ng, out = compositor_tree(empty_scene)
    rl = ng.nodes.new("CompositorNodeRLayers")
    names = [s.name for s in rl.outputs if s.enabled]
    for p in ("Image", "MotionBlur", "SpeedLines", "Stroboscopic", "Instant"):
        assert p in names, names
    empty_scene.view_layers[0].motion_effects.use_pass_stroboscopic = False   # requeried at once
    names = [s.name for s in rl.outputs if s.enabled]
    assert "Stroboscopic" not in names and "MotionBlur" in names
    ng.links.new(rl.outputs["MotionBlur"], out.inputs["Image"])
    s = empty_scene.render.image_settings
    set_media_type(s, "IMAGE")
    s.file_format = "OPEN_EXR"
    s.color_depth = "32"
    empty_scene.render.filepath = str(tmp_path / "comp.exr")
    bpy.ops.render.render(write_still=True)
    inp = oiio.ImageInput.open(str(tmp_path / "comp.exr"))
    img = np.asarray(inp.read_image(0, 0, 0, inp.spec().nchannels, oiio.FLOAT))[::-1]
    inp.close()
    cov = analytic_box_blur()
    assert np.abs(img[:, :, 3] - cov).max() < 1e-6
    assert np.abs(img[:, :, 0] - cov).max() < 1e-6


def test_disabled_pass_not_in_result(empty_scene, tmp_path):
    sliding_square_scene(empty_scene)
    vl = empty_scene.view_layers[0].motion_effects
    vl.use_pass_speed_lines = False
    layers = render_to_exr(empty_scene, tmp_path / "p.exr")
    assert "SpeedLines" not in layers and "MotionBlur" in layers and "Depth" not in layers


def test_render_error_reported_and_frame_restored(empty_scene, tmp_path, monkeypatch, capsys):
    from motion_effects.engine import final

    sliding_square_scene(empty_scene)
    empty_scene.frame_set(6, subframe=0.25)
    real = dg.read_geometry
    n = {"calls": 0}

    def flaky(*a, **k):
        n["calls"] += 1
        if n["calls"] == 4:      # mid-sampling, after three frame_set calls
            raise RuntimeError("evaluation failed")
        return real(*a, **k)

    # the square is rigid; force per-sample mesh reads so the failure lands inside the sampling loop
    monkeypatch.setattr(dg, "is_rigid_candidate", lambda ob: False)
    monkeypatch.setattr(dg, "read_geometry", flaky)
    empty_scene.render.filepath = str(tmp_path / "err.exr")
    with pytest.raises(RuntimeError, match="Motion Effects: evaluation failed"):
        bpy.ops.render.render(write_still=False)
    assert final.LAST_STATS["error"] == "evaluation failed"
    assert (empty_scene.frame_current, empty_scene.frame_subframe) == (6, 0.25)
    assert "Traceback" in capsys.readouterr().err


def test_panoramic_camera_is_a_clear_error(empty_scene):
    cam = add_camera(empty_scene)
    cam.data.type = "PANO"
    add_square(empty_scene)
    with pytest.raises(RuntimeError, match="camera 'Camera' is PANO.*perspective and orthographic"):
        bpy.ops.render.render()
    with pytest.raises(dg.SceneReadError, match="no active camera"):
        empty_scene.camera = None
        read(empty_scene)


@pytest.mark.parametrize("stage", ["read", "render"])
def test_cancelled_render_stops(empty_scene, tmp_path, monkeypatch, stage):
    """test_break True during the depsgraph sampling, or only once the pure renderer polls it
    (between kernel chunks): either way the render stops, writes nothing and restores the frame."""
    from motion_effects.engine import final

    sliding_square_scene(empty_scene)
    empty_scene.frame_set(6, subframe=0.5)
    calls = {"after_read": 0}

    def test_break(engine):
        if stage == "read":
            return True
        if "frame_sets" in final.LAST_STATS:      # the read is done
            calls["after_read"] += 1
            return calls["after_read"] >= 2       # the 1st poll is the engine's own, between stages
        return False

    monkeypatch.setattr(final, "engine_test_break", test_break)
    bpy.ops.render.render()
    assert final.LAST_STATS.get("cancelled") is True
    assert "seconds" not in final.LAST_STATS and "error" not in final.LAST_STATS
    if stage == "read":
        assert "frame_sets" not in final.LAST_STATS
    else:
        assert calls["after_read"] == 2 and "render" not in final.LAST_STATS
    assert (empty_scene.frame_current, empty_scene.frame_subframe) == (6, 0.5)


def test_render_with_changing_topology_warns_and_goes_on(empty_scene, tmp_path):
    from motion_effects.engine import final

    sliding_square_scene(empty_scene)
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=4, y_subdivisions=4, size=1.0, location=(2.0, 1.5, 0.0))
    grow = bpy.context.object
    grow.name = "Growing"
    grow.data.materials.append(emission_material("Red", (1.0, 0.0, 0.0)))
    mod = grow.modifiers.new("Build", "BUILD")
    mod.frame_start = 1
    mod.frame_duration = 20
    add_effect(grow, "SPEED_LINES", past=3.0)
    empty_scene.frame_set(6)
    layers = render_to_exr(empty_scene, tmp_path / "topo.exr")
    warnings = final.LAST_STATS["warnings"]
    assert len(warnings) == 1 and "'Growing'" in warnings[0]
    assert final.LAST_STATS["objects"]["Growing"] == "INSTANT_FALLBACK"
    # the rest of the render went on: the square's blur is still exact
    assert np.abs(layers["MotionBlur"][:, :, 3] - analytic_box_blur()).max() < 1e-6
    # the fallback object is in the image (red, instant) but in no effect layer
    red = layers["Combined"][:, :, 0] - layers["Combined"][:, :, 1]
    assert red.max() > 0.5
    assert layers["SpeedLines"][:, :, 3].max() == 0.0


def test_fox_run_cycle_with_speed_lines(empty_scene, tmp_path):
    """The skinned Fox (armature action 'Run', carried forward) renders with speed lines: the mesh is
    read as DEFORMING (armature modifier) at every sample time, and the SpeedLines layer has lines
    behind the fox (lower y = earlier positions) and nothing ahead of it."""
    from motion_effects.engine import final

    fox, arm = fox_scene(empty_scene)
    empty_scene.render.resolution_x, empty_scene.render.resolution_y = 48, 24
    empty_scene.render.film_transparent = True
    add_effect(fox, "SPEED_LINES", past=8.0, seed_count=24, width=4.0, length=8.0,
               color_mode="COLOR", color=(1.0, 0.5, 0.0))
    add_effect(fox, "INSTANT")          # the fox itself, at the current frame, in front of its lines
    empty_scene.motion_effects.tao_samples_per_frame = 2
    empty_scene.frame_set(14)
    layers = render_to_exr(empty_scene, tmp_path / "fox.exr")
    assert final.LAST_STATS["objects"] == {"fox": "DEFORMING"}
    assert final.LAST_STATS["warnings"] == []
    assert empty_scene.frame_current == 14
    snap, _, _ = read(empty_scene)
    (o,) = snap.objects
    assert np.array_equal(o.motion.times, np.arange(12, 29) / 2.0)
    # the legs move relative to the body: local shape differs between run-cycle samples
    rel = o.motion.positions - o.motion.positions.mean(axis=1, keepdims=True)
    assert np.abs(rel[4] - rel[0]).max() > 1.0
    # seeds are placed on the undeformed mesh, the same for every frame of the animation
    rest = np.array([v.co for v in fox.data.vertices], dtype=np.float64)
    assert np.array_equal(o.motion.attributes["rest_position"], rest.astype(np.float32).astype(np.float64))
    lines = layers["SpeedLines"][:, :, 3]
    assert lines.max() > 0.2
    # camera looks down -x with +y to the right of the image: the fox runs right, lines trail left
    cam = snap.camera
    px = cam.project(cam.to_camera(o.motion.positions[-1]))[:, 0]
    cols = np.nonzero(lines.max(axis=0) > 0.05)[0]
    assert cols.min() < px.min() - 2 and cols.max() <= px.max() + 1
    assert layers["Instant"][:, :, 3].max() == pytest.approx(1.0)
    pure = read_layers_pure(snap)
    for name in ("Combined", "SpeedLines", "Instant"):
        assert np.array_equal(layers[name], pure[name]), name


def read_layers_pure(snap):
    from motion_effects.effects.render import render
    return render(snap)


@pytest.mark.parametrize("crop", [False, True])
def test_render_region_border(empty_scene, tmp_path, crop):
    add_camera(empty_scene, location=(0.0, 0.0, 10.0), ortho_scale=8.0)
    sq = add_square(empty_scene)
    sq.data.materials.append(emission_material("W"))
    r = empty_scene.render
    r.film_transparent = True
    r.use_border, r.use_crop_to_border = True, crop
    r.border_min_x, r.border_max_x, r.border_min_y, r.border_max_y = 0.25, 0.75, 0.5, 1.0
    layers = render_to_exr(empty_scene, tmp_path / "b.exr")
    alpha = layers["Combined"][:, :, 3]
    # the unit square covers pixels x 14..17, y 10..13; the region is x 8..23, y 12..23
    full = np.zeros((24, 32))
    full[10:14, 14:18] = 1.0
    inside = np.zeros((24, 32), dtype=bool)
    inside[12:24, 8:24] = True
    if crop:
        assert alpha.shape == (12, 16) and np.array_equal(alpha, full[12:24, 8:24])
    else:
        assert alpha.shape == (24, 32) and np.array_equal(alpha, np.where(inside, full, 0.0))


def test_collection_instances_render_instantly(empty_scene):
    add_camera(empty_scene)
    src = add_square(empty_scene, name="Tile")
    col = bpy.data.collections.new("Tiles")
    empty_scene.collection.children.link(col)
    empty_scene.collection.objects.unlink(src)
    col.objects.link(src)
    empty_scene.view_layers[0].layer_collection.children["Tiles"].exclude = True
    add_effect(src, "MOTION_BLUR", past=2.0)
    for i, x in enumerate((-1.0, 2.0)):
        e = bpy.data.objects.new(f"Inst{i}", None)
        e.instance_type = "COLLECTION"
        e.instance_collection = col
        e.location = (x, 0.0, 0.0)
        empty_scene.collection.objects.link(e)
    snap, warnings, _ = read(empty_scene)
    names = sorted(o.name for o in snap.objects)
    assert len(names) == 2 and names[0].startswith("Inst0/Tile.") and names[1].startswith("Inst1/Tile."), names
    xs = sorted(float(o.motion.positions[0, :, 0].mean()) for o in snap.objects)
    assert xs == pytest.approx([-1.0, 2.0])
    assert all(o.effects == [] and o.motion.n_samples == 1 for o in snap.objects)
    assert len(warnings) == 1 and "'Tile' is instanced by" in warnings[0]


class _Layout:
    """Records what a panel draws (headless Blender cannot run a real UI layout)."""

    def __init__(self, log):
        self.log = log
        self.use_property_split = self.use_property_decorate = self.active = False

    def _child(self, *a, **k):
        return _Layout(self.log)

    row = column = box = _child

    def prop(self, data, attr, **k):
        assert hasattr(data, attr), attr
        self.log.append(("prop", data, attr))

    def template_curve_mapping(self, data, attr, **k):
        self.log.append(("curve", data, attr))

    def template_ID(self, data, attr, **k):
        self.log.append(("id", data, attr))

    def template_list(self, *a, **k):
        self.log.append(("list",) + a[:1])

    def operator(self, idname, **k):
        self.log.append(("op", idname))
        return type("Op", (), {})()

    def operator_menu_enum(self, idname, prop, **k):
        self.log.append(("op", idname))

    def label(self, **k):
        self.log.append(("label", k.get("text")))

    def separator(self, **k):
        pass


def test_object_panel_says_when_only_the_effects_are_drawn(empty_scene):
    """Speed Lines (or a Time Shift) alone draw no surface of the object: the panel says to add
    Instant; with Instant, Motion Blur or Stroboscopic, or no effect, it says nothing."""
    from types import SimpleNamespace

    from motion_effects.ui import panels

    hint = "Only the effects are drawn: add Instant to show the object itself"
    ob = add_square(empty_scene)
    ctx = SimpleNamespace(object=ob, scene=empty_scene, view_layer=empty_scene.view_layers[0],
                          engine="MOTION_EFFECTS")

    def labels():
        log = []
        panels.MOTIONEFFECTS_PT_object.draw(SimpleNamespace(layout=_Layout(log)), ctx)
        return [x[1] for x in log if x[0] == "label"]

    assert hint not in labels()                       # no effect: the object is drawn as usual
    with bpy.context.temp_override(object=ob, active_object=ob):
        bpy.ops.motion_effects.effect_add(type="TIME_SHIFT")
        bpy.ops.motion_effects.effect_add(type="SPEED_LINES")
    assert hint in labels()
    with bpy.context.temp_override(object=ob, active_object=ob):
        bpy.ops.motion_effects.effect_add(type="INSTANT")
    assert hint not in labels()
    ob.motion_effects.effects[2].enabled = False      # a disabled Instant draws nothing
    assert hint in labels()
    ob.motion_effects.effects[2].type = "MOTION_BLUR"
    ob.motion_effects.effects[2].enabled = True
    assert hint not in labels()


def test_object_panel_draws_every_declared_param(empty_scene):
    from types import SimpleNamespace

    from motion_effects.effects.api import get_effect
    from motion_effects.ui import panels

    ob = add_square(empty_scene)
    for type_id in ("MOTION_BLUR", "SPEED_LINES", "STROBOSCOPIC"):
        bpy.ops.object.select_all(action="DESELECT")
        ctx = SimpleNamespace(object=ob, scene=empty_scene, view_layer=empty_scene.view_layers[0],
                              engine="MOTION_EFFECTS")
        with bpy.context.temp_override(object=ob, active_object=ob):
            bpy.ops.motion_effects.effect_add(type=type_id)
        e = ob.motion_effects.effects[ob.motion_effects.active_index]
        assert e.type == type_id
        log = []
        panel = SimpleNamespace(layout=_Layout(log))
        panels.MOTIONEFFECTS_PT_object.draw(panel, ctx)
        group = getattr(e, props.group_attr(type_id))
        drawn = {x[2] for x in log if x[0] in ("prop", "id") and x[1] == group}
        assert ("prop", e, "relative_to") in log, type_id    # Motion Relative to
        for p in get_effect(type_id).params:
            if p.kind == "CURVE":
                # the add operator made the helper node, so the real curve widget is drawn
                assert ("curve", props.curve_node(e, type_id, p.name), "mapping") in log
            else:
                assert p.name in drawn, (type_id, p.name)
        assert ("list", "MOTIONEFFECTS_UL_effects") in log
    with bpy.context.temp_override(object=ob, active_object=ob):
        bpy.ops.motion_effects.effect_move(direction="UP")
        assert [x.type for x in ob.motion_effects.effects] == ["MOTION_BLUR", "STROBOSCOPIC", "SPEED_LINES"]
        ob.motion_effects.active_index = 0
        bpy.ops.motion_effects.effect_remove()
    assert [x.type for x in ob.motion_effects.effects] == ["STROBOSCOPIC", "SPEED_LINES"]
    # the removed entry's curve node went with it
    assert len(bpy.data.node_groups[props.CURVE_GROUP].nodes) == 0
    log = []
    panels.MOTIONEFFECTS_PT_passes.draw(SimpleNamespace(layout=_Layout(log)), ctx)
    assert {x[2] for x in log if x[0] == "prop"} == {"use_pass_depth", "use_pass_instant", "use_pass_motion_blur",
                                                    "use_pass_speed_lines", "use_pass_stroboscopic",
                                                    "use_pass_time_shift",
                                                    "layer_holdout"}


def test_nan_positions_in_window_fall_back(empty_scene, monkeypatch):
    """A sample with NaN positions (e.g. a broken driver) inside the window: warning, instant fallback."""
    add_camera(empty_scene)
    ob = moving_cube(empty_scene, "Broken")
    add_effect(ob, "MOTION_BLUR", past=1.0)
    empty_scene.motion_effects.tao_samples_per_frame = 2
    empty_scene.frame_set(5)
    cache = SampleCache()
    bad = np.full((8, 3), np.nan)
    cache.put(empty_scene.name, "Broken", 4.5, meshes.Sample(np.eye(4), bad, None, 8, 12))
    monkeypatch.setattr(dg, "is_rigid_candidate", lambda o: False)   # read meshes, not matrices
    snap, warnings, stats = read(empty_scene, cache=cache)
    (o,) = snap.objects
    assert len(warnings) == 1 and "'Broken'" in warnings[0] and "NaN" in warnings[0]
    assert o.effects == [] and o.motion.n_samples == 1 and stats["objects"]["Broken"] == "INSTANT_FALLBACK"


def test_seed_vertex_group(empty_scene):
    add_camera(empty_scene)
    ob = moving_cube(empty_scene, "Seeded")
    vg = ob.vertex_groups.new(name=meshes.SEED_GROUP)
    vg.add([1, 6], 1.0, "REPLACE")
    vg.add([3], 0.0, "REPLACE")           # weight 0: not a seed
    add_effect(ob, "SPEED_LINES", past=2.0, seed_mode="VERTICES")
    empty_scene.frame_set(5)
    snap, _, _ = read(empty_scene)
    assert snap.objects[0].seed_vertices.tolist() == [1, 6]


def test_animation_render_reuses_samples(empty_scene, tmp_path):
    """An animation job evaluates each sample time once: 16 new times + restore for the first frame,
    then 3 + restore per frame (window 4 frames, 4 samples per frame, the current frame is free), and a
    reused frame is bit-identical to the same frame rendered alone."""
    from motion_effects.engine import final

    sliding_square_scene(empty_scene)
    s = empty_scene.render.image_settings
    set_media_type(s, "MULTI_LAYER_IMAGE")
    s.file_format = "OPEN_EXR_MULTILAYER"
    s.color_depth = "32"
    empty_scene.frame_start, empty_scene.frame_end = 3, 5
    empty_scene.render.filepath = str(tmp_path / "anim_")
    bpy.ops.render.render(animation=True)
    assert [(f, n) for f, n, _, _ in final.JOB_LOG] == [(3.0, 17), (4.0, 4), (5.0, 4)]
    anim = read_exr_layers(tmp_path / "anim_0005.exr")
    empty_scene.frame_set(5)
    still = render_to_exr(empty_scene, tmp_path / "still.exr")
    assert [(f, n) for f, n, _, _ in final.JOB_LOG] == [(5.0, 17)]
    for name in still:
        assert np.array_equal(anim[name], still[name]), name


def test_lit_scene_settings_reach_the_renderer(empty_scene, tmp_path):
    """Principled material lit by a sun, 4 pixel samples, Blackman-Harris, perspective camera,
    stroboscopic copies after a time shift: the settings arrive in the snapshot and F12 gives the pure
    renderer's pixels."""
    from motion_effects.effects.render import render

    add_camera(empty_scene, location=(0.0, -8.0, 3.0), rotation=(math.radians(70), 0.0, 0.0))
    bpy.ops.mesh.primitive_uv_sphere_add(segments=12, ring_count=6, radius=0.8)
    ball = bpy.context.object
    mat = new_material("Red")
    mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (0.8, 0.1, 0.1, 1.0)
    ball.data.materials.append(mat)
    key_location(ball, [(1, (-3.0, 0.0, 0.0)), (11, (3.0, 0.0, 0.0))])
    add_effect(ball, "TIME_SHIFT", magnitude=-0.5, max_shift=2.0)
    add_effect(ball, "STROBOSCOPIC", past=6.0, spacing=2.0)
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy = 4.0
    empty_scene.collection.objects.link(sun)
    st = empty_scene.motion_effects
    st.pixel_samples, st.filter_type, st.filter_width = 4, "BLACKMAN_HARRIS", 2.0
    empty_scene.frame_set(8)
    layers = render_to_exr(empty_scene, tmp_path / "lit.exr")
    snap, warnings, _ = read(empty_scene)
    assert warnings == []
    assert snap.camera.samples == 4 and snap.settings.filter == "BLACKMAN_HARRIS"
    assert snap.settings.filter_width == 2.0 and snap.lights[0].type == "SUN"
    (o,) = snap.objects
    assert [e.type_id for e in o.effects] == ["TIME_SHIFT", "STROBOSCOPIC"]
    # the lag widens the sampled range by max_shift: [8 - 6 - 2, 8]
    assert o.motion.times[0] == 0.0 and o.motion.times[-1] == 8.0
    pure = render(snap)
    assert set(layers) == set(pure) - {"Depth"}      # Depth is off by default
    for name, arr in layers.items():
        assert np.array_equal(arr, pure[name]), name
    assert layers["Stroboscopic"][:, :, 3].max() > 0.5
    red = layers["Combined"][:, :, 0] > 2 * layers["Combined"][:, :, 1] + 1e-3
    assert red.any()


def test_packed_and_generated_textures(empty_scene, tmp_path):
    add_camera(empty_scene)
    ob = add_square(empty_scene, "Tex")
    mat = new_material("T")
    src = bpy.data.images.new("src", 4, 2)
    src.pixels = [0.25] * 32
    src.filepath_raw = str(tmp_path / "src.png")
    src.file_format = "PNG"
    src.save()
    img = bpy.data.images.load(str(tmp_path / "src.png"))
    img.pack()
    (tmp_path / "src.png").unlink()              # only the packed bytes remain
    tex = mat.node_tree.nodes.new("ShaderNodeTexImage")
    tex.image = img
    mat.node_tree.links.new(tex.outputs["Color"], mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"])
    ob.data.materials.append(mat)
    snap, _, _ = read(empty_scene)
    path = snap.objects[0].material.base_color_texture
    assert path.endswith(".png") and open(path, "rb").read() == bytes(img.packed_file.data)
    # a generated image (no file) is read through its pixels, decoded as Blender decodes it
    gen = bpy.data.images.new("gen", 4, 2)
    px = np.array([[i / 7.0, j, 0.25, 1.0] for j in range(2) for i in range(4)], dtype=np.float32)
    gen.pixels.foreach_set(px.ravel())
    tex.image = gen
    snap, warnings, _ = read(empty_scene)
    assert not warnings
    path = snap.objects[0].material.base_color_texture
    ii, jj = np.meshgrid(np.arange(4), np.arange(2))
    uv = np.stack([(ii.ravel() + 0.5) / 4, (jj.ravel() + 0.5) / 2], axis=1)
    stored = np.round(px[:, :3] * 255.0) / 255.0              # a byte image keeps 8 bits
    got = TextureCache().rgb(path, uv)
    np.testing.assert_allclose(got, srgb_to_linear(stored), atol=1e-6)
    # Non-Color: data, not decoded (set before the pixels: it regenerates a generated image)
    data = bpy.data.images.new("data", 4, 2)
    data.colorspace_settings.name = "Non-Color"
    data.pixels.foreach_set(px.ravel())
    tex.image = data
    snap, _, _ = read(empty_scene)
    np.testing.assert_allclose(TextureCache().rgb(snap.objects[0].material.base_color_texture, uv), stored,
                               atol=1e-6)
    # an image that cannot be read: a warning naming the material; the object renders without it
    tex.image = bpy.data.images.new("bad", 2, 2)
    tex.image.source = "MOVIE"
    snap, warnings, _ = read(empty_scene)
    assert snap.objects[0].material.base_color_texture is None
    assert len(warnings) == 1 and warnings[0].startswith("material 'T': image 'bad'"), warnings


def test_layer_holdout_setting_reaches_the_renderer(empty_scene, tmp_path):
    """An instant (no-effect) square in front of a blurred one: with 'Hold Out Effect Layers' the
    MotionBlur layer is empty where the front square covers it; without, it shows the blur there."""
    from motion_effects.effects.render import render

    add_camera(empty_scene, ortho_scale=4.0)
    empty_scene.render.resolution_x, empty_scene.render.resolution_y = 16, 16
    empty_scene.render.resolution_percentage = 100
    back = add_square(empty_scene, "Back", size=2.0, z=0.0)
    back.data.materials.append(emission_material("B", (0.0, 1.0, 0.0)))
    key_location(back, [(1, (-0.5, 0.0, 0.0)), (5, (0.5, 0.0, 0.0))])
    add_effect(back, "MOTION_BLUR", past=4.0)
    front = add_square(empty_scene, "Front", size=1.0, z=1.0)
    front.data.materials.append(emission_material("F", (1.0, 0.0, 0.0)))
    empty_scene.frame_set(5)
    mid = (slice(7, 9), slice(7, 9))                     # the pixels the front square covers
    alone = render_to_exr(empty_scene, tmp_path / "alone.exr")
    assert alone["MotionBlur"][mid + (3,)].min() > 0.5
    empty_scene.motion_effects.layer_holdout = True
    held = render_to_exr(empty_scene, tmp_path / "held.exr")
    snap, _, _ = read(empty_scene)
    assert snap.settings.layer_holdout is True
    assert held["MotionBlur"][mid + (3,)].max() == 0.0
    assert np.array_equal(held["Combined"], alone["Combined"])
    pure = render(snap)
    assert np.array_equal(held["MotionBlur"], pure["MotionBlur"])


def test_material_reader_principled_mix_slots_and_one_warning_per_material(empty_scene):
    from motion_effects.effects.scene import MaterialSlots, MixMaterial
    add_camera(empty_scene)
    coat = new_material("Coated")
    p = coat.node_tree.nodes["Principled BSDF"]
    p.inputs["Coat Weight"].default_value = 0.5
    p.inputs["Metallic"].default_value = 0.25
    p.inputs["IOR"].default_value = 1.8
    p.inputs["Specular Tint"].default_value = (0.5, 0.6, 0.7, 1.0)
    p.distribution = "GGX"
    mix = new_material("Mixed")
    nt = mix.node_tree
    for n in list(nt.nodes):
        nt.nodes.remove(n)
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    m = nt.nodes.new("ShaderNodeMixShader")
    m.inputs["Fac"].default_value = 0.3
    d = nt.nodes.new("ShaderNodeBsdfDiffuse")
    d.inputs["Color"].default_value = (0.1, 0.2, 0.3, 1.0)
    e = nt.nodes.new("ShaderNodeEmission")
    e.inputs["Strength"].default_value = 2.0
    nt.links.new(d.outputs[0], m.inputs[1])
    nt.links.new(e.outputs[0], m.inputs[2])
    nt.links.new(m.outputs[0], out.inputs["Surface"])
    obs = []
    for k in range(2):       # two objects share the coated material: one warning
        bpy.ops.mesh.primitive_cube_add(size=1.0, location=(3.0 * k, 0.0, 0.0))
        ob = bpy.context.object
        ob.data.materials.append(coat)
        ob.data.materials.append(mix)
        for i, poly in enumerate(ob.data.polygons):
            poly.material_index = 1 if i < 2 else 0
        obs.append(ob)
    snap, warnings, _ = read(empty_scene)
    assert [w for w in warnings if "coat" in w] == ["material 'Coated': the Principled BSDF's coat is not rendered "
                                                    "(Coat Weight 0.5)"], warnings
    mat = snap.objects[0].material
    assert isinstance(mat, MaterialSlots) and len(mat.materials) == 2
    # each quad is two triangles that keep the quad's material index
    np.testing.assert_array_equal(mat.face_slot, [1, 1, 1, 1] + [0] * 8)
    c, x = mat.materials
    assert (c.metallic, c.ior, c.multiscatter) == (0.25, pytest.approx(1.8), False)
    assert c.specular_tint == pytest.approx((0.5, 0.6, 0.7))
    assert isinstance(x, MixMaterial) and x.factor == pytest.approx(0.3)
    assert x.a.shader == "DIFFUSE" and x.a.base_color == pytest.approx((0.1, 0.2, 0.3))
    assert x.b.shader == "EMISSION" and x.b.emission_strength == 2.0
