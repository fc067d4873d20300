"""Node-configurable and scripted effect programs (effects/nodegraph/, effects/scripted.py), pure."""
from __future__ import annotations

import numpy as np
import pytest

from motion_effects.effects import builtin, curves, scripted
from motion_effects.effects import nodegraph as ng
from motion_effects.effects.api import EffectContext, Emitted, get_effect
from motion_effects.effects.nodegraph import GraphDesc, LinkDesc as L, NodeDesc as N, NodeGraphError
from motion_effects.effects.scene import EffectInstance
from motion_effects.tao.soa import Fragments

FRAME = 10.0
DT = 0.25


def make_frags(n_samples=40, seed=1):
    """Fragments of one object: each pixel sample sees a trace over [2, 18] on the dt grid, two
    depth layers, the nearer visible.  Values are arbitrary but consistent (time = bin midpoint)."""
    rng = np.random.default_rng(seed)
    rows = []
    for s in range(n_samples):
        t0 = rng.uniform(2.0, 9.0)
        t1 = rng.uniform(11.0, 18.0)
        k0, k1 = int(np.floor(t0 / DT)), int(np.floor(t1 / DT))
        for layer in (0, 1):
            for k in range(k0, k1 + 1):
                a, b = max(t0, k * DT), min(t1, (k + 1) * DT)
                if b <= a:
                    continue
                rows.append((s, k, 0.5 * (a + b), b - a, layer))
    m = len(rows)
    f = Fragments.empty(m)
    arr = np.array(rows)
    f.sample[:] = arr[:, 0].astype(np.int64)
    f.bin[:] = arr[:, 1].astype(np.int64)
    f.time[:] = arr[:, 2]
    f.duration[:] = arr[:, 3]
    layer = arr[:, 4].astype(int)
    f.trace[:] = f.sample * 2 + layer
    f.segment[:] = f.trace
    f.depth[:] = 5.0 + layer + 0.01 * f.sample
    f.visible[:] = layer == 0
    f.facing[:] = np.where(layer == 0, 1, -1)
    f.position[:] = np.column_stack([0.1 * f.time + 0.01 * f.sample, 0.02 * f.sample, -f.depth])
    nrm = rng.normal(size=(m, 3))
    f.normal[:] = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    f.uv[:] = rng.uniform(0.0, 1.0, size=(m, 2))
    f.velocity[:] = np.column_stack([0.1 + 0.01 * f.sample, 0.03 * np.sin(f.time), np.zeros(m)])
    f.bary[:] = 1.0 / 3.0
    return f


def shade(fr):
    return np.column_stack([0.5 + 0.5 * np.sin(fr.time), fr.uv[:, 0], 0.25 + 0.0 * fr.time])


def seeds(times):
    times = np.asarray(times, dtype=np.float64)
    base = np.array([[0.0, 0.0, -5.0], [1.0, 0.4, -5.0], [0.5, 0.8, -5.2]])
    return base[None, :, :] + np.stack([0.1 * times, 0.0 * times, 0.0 * times], axis=1)[:, None, :]


def ctx_factory(inst):
    return builtin.make_context(inst, FRAME, shade, dt=DT, obj_index=0)


def ctx_for(inst):
    c = ctx_factory(inst)
    if inst.type_id == "SPEED_LINES":
        c.seeds = seeds
    return c


def run(effects, frags):
    return builtin.run_object_effects(frags, effects, ctx_for)


def assert_same(a: Emitted, b: Emitted):
    np.testing.assert_array_equal(a.index, b.index)
    np.testing.assert_array_equal(a.color, b.color)
    np.testing.assert_array_equal(a.coverage, b.coverage)
    np.testing.assert_array_equal(a.depth, b.depth)


# Non-default constant settings for every built-in, so equality is not a defaults coincidence.
CASES = {
    "INSTANT": (0.0, 0.0, {"time_offset": -2.0, "opacity": 0.7}),
    "MOTION_BLUR": (6.0, 2.0, {"weight": "CUSTOM", "curve": ((0.0, 0.2), (0.6, 1.5), (1.0, 0.0)),
                               "opacity": 0.9}),
    "SPEED_LINES": (8.0, 0.0, {"width": 0.3, "length": 6.0, "fade_tail": 0.3, "color_mode": "COLOR",
                               "color": (0.2, 0.4, 0.9)}),
    "STROBOSCOPIC": (7.0, 0.0, {"spacing": 1.5, "time_falloff": 0.5, "angle_falloff": 0.3}),
}


