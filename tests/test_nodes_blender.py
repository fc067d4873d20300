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
    ok, reason = en.scripts_trusted()          # asks Blender
    assert not ok and "Auto Run Python Scripts is off" in reason
    assert un.script_trust() == (ok, reason)  # what the panel shows: the same answer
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


def test_trust_reason_follows_blenders_answer(tmp_path):
    """scripts_allowed follows Blender's answer (runs_drivers) alone; the preference and the excluded
    paths only word the reason.  Nothing is read from a command line."""
    allowed = scripted.scripts_allowed
    assert allowed(runs_drivers=True, use_auto_execute=True)[0]
    assert allowed(runs_drivers=True, use_auto_execute=False)[0]          # trusted open, or blender -y
    assert not allowed(runs_drivers=False, use_auto_execute=True)[0]      # untrusted open, or -Y
    assert not allowed(runs_drivers=None, use_auto_execute=True)[0]       # not asked yet: no
    ok, why = allowed(runs_drivers=False, use_auto_execute=False)
    assert not ok and "Auto Run Python Scripts is off" in why
    p_dir, q_dir = f"{tmp_path / 'p'}/", f"{tmp_path / 'q'}/"
    blend = str(tmp_path / "p" / "a.blend")
    ok, why = allowed(runs_drivers=False, use_auto_execute=True, excluded=[(p_dir, False)], blend_path=blend)
    assert not ok and f"excluded path '{p_dir}'" in why
    ok, why = allowed(runs_drivers=False, use_auto_execute=True, excluded=[("*/secret/*", True)],
                      blend_path=str(tmp_path / "x" / "secret" / "a.blend"))
    assert not ok and "excluded path '*/secret/*'" in why
    ok, why = allowed(runs_drivers=False, use_auto_execute=True, excluded=[(q_dir, False)], blend_path=blend)
    assert not ok and "Trusted Source" in why and "excluded" not in why
    ok, why = allowed(runs_drivers=False, use_auto_execute=True, excluded=[("C:\\Users\\", False)],
                      blend_path="c:\\users\\a.blend", windows=True)
    assert "excluded path" in why


def test_last_answer_is_per_file_and_follows_preference_changes():
    """What the render thread of an interactive render and the panels use: the last answer, for the
    open file only; a preference changed since then decides alone (Blender sets its flag to it)."""
    scripted.file_loaded()
    assert scripted.known_trust(True) is None
    scripted.record_check(True, pref=False)           # e.g. opened with Trusted Source, preference off
    assert scripted.known_trust(False) is True
    assert scripted.known_trust(True) is True
    scripted.record_check(False, pref=True)           # e.g. opened without Trusted Source
    assert scripted.known_trust(True) is False
    assert scripted.known_trust(False) is False
    scripted.file_loaded()
    assert scripted.known_trust(True) is None


def test_trust_from_another_thread_uses_the_last_answer(empty_scene, auto_run):
    """Off the main thread (an F12 render's thread) Blender cannot be asked: the last answer for this
    file is used, and without one scripted effects do not run."""
    import threading
    from motion_effects.engine import trust
    auto_run(True)
    got = []
    t = threading.Thread(target=lambda: got.append(trust.script_trust()))
    scripted.file_loaded()
    t.start()
    t.join()
    assert not got[0][0] and "not been asked" in got[0][1]
    assert trust.script_trust()[0]                    # the main thread asks Blender (and records it)
    t = threading.Thread(target=lambda: got.append(trust.script_trust()))
    t.start()
    t.join()
    assert got[1][0]


def test_preference_change_drops_the_last_answer_and_asks_again(empty_scene, auto_run):
    """What the message bus delivers when Auto Run Python Scripts changes (the interactive Blender's
    event loop calls engine.trust._pref_changed): a change and its undo cannot revive a stale answer.
    Asking leaves the open file as it was."""
    from motion_effects.engine import trust
    auto_run(False)
    scripted_scene(empty_scene)
    scripted.record_check(True, pref=False)           # stale: say, trusted before an on / off toggle
    assert scripted.known_trust(False) is True
    before = (sorted(bpy.data.scenes.keys()), sorted(bpy.data.objects.keys()), empty_scene.frame_current)
    trust._pref_changed()
    assert scripted.known_trust(False) is False
    assert (sorted(bpy.data.scenes.keys()), sorted(bpy.data.objects.keys()), empty_scene.frame_current) == before


def test_file_with_scripted_effects_is_checked_when_opened_and_when_changed(empty_scene, tmp_path, auto_run):
    """load_post asks Blender for a file with scripted effects (so an F12 render's thread finds an
    answer); a scene change that adds one asks too."""
    auto_run(True)
    scripted_scene(empty_scene)
    path = tmp_path / "scripted.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    assert scripted.known_trust(True) is True
    bpy.ops.wm.read_factory_settings(use_empty=True)
    auto_run(True)
    assert scripted.known_trust(True) is None         # a new file, not asked yet
    scene = bpy.context.scene
    scene.render.engine = "MOTION_EFFECTS"
    a = scripted_scene(scene, use_tree=False)
    a.update_tag()                                    # what editing the effect list in the UI does
    bpy.context.view_layer.update()                   # depsgraph_update_post
    assert scripted.known_trust(True) is True


