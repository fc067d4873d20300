"""Effect node trees and scripted effects through Blender (ui/nodes.py, engine/nodes.py): generated
node classes, reading a tree, identical pixels to the effect list, trust for scripted effects, saving
and reopening a .blend.  Renders are 32 x 24."""
from __future__ import annotations

import numpy as np
import pytest

import bpy
from blender_util import (add_camera, add_effect, add_square, addon, emission_material,  # noqa: F401
                          empty_scene, key_location, render_to_exr)

from motion_effects.effects import nodegraph, scripted
from motion_effects.engine import depsgraph as dg
from motion_effects.engine import final
from motion_effects.engine import nodes as en
from motion_effects.ui import nodes as un
from motion_effects.ui import properties as props


@pytest.fixture
def auto_run():
    """Set Auto Run Python Scripts for one test and restore it."""
    fp = bpy.context.preferences.filepaths
    old = fp.use_scripts_auto_execute

    def set_(on):
        fp.use_scripts_auto_execute = on
    yield set_
    fp.use_scripts_auto_execute = old


def sliding(scene, name="Square", y=0.0, move=True):
    """An emissive unit square; moving: x = -2 .. 2 over frames 1 .. 11, rendered at frame 6 under an
    orthographic camera looking down (0.25 units per pixel, x in [-4, 4], y in [-3, 3])."""
    if scene.camera is None:
        add_camera(scene, location=(0.0, 0.0, 10.0), ortho_scale=8.0)
    sq = add_square(scene, name=name)
    sq.location = (0.0, y, 0.0)
    sq.data.materials.append(emission_material(name + "Mat"))
    if move:
        key_location(sq, [(1, (-2.0, y, 0.0)), (11, (2.0, y, 0.0))])
    scene.motion_effects.emission_only = True
    scene.render.film_transparent = True
    scene.frame_set(6)
    return sq


def analytic_box_blur(past=4.0, frame=6.0):
    """(H, W) coverage of the sliding square under a box blur over [frame - past, frame]."""
    xs = -4.0 + (np.arange(32) + 0.5) * 0.25
    ys = -3.0 + (np.arange(24) + 0.5) * 0.25
    t0, t1 = frame - past, frame
    lo = np.maximum(t0, 1.0 + (xs - 0.5 + 2.0) / 0.4)
    hi = np.minimum(t1, 1.0 + (xs + 0.5 + 2.0) / 0.4)
    frac = np.clip(hi - lo, 0.0, None) / (t1 - t0)
    return (np.abs(ys) < 0.5)[:, None] * frac[None, :]


def new_tree(ob, name="Effects"):
    tree = bpy.data.node_groups.new(name, un.TREE_ID)
    out = tree.nodes.new(un.node_idname("OUTPUT"))
    ob.motion_effects.node_tree = tree
    return tree, out


def add_node(tree, type_id, **values):
    node = tree.nodes.new(un.node_idname(type_id))
    set_values(node, **values)
    return node


def set_values(node, **values):
    t = node.me_type()
    for k, v in values.items():
        sock = next((s for s in node.inputs if s.identifier == k), None)
        if sock is not None:
            sock.default_value = (tuple(v) + (1.0,)) if sock.bl_idname == "NodeSocketColor" else v
            continue
        p = t.prop(k)
        if p.kind == "CURVE":
            un.set_curve(node, k, v)
        else:
            setattr(node, un.prop_attr(t, p), v)


def sock(node, ident, outputs=False):
    return next(s for s in (node.outputs if outputs else node.inputs) if s.identifier == ident)


def link(tree, a, a_sock, b, b_sock):
    tree.links.new(sock(a, a_sock, True), sock(b, b_sock))


# -- registration and generated classes ---------------------------------------------------------------