def one_effect_tree(type_id, past, future, values):
    return GraphDesc([N("fx", "EFFECT_" + type_id, dict(values, window_past=past, window_future=future)),
                      N("out", "OUTPUT")], [L("fx", "effect", "out", "effects")], name="t")


@pytest.mark.parametrize("type_id", list(CASES))
def test_node_tree_equals_builtin_effect(type_id):
    past, future, values = CASES[type_id]
    tree = ng.compile_graph(one_effect_tree(type_id, past, future, values))
    inst = tree.instances()
    ref = EffectInstance(type_id, past, future, get_effect(type_id).resolve(values))
    assert len(inst) == 1 and type(inst[0]) is EffectInstance
    assert (inst[0].type_id, inst[0].window_past, inst[0].window_future, inst[0].params) == \
        (ref.type_id, ref.window_past, ref.window_future, ref.params)
    fr = make_frags()
    (_, a), = run([ref], fr)
    (_, b), = run(inst, fr)
    assert len(a.index) > 0
    assert_same(a, b)
    # The compiled program itself (the path taken once a field is linked) gives the same fragments.
    assert_same(tree.effects[0].program(fr, ctx_for(ref)), a)


def test_time_shift_node_feeds_the_effects_after_it():
    shift = {"magnitude": -8.0, "max_shift": 3.0}
    strobe = CASES["STROBOSCOPIC"][2]
    desc = GraphDesc([N("shift", "EFFECT_TIME_SHIFT", dict(shift, window_past=0.0)),
                      N("strobe", "EFFECT_STROBOSCOPIC", dict(strobe, window_past=7.0)),
                      N("out", "OUTPUT")],
                     [L("shift", "effect", "out", "effects"), L("strobe", "effect", "out", "effects")])
    inst = ng.compile_graph(desc).instances()
    ref = [EffectInstance("TIME_SHIFT", 0.0, 0.0, shift), EffectInstance("STROBOSCOPIC", 7.0, 0.0, strobe)]
    fr = make_frags()
    (_, a), = run(ref, fr)
    (_, b), = run(inst, fr)
    assert [i.type_id for i in inst] == ["TIME_SHIFT", "STROBOSCOPIC"]
    assert_same(a, b)
    # And the shift changed something (the test can fail).
    (_, c), = run(ref[1:], fr)
    assert not (c.index.shape == a.index.shape and np.array_equal(c.index, a.index))


def fig8a_desc():
    """Paper Fig. 8a: the rod's weighted blur plus a crisp copy at the current frame, nodes only."""
    return GraphDesc(
        [N("blur", "EFFECT_MOTION_BLUR", {"weight": "CUSTOM", "curve": ((0.0, 0.0), (1.0, 1.0)),
                                          "window_past": 8.0, "opacity": 0.8}),
         N("crisp", "EFFECT_INSTANT", {}), N("out", "OUTPUT")],
        [L("blur", "effect", "out", "effects"), L("crisp", "effect", "out", "effects")], name="fig8a")


def test_fig8a_tree_is_a_blur_and_an_instant_entry():
    inst = ng.compile_graph(fig8a_desc()).instances()
    assert [(i.type_id, i.window_past, i.name) for i in inst] == [("MOTION_BLUR", 8.0, "blur"),
                                                                   ("INSTANT", 0.0, "crisp")]
    fr = make_frags()
    res = run(inst, fr)
    blur = {k: v for k, v in fig8a_desc().nodes[0].values.items() if k != "window_past"}
    ref = run([EffectInstance("MOTION_BLUR", 8.0, 0.0, blur), EffectInstance("INSTANT")], fr)
    assert len(res) == 2 and all(len(em.index) for _, em in res)
    for (_, a), (_, b) in zip(res, ref):
        assert_same(a, b)