# A file with a Python driver (custom property 'driver_ran': 1 when Blender runs it) and a scripted
# effect on A whose Text writes a marker file whenever its code runs.  The child process opens it
# under each case and renders; the scripted effect must run exactly when the driver runs.
_TRUST_CHILD = r'''
import importlib.util, json, os, sys
root, folder, marker = sys.argv[-3:]
spec = importlib.util.spec_from_file_location("motion_effects", os.path.join(root, "__init__.py"),
                                              submodule_search_locations=[root])
m = importlib.util.module_from_spec(spec); sys.modules["motion_effects"] = m; spec.loader.exec_module(m)
import bpy
m.register()
from motion_effects.engine.final import LAST_STATS
prefs = bpy.context.preferences
out = {}
for file, (name, pref, use_scripts, excluded) in json.loads(os.environ["TRUST_CASES"]):
    blend = os.path.join(folder, file)
    prefs.filepaths.use_scripts_auto_execute = pref
    while len(prefs.autoexec_paths):
        prefs.autoexec_paths.remove(prefs.autoexec_paths[0])
    if excluded:
        prefs.autoexec_paths.new().path = os.path.dirname(blend) + os.sep
    kw = {} if use_scripts is None else {"use_scripts": use_scripts}
    bpy.ops.wm.open_mainfile(filepath=blend, **kw)
    if os.path.exists(marker):
        os.remove(marker)
    bpy.ops.render.render()
    dg = bpy.context.evaluated_depsgraph_get()
    oracle = bpy.data.scenes["Oracle"]          # not shown in the window: its driver runs only now
    oracle.view_layers[0].update()
    b = bpy.data.objects["B"]
    out[file + ":" + name] = {"driver": b.evaluated_get(dg)["driver_ran"] == 1.0 if "driver_ran" in b else None,
                 "late_driver": oracle.evaluated_get(oracle.view_layers[0].depsgraph)["driver_ran"] == 1.0,
                 "script": os.path.exists(marker), "error": LAST_STATS.get("error"),
                 "warnings": LAST_STATS.get("warnings", [])}
print("REPORT " + json.dumps(out))
'''

# (name, Auto Run Python Scripts, open_mainfile use_scripts (None: not given), file under an excluded path)
_TRUST_CASES = [
    ("auto_run_off", False, None, False),
    ("auto_run_on", True, None, False),
    ("trusted_source_unticked_auto_run_on", True, False, False),
    ("trusted_source_ticked_auto_run_off", False, True, False),
    ("excluded_path_auto_run_on", True, None, True),
]


def test_scripted_effect_runs_exactly_when_blender_runs_the_files_python_driver(empty_scene, tmp_path, auto_run):
    """Child processes through bpy, each with '-y' among its arguments (Blender as a module never reads
    it): for every case the scripted effect runs iff the file's Python driver runs; Trusted Source
    unticked blocks both even with Auto Run on, ticked runs both with Auto Run off."""
    import json
    import os
    import pathlib
    import subprocess
    import sys
    root = pathlib.Path(__file__).resolve().parents[1]
    marker = tmp_path / "scripted_ran"
    scripted_scene(empty_scene)
    text = bpy.data.texts["box_blur.py"]
    # The marker is written when the Text's code runs at all: when it is loaded, and by every program call.
    touch = f"open({str(marker)!r}, 'w').close()"
    text.from_string(touch + "\n" + BOX_SCRIPT.replace("    lo, hi = ctx.window", f"    {touch}\n    lo, hi = ctx.window"))
    # Two files: a Python driver only on a second scene that no window shows (evaluated only after the
    # render, so Blender has blocked nothing before the scene is read), and the same driver also on B
    # (evaluated when the file is opened).
    folder = tmp_path / "trust"
    folder.mkdir()
    for owner, file in ((bpy.data.scenes.new("Oracle"), "late_driver.blend"),
                        (bpy.data.objects["B"], "drivers.blend")):
        owner["driver_ran"] = 0.0
        fc = owner.driver_add('["driver_ran"]')
        fc.driver.type = "SCRIPTED"
        fc.driver.expression = "bpy.app.version[0] > 0"     # attribute access: runs only when trusted
        assert not fc.driver.is_simple_expression
        bpy.ops.wm.save_as_mainfile(filepath=str(folder / file), copy=True)
    script = tmp_path / "child.py"
    script.write_text(_TRUST_CHILD)
    cases = [(f, c) for f in ("late_driver.blend", "drivers.blend") for c in _TRUST_CASES]
    env = dict(os.environ, TRUST_CASES=json.dumps(cases))
    proc = subprocess.run([sys.executable, str(script), "-y", str(root), str(folder), str(marker)],
                          capture_output=True, text=True, env=env, timeout=600)
    line = next((l for l in proc.stdout.splitlines() if l.startswith("REPORT ")), None)
    assert line is not None, proc.stdout[-3000:] + proc.stderr[-3000:]
    got = json.loads(line[len("REPORT "):])
    assert sorted(got) == sorted(f"{f}:{c[0]}" for f, c in cases)
    for key, case in got.items():
        assert case["error"] is None, (key, case)
        assert case["script"] == case["late_driver"], (key, case)
        assert case["driver"] in (None, case["late_driver"]), (key, case)
        if not case["script"]:
            assert any("scripted effect 'box_blur.py' skipped" in w for w in case["warnings"]), (key, case)
    for f, _ in cases:
        assert not got[f + ":auto_run_off"]["script"]                     # '-y' in sys.argv trusts nothing
        assert got[f + ":auto_run_on"]["script"]
        assert not got[f + ":trusted_source_unticked_auto_run_on"]["script"]
        assert got[f + ":trusted_source_ticked_auto_run_off"]["script"]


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
    a.update_tag()                      # as editing it in the UI: the scene update asks Blender
    bpy.context.view_layer.update()
    calls = []
    panel = type("P", (), {"layout": _Layout(calls)})()
    un.MOTIONEFFECTS_PT_object_nodes.draw(panel, type("C", (), {"object": a})())
    assert ("label", "Scripted effect 'box_blur.py' will not run") in calls
    assert any(c[0] == "label" and "Auto Run Python Scripts is off" in c[1] for c in calls)