def test_node_classes_generated_from_declarations(empty_scene):
    types = nodegraph.node_types()
    for tid, t in types.items():
        cls = bpy.types.Node.bl_rna_get_subclass_py(un.node_idname(tid))
        assert cls is not None and cls.is_registered and cls.bl_label == t.label
    tree = bpy.data.node_groups.new("T", un.TREE_ID)
    assert tree.bl_idname == "MotionEffectNodeTree" and tree.bl_rna.name == "Motion Effect Nodes"
    node = tree.nodes.new(un.node_idname("EFFECT_MOTION_BLUR"))
    decl = types["EFFECT_MOTION_BLUR"]
    assert [s.identifier for s in node.inputs] == [s.identifier for s in decl.inputs]
    assert [s.identifier for s in node.outputs] == ["effect"]
    assert sock(node, "opacity").default_value == 1.0 and sock(node, "opacity").bl_idname == "NodeSocketFloatFactor"
    # Non-socket settings are node properties; a CURVE setting has its widget's helper node.
    assert node.weight == "BOX" and un.helper(node, "curve_node") is not None
    # Parameters that cannot vary per fragment are drawn as plain values (node properties), not sockets.
    strobe = tree.nodes.new(un.node_idname("EFFECT_STROBOSCOPIC"))
    assert "spacing" not in [s.identifier for s in strobe.inputs] and strobe.spacing == 2.0
    assert "opacity" in [s.identifier for s in strobe.inputs]
    shift = tree.nodes.new(un.node_idname("EFFECT_TIME_SHIFT"))
    assert [s.identifier for s in shift.inputs] == [] and shift.magnitude == -1.0 and shift.max_shift == 10.0
    assert sock(tree.nodes.new(un.node_idname("OUTPUT")), "effects").is_multi_input
    # The object namespace has the node tree pointer, restricted to this tree type.
    ob = add_square(empty_scene)
    ob.motion_effects.node_tree = tree
    assert ob.motion_effects.node_tree == tree
    # The pointer's poll filters the UI only; a wrong tree type set from Python is a clear error.
    ob.motion_effects.node_tree = bpy.data.node_groups.new("S", "ShaderNodeTree")
    with pytest.raises(dg.SceneReadError, match="'S' is a ShaderNodeTree.*Motion Effect Nodes"):
        en.effects_from_object(ob)
    # The Add menu: one submenu per category, each listing that category's nodes.
    assert all(hasattr(bpy.types, f"NODE_MT_motion_effects_{c.lower()}") for c, _ in un.CATEGORIES)


def test_each_node_owns_its_helper_and_removing_frees_it(empty_scene):
    tree = bpy.data.node_groups.new("T", un.TREE_ID)
    a = add_node(tree, "FLOAT_CURVE", curve=((0.0, 0.25), (1.0, 0.75)))
    b = tree.nodes.new(un.node_idname("FLOAT_CURVE"))
    c = tree.nodes.new(un.node_idname("COLOR_RAMP"))
    group = bpy.data.node_groups[props.CURVE_GROUP]
    names = [a.curve_node, b.curve_node, c.elements_node]
    assert len(set(names)) == 3 and all(n in group.nodes for n in names)
    assert en.curve_points(un.helper(a, "curve_node").mapping) == ((0.0, 0.25), (1.0, 0.75))
    assert en.curve_points(un.helper(b, "curve_node").mapping) == ((0.0, 0.0), (1.0, 1.0))
    tree.nodes.remove(a)
    assert [n in group.nodes for n in names] == [False, True, True]


# -- reading a tree ----------------------------------------------------------------------------------