def test_linked_coverage_and_color_are_evaluated_on_emitted_fragments():
    pts = ((0.0, 1.0), (0.5, 0.25), (1.0, 0.0))
    ramp = ((0.0, (1.0, 0.0, 0.0, 1.0)), (0.2, (0.0, 1.0, 0.0, 1.0)), (0.4, (0.0, 0.0, 1.0, 1.0)))
    desc = GraphDesc(
        [N("frag", "FRAGMENT"),
         N("curve", "FLOAT_CURVE", {"curve": pts}),
         N("ramp", "COLOR_RAMP", {"elements": ramp, "interpolation": "LINEAR"}),
         N("blur", "EFFECT_MOTION_BLUR", {"window_past": 6.0}), N("out", "OUTPUT")],
        [L("frag", "age_normalized", "curve", "value"), L("curve", "value", "blur", "coverage_factor"),
         L("frag", "speed", "ramp", "factor"), L("ramp", "color", "blur", "emit_color"),
         L("blur", "effect", "out", "effects")])
    tree = ng.compile_graph(desc)
    inst = tree.instances()
    assert type(inst[0]) is ng.ProgramInstance
    fr = make_frags()
    ref_inst = EffectInstance("MOTION_BLUR", 6.0, 0.0, {})
    (_, ref), = run([ref_inst], fr)
    got = inst[0].program(fr, ctx_for(ref_inst))
    np.testing.assert_array_equal(got.index, ref.index)
    sub = fr.take(ref.index)
    age_n = (FRAME - sub.time) / 6.0
    np.testing.assert_allclose(got.coverage, np.clip(ref.coverage * np.interp(age_n, *np.array(pts).T), 0, 1),
                               rtol=0, atol=1e-15)
    speed = np.linalg.norm(sub.velocity, axis=1)
    exp = np.stack([np.interp(speed, [0.0, 0.2, 0.4], [c[i] for _, c in ramp]) for i in range(3)], axis=1)
    np.testing.assert_allclose(got.color, exp, rtol=0, atol=1e-15)


def test_unlinked_coverage_factor_scales_coverage():
    desc = one_effect_tree("MOTION_BLUR", 6.0, 0.0, {"coverage_factor": 0.25})
    e = ng.compile_graph(desc).effects[0]
    assert not e.trivial and e.coverage == 0.25
    fr = make_frags()
    ref_inst = EffectInstance("MOTION_BLUR", 6.0, 0.0, {})
    (_, ref), = run([ref_inst], fr)
    got = e.program(fr, ctx_for(ref_inst))
    np.testing.assert_array_equal(got.coverage, ref.coverage * 0.25)


def test_linked_parameter_reaches_ctx_params_per_fragment():
    """A linked parameter arrives in ctx.params as a per-fragment array (clamped to its range)."""
    seen = {}

    def program(frags, ctx):
        seen["opacity"] = ctx.params["opacity"]
        return Emitted.empty()

    from dataclasses import replace
    decl = replace(get_effect("INSTANT"), program=program)
    desc = GraphDesc([N("frag", "FRAGMENT"), N("m", "MATH", {"operation": "MULTIPLY", "b": 0.2}),
                      N("fx", "EFFECT_INSTANT"), N("out", "OUTPUT")],
                     [L("frag", "time", "m", "a"), L("m", "value", "fx", "opacity"),
                      L("fx", "effect", "out", "effects")])
    e = ng.compile_graph(desc).effects[0]
    e.decl = decl
    fr = make_frags()
    e.program(fr, ctx_for(EffectInstance("INSTANT")))
    np.testing.assert_array_equal(seen["opacity"], np.clip(fr.time * 0.2, 0.0, 1.0))


def test_program_that_rejects_per_fragment_params_names_node_and_socket():
    """A program (e.g. a script) that fails on a per-fragment array: the error names node and socket."""
    from dataclasses import replace

    def program(frags, ctx):
        if ctx.params["opacity"] > 0.5:     # ValueError for an array: not written for per-fragment values
            return Emitted.empty()
        return Emitted.empty()

    desc = GraphDesc([N("frag", "FRAGMENT"), N("fx", "EFFECT_INSTANT"), N("out", "OUTPUT")],
                     [L("frag", "visible", "fx", "opacity"), L("fx", "effect", "out", "effects")])
    e = ng.compile_graph(desc).effects[0]
    e.decl = replace(get_effect("INSTANT"), program=program)
    with pytest.raises(NodeGraphError) as err:
        e.program(make_frags(), ctx_for(EffectInstance("INSTANT")))
    assert err.value.node == "fx" and err.value.socket == "opacity"
    assert "'fx'" in str(err.value) and "'opacity'" in str(err.value)


