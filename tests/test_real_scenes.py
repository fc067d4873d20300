"""Scenes built from ordinary Blender objects and settings (issue 19 items 1, 3, 4, 5): curves, text,
surfaces and metaballs render from their evaluated meshes, hair and point clouds are skipped with a
warning, one bad object does not stop the frame, an offset Instant shows its own time, a zero-length
window is the instant."""
from __future__ import annotations

import math

import numpy as np
import pytest

import bpy
from blender_util import (add_camera, add_effect, add_square, addon, emission_material, empty_scene,  # noqa: F401
                          key_location, new_material, render_to_exr, scene_frame_set)

from motion_effects.engine import depsgraph as dg
from motion_effects.engine import final


def read(scene, **kw):
    return dg.read_scene(bpy.context.evaluated_depsgraph_get(), scene_frame_set(scene), **kw)


def top_scene(scene, w=64, h=48, scale=8.0):
    """An orthographic camera looking straight down at the z = 0 plane: x in [-4, 4], y in [-3, 3]
    at 64x48 (0.125 units per pixel), emission only, transparent film, pixel-centre samples."""
    scene.render.resolution_x, scene.render.resolution_y = w, h
    add_camera(scene, location=(0.0, 0.0, 10.0), ortho_scale=scale)
    scene.motion_effects.emission_only = True
    scene.motion_effects.filter_type = "BOX"
    scene.render.film_transparent = True


def pixel_centres(w=64, h=48, scale=8.0):
    """(H, W) world x and y of the pixel centres of top_scene (row 0 at the bottom)."""
    px = scale / w
    xs = -0.5 * scale + (np.arange(w) + 0.5) * px
    ys = -0.5 * h * px + (np.arange(h) + 0.5) * px
    return np.meshgrid(xs, ys)