def test_graph_from_tree_reads_values_links_reroutes_and_order(empty_scene):
    ob = add_square(empty_scene)
    tree, out = new_tree(ob)
    blur = add_node(tree, "EFFECT_MOTION_BLUR", weight="CUSTOM", curve=((0.0, 0.0), (0.5, 2.0), (1.0, 0.5)),
                    window_past=6.0, opacity=0.75)
    inst = add_node(tree, "EFFECT_INSTANT", time_offset=-1.0)
    frag = add_node(tree, "FRAGMENT")
    ramp = add_node(tree, "COLOR_RAMP")
    reroute = tree.nodes.new("NodeReroute")
    link(tree, blur, "effect", out, "effects")
    link(tree, inst, "effect", out, "effects")
    tree.links.new(sock(frag, "speed", True), reroute.inputs[0])
    tree.links.new(reroute.outputs[0], sock(ramp, "factor"))
    link(tree, ramp, "color", blur, "emit_color")
    d = en.graph_from_tree(tree)
    by = {n.name: n for n in d.nodes}
    assert by[blur.name].values["curve"] == ((0.0, 0.0), (0.5, 2.0), (1.0, 0.5))
    assert by[blur.name].values["opacity"] == 0.75 and by[blur.name].values["window_past"] == 6.0
    assert by[inst.name].values["time_offset"] == -1.0
    assert by[ramp.name].values["elements"] == ((0.0, (0.0, 0.0, 0.0, 1.0)), (1.0, (1.0, 1.0, 1.0, 1.0)))
    assert nodegraph.LinkDesc(frag.name, "speed", ramp.name, "factor") in d.links     # through the reroute
    order = [l.from_node for l in d.links if l.to_node == out.name]
    assert order == [l.from_node.name for l in sock(out, "effects").links]            # top to bottom
    eff = nodegraph.compile_graph(d).instances()
    assert [e.type_id for e in eff] == [{blur.name: "MOTION_BLUR", inst.name: "INSTANT"}[n] for n in order]


def test_editing_the_tree_invalidates_the_compiled_cache(empty_scene):
    ob = add_square(empty_scene)
    tree, out = new_tree(ob)
    blur = add_node(tree, "EFFECT_MOTION_BLUR", window_past=4.0)
    link(tree, blur, "effect", out, "effects")
    nodegraph.clear_cache()
    c0 = nodegraph.stats["compiled"]
    assert en.effects_from_object(ob)[0].params["opacity"] == 1.0
    en.effects_from_object(ob)
    assert nodegraph.stats["compiled"] == c0 + 1                      # unchanged tree: cache hit
    sock(blur, "opacity").default_value = 0.4
    assert en.effects_from_object(ob)[0].params["opacity"] == pytest.approx(0.4)
    blur.weight = "RAMP"
    assert en.effects_from_object(ob)[0].params["weight"] == "RAMP"
    h = un.helper(blur, "curve_node")
    h.mapping.curves[0].points[0].location = (0.0, 0.25)             # editing the curve widget
    h.mapping.update()
    assert en.effects_from_object(ob)[0].params["curve"][0] == (0.0, 0.25)
    assert nodegraph.stats["compiled"] == c0 + 4


def test_invalid_tree_error_names_object_tree_node_and_socket(empty_scene):
    ob = add_square(empty_scene)
    tree, out = new_tree(ob, "Broken")
    with pytest.raises(dg.SceneReadError, match="object 'Square', node tree 'Broken'.*'Effect Output' socket "
                                               "'Effects' must be linked"):
        en.effects_from_object(ob)
    m1 = add_node(tree, "MATH")
    m2 = add_node(tree, "MATH")
    blur = add_node(tree, "EFFECT_MOTION_BLUR")
    link(tree, blur, "effect", out, "effects")
    link(tree, m1, "value", m2, "a")
    link(tree, m2, "value", m1, "a")
    link(tree, m2, "value", blur, "coverage_factor")
    # Blender itself marks the link that closes the cycle invalid; either way the error names it.
    with pytest.raises(dg.SceneReadError, match=r"node 'Math(\.001)?' socket 'A'.*cycle"):
        en.effects_from_object(ob)


# -- identical pixels ----------------------------------------------------------------------------------

CASES = {
    "INSTANT": [("INSTANT", 0.0, 0.0, {"time_offset": -1.5, "opacity": 0.8})],
    "MOTION_BLUR": [("MOTION_BLUR", 4.0, 1.0, {"weight": "CUSTOM", "curve": ((0.0, 0.2), (0.5, 1.4), (1.0, 0.3))})],
    "SPEED_LINES": [("SPEED_LINES", 5.0, 0.0, {"width": 0.2, "length": 5.0, "seed_count": 6})],
    "STROBOSCOPIC": [("STROBOSCOPIC", 5.0, 0.0, {"spacing": 1.5, "time_falloff": 0.5})],
    "TIME_SHIFT": [("TIME_SHIFT", 0.0, 0.0, {"magnitude": -4.0, "max_shift": 2.0}),
                   ("STROBOSCOPIC", 5.0, 0.0, {"spacing": 1.5})],
}