def test_linked_parameter_runs_through_run_object_effects():
    """Instant opacity linked to a per-fragment field: the ProgramInstance runs its own program in
    run_object_effects, so each emitted fragment gets opacity = the field at that fragment."""
    desc = GraphDesc([N("frag", "FRAGMENT"), N("dot", "VECTOR_MATH", {"operation": "DOT_PRODUCT", "b": (1.0, 0.0, 0.0)}),
                      N("fx", "EFFECT_INSTANT"), N("out", "OUTPUT")],
                     [L("frag", "uv", "dot", "a"), L("dot", "value", "fx", "opacity"),
                      L("fx", "effect", "out", "effects")])
    inst = ng.compile_graph(desc).instances()
    assert type(inst[0]) is ng.ProgramInstance
    fr = make_frags()
    (_, ref), = run([EffectInstance("INSTANT", 0.0, 0.0, {"opacity": 1.0})], fr)
    (_, got), = run(inst, fr)
    np.testing.assert_array_equal(got.index, ref.index)
    np.testing.assert_array_equal(got.coverage, fr.uv[ref.index, 0])
    np.testing.assert_array_equal(got.color, ref.color)
    # A linked strobe colour in Color mode: each copy gets the colour of its fragment.
    desc = GraphDesc([N("frag", "FRAGMENT"),
                      N("fx", "EFFECT_STROBOSCOPIC", {"spacing": 1.5, "color_mode": "COLOR", "window_past": 7.0}),
                      N("out", "OUTPUT")],
                     [L("frag", "uv", "fx", "color"), L("fx", "effect", "out", "effects")])
    (_, got), = run(ng.compile_graph(desc).instances(), fr)
    (_, ref), = run([EffectInstance("STROBOSCOPIC", 7.0, 0.0, {"spacing": 1.5, "color_mode": "COLOR"})], fr)
    np.testing.assert_array_equal(got.index, ref.index)
    np.testing.assert_array_equal(got.coverage, ref.coverage)
    np.testing.assert_array_equal(got.color, np.column_stack([fr.uv[ref.index], np.zeros(ref.index.size)]))


def test_fixed_parameters_are_settings_and_linking_one_is_named():
    """Strobe Spacing (the copy times), Instant Time Offset, Time Shift Magnitude / Max Shift cannot vary
    per fragment: they are node settings, and a link into one names the node and the socket."""
    for tid, fixed in (("EFFECT_STROBOSCOPIC", "spacing"), ("EFFECT_INSTANT", "time_offset"),
                       ("EFFECT_TIME_SHIFT", "magnitude"), ("EFFECT_TIME_SHIFT", "max_shift")):
        t = ng.get_node_type(tid)
        assert fixed not in [s.identifier for s in t.inputs] and t.prop(fixed).per_fragment is False
    t = ng.get_node_type("EFFECT_STROBOSCOPIC")
    assert [s.identifier for s in t.inputs] == ["time_falloff", "angle_falloff", "texture_falloff", "opacity", "color",
                                                "emit_color", "coverage_factor"]
    desc = GraphDesc([N("frag", "FRAGMENT"), N("strobe", "EFFECT_STROBOSCOPIC"), N("out", "OUTPUT")],
                     [L("frag", "age", "strobe", "spacing"), L("strobe", "effect", "out", "effects")])
    with pytest.raises(NodeGraphError) as err:
        ng.compile_graph(desc)
    assert (err.value.node, err.value.socket) == ("strobe", "spacing")
    assert "node 'strobe' (Stroboscopic) socket 'Spacing'" in str(err.value)
    assert "cannot vary per fragment" in str(err.value) and "set the value on the node" in str(err.value)
    # The setting's value still comes from the node's values.
    e = ng.compile_graph(one_effect_tree("STROBOSCOPIC", 5.0, 0.0, {"spacing": 0.75})).effects[0]
    assert e.params["spacing"] == 0.75 and e.trivial