def projected_mask(ob, w=64, h=48, scale=8.0):
    """(H, W) bool: pixel centres inside Blender's own evaluated mesh of ob seen from above (its
    triangles in world x, y), computed here by point-in-triangle tests, not by the renderer."""
    dgr = bpy.context.evaluated_depsgraph_get()
    ev = ob.evaluated_get(dgr)
    mesh = ev.to_mesh()
    try:
        mesh.calc_loop_triangles()
        m = np.array(ev.matrix_world)
        co = np.array([m @ np.array([*v.co, 1.0]) for v in mesh.vertices])[:, :2]
        tris = np.array([t.vertices[:] for t in mesh.loop_triangles])
    finally:
        ev.to_mesh_clear()
    X, Y = pixel_centres(w, h, scale)
    P = np.stack([X.ravel(), Y.ravel()], axis=1)
    inside = np.zeros(P.shape[0], bool)
    for a, b, c in co[tris]:
        d1 = (P[:, 0] - b[0]) * (a[1] - b[1]) - (a[0] - b[0]) * (P[:, 1] - b[1])
        d2 = (P[:, 0] - c[0]) * (b[1] - c[1]) - (b[0] - c[0]) * (P[:, 1] - c[1])
        d3 = (P[:, 0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (P[:, 1] - a[1])
        neg = (d1 < 0) | (d2 < 0) | (d3 < 0)
        pos = (d1 > 0) | (d2 > 0) | (d3 > 0)
        inside |= ~(neg & pos)
    return inside.reshape(h, w)


def bevelled_line(scene, name="Tube", x0=-0.5, x1=0.5, radius=0.5):
    """A straight poly curve along x from x0 to x1 with a round bevel of `radius`: from above, the
    rectangle [x0, x1] x [-radius, radius] (the bevel's circle has points at 0 and 90 degrees)."""
    cu = bpy.data.curves.new(name, "CURVE")
    cu.dimensions = "3D"
    sp = cu.splines.new("POLY")
    sp.points.add(1)
    sp.points[0].co = (x0, 0.0, 0.0, 1.0)
    sp.points[1].co = (x1, 0.0, 0.0, 1.0)
    cu.bevel_depth = radius
    cu.bevel_resolution = 4
    ob = bpy.data.objects.new(name, cu)
    scene.collection.objects.link(ob)
    ob.data.materials.append(emission_material(name + "Mat"))
    return ob


# -- item 1: every object Blender renders as triangles -------------------------------------------------

def test_bevelled_curve_renders_its_analytic_rectangle(empty_scene, tmp_path):
    top_scene(empty_scene)
    bevelled_line(empty_scene, x0=-2.0, x1=2.0, radius=0.5)
    layers = render_to_exr(empty_scene, tmp_path / "curve.exr")
    assert final.LAST_STATS.get("error") is None and final.LAST_STATS["warnings"] == []
    assert final.LAST_STATS["objects"] == {"Tube": "STATIC"}
    X, Y = pixel_centres()
    expect = (np.abs(X) < 2.0) & (np.abs(Y) < 0.5)           # 32 x 8 pixels
    alpha = layers["Combined"][:, :, 3]
    assert expect.sum() == 256
    assert np.array_equal(alpha, expect.astype(np.float32))
    assert np.array_equal(layers["Instant"][:, :, 3], alpha)
    snap, _, _ = read(empty_scene)
    assert [o.name for o in snap.objects] == ["Tube"]          # once, not also as its own mesh 'instance'


@pytest.mark.parametrize("kind", ["FONT", "META", "SURFACE"])
def test_text_metaball_surface_cover_their_evaluated_mesh(empty_scene, tmp_path, kind):
    top_scene(empty_scene)
    if kind == "FONT":
        bpy.ops.object.text_add(location=(-3.0, -1.0, 0.0))
        ob = bpy.context.object
        ob.data.body = "Mo"
        ob.data.size = 3.0
    elif kind == "META":
        bpy.ops.object.metaball_add(type="BALL", radius=2.0, location=(0.3, 0.0, 0.0))
        ob = bpy.context.object
    else:
        bpy.ops.surface.primitive_nurbs_surface_sphere_add(radius=2.0, location=(0.0, 0.2, 0.0))
        ob = bpy.context.object
    if kind == "META":   # F12 evaluates at the render resolution, the test's depsgraph at the viewport one
        ob.data.render_resolution = ob.data.resolution
    ob.data.materials.append(emission_material("W"))
    layers = render_to_exr(empty_scene, tmp_path / "ob.exr")
    assert final.LAST_STATS.get("error") is None and final.LAST_STATS["warnings"] == []
    assert list(final.LAST_STATS["objects"]) == [ob.name]
    expect = projected_mask(ob)
    alpha = layers["Combined"][:, :, 3]
    assert 150 < expect.sum() < 0.8 * expect.size
    assert np.array_equal(alpha > 0.5, expect)
    assert set(np.unique(alpha)) <= {0.0, 1.0}
    snap, _, _ = read(empty_scene)
    assert [o.name for o in snap.objects] == [ob.name]         # once, not also as its own mesh 'instance'


def test_metaball_family_is_one_mesh_on_its_basis(empty_scene):
    top_scene(empty_scene)
    bpy.ops.object.metaball_add(type="BALL", radius=1.0, location=(-0.6, 0.0, 0.0))
    basis = bpy.context.object
    bpy.ops.object.metaball_add(type="BALL", radius=1.0, location=(0.6, 0.0, 0.0))
    member = bpy.context.object
    assert (basis.name, member.name) == ("Mball", "Mball.001")
    snap, warnings, _ = read(empty_scene)
    assert [o.name for o in snap.objects] == ["Mball"] and warnings == []
    xs = snap.objects[0].motion.positions[0, :, 0]
    assert xs.min() < -1.0 and xs.max() > 1.0                 # both balls in the basis mesh
    # the family moving together (member parented to the basis): a metaball is never assumed rigid;
    # its polygonised mesh is read at every sample (and differs in the last bits: DEFORMING)
    member.parent = basis
    member.location = (1.2, 0.0, 0.0)
    key_location(basis, [(1, (-0.6, 0.0, 0.0)), (11, (3.4, 0.0, 0.0))])
    add_effect(basis, "MOTION_BLUR", past=2.0)
    empty_scene.frame_set(6)
    snap, warnings, stats = read(empty_scene)
    assert stats["objects"] == {"Mball": "DEFORMING"} and warnings == []
    m = snap.objects[0].motion
    assert m.n_samples == 9 and m.positions[-1, :, 0].mean() - m.positions[0, :, 0].mean() == pytest.approx(0.8)
    # the member moving on its own reshapes the basis mesh: read per sample, it changes its vertex
    # count (marching cubes), so the basis falls back to an instant render with a warning
    key_location(member, [(1, (1.2, 0.0, 0.0)), (11, (2.2, 0.0, 0.0))])
    snap, warnings, stats = read(empty_scene)
    assert stats["objects"] == {"Mball": "INSTANT_FALLBACK"}
    assert len(warnings) == 1 and "'Mball'" in warnings[0] and "vertex/face count changes" in warnings[0]
    # effects on a member are not used: say so, naming both
    add_effect(member, "SPEED_LINES", past=2.0)
    _, warnings, _ = read(empty_scene)
    assert len(warnings) == 2 and "'Mball.001'" in warnings[0] and "give them to 'Mball'" in warnings[0]


def _analytic_box_blur(past=4.0, frame=6.0, w=32, h=24):
    """Coverage of a unit square whose centre moves x = -2 + 0.4 (t - 1), box-blurred over
    [frame - past, frame], at the pixel centres of a 32x24 top view of x in [-4, 4] (the same oracle as
    test_blender_engine.analytic_box_blur)."""
    xs = -4.0 + (np.arange(w) + 0.5) * 0.25
    ys = -3.0 + (np.arange(h) + 0.5) * 0.25
    t0, t1 = frame - past, frame
    lo = np.maximum(t0, 1.0 + (xs - 0.5 + 2.0) / 0.4)
    hi = np.minimum(t1, 1.0 + (xs + 0.5 + 2.0) / 0.4)
    frac = np.clip(hi - lo, 0.0, None) / (t1 - t0)
    return (np.abs(ys) < 0.5)[:, None] * frac[None, :]


def test_moving_curve_gets_motion_blur_and_rigid_vs_deforming(empty_scene, tmp_path):
    """A bevelled curve 1 unit long with radius 0.5 (a unit square from above) sliding in x: its Motion
    Blur is the analytic box blur; its evaluated mesh is the same at every sample, so it is read as
    RIGID (provably: the sampled local meshes are equal), while an animated bevel makes it DEFORMING."""
    top_scene(empty_scene, w=32, h=24)
    tube = bevelled_line(empty_scene)
    key_location(tube, [(1, (-2.0, 0.0, 0.0)), (11, (2.0, 0.0, 0.0))])
    add_effect(tube, "MOTION_BLUR", past=4.0)
    empty_scene.frame_set(6)
    layers = render_to_exr(empty_scene, tmp_path / "blur.exr")
    assert final.LAST_STATS["objects"] == {"Tube": "RIGID"} and final.LAST_STATS["warnings"] == []
    assert np.abs(layers["MotionBlur"][:, :, 3] - _analytic_box_blur()).max() < 1e-6
    tube.data.bevel_depth = 0.3
    tube.data.keyframe_insert("bevel_depth", frame=1)
    tube.data.bevel_depth = 0.6
    tube.data.keyframe_insert("bevel_depth", frame=11)
    snap, warnings, stats = read(empty_scene)
    assert stats["objects"] == {"Tube": "DEFORMING"} and warnings == []
    width = [np.ptp(p[:, 1]) for p in snap.objects[0].motion.positions]
    assert width[-1] > width[0] + 0.05


def test_hair_point_cloud_and_particle_paths_warn_and_the_frame_goes_on(empty_scene, tmp_path):
    top_scene(empty_scene)
    sq = add_square(empty_scene, size=2.0)
    sq.data.materials.append(emission_material("W"))
    hair = bpy.data.hair_curves.new("HairData")
    hair.add_curves([4, 4])
    empty_scene.collection.objects.link(bpy.data.objects.new("Hair", hair))
    cloud = bpy.data.pointclouds.new("CloudData")
    empty_scene.collection.objects.link(bpy.data.objects.new("Cloud", cloud))
    grass = add_square(empty_scene, "Grass", size=1.0, z=-1.0)
    grass.location = (3.0, 2.0, 0.0)
    grass.modifiers.new("Fur", "PARTICLE_SYSTEM")
    grass.particle_systems[0].settings.type = "HAIR"             # Render As: Path by default
    layers = render_to_exr(empty_scene, tmp_path / "hair.exr")
    assert final.LAST_STATS.get("error") is None
    warnings = final.LAST_STATS["warnings"]
    assert len(warnings) == 3, warnings
    assert any("'Hair'" in w and "2 curves" in w and "not rendered" in w for w in warnings)
    assert any("'Cloud'" in w and "0 points" in w for w in warnings)
    assert any("'Grass'" in w and "particle system" in w and "paths" in w for w in warnings)
    X, Y = pixel_centres()
    alpha = layers["Combined"][:, :, 3]
    assert np.array_equal(alpha > 0.5, ((np.abs(X) < 1) & (np.abs(Y) < 1)) |
                          ((np.abs(X - 3) < 0.5) & (np.abs(Y - 2) < 0.5)))


# -- item 3: one bad object does not stop the frame ----------------------------------------------------

def test_nan_location_without_effects_is_left_out_of_every_frame(empty_scene, tmp_path):
    top_scene(empty_scene)
    sq = add_square(empty_scene, size=2.0)
    sq.data.materials.append(emission_material("W"))
    bpy.ops.mesh.primitive_cube_add(size=1.0)
    bad = bpy.context.object
    bad.name = "Lost"
    bad.location = (math.nan, 0.0, 0.0)
    empty_scene.frame_start, empty_scene.frame_end = 1, 2
    empty_scene.render.image_settings.file_format = "PNG"
    empty_scene.render.filepath = str(tmp_path / "anim_")
    bpy.ops.render.render(animation=True)
    assert [f for f, *_ in final.JOB_LOG] == [1.0, 2.0]          # the whole animation rendered
    assert final.LAST_STATS["objects"]["Lost"] == "SKIPPED"
    assert len(final.LAST_STATS["warnings"]) == 1 and "'Lost'" in final.LAST_STATS["warnings"][0]
    assert (tmp_path / "anim_0001.png").exists() and (tmp_path / "anim_0002.png").exists()
    # an instance (here of a collection, by an empty at a NaN location) is left out with a warning too
    bpy.data.objects.remove(bad)
    tile = add_square(empty_scene, "Tile")
    col = bpy.data.collections.new("Tiles")
    empty_scene.collection.children.link(col)
    empty_scene.collection.objects.unlink(tile)
    col.objects.link(tile)
    empty_scene.view_layers[0].layer_collection.children["Tiles"].exclude = True
    inst = bpy.data.objects.new("Inst", None)
    inst.instance_type = "COLLECTION"
    inst.instance_collection = col
    inst.location = (math.nan, 0.0, 0.0)
    empty_scene.collection.objects.link(inst)
    snap, warnings, _ = read(empty_scene)
    assert [o.name for o in snap.objects] == ["Square"]
    assert len(warnings) == 1 and "'Tile' (instanced by 'Inst')" in warnings[0] and "NaN" in warnings[0]


def test_zero_area_mesh_with_speed_lines_renders_without_effects(empty_scene, tmp_path):
    top_scene(empty_scene, w=32, h=24)
    flat = bpy.data.meshes.new("Flat")
    flat.from_pydata([(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (2.0, 0.0, 0.0)], [], [(0, 1, 2)])
    line = bpy.data.objects.new("Line", flat)
    empty_scene.collection.objects.link(line)
    key_location(line, [(1, (0.0, 0.0, 0.0)), (11, (3.0, 0.0, 0.0))])
    add_effect(line, "SPEED_LINES", past=3.0)
    sq = add_square(empty_scene)
    sq.data.materials.append(emission_material("W"))
    key_location(sq, [(1, (-2.0, 0.0, 0.0)), (11, (2.0, 0.0, 0.0))])
    add_effect(sq, "MOTION_BLUR", past=4.0)
    empty_scene.frame_set(6)
    layers = render_to_exr(empty_scene, tmp_path / "flat.exr")
    assert final.LAST_STATS.get("error") is None
    (w,) = final.LAST_STATS["warnings"]
    assert "'Line'" in w and "zero area" in w and "without effects" in w
    assert final.LAST_STATS["render"]["n_objects_instant"] == 1
    assert np.abs(layers["MotionBlur"][:, :, 3] - _analytic_box_blur()).max() < 1e-6
    assert layers["SpeedLines"][:, :, 3].max() == 0.0


def test_unreadable_texture_is_a_warning_not_a_failed_frame(empty_scene, tmp_path):
    top_scene(empty_scene, w=32, h=24)
    empty_scene.motion_effects.emission_only = False
    ob = add_square(empty_scene, "Tex", size=2.0)
    mat = new_material("T")
    tex = mat.node_tree.nodes.new("ShaderNodeTexImage")
    tex.image = bpy.data.images.new("gen", 2, 2)
    tex.image.source = "MOVIE"                      # a movie image without a file: nothing to read
    mat.node_tree.links.new(tex.outputs["Color"], mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"])
    ob.data.materials.append(mat)
    layers = render_to_exr(empty_scene, tmp_path / "tex.exr")
    assert final.LAST_STATS.get("error") is None
    (w,) = final.LAST_STATS["warnings"]
    assert "material 'T'" in w and "image 'gen' is a movie" in w and "without this texture" in w
    assert layers["Combined"][:, :, 3].max() == 1.0


def test_invalid_motion_data_leaves_one_object_out():
    """The pure renderer: an object whose MotionData went bad after it was built (NaN positions) is
    left out with a warning naming it; the others render."""
    from motion_effects.effects.render import render
    from motion_effects.effects.scene import Material, ObjectSnapshot, RenderSettings, SceneSnapshot
    from motion_effects.tao.camera import Camera, ortho_frame
    from motion_effects.tao.motion import MotionData

    cam = Camera(matrix_world=np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 10], [0, 0, 0, 1]], float),
                 width=8, height=6, frame=ortho_frame(8, 6, 8.0), projection="ORTHO", clip_start=0.1, clip_end=100.0)
    quad = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    good = MotionData("Good", faces, [1.0], quad[None])
    bad = MotionData("Bad", faces, [1.0], quad[None] + [2.0, 0.0, 0.0])
    bad.positions[0, 1, 0] = np.nan
    emit = Material(base_color=(0, 0, 0), emission=(1, 1, 1), emission_strength=1.0, emission_only=True)
    scene = SceneSnapshot(cam, [ObjectSnapshot("Good", good, emit), ObjectSnapshot("Bad", bad, emit)],
                          settings=RenderSettings(frame=1.0, transparent=True))
    stats = {}
    out = render(scene, stats=stats)
    assert len(scene.objects) == 2                                 # the caller's scene is unchanged
    assert len(stats["warnings"]) == 1 and "object 'Bad'" in stats["warnings"][0]
    assert stats["n_objects_instant"] == 1
    assert out["Combined"][:, :, 3].sum() == 4.0                   # Good's 2 x 2 pixels


# -- item 4: Instant with a time offset alone ----------------------------------------------------------

def test_instant_with_time_offset_shows_its_own_time(empty_scene, tmp_path):
    """A unit square moving x = (t - 1) * 0.4 - 2 with only an Instant effect, time_offset -4, at frame
    9: it shows where it was at frame 5 (x = -0.4), not at frame 9 (x = 1.2)."""
    top_scene(empty_scene, w=32, h=24)
    sq = add_square(empty_scene)
    sq.data.materials.append(emission_material("W"))
    key_location(sq, [(1, (-2.0, 0.0, 0.0)), (11, (2.0, 0.0, 0.0))])
    add_effect(sq, "INSTANT", time_offset=-4.0)
    empty_scene.frame_set(9)
    layers = render_to_exr(empty_scene, tmp_path / "inst.exr")
    assert final.LAST_STATS["warnings"] == [] and empty_scene.frame_current == 9
    X, Y = pixel_centres(32, 24)
    expect = (np.abs(X + 0.4) < 0.5) & (np.abs(Y) < 0.5)
    assert np.array_equal(layers["Instant"][:, :, 3], expect.astype(np.float32))
    for mode in ("UNIFORM", "ADAPTIVE"):
        empty_scene.motion_effects.tao_sampling = mode
        snap, warnings, stats = read(empty_scene)
        assert np.array_equal(snap.objects[0].motion.times, [5.0]) and warnings == [], mode
        assert snap.objects[0].motion.positions[0, :, 0].mean() == pytest.approx(-0.4), mode


# -- item 5: zero-length and negative windows ----------------------------------------------------------

@pytest.mark.parametrize("per_frame", [4, 1])
def test_zero_length_motion_blur_is_the_instant(empty_scene, tmp_path, per_frame):
    """Motion Blur with Past = Future = 0 renders the square at the current frame (coverage 1), in the
    MotionBlur layer and the combined image, alone or next to a windowed effect on the same object."""
    top_scene(empty_scene, w=32, h=24)
    empty_scene.motion_effects.tao_samples_per_frame = per_frame
    sq = add_square(empty_scene)
    sq.data.materials.append(emission_material("W"))
    key_location(sq, [(1, (-2.0, 0.0, 0.0)), (11, (2.0, 0.0, 0.0))])
    blur = add_effect(sq, "MOTION_BLUR")
    empty_scene.frame_set(6)                                       # x = 0
    X, Y = pixel_centres(32, 24)
    expect = ((np.abs(X) < 0.5) & (np.abs(Y) < 0.5)).astype(np.float32)
    layers = render_to_exr(empty_scene, tmp_path / "zero.exr")
    assert final.LAST_STATS["warnings"] == []
    assert np.array_equal(layers["MotionBlur"][:, :, 3], expect)
    assert np.array_equal(layers["Combined"][:, :, 3], expect)
    add_effect(sq, "STROBOSCOPIC", past=3.0)                       # now sampled over [3, 6]
    layers = render_to_exr(empty_scene, tmp_path / "zero2.exr")
    assert np.array_equal(layers["MotionBlur"][:, :, 3], expect)
    # a negative window typed in the UI (or set from Python) is stored as 0, as its description says
    blur.window_past = -2.0
    assert blur.window_past == 0.0
    rna = blur.bl_rna.properties["window_past"]
    assert "negative value" in rna.description and "stored as 0" in rna.description