@pytest.mark.parametrize("case", list(CASES))
def test_node_tree_renders_identical_pixels_to_effect_list(empty_scene, tmp_path, case):
    sq = sliding(empty_scene)
    for type_id, past, future, params in CASES[case]:
        add_effect(sq, type_id, past=past, future=future, **params)
    ref = render_to_exr(empty_scene, tmp_path / "list.exr")
    tree, out = new_tree(sq)       # replaces the list (which stays, unused)
    made = [add_node(tree, "EFFECT_" + type_id, window_past=past, window_future=future, **params)
            for type_id, past, future, params in CASES[case]]
    # A multi-input socket lists its newest link on top, and effects run top to bottom (the list's
    # order), so link the last effect first.
    for n in reversed(made):
        link(tree, n, "effect", out, "effects")
    assert [l.from_node.name for l in sock(out, "effects").links] == [n.name for n in made]
    got = render_to_exr(empty_scene, tmp_path / "nodes.exr")
    layer = {"TIME_SHIFT": "Stroboscopic"}.get(case, case.title().replace("_", ""))
    assert ref["Combined"][:, :, 3].max() > 0
    assert set(got) == set(ref)
    for name in ref:
        assert np.array_equal(got[name], ref[name]), name
    assert np.array_equal(got[layer], ref[layer])


def fig8a_tree(ob):
    """Paper Fig. 8a with nodes only: the weighted blur of the rod plus a crisp copy at the current frame."""
    tree, out = new_tree(ob, "Fig8a")
    blur = add_node(tree, "EFFECT_MOTION_BLUR", weight="CUSTOM", curve=((0.0, 0.0), (1.0, 1.0)),
                    window_past=4.0, opacity=0.8)
    crisp = add_node(tree, "EFFECT_INSTANT")
    link(tree, blur, "effect", out, "effects")
    link(tree, crisp, "effect", out, "effects")
    return tree


def test_fig8a_tree_renders_like_its_effect_list(empty_scene, tmp_path):
    sq = sliding(empty_scene)
    add_effect(sq, "MOTION_BLUR", past=4.0, weight="CUSTOM", curve=((0.0, 0.0), (1.0, 1.0)), opacity=0.8)
    add_effect(sq, "INSTANT")
    ref = render_to_exr(empty_scene, tmp_path / "list.exr")
    fig8a_tree(sq)
    got = render_to_exr(empty_scene, tmp_path / "nodes.exr")
    for name in ref:
        assert np.array_equal(got[name], ref[name]), name
    # The crisp copy is fully opaque where the square is now (x in [-0.5, 0.5] at frame 6).
    assert np.all(got["Instant"][10:14, 14:18, 3] == 1.0)
    assert 0.0 < got["MotionBlur"][12, 8, 3] < 0.8