def test_non_finite_field_in_a_linked_parameter_names_the_socket():
    # exp(1000 t) - exp(1000 t) is inf - inf = NaN wherever t > 0.71: the range clamp keeps NaN.
    desc = GraphDesc([N("frag", "FRAGMENT"), N("k", "MATH", {"operation": "MULTIPLY", "b": 1000.0}),
                      N("e", "MATH", {"operation": "EXPONENT"}), N("d", "MATH", {"operation": "SUBTRACT"}),
                      N("blur", "EFFECT_MOTION_BLUR", {"window_past": 6.0}), N("out", "OUTPUT")],
                     [L("frag", "time", "k", "a"), L("k", "value", "e", "a"), L("e", "value", "d", "a"),
                      L("e", "value", "d", "b"), L("d", "value", "blur", "opacity"), L("blur", "effect", "out", "effects")])
    inst = ng.compile_graph(desc).instances()
    with np.errstate(over="ignore", invalid="ignore"), pytest.raises(NodeGraphError) as err:
        run(inst, make_frags())
    assert (err.value.node, err.value.socket) == ("blur", "opacity")
    assert "socket 'opacity'" in str(err.value) and "must be finite, got nan at fragment" in str(err.value)


# -- field nodes ---------------------------------------------------------------------------------

def eval_field(nodes, links, socket=("fx", "coverage_factor"), frags=None):
    """Evaluate the field linked into the blur's Coverage socket on fragments."""
    desc = GraphDesc(nodes + [N("fx", "EFFECT_MOTION_BLUR", {"window_past": 6.0}), N("out", "OUTPUT")],
                     links + [L("fx", "effect", "out", "effects")])
    e = ng.compile_graph(desc).effects[0]
    fr = frags if frags is not None else make_frags(5)
    return e.emit_fields.run(fr, ctx_for(EffectInstance("MOTION_BLUR", 6.0)))["coverage_factor"], fr


def test_math_node_operations_exact():
    a = np.array([-2.0, 0.0, 0.5, 3.0])
    b = np.array([0.0, 2.0, 0.0, 2.0])
    expect = {"DIVIDE": [0.0, 0.0, 0.0, 1.5], "POWER": [1.0, 0.0, 1.0, 9.0], "MODULO": [0.0, 0.0, 0.0, 1.0],
              "MINIMUM": [-2.0, 0.0, 0.0, 2.0], "GREATER_THAN": [0.0, 0.0, 1.0, 1.0],
              "FRACT": [0.0, 0.0, 0.5, 0.0], "SQRT": [0.0, 0.0, np.sqrt(0.5), np.sqrt(3.0)],
              "ROUND": [-2.0, 0.0, 1.0, 3.0], "LOGARITHM": [0.0, 0.0, 0.0, np.log(3.0) / np.log(2.0)]}
    for op, want in expect.items():
        r = ng.MATH_OPS[op][2](a, b, 0.0)
        np.testing.assert_array_equal(r, want, err_msg=op)


def test_map_range_compare_mix_vector_math_through_the_compiler():
    fr = make_frags(5)
    nodes = [N("frag", "FRAGMENT"),
             N("mr", "MAP_RANGE", {"from_min": 2.0, "from_max": 18.0, "to_min": 0.0, "to_max": 1.0}),
             N("vm", "VECTOR_MATH", {"operation": "LENGTH"}),
             N("cmp", "COMPARE", {"operation": "GREATER_THAN"}),
             N("mix", "MIX", {"clamp_factor": True})]
    links = [L("frag", "time", "mr", "value"), L("frag", "velocity", "vm", "a"),
             L("vm", "value", "cmp", "a"), L("frag", "speed", "cmp", "b"),
             L("cmp", "result", "mix", "factor"), L("mr", "result", "mix", "a"),
             L("mix", "result", "fx", "coverage_factor")]
    got, fr = eval_field(nodes, links, frags=fr)
    # |v| (vector math) equals speed exactly, so the compare is 0 and mix returns A = map range.
    np.testing.assert_array_equal(got, np.clip((fr.time - 2.0) / 16.0, 0.0, 1.0))


def test_implicit_conversions_value_to_vector_and_colour_to_value():
    nodes = [N("v", "VALUE", {"value": 0.25}), N("vm", "VECTOR_MATH", {"operation": "DOT_PRODUCT"}),
             N("rgb", "RGB", {"color": (1.0, 0.0, 0.0)}), N("m", "MATH", {"operation": "ADD"})]
    links = [L("v", "value", "vm", "a"), L("v", "value", "vm", "b"),      # (.25,.25,.25).(.25,.25,.25)
             L("vm", "value", "m", "a"), L("rgb", "color", "m", "b"),    # + luminance of red
             L("m", "value", "fx", "coverage_factor")]
    got, fr = eval_field(nodes, links)
    np.testing.assert_allclose(got, np.full(len(fr), 3 * 0.0625 + 0.2126), rtol=0, atol=1e-15)


def test_noise_node_is_deterministic_and_in_unit_range():
    nodes = [N("nz", "NOISE", {"detail": 1})]
    links = [L("nz", "fac", "fx", "coverage_factor")]
    a, fr = eval_field(nodes, links)
    b, _ = eval_field(nodes, links, frags=fr)
    np.testing.assert_array_equal(a, b)
    from motion_effects.effects import noise
    np.testing.assert_array_equal(a, noise.fbm3(fr.position * 5.0, seed=0, octaves=2, gain=0.5))
    assert a.min() >= 0.0 and a.max() <= 1.0 and a.std() > 0


def test_image_texture_node_uses_ctx_textures_by_uv():
    calls = []

    def textures(name, uv):
        calls.append(name)
        return np.column_stack([uv[:, 0], uv[:, 1], np.zeros(len(uv)), np.full(len(uv), 0.5)])

    desc = GraphDesc([N("img", "IMAGE", {"image": "x.png"}), N("fx", "EFFECT_MOTION_BLUR", {"window_past": 6.0}),
                      N("out", "OUTPUT")],
                     [L("img", "alpha", "fx", "coverage_factor"), L("img", "color", "fx", "emit_color"),
                      L("fx", "effect", "out", "effects")])
    e = ng.compile_graph(desc).effects[0]
    fr = make_frags(5)
    ctx = ctx_for(EffectInstance("MOTION_BLUR", 6.0))
    ctx.textures = textures
    vals = e.emit_fields.run(fr, ctx)
    assert calls == ["x.png"]    # one lookup serves both outputs of the node
    np.testing.assert_array_equal(vals["emit_color"][:, :2], fr.uv)
    np.testing.assert_array_equal(vals["coverage_factor"], 0.5)


def test_seed_distance_field():
    fr = make_frags(5)
    ctx = ctx_for(EffectInstance("SPEED_LINES", 8.0))
    d = ng.seed_distance(fr, ctx)
    want = np.min(np.linalg.norm(fr.position[:, None, :] - seeds(fr.time), axis=2), axis=1)
    np.testing.assert_allclose(d, want, rtol=0, atol=1e-15)


def test_color_ramp_constant_and_ends():
    els = ((0.25, (0.0, 0.0, 0.0, 1.0)), (0.75, (1.0, 1.0, 1.0, 0.0)))
    c, a = ng.eval_color_ramp(els, "CONSTANT", np.array([0.0, 0.5, 0.75, 1.0]))
    np.testing.assert_array_equal(c[:, 0], [0.0, 0.0, 1.0, 1.0])
    np.testing.assert_array_equal(a, [1.0, 1.0, 0.0, 0.0])
    c, _ = ng.eval_color_ramp(els, "LINEAR", np.array([0.5]))
    np.testing.assert_array_equal(c, [[0.5, 0.5, 0.5]])


def test_float_curve_uses_the_shared_curve_convention():
    pts = ((0.0, 0.0), (0.3, 0.9), (1.0, 0.1))
    x = np.linspace(-0.5, 1.5, 41)
    np.testing.assert_array_equal(ng.eval_curve(pts, x), curves.evaluate(pts, x))


# -- errors --------------------------------------------------------------------------------------

def error_of(desc):
    with pytest.raises(NodeGraphError) as err:
        ng.compile_graph(desc)
    return err.value


def test_cycle_is_named():
    e = error_of(GraphDesc([N("m1", "MATH"), N("m2", "MATH"), N("fx", "EFFECT_MOTION_BLUR"), N("out", "OUTPUT")],
                           [L("m1", "value", "m2", "a"), L("m2", "value", "m1", "a"),
                            L("m2", "value", "fx", "coverage_factor"), L("fx", "effect", "out", "effects")]))
    assert "cycle" in str(e) and e.node in ("m1", "m2") and e.socket == "a"
    assert f"'{e.node}'" in str(e)


def test_missing_required_link_is_named():
    e = error_of(GraphDesc([N("out", "OUTPUT")], []))
    assert (e.node, e.socket) == ("out", "effects") and "must be linked" in str(e)
    e = error_of(GraphDesc([N("fx", "EFFECT_INSTANT")], []))
    assert "no Effect Output" in str(e)