def test_tree_saved_in_blend_renders_after_reopening(empty_scene, tmp_path):
    sq = sliding(empty_scene)
    tree = fig8a_tree(sq)
    blur = next(n for n in tree.nodes if n.me_type_id == "EFFECT_MOTION_BLUR")
    un.helper(blur, "curve_node").mapping.curves[0].points[0].location = (0.0, 0.125)
    before = render_to_exr(empty_scene, tmp_path / "before.exr")
    path = str(tmp_path / "nodes.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=path)
    scene = bpy.context.scene
    ob = scene.objects["Square"]
    assert ob.motion_effects.node_tree is not None and ob.motion_effects.node_tree.name == "Fig8a"
    blur = next(n for n in ob.motion_effects.node_tree.nodes if n.me_type_id == "EFFECT_MOTION_BLUR")
    eff = {e.type_id: e for e in en.effects_from_object(ob)}
    assert eff["MOTION_BLUR"].params["curve"] == ((0.0, 0.125), (1.0, 1.0)) and eff["MOTION_BLUR"].window_past == 4.0
    after = render_to_exr(scene, tmp_path / "after.exr")
    for name in before:
        assert np.array_equal(after[name], before[name]), name


# -- scripted effects ----------------------------------------------------------------------------------

BOX_SCRIPT = '''
PARAMS = [Param("gain", "FLOAT", 1.0, "Scales the coverage", min=0.0, max=1.0)]

def program(frags, ctx):
    # A box-weighted blur written as a script: coverage = time inside the window / window length.
    lo, hi = ctx.window
    a = np.maximum(frags.time - 0.5 * frags.duration, lo)
    b = np.minimum(frags.time + 0.5 * frags.duration, hi)
    idx = np.flatnonzero(frags.visible & (frags.time >= lo) & (frags.time <= hi))
    cov = np.clip(b[idx] - a[idx], 0.0, None) / (hi - lo) * ctx.params["gain"]
    return Emitted(idx, ctx.shade(frags.take(idx)), cov, frags.depth[idx])
'''


def scripted_scene(scene, use_tree=True):
    """Square A (moving, the scripted blur) and square B (static, no effects) above it."""
    a = sliding(scene, "A")
    sliding(scene, "B", y=2.0, move=False)
    text = bpy.data.texts.new("box_blur.py")
    text.from_string(BOX_SCRIPT)
    if use_tree:
        tree, out = new_tree(a, "Scripted")
        node = add_node(tree, "EFFECT_SCRIPTED", window_past=4.0)
        node.text = text
        link(tree, node, "effect", out, "effects")
    else:
        add_effect(a, "SCRIPTED", past=4.0, text=text.name)
    return a


@pytest.mark.parametrize("use_tree", [True, False], ids=["node", "entry"])
def test_scripted_effect_runs_in_trusted_file(empty_scene, tmp_path, auto_run, use_tree):
    auto_run(True)
    scripted_scene(empty_scene, use_tree)
    layers = render_to_exr(empty_scene, tmp_path / "s.exr")
    alpha = layers["Combined"][:, :, 3]
    box = analytic_box_blur()
    rows_a = slice(10, 14)
    assert np.abs(alpha[rows_a] - box[rows_a]).max() < 1e-6
    assert np.all(alpha[18:22, 14:18] == 1.0)        # B: instant render
    assert un.script_trust()[0]


@pytest.mark.parametrize("use_tree", [True, False], ids=["node", "entry"])
def test_scripted_effect_blocked_with_auto_run_off(empty_scene, tmp_path, auto_run, use_tree):
    auto_run(False)
    scripted_scene(empty_scene, use_tree)
    ok, reason = un.script_trust()
    assert not ok and "Auto Run Python Scripts is off" in reason
    layers = render_to_exr(empty_scene, tmp_path / "s.exr")
    alpha = layers["Combined"][:, :, 3]
    # A's scripted effect is left out: A has no effect left, so it renders like any object without
    # effects (the instant render: the unit square at x in [-0.5, 0.5], columns 14..17), not blurred.
    inst = np.zeros((4, 32))
    inst[:, 14:18] = 1.0
    assert np.array_equal(alpha[10:14], inst)
    assert np.all(alpha[18:22, 14:18] == 1.0)        # everything else renders
    # The render's warnings (reported through RenderEngine.report) say which effect and why.
    assert any("object 'A'" in w and "box_blur.py" in w and "skipped" in w and "Auto Run" in w
               for w in final.LAST_STATS["warnings"]), final.LAST_STATS["warnings"]
    assert scripted.loaded_script("box_blur.py") is None


def test_scripted_effect_error_names_text_and_line(empty_scene, auto_run):
    auto_run(True)
    a = scripted_scene(empty_scene)
    bpy.data.texts["box_blur.py"].from_string("def program(frags, ctx):\n    return (\n")
    with pytest.raises(dg.SceneReadError, match=r"Text 'box_blur.py', line 2"):
        en.effects_from_object(a)


def test_excluded_path_and_command_line_follow_blenders_rule():
    allowed = scripted.scripts_allowed
    assert allowed(use_auto_execute=True, blend_path="/p/a.blend")[0]
    assert not allowed(use_auto_execute=True, excluded=[("/p/", False)], blend_path="/p/a.blend")[0]
    assert not allowed(use_auto_execute=True, excluded=[("*/secret/*", True)], blend_path="/x/secret/a.blend")[0]
    assert allowed(use_auto_execute=True, excluded=[("/q/", False)], blend_path="/p/a.blend")[0]
    # -y overrides the preference and the excluded paths; -Y forbids; the last one given wins.
    assert allowed(use_auto_execute=False, excluded=[("/p/", False)], blend_path="/p/a.blend", argv=["blender", "-y"])[0]
    assert not allowed(use_auto_execute=True, argv=["blender", "-y", "-Y"])[0]
    assert allowed(use_auto_execute=True, argv=["blender", "--", "-Y"])[0]      # a script's own argument
    assert not allowed(use_auto_execute=True, autoexec_fail=True, autoexec_fail_message="Driver 'x'")[0]
    assert not allowed(use_auto_execute=True, excluded=[("C:\\Users\\", False)], blend_path="c:\\users\\a.blend",
                       windows=True)[0]


def test_linked_coverage_field_renders_scaled_coverage(empty_scene, tmp_path):
    """A linked field makes the entry a ProgramInstance, which the effect runner runs: the blur's
    coverage is scaled by the field (0.5 here, exactly)."""
    sq = sliding(empty_scene)
    tree, out = new_tree(sq)
    blur = add_node(tree, "EFFECT_MOTION_BLUR", window_past=4.0)
    half = add_node(tree, "VALUE", value=0.5)
    link(tree, blur, "effect", out, "effects")
    link(tree, half, "value", blur, "coverage_factor")
    assert isinstance(en.effects_from_object(sq)[0], nodegraph.ProgramInstance)
    layers = render_to_exr(empty_scene, tmp_path / "f.exr")
    assert np.abs(layers["MotionBlur"][:, :, 3] - 0.5 * analytic_box_blur()).max() < 1e-6


def test_linked_parameter_renders_per_fragment_values(empty_scene, tmp_path):
    """Instant Opacity linked to (world x > 0) * 0.5 + 0.25 through Vector Math and Math nodes: at frame 6
    the square covers x in [-0.5, 0.5] (pixel columns 14..17, column edges on x = 0), so its left
    half has alpha 0.25 and its right half 0.75, exactly."""
    sq = sliding(empty_scene)
    tree, out = new_tree(sq)
    frag = add_node(tree, "FRAGMENT")
    dot = add_node(tree, "VECTOR_MATH", operation="DOT_PRODUCT")
    sock(dot, "b").default_value = (1.0, 0.0, 0.0)
    step = add_node(tree, "MATH", operation="GREATER_THAN", b=0.0)
    ramp = add_node(tree, "MATH", operation="MULTIPLY_ADD", b=0.5, c=0.25)
    inst = add_node(tree, "EFFECT_INSTANT")
    link(tree, frag, "position", dot, "a")
    link(tree, dot, "value", step, "a")
    link(tree, step, "value", ramp, "a")
    link(tree, ramp, "value", inst, "opacity")
    link(tree, inst, "effect", out, "effects")
    got = render_to_exr(empty_scene, tmp_path / "p.exr")
    alpha = got["Instant"][:, :, 3]
    want = np.zeros((24, 32))
    want[10:14, 14:16] = 0.25
    want[10:14, 16:18] = 0.75
    assert np.abs(alpha - want).max() < 1e-6
    # Emission-only white SHADE: premultiplied colour equals alpha.
    assert np.abs(got["Instant"][:, :, 0] - want).max() < 1e-6



def test_linked_color_parameter_renders_per_fragment_colors(empty_scene, tmp_path):
    """A Stroboscopic copy at the current frame only (no past window) in Color mode, its Color linked to the
    world position: the colour clamps to its declared range [0, 1e6], so red = max(x, 0) and green =
    max(y, 0), linear inside every pixel (the kink x = 0 is a column edge): each pixel holds the value
    at its centre."""
    sq = sliding(empty_scene)
    tree, out = new_tree(sq)
    frag = add_node(tree, "FRAGMENT")
    strobe = add_node(tree, "EFFECT_STROBOSCOPIC", spacing=1.5, color_mode="COLOR")
    link(tree, frag, "position", strobe, "color")
    link(tree, strobe, "effect", out, "effects")
    got = render_to_exr(empty_scene, tmp_path / "c.exr")["Stroboscopic"]
    xs = -4.0 + (np.arange(32) + 0.5) * 0.25
    ys = -3.0 + (np.arange(24) + 0.5) * 0.25
    inside = (np.abs(ys) < 0.5)[:, None] & (np.abs(xs) < 0.5)[None, :]
    assert np.abs(got[:, :, 3] - inside).max() < 1e-6
    assert np.abs(got[:, :, 0] - inside * np.maximum(xs, 0.0)[None, :]).max() < 1e-6
    assert np.abs(got[:, :, 1] - inside * np.maximum(ys, 0.0)[:, None]).max() < 1e-6
    assert np.abs(got[:, :, 2]).max() < 1e-6 and got[:, :, 0].max() > 0.3


def test_node_from_a_file_where_spacing_was_a_socket(empty_scene):
    """Strobe Spacing used to be a socket: an old node's socket value is still read, and a link into it
    is an error naming the object, tree, node and socket."""
    sq = sliding(empty_scene)
    tree, out = new_tree(sq)
    strobe = add_node(tree, "EFFECT_STROBOSCOPIC", window_past=5.0)
    old = strobe.inputs.new("NodeSocketFloat", "Spacing", identifier="spacing")
    old.default_value = 0.75
    link(tree, strobe, "effect", out, "effects")
    assert en.effects_from_object(sq)[0].params["spacing"] == 0.75
    strobe.spacing = 1.25        # once set on the node, the setting wins
    assert en.effects_from_object(sq)[0].params["spacing"] == 1.25
    frag = add_node(tree, "FRAGMENT")
    link(tree, frag, "age", strobe, "spacing")
    with pytest.raises(dg.SceneReadError, match=r"object 'Square', node tree 'Effects': node 'Stroboscopic' "
                                                r"\(Stroboscopic\) socket 'Spacing' is linked to 'Fragment', but "
                                                r"'Spacing' cannot vary per fragment"):
        en.effects_from_object(sq)


class _Layout:
    """A stand-in for bpy.types.UILayout that checks every property a draw call names exists."""

    def __init__(self, calls):
        self.calls = calls

    def _check(self, data, attr):
        assert attr in data.bl_rna.properties, f"{data!r} has no property '{attr}'"

    def prop(self, data, attr, **kw):
        self._check(data, attr)
        self.calls.append(("prop", attr))

    def template_ID(self, data, attr, **kw):
        self._check(data, attr)
        self.calls.append(("template_ID", attr))

    def template_curve_mapping(self, data, attr, **kw):
        self._check(data, attr)
        self.calls.append(("curve", data.name))

    def template_color_ramp(self, data, attr, **kw):
        self._check(data, attr)
        self.calls.append(("ramp", data.name))

    def label(self, text="", **kw):
        self.calls.append(("label", text))

    def column(self, **kw):
        return self

    row = column


def test_node_buttons_and_panel_draw_name_real_properties(empty_scene, auto_run):
    tree = bpy.data.node_groups.new("T", un.TREE_ID)
    for tid in nodegraph.node_types():
        calls = []
        node = tree.nodes.new(un.node_idname(tid))
        node.draw_buttons(bpy.context, _Layout(calls))
        t = node.me_type()
        shown = {c[1] for c in calls if c[0] in ("prop", "template_ID")}
        want = {un.prop_attr(t, p) for p in t.props if p.kind != "CURVE" and not un.is_ramp(t, p)
                and not (tid == "COLOR_RAMP" and p.name == "interpolation")}
        assert shown == want, tid
        assert sum(c[0] in ("curve", "ramp") for c in calls) == sum(p.kind == "CURVE" or un.is_ramp(t, p)
                                                                   for p in t.props), tid
    # The panel line for a scripted effect that will not run.
    auto_run(False)
    a = scripted_scene(empty_scene)
    bpy.context.view_layer.objects.active = a
    calls = []
    panel = type("P", (), {"layout": _Layout(calls)})()
    un.MOTIONEFFECTS_PT_object_nodes.draw(panel, type("C", (), {"object": a})())
    assert ("label", "Scripted effect 'box_blur.py' will not run") in calls
    assert any(c[0] == "label" and "Auto Run Python Scripts is off" in c[1] for c in calls)