def test_type_mismatch_is_named():
    e = error_of(GraphDesc([N("frag", "FRAGMENT"), N("out", "OUTPUT")], [L("frag", "time", "out", "effects")]))
    assert (e.node, e.socket) == ("out", "effects") and "expects effect" in str(e) and "'Time'" in str(e)
    e = error_of(GraphDesc([N("a", "EFFECT_INSTANT"), N("b", "EFFECT_MOTION_BLUR"), N("out", "OUTPUT")],
                           [L("a", "effect", "b", "coverage_factor"), L("b", "effect", "out", "effects")]))
    assert (e.node, e.socket) == ("b", "coverage_factor") and "expects float" in str(e)


def test_unknown_socket_bad_value_and_double_link_are_named():
    e = error_of(GraphDesc([N("fx", "EFFECT_INSTANT"), N("out", "OUTPUT")], [L("fx", "nope", "out", "effects")]))
    assert (e.node, e.socket) == ("fx", "nope")
    e = error_of(one_effect_tree("MOTION_BLUR", 4.0, 0.0, {"weight": "WOBBLY"}))
    assert e.node == "fx" and "weight" in str(e)
    e = error_of(GraphDesc([N("v1", "VALUE"), N("v2", "VALUE"), N("fx", "EFFECT_MOTION_BLUR"), N("out", "OUTPUT")],
                           [L("v1", "value", "fx", "coverage_factor"), L("v2", "value", "fx", "coverage_factor"),
                            L("fx", "effect", "out", "effects")]))
    assert (e.node, e.socket) == ("fx", "coverage_factor")


def test_muted_node_counts_as_unlinked():
    desc = GraphDesc([N("v", "VALUE", {"value": 0.5}, muted=True), N("fx", "EFFECT_MOTION_BLUR"), N("out", "OUTPUT")],
                     [L("v", "value", "fx", "coverage_factor"), L("fx", "effect", "out", "effects")])
    assert ng.compile_graph(desc).effects[0].trivial


# -- cache ---------------------------------------------------------------------------------------

def test_compiled_cache_hits_and_invalidates_on_edit():
    ng.clear_cache()
    d1 = one_effect_tree("MOTION_BLUR", 4.0, 0.0, {"opacity": 0.5})
    before = dict(ng.stats)
    t1 = ng.compile_graph(d1)
    t2 = ng.compile_graph(one_effect_tree("MOTION_BLUR", 4.0, 0.0, {"opacity": 0.5}))
    assert t1 is t2 and ng.stats["compiled"] == before["compiled"] + 1 and ng.stats["hits"] == before["hits"] + 1
    t3 = ng.compile_graph(one_effect_tree("MOTION_BLUR", 4.0, 0.0, {"opacity": 0.6}))   # value edited
    assert t3 is not t1 and t3.effects[0].params["opacity"] == 0.6
    d4 = one_effect_tree("MOTION_BLUR", 4.0, 0.0, {"opacity": 0.5})
    d4.links.append(L("fx", "effect", "out", "effects"))                                 # link edited
    assert d4.key() != d1.key()
    assert ng.stats["compiled"] == before["compiled"] + 2


# -- scripted effects ----------------------------------------------------------------------------

PROGRAM = '''
PARAMS = [Param("gain", "FLOAT", 0.5, "Coverage of every visible fragment", min=0.0, max=1.0)]
LABEL = "Half"

def program(frags, ctx):
    idx = np.flatnonzero(frags.visible & (frags.time <= ctx.current_time))
    return Emitted(idx, np.ones((idx.size, 3)), np.full(idx.size, ctx.params["gain"]), frags.depth[idx])
'''


def test_scripted_program_runs_with_its_params():
    decl = scripted.compile_effect_program(PROGRAM, "half.py")
    assert decl.type_id == "SCRIPT:half.py" and decl.label == "Half" and decl.params[0].name == "gain"
    fr = make_frags()
    ctx = EffectContext(FRAME, (4.0, 10.0), decl.resolve({}), shade)
    em = decl.program(fr, ctx)
    np.testing.assert_array_equal(em.index, np.flatnonzero(fr.visible & (fr.time <= FRAME)))
    np.testing.assert_array_equal(em.coverage, 0.5)


def test_scripted_errors_name_text_and_line():
    with pytest.raises(scripted.ScriptError) as err:
        scripted.compile_effect_program("x = 1\ndef program(frags, ctx)\n    pass\n", "bad.py")
    assert err.value.text == "bad.py" and err.value.line == 2 and "Text 'bad.py', line 2" in str(err.value)
    with pytest.raises(scripted.ScriptError) as err:
        scripted.compile_effect_program("x = 1\n", "empty.py")
    assert "def program(frags, ctx)" in str(err.value)
    src = "def program(frags, ctx):\n    a = 1\n    return a / 0\n"
    decl = scripted.compile_effect_program(src, "div.py")
    with pytest.raises(scripted.ScriptError) as err:
        decl.program(make_frags(2), EffectContext(FRAME, (0, 10), {}, shade))
    assert err.value.line == 3 and "ZeroDivisionError" in str(err.value) and "'div.py'" in str(err.value)
    bad = scripted.compile_effect_program("def program(frags, ctx):\n    return 3\n", "ret.py")
    with pytest.raises(scripted.ScriptError, match="must return Emitted"):
        bad.program(make_frags(2), EffectContext(FRAME, (0, 10), {}, shade))


def test_scripted_node_runs_loaded_program_and_skips_without_loader():
    desc = GraphDesc([N("s", "EFFECT_SCRIPTED", {"text": "half.py", "window_past": 6.0}),
                      N("blur", "EFFECT_MOTION_BLUR", {"window_past": 6.0}), N("out", "OUTPUT")],
                     [L("s", "effect", "out", "effects"), L("blur", "effect", "out", "effects")],
                     scripts={"half.py": PROGRAM}, trusted=False)
    scripted.unload_script("half.py")
    t = ng.compile_graph(desc)                      # no loader: the script is left out, the blur stays
    assert [e.decl.type_id for e in t.effects] == ["MOTION_BLUR"] and t.skipped[0][0] == "s"
    desc.trusted = True
    t = ng.compile_graph(desc, lambda name: scripted.load_script(name, desc.scripts[name]))
    inst = t.instances()
    assert [(i.type_id, i.params) for i in inst] == [("SCRIPTED", {"text": "half.py"}), ("MOTION_BLUR", inst[1].params)]
    fr = make_frags()
    (_, em), _ = run(inst, fr)
    np.testing.assert_array_equal(em.coverage, 0.5)
    scripted.unload_script("half.py")
    with pytest.raises(scripted.ScriptError, match="not loaded"):
        run(inst, fr)


def test_skipped_scripted_node_gives_the_loaders_current_reason():
    """A cached tree does not repeat an old skip reason: the same description compiled with a loader
    that now gives another reason reports that one."""
    desc = GraphDesc([N("s", "EFFECT_SCRIPTED", {"text": "half.py", "window_past": 6.0}),
                      N("blur", "EFFECT_MOTION_BLUR", {"window_past": 6.0}), N("out", "OUTPUT")],
                     [L("s", "effect", "out", "effects"), L("blur", "effect", "out", "effects")],
                     scripts={"half.py": PROGRAM}, trusted=False)

    def skip(reason):
        def load(name):
            raise ng.EffectSkipped(f"scripted effect '{name}' skipped: {reason}")
        return load
    assert "Auto Run Python Scripts is off" in ng.compile_graph(desc, skip("Auto Run Python Scripts is off")).skipped[0][1]
    got = ng.compile_graph(desc, skip("opened without 'Trusted Source'")).skipped
    assert len(got) == 1 and "Trusted Source" in got[0][1], got


def test_every_node_type_is_documented():
    import pathlib
    doc = (pathlib.Path(__file__).resolve().parents[1] / "docs" / "NODES.md").read_text()
    missing = [t.type_id for t in ng.node_types().values() if f"#### {t.label} (`{t.type_id}`)" not in doc]
    assert not missing, f"docs/NODES.md lacks {missing}"
    # The effect nodes' reference lists exactly their (linkable) sockets and their settings.
    import re
    for t in ng.node_types().values():
        if not t.effect:
            continue
        sec = doc.split(f"#### {t.label} (`{t.type_id}`)", 1)[1].split("####", 1)[0]
        inputs = re.search(r"^Inputs: (.*)$", sec, re.M).group(1)
        assert re.findall(r"\*\*([^*]+)\*\*", inputs) == [s.name for s in t.inputs], t.type_id
        settings = re.search(r"^Settings: (.*)$", sec, re.M).group(1)
        assert [x.split(" (")[0] for x in settings.rstrip(".").split("; ")] == \
            [p.label or p.name.replace("_", " ").title() for p in t.props], t.type_id
