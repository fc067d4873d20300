"""Effect programs (paper §5.1): exact answers on hand-built fragments.

The fragments come from a tiny synthetic generator (frags_from_segments): per pixel sample, time
intervals during which a surface covers it, cut on the dt grid exactly like tao/fragments.py does
(time = midpoint of the part of a bin, duration = its length), with attributes from callables.
"""
import math
import re

import numpy as np
import pytest

from motion_effects.effects import builtin, curves, seeds, windows
from motion_effects.effects.api import EffectContext, EffectParamError, effect_types, get_effect
from motion_effects.effects.builtin import fragments_at, make_context, run_object_effects, speed_lines
from motion_effects.effects.scene import EffectInstance
from motion_effects.tao.motion import MotionData
from motion_effects.tao.soa import Fragments


# ------------------------------------------------------------------------------------------------
# Synthetic fragments

def frags_from_segments(segs, dt, window=None):
    """segs: dicts with sample, t0, t1 and optional depth, position(t), velocity(t), normal, uv, trace,
    face.  Each is clipped to `window`, then cut at k*dt into fragments; visible = nearest per (sample,
    bin)."""
    rows = []
    for i, s in enumerate(segs):
        t0, t1 = float(s["t0"]), float(s["t1"])
        if window is not None:
            t0, t1 = max(t0, window[0]), min(t1, window[1])
            if t1 < t0:
                continue
        k0, k1 = math.floor(t0 / dt), math.floor(t1 / dt)
        for k in range(k0, k1 + 1):
            a, b = max(t0, k * dt), min(t1, (k + 1) * dt)
            if b <= a and t1 > t0:
                continue
            t = 0.5 * (a + b)
            pos = s.get("position", lambda t: np.zeros(3))
            vel = s.get("velocity", lambda t: np.zeros(3))
            depth = s.get("depth", 1.0)
            rows.append(dict(sample=s["sample"], obj=0, face=s.get("face", 0), segment=i,
                             trace=s.get("trace", i), bin=k, time=t, duration=b - a,
                             bary=np.array([1 / 3, 1 / 3, 1 / 3]),
                             depth=depth(t) if callable(depth) else float(depth),
                             position=np.asarray(pos(t), float), normal=np.asarray(s.get("normal", (0, 0, 1)), float),
                             uv=np.asarray(s.get("uv", (0.0, 0.0)), float), velocity=np.asarray(vel(t), float),
                             facing=1, visible=False))
    if not rows:
        return Fragments.empty(0)
    f = Fragments(**{k: np.array([r[k] for r in rows]) for k in rows[0]})
    f.sample = f.sample.astype(np.int64)
    f.trace = f.trace.astype(np.int64)
    f.bin = f.bin.astype(np.int64)
    f.facing = f.facing.astype(np.int8)
    key = f.sample * 10**6 + f.bin
    order = np.lexsort((f.depth, key))
    first = np.ones(len(order), bool)
    first[1:] = key[order][1:] != key[order][:-1]
    f.visible[order[first]] = True
    return f


def at(f, q, window, shift=0.0):
    """The surface seen at q among fragments whose (shifted) time lies in the window."""
    t = f.time + shift
    return fragments_at(f, q - shift, (t >= window[0]) & (t <= window[1]))


def shade_uvx(frags):
    """A SHADE that depends on the fragment, so a wrong index shows up as a wrong color."""
    return np.column_stack([frags.uv[:, 0], frags.uv[:, 1], frags.position[:, 0] * 0.1 + 0.5])


def ctx_for(type_id, current, window, params=None, **kw):
    return EffectContext(current_time=current, window=window, params=dict(params or {}), shade=shade_uvx, **kw)


def run(type_id, frags, current, window, params=None, **kw):
    return get_effect(type_id).program(frags, ctx_for(type_id, current, window, params, **kw))


def coverage_per_sample(em, frags, n):
    out = np.zeros(n)
    np.add.at(out, frags.sample[em.index], em.coverage)
    return out


def sliding_square_pixel(dt, window, uv=(0.25, 0.75)):
    """Unit square [-1,1]^2 at distance 5 sliding +4 in x over frames [0, 1]; the pixel ray through
    (1.5, 0.3) is inside for tau in [0.125, 0.625] (DESIGN.md §8)."""
    seg = dict(sample=0, t0=0.125, t1=0.625, depth=5.0, uv=uv,
               position=lambda t: np.array([1.5, 0.3, -5.0]), velocity=lambda t: np.array([4.0, 0.0, 0.0]))
    return frags_from_segments([seg], dt, window)


# ------------------------------------------------------------------------------------------------
# Declarations

def test_builtins_registered_in_order_with_stable_ids_and_layers():
    ids = [d.type_id for d in effect_types()][:5]
    assert ids == ["INSTANT", "MOTION_BLUR", "SPEED_LINES", "STROBOSCOPIC", "TIME_SHIFT"]
    layers = {d.type_id: d.layer for d in effect_types()}
    assert layers["INSTANT"] == "Instant" and layers["MOTION_BLUR"] == "MotionBlur"
    assert layers["SPEED_LINES"] == "SpeedLines" and layers["STROBOSCOPIC"] == "Stroboscopic"
    assert layers["TIME_SHIFT"] == "TimeShift" and get_effect("TIME_SHIFT").modifies_time


def test_every_param_is_declared_completely():
    for d in effect_types()[:5]:
        names = [p.name for p in d.params]
        assert len(names) == len(set(names)), d.type_id
        for p in d.params:
            assert re.fullmatch(r"[a-z][a-z0-9_]*", p.name), (d.type_id, p.name)
            assert p.doc and p.kind in ("FLOAT", "INT", "BOOL", "ENUM", "COLOR", "VECTOR", "CURVE", "INT_LIST",
                                        "STRING", "IMAGE")
            assert p.unit in ("", "FRAMES", "PIXELS", "LENGTH", "ANGLE", "FACTOR")
            if p.kind in ("FLOAT", "INT"):
                assert p.min is not None and p.max is not None and p.min <= p.default <= p.max, (d.type_id, p.name)
            if p.kind == "ENUM":
                assert p.default in [it[0] for it in p.items] and all(len(it) == 3 for it in p.items)
        d.resolve({})  # every default validates


def _bad_values(p):
    if p.kind in ("FLOAT", "INT"):
        out = [p.min - 1, p.max + 1, float("nan"), "abc"]
        if p.kind == "INT":
            out.append(p.min + 0.5)
        return out
    if p.kind == "ENUM":
        return ["NOT_AN_ITEM"]
    if p.kind == "COLOR":
        return [(1.0, 1.0), (-1.0, 0.0, 0.0)]
    if p.kind == "CURVE":
        return [((0.0, 1.0), (2.0, 1.0)), ((0.5, 1.0), (0.2, 1.0)), ((0.0, -1.0), (1.0, 1.0)), [1, 2, 3]]
    if p.kind == "BOOL":
        return ["yes", 2, None]
    if p.kind == "INT_LIST":
        return [(1, -2), (1, 2.5), 7]
    return []


def test_every_param_range_is_enforced_with_a_message_naming_effect_and_parameter():
    checked = 0
    for d in effect_types()[:5]:
        for p in d.params:
            for v in _bad_values(p):
                with pytest.raises(EffectParamError) as e:
                    d.resolve({p.name: v})
                msg = str(e.value)
                assert d.type_id in msg and p.name in msg, msg
                checked += 1
            if p.kind in ("FLOAT", "INT"):
                assert d.resolve({p.name: p.min})[p.name] == p.min
                assert d.resolve({p.name: p.max})[p.name] == p.max
    assert checked > 100
    with pytest.raises(EffectParamError, match="unknown parameter"):
        get_effect("INSTANT").resolve({"time_ofset": 1.0})


# ------------------------------------------------------------------------------------------------
# Curves

def test_curve_integral_is_exact_for_piecewise_linear():
    pts = ((0.0, 0.0), (0.25, 2.0), (0.25, 1.0), (1.0, 3.0))
    assert curves.evaluate(pts, 0.125) == pytest.approx(1.0, abs=1e-15)
    assert curves.evaluate(pts, 0.25) == 1.0  # right of the step
    assert curves.evaluate(pts, [-1.0, 2.0]).tolist() == [0.0, 3.0]
    # 0.25*2/2 + 0.75*(1+3)/2 = 0.25 + 1.5
    assert curves.integrate(pts, 0.0, 1.0) == pytest.approx(1.75, abs=1e-15)
    # int_0.1^0.25 8x dx + int_0.25^0.9 (1 + 8/3 (x - 0.25)) dx = 0.21 + 0.65 + 4/3 * 0.65^2
    assert curves.integrate(pts, 0.1, 0.9) == pytest.approx(0.21 + 0.65 + 4.0 / 3.0 * 0.65**2, abs=1e-15)
    assert curves.integrate(pts, 1.0, 1.5) == pytest.approx(1.5, abs=1e-15)  # constant extension
    assert curves.integrate(curves.preset("RAMP"), 0.0, 1.0) == 1.0
    assert curves.evaluate(((0.0, 0.0), (1.0, 1.0)), 0.25, smooth=True) == pytest.approx(0.15625)


@pytest.mark.parametrize("pts", [curves.PRESETS["BOX"], curves.PRESETS["RAMP"], curves.PRESETS["FADE_OUT"],
                                 ((0.25, -1.5), (0.75, 3.0)), ((0.5, 2.0), (0.5, 1.0)), ((-2.0, 0.0), (0.0, 0.0))])
def test_two_point_antiderivative_is_the_general_formula(pts):
    """The one-piece path (scalar piece ends) gives the general formula's bits, for x inside, at and
    beyond the ends, at a step (zero-width piece), for any shape of x (0-d included); and exact values."""
    p = curves.as_points(pts)
    rng = np.random.default_rng(2)
    x = np.concatenate([rng.random(5000) * 3.0 - 1.0, p[:, 0], np.nextafter(p[:, 0], -np.inf),
                        np.nextafter(p[:, 0], np.inf), [0.0, -0.0, 1.0, 1e300, -1e300]])
    got = curves.antiderivative(p, x)
    np.testing.assert_array_equal(got, curves._antiderivative_pieces(p, x))
    grid = x.reshape(-1, 1)[: 5000].reshape(50, 100)
    np.testing.assert_array_equal(curves.antiderivative(p, grid), curves._antiderivative_pieces(p, grid))
    for v in (0.3, p[0, 0], p[1, 0] + 1.0):
        assert curves.antiderivative(p, v) == curves._antiderivative_pieces(p, np.float64(v))
        assert np.ndim(curves.antiderivative(p, v)) == 0
    assert curves.integrate(curves.preset("BOX"), 0.25, 0.75) == 0.5
    assert curves.integrate(curves.preset("RAMP"), 0.5, 1.0) == 0.75
    assert curves.antiderivative(curves.preset("BOX"), -0.5) == -0.5    # constant extension to the left


# ------------------------------------------------------------------------------------------------
# Motion blur

@pytest.mark.parametrize("dt", [0.1, 0.037, 1.0 / 64])
@pytest.mark.parametrize("window", [(0.0, 1.0), (0.2, 0.9), (-0.3, 0.55)])
def test_box_blur_is_time_inside_over_window(dt, window):
    f = sliding_square_pixel(dt, window)
    em = run("MOTION_BLUR", f, current=0.5, window=window)
    inside = max(0.0, min(0.625, window[1]) - max(0.125, window[0]))
    assert coverage_per_sample(em, f, 1)[0] == pytest.approx(inside / (window[1] - window[0]), abs=1e-9)
    assert np.all((f.time[em.index] >= window[0]) & (f.time[em.index] <= window[1]))
    assert np.array_equal(em.depth, f.depth[em.index])


def test_ramp_and_custom_weights_are_integrated_exactly_and_normalize_scales():
    f = sliding_square_pixel(0.1, (0.0, 1.0))
    ramp = run("MOTION_BLUR", f, 0.5, (0.0, 1.0), {"weight": "RAMP"})
    assert coverage_per_sample(ramp, f, 1)[0] == pytest.approx(0.625**2 - 0.125**2, abs=1e-12)
    # Custom weight 3 everywhere: not normalised by default (coverage 1.5, clamped per fragment only)
    c3 = run("MOTION_BLUR", f, 0.5, (0.0, 1.0), {"weight": "CUSTOM", "curve": ((0.0, 3.0), (1.0, 3.0))})
    assert coverage_per_sample(c3, f, 1)[0] == pytest.approx(1.5, abs=1e-12)
    n3 = run("MOTION_BLUR", f, 0.5, (0.0, 1.0),
             {"weight": "CUSTOM", "curve": ((0.0, 3.0), (1.0, 3.0)), "normalize": True})
    assert coverage_per_sample(n3, f, 1)[0] == pytest.approx(0.5, abs=1e-12)
    half = run("MOTION_BLUR", f, 0.5, (0.0, 1.0), {"opacity": 0.5})
    assert coverage_per_sample(half, f, 1)[0] == pytest.approx(0.25, abs=1e-12)
    with pytest.raises(EffectParamError, match="normalize"):
        run("MOTION_BLUR", f, 0.5, (0.0, 1.0), {"weight": "CUSTOM", "curve": ((0.0, 0.0), (1.0, 0.0)),
                                                 "normalize": True})


@pytest.mark.parametrize("reference", ["CURRENT", "TRACE_END", "TRACE_START"])
def test_zero_length_blur_is_the_instant(reference):
    """Past = Future = 0: the blur's limit, the surface seen at that instant with the whole curve's
    weight (BOX and RAMP 2x: 1; a flat 0.4: 0.4), not nothing; an instant the surface does not cover
    gets nothing."""
    f = sliding_square_pixel(0.1, None)                  # the ray is inside for t in [0.125, 0.625]
    flat = {"weight": "CUSTOM", "curve": ((0.0, 0.4), (1.0, 0.4))}
    for q, weight, expect in ((0.3, {"weight": "BOX"}, 1.0), (0.3, {"weight": "RAMP"}, 1.0), (0.3, flat, 0.4),
                              (0.7, {"weight": "BOX"}, 0.0)):
        em = run("MOTION_BLUR", f, q, (q, q), {**weight, "reference": reference}, dt=0.1)
        assert coverage_per_sample(em, f, 1)[0] == pytest.approx(expect, abs=1e-12), (q, weight)
        if expect:
            assert np.array_equal(em.index, fragments_at(f, q))


def _layered_scene(dt):
    """Several pixel samples, two surfaces (near square moving, far static plane), partial bins."""
    segs = []
    for s in range(12):
        start = 0.05 + 0.071 * s
        segs.append(dict(sample=s, t0=start, t1=start + 0.33, depth=2.0, uv=(0.1 * s, 0.2),
                         position=lambda t, s=s: np.array([s, t, 0.0])))
        segs.append(dict(sample=s, t0=-1.0, t1=2.0, depth=7.0, uv=(0.5, 0.01 * s),
                         position=lambda t, s=s: np.array([s, 0.0, -5.0])))
    return frags_from_segments(segs, dt, (-1.0, 2.0))


@pytest.mark.parametrize("current", [0.3, 0.5, 0.4, 0.777])
def test_spike_on_zero_floor_reproduces_instant_exactly(current):
    f = _layered_scene(0.1)
    inst = run("INSTANT", f, current, (current - 0.1, current + 0.1))
    spike = run("MOTION_BLUR", f, current, (current - 1.0, current + 0.5), {"weight": "SPIKE"})
    for name in ("index", "color", "coverage", "depth"):
        assert np.array_equal(getattr(inst, name), getattr(spike, name)), name
    assert np.all(inst.coverage == 1.0)
    # Exactly one surface per pixel sample, the nearest one covering it at `current`.
    assert np.array_equal(np.sort(f.sample[inst.index]), np.arange(12))
    for i in inst.index:
        s = f.sample[i]
        start = 0.05 + 0.071 * s
        near_covers = start <= current <= start + 0.33
        assert f.depth[i] == (2.0 if near_covers else 7.0)


def test_spike_on_a_floor_adds_a_faint_box_blur():
    f = sliding_square_pixel(0.1, (0.0, 1.0))
    em = run("MOTION_BLUR", f, 0.3, (0.0, 1.0), {"weight": "SPIKE", "spike_floor": 0.2, "spike_weight": 0.5})
    total = coverage_per_sample(em, f, 1)[0]
    assert total == pytest.approx(0.2 * 0.5 + 0.5, abs=1e-12)


def test_instant_at_a_time_not_covered_emits_nothing_and_offset_moves_the_instant():
    f = sliding_square_pixel(0.1, (0.0, 1.0))
    assert len(run("INSTANT", f, 0.7, (0.6, 0.8)).index) == 0
    # The pixel is covered during [0.125, 0.625]: exactly at the ends too, not beyond (not bin-rounded)
    for q, n in ((0.124, 0), (0.125, 1), (0.625, 1), (0.626, 0), (0.13, 1)):
        em = run("INSTANT", f, 0.0, (q - 0.1, q + 0.1), {"time_offset": q})
        assert len(em.index) == n, q
    # Outside its window it emits nothing.
    assert len(run("INSTANT", f, 0.0, (0.0, 0.1), {"time_offset": 0.3}).index) == 0


def test_reference_time_blur_grows_with_the_trace_age():
    # Three pixels passed by the object at different times: each is covered for 0.5 frames and left at
    # r = 10, 7, 4 (ages 0, 3, 6 at current 10).  TRACE_END box: coverage = min(D, Lr) / Lr with
    # Lr = blur_length + growth * age.
    segs = [dict(sample=i, t0=r - 0.5, t1=r, depth=1.0) for i, r in enumerate((10.0, 7.0, 4.0))]
    f = frags_from_segments(segs, 0.1, (0.0, 10.0))
    em = run("MOTION_BLUR", f, 10.0, (0.0, 10.0), {"reference": "TRACE_END", "blur_length": 0.25,
                                                  "blur_growth": 0.5})
    got = coverage_per_sample(em, f, 3)
    Lr = np.array([0.25, 0.25 + 1.5, 0.25 + 3.0])
    assert got == pytest.approx(np.minimum(0.5, Lr) / Lr, abs=1e-12)
    # A ramp anchored at the trace end: the weight x runs over [r - Lr, r]; for Lr = 2, D = 0.5 the part is
    # x in [0.75, 1] of w = 2x -> 1 - 0.5625.
    em = run("MOTION_BLUR", f, 10.0, (0.0, 10.0), {"reference": "TRACE_END", "blur_length": 2.0,
                                                  "blur_growth": 0.0, "weight": "RAMP"})
    assert coverage_per_sample(em, f, 3) == pytest.approx([0.4375] * 3, abs=1e-12)
    # TRACE_START anchors at the earliest time: same box result by symmetry.
    em = run("MOTION_BLUR", f, 10.0, (0.0, 10.0), {"reference": "TRACE_START", "blur_length": 0.25,
                                                  "blur_growth": 0.5})
    ages = np.abs(10.0 - np.array([9.5, 6.5, 3.5]))
    Ls = 0.25 + 0.5 * ages
    assert coverage_per_sample(em, f, 3) == pytest.approx(np.minimum(0.5, Ls) / Ls, abs=1e-12)
    # SPIKE with a trace reference puts the spike on the fragment holding r.
    em = run("MOTION_BLUR", f, 10.0, (0.0, 10.0), {"reference": "TRACE_END", "weight": "SPIKE"})
    assert len(em.index) == 3 and np.all(em.coverage == 1.0)
    assert np.allclose(f.time[em.index] + 0.5 * f.duration[em.index], [10.0, 7.0, 4.0])


# ------------------------------------------------------------------------------------------------
# Stroboscopic

def _moving_bar(n_pix=80, speed=0.5, length=1.5, dt=0.1, window=(-10.0, 1.0)):
    """A bar [x - length, x] with x = speed*t moving +x over pixels at x_p = 0.1 p - 4 (1D, ortho)."""
    segs = []
    for p in range(n_pix):
        xp = 0.1 * p - 4.0
        # covered while x(t) - length <= xp <= x(t)
        segs.append(dict(sample=p, t0=xp / speed, t1=(xp + length) / speed, depth=3.0, uv=(0.01 * p, 0.5),
                         position=lambda t, xp=xp: np.array([xp, 0.0, 0.0]),
                         velocity=lambda t: np.array([speed, 0.0, 0.0])))
    return frags_from_segments(segs, dt, window)


def test_strobe_copies_sit_exactly_at_the_strobe_times():
    f = _moving_bar()
    em = run("STROBOSCOPIC", f, 0.0, (-8.0, 0.0), {"spacing": 2.5, "time_falloff": 0.5})
    # Copies at 0, -2.5, -5, -7.5: each equals the instant render at that time, with coverage
    # 1 - 0.5 * age / 8.
    expect_idx, expect_cov = [], []
    for k in range(4):
        T = -2.5 * k
        idx = at(f, T, (-8.0, 0.0))
        expect_idx.append(idx)
        expect_cov.append(np.full(idx.shape[0], 1.0 - 0.5 * (2.5 * k) / 8.0))
        a, b = f.time[idx] - f.duration[idx] / 2, f.time[idx] + f.duration[idx] / 2
        assert np.all((a <= T + 1e-12) & (b >= T - 1e-12))
        # the bar covers exactly the pixels with x(T) - length <= xp <= x(T) (at T = 0 the leading edge
        # x = 0 is only touched by the bin after the window's end, so it is left out)
        xs = 0.1 * f.sample[idx] - 4.0
        allx = 0.1 * np.arange(80) - 4.0
        inside = (allx >= 0.5 * T - 1.5 - 1e-12) & (allx <= 0.5 * T + 1e-12)
        if T == 0.0:
            inside &= allx < -1e-9
        assert np.array_equal(np.sort(xs), allx[inside])
    idx = np.concatenate(expect_idx)
    cov = np.concatenate(expect_cov)
    order = np.lexsort((np.arange(idx.shape[0]), idx))
    assert np.array_equal(em.index, idx[order])
    assert np.allclose(em.coverage, cov[order], atol=1e-15)
    assert np.array_equal(em.color, shade_uvx(f.take(em.index)))


def test_strobe_options_current_max_copies_angle_and_texture():
    f = _moving_bar()
    w = (-8.0, 0.0)
    no_cur = run("STROBOSCOPIC", f, 0.0, w, {"spacing": 2.5, "include_current": False, "time_falloff": 0.0})
    assert not np.isin(no_cur.index, at(f, 0.0, w)).any()
    one = run("STROBOSCOPIC", f, 0.0, w, {"spacing": 2.5, "max_copies": 1, "time_falloff": 0.0})
    assert np.array_equal(one.index, np.sort(np.concatenate([at(f, 0.0, w), at(f, -2.5, w)])))
    # Normals along +x face the motion: kept; along -x: faded by angle_falloff.
    fwd = run("STROBOSCOPIC", f, 0.0, w, {"spacing": 2.5, "angle_falloff": 0.8, "time_falloff": 0.0})
    assert np.allclose(fwd.coverage, 1.0 - 0.8 * 0.5)  # normal (0,0,1) is at 90 degrees: f = 1/2
    f.normal[:] = (-1.0, 0.0, 0.0)
    back = run("STROBOSCOPIC", f, 0.0, w, {"spacing": 2.5, "angle_falloff": 0.8, "time_falloff": 0.0})
    assert np.allclose(back.coverage, 0.2)
    inv = run("STROBOSCOPIC", f, 0.0, w, {"spacing": 2.5, "angle_falloff": 0.8, "time_falloff": 0.0,
                                          "angle_invert": True})
    assert np.allclose(inv.coverage, 1.0)
    # Texture: luminance by UV; uv.x = 0.01 p.
    tex = lambda name, uv: np.column_stack([uv[:, 0]] * 3)
    t = run("STROBOSCOPIC", f, 0.0, w, {"spacing": 2.5, "texture": "stripes.png", "time_falloff": 0.0,
                                        "texture_falloff": 1.0}, textures=tex)
    assert np.allclose(t.coverage, np.clip(f.uv[t.index, 0], 0, 1)[t.coverage > 0])
    with pytest.raises(EffectParamError, match="texture"):
        run("STROBOSCOPIC", f, 0.0, w, {"texture": "stripes.png"})


# ------------------------------------------------------------------------------------------------
# Speed lines

def _plane_under_seed(ys, xs, v=1.0, dt=0.05, window=(-10.0, 0.0)):
    """A large plane moving +x at speed v covering every pixel sample (x, y) during the window; the
    surface point under the pixel is (x, y, 0).  One seed on the plane passes x = 0 at t = 0."""
    segs = []
    pix = []
    for y in ys:
        for x in xs:
            pix.append((x, y))
            segs.append(dict(sample=len(pix) - 1, t0=window[0], t1=window[1], depth=4.0,
                             position=lambda t, x=x, y=y: np.array([x, y, 0.0]),
                             velocity=lambda t: np.array([v, 0.0, 0.0])))
    f = frags_from_segments(segs, dt, window)
    seed_fn = lambda times: np.stack([v * np.asarray(times), 0 * times, 0 * times], axis=1)[:, None, :]
    return f, np.array(pix), seed_fn


def test_speed_line_width_for_a_seed_moving_across_the_view():
    ys = [0.0, 0.01, 0.019, 0.021, 0.03, -0.015, -0.025]
    xs = [-0.5, -2.0, -4.5, -7.0, -9.0]
    f, pix, seed_fn = _plane_under_seed(ys, xs)
    params = {"width": 0.02, "length": 8.0, "fade_head": 0.0, "fade_tail": 0.0}
    em = run("SPEED_LINES", f, 0.0, (-10.0, 0.0), params, seeds=seed_fn)
    hit = np.zeros(len(pix), bool)
    hit[f.sample[em.index]] = True
    # The seed at time t sits at (t, 0, 0); it passes the pixel (x, y) at t = x at distance |y|, and the
    # closest approach is found inside a fragment whatever dt is: exactly |y| < width, -8 <= x <= 0.
    expected = (np.abs(pix[:, 1]) < 0.02) & (pix[:, 0] >= -8.0) & (pix[:, 0] <= 0.0)
    assert np.array_equal(hit, expected)
    # One fragment per pixel sample and seed, the one holding the closest approach at t = x.
    assert len(np.unique(f.sample[em.index])) == len(em.index)
    x_of = pix[f.sample[em.index], 0]
    ends = f.time[em.index][:, None] + np.array([-0.5, 0.5]) * f.duration[em.index][:, None]
    assert np.all((ends[:, 0] <= x_of + 1e-12) & (ends[:, 1] >= x_of - 1e-12))
    assert np.all(em.coverage == 1.0)
    # The same pixels for a coarse and a fine trace sampling distance.
    for dt in (0.5, 0.013):
        g, _, _ = _plane_under_seed(ys, xs, dt=dt)
        em2 = run("SPEED_LINES", g, 0.0, (-10.0, 0.0), params, seeds=seed_fn)
        hit2 = np.zeros(len(pix), bool)
        hit2[g.sample[em2.index]] = True
        assert np.array_equal(hit2, expected), dt


def test_speed_line_tail_width_and_fades():
    ys = [0.0, 0.015, 0.025, 0.035]
    xs = [-0.5, -6.0]
    f, pix, seed_fn = _plane_under_seed(ys, xs)
    # width grows from 0.02 at the head to 0.04 at the tail (u = 1 at t = -8): at x = -6 (u = 0.75) the
    # width is 0.035, so y = 0.025 is on the line there but not at x = -0.5 (width 0.02125).
    em = run("SPEED_LINES", f, 0.0, (-10.0, 0.0),
             {"width": 0.02, "width_tail": 2.0, "length": 8.0, "fade_head": 0.0, "fade_tail": 0.0},
             seeds=seed_fn)
    hits = {tuple(pix[s]) for s in f.sample[em.index]}
    assert hits == {(-0.5, 0.0), (-0.5, 0.015), (-6.0, 0.0), (-6.0, 0.015), (-6.0, 0.025)}
    # Fades: head over 0.25 of the length, tail over 0.5; at u = x/-8: -0.5 -> u=1/16 -> 0.25 fade-in,
    # -6 -> u = 0.75 -> fade-out (1 - 0.75) / 0.5 = 0.5.  u is taken at the closest approach t = x.
    em = run("SPEED_LINES", f, 0.0, (-10.0, 0.0),
             {"width": 0.02, "length": 8.0, "fade_head": 0.25, "fade_tail": 0.5}, seeds=seed_fn)
    for i, c in zip(em.index, em.coverage):
        u = -pix[f.sample[i], 0] / 8.0
        assert c == pytest.approx(min(1.0, u / 0.25) * min(1.0, (1 - u) / 0.5), abs=1e-12)
    x_hit = sorted(set(pix[f.sample[em.index], 0]))
    assert x_hit == [-6.0, -0.5]
    # Gap: the head moves back by the gap, so x = -0.5 (t ~ -0.5) is before the head.
    em = run("SPEED_LINES", f, 0.0, (-10.0, 0.0), {"width": 0.02, "length": 8.0, "gap": 1.0}, seeds=seed_fn)
    assert set(pix[f.sample[em.index], 0]) == {-6.0}


def test_speed_line_tubular_normal_noise_and_errors():
    f, pix, seed_fn = _plane_under_seed([0.0, 0.01, -0.01], [-3.0])
    seen = {}

    def shade_normal(fr):
        seen["n"] = fr.normal.copy()
        return np.ones((len(fr), 3))

    ctx = EffectContext(current_time=0.0, window=(-10.0, 0.0), shade=shade_normal, seeds=seed_fn,
                        params={"width": 0.02, "length": 8.0, "tubular": True, "fade_head": 0, "fade_tail": 0})
    em = builtin.speed_lines_program(f, ctx)
    n = seen["n"]
    ys = pix[f.sample[em.index], 1]
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    # Bent toward the side of the line the fragment is on, by s = distance / width (~0.5 at |y| = 0.01).
    assert np.all(np.sign(n[ys != 0, 1]) == np.sign(ys[ys != 0]))
    assert np.allclose(np.abs(n[ys != 0, 1]), np.abs(ys[ys != 0]) / 0.02, atol=0.07)
    center = n[ys == 0]
    assert np.allclose(center, [0, 0, 1], atol=0.1)
    # Noise attenuates deterministically.
    p = {"width": 0.02, "length": 8.0, "noise_amount": 1.0, "fade_head": 0, "fade_tail": 0}
    a = run("SPEED_LINES", f, 0.0, (-10.0, 0.0), p, seeds=seed_fn)
    b = run("SPEED_LINES", f, 0.0, (-10.0, 0.0), p, seeds=seed_fn)
    assert np.array_equal(a.coverage, b.coverage) and np.all(a.coverage <= 1.0)
    with pytest.raises(ValueError, match="seeds"):
        run("SPEED_LINES", f, 0.0, (-10.0, 0.0), {})


# ------------------------------------------------------------------------------------------------
# Seeds

def _grid_motion(n=6, times=(0.0, 1.0, 3.0), shift=(1.0, 0.5, 0.0)):
    xs, ys = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1))
    v = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)])
    faces = []
    for j in range(n):
        for i in range(n):
            a = j * (n + 1) + i
            faces += [(a, a + 1, a + n + 2), (a, a + n + 2, a + n + 1)]
    pos = np.stack([v + np.asarray(shift) * t for t in times])
    uvs = v[np.array(faces)][:, :, :2]
    return MotionData("grid", np.array(faces), np.array(times, float), pos, uvs=uvs)


def test_distribute_seeds_is_deterministic_on_the_surface_and_well_spread():
    m = _grid_motion()
    f1, b1 = seeds.distribute_seeds(m, 16, rng_seed=3)
    f2, b2 = seeds.distribute_seeds(m, 16, rng_seed=3)
    assert np.array_equal(f1, f2) and np.array_equal(b1, b2)
    assert f1.shape == (16,) and b1.shape == (16, 3)
    assert np.all(b1 >= 0) and np.allclose(b1.sum(axis=1), 1.0)
    p = seeds.seed_positions(m, f1, b1, [0.0])[0]
    d = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(16) * 9
    # 16 points on the unit square: farthest-point sampling keeps them at least ~1/4 apart (a random
    # pick of 16 gives typically ~0.05).
    assert d.min() > 0.15
    f3, _ = seeds.distribute_seeds(m, 16, rng_seed=4)
    assert not np.array_equal(f1, f3)


def test_distribute_seeds_does_not_depend_on_the_order_of_faces_or_corners():
    """The same surface stored with its faces in another order and each face's corners rotated (as
    Blender may store one mesh from one process to the next) gives the same seed points."""
    m = _grid_motion()
    f1, b1 = seeds.distribute_seeds(m, 16, rng_seed=3)
    rng = np.random.default_rng(7)
    perm = rng.permutation(m.n_faces)
    rot = rng.integers(0, 3, m.n_faces)
    faces = np.stack([np.roll(m.faces[p], -int(r)) for p, r in zip(perm, rot)])
    shuffled = MotionData("grid", faces, m.times, m.positions)
    f2, b2 = seeds.distribute_seeds(shuffled, 16, rng_seed=3)
    p1 = seeds.seed_positions(m, f1, b1, [0.0])[0]
    p2 = seeds.seed_positions(shuffled, f2, b2, [0.0])[0]
    assert np.array_equal(perm[f2], f1)
    np.testing.assert_allclose(p2, p1, rtol=0, atol=1e-12)


def test_seed_positions_follow_the_linear_motion_and_vertex_seeds():
    m = _grid_motion()
    faces, barys = seeds.vertex_seeds(m, [0, 48])
    pos = seeds.seed_positions(m, faces, barys, [0.0, 0.5, 2.0, 5.0])
    v0 = m.positions[0][[0, 48]]
    # shift (1, .5, 0) per frame, held after the last sample t = 3
    exp = np.stack([v0, v0 + [0.5, 0.25, 0], v0 + [2, 1, 0], v0 + [3, 1.5, 0]])
    assert np.allclose(pos, exp, atol=1e-15)
    fn = seeds.make_seed_fn(m, {"seed_mode": "VERTICES", "seed_vertices": (48,)})
    assert fn.count == 1 and np.allclose(fn.uv, [[1.0, 1.0]]) and fn([0.5]).shape == (1, 1, 3)
    fn = seeds.make_seed_fn(m, {"seed_mode": "VERTICES", "seed_vertices": ()}, seed_vertices=np.array([0]))
    assert np.allclose(fn([0.0])[0, 0], [0, 0, 0])
    with pytest.raises(seeds.SeedError, match="'grid'.*49 vertices"):
        seeds.vertex_seeds(m, [49])
    with pytest.raises(seeds.SeedError, match="no seed vertices"):
        seeds.make_seed_fn(m, {"seed_mode": "VERTICES", "seed_vertices": ()})
    assert seeds.make_seed_fn(m, get_effect("SPEED_LINES").resolve({"seed_count": 5})).count == 5


# ------------------------------------------------------------------------------------------------
# Time shift

def _rotating_rod(omega, radii, angles, dt, window, half_width=0.02):
    """A thin rod along the angle omega*t from the origin (top view).  Pixel sample at polar (rho, phi)
    is covered while |phi - omega t| < asin(half_width / rho), its surface point moving at omega*rho."""
    segs, pix = [], []
    for rho in radii:
        for phi in angles:
            pix.append((rho, phi))
            d = math.asin(half_width / rho)
            pos = np.array([rho * math.cos(phi), rho * math.sin(phi), 0.0])
            vel = omega * rho * np.array([-math.sin(phi), math.cos(phi), 0.0])
            segs.append(dict(sample=len(pix) - 1, t0=(phi - d) / omega, t1=(phi + d) / omega, depth=5.0,
                             position=lambda t, pos=pos: pos, velocity=lambda t, vel=vel: vel))
    return frags_from_segments(segs, dt, window), np.array(pix)


def test_time_shift_makes_the_tip_of_a_rotating_rod_lag():
    omega, m = 0.1, -2.0
    radii = [0.5, 1.0, 2.0]
    angles = np.linspace(0.0, 1.5, 301)  # 0.005 rad apart
    f, pix = _rotating_rod(omega, radii, angles, 0.1, (-5.0, 15.0))
    shift_ctx = EffectContext(current_time=10.0, window=(-5.0, 15.0), params={"magnitude": m, "max_shift": 100.0},
                              shade=shade_uvx, dt=0.1)
    shifted = builtin.time_shift_program(f, shift_ctx)
    assert len(shifted) == len(f)
    # t' = t - m |v| = t + 2 * omega * rho: later for faster (outer) points
    assert np.allclose(shifted.time - f.time, -m * omega * pix[f.sample, 0], atol=1e-15)
    em = run("INSTANT", shifted, 10.0, (9.9, 10.1))
    for rho in radii:
        sel = pix[shifted.sample[em.index], 0] == rho
        mean_angle = pix[shifted.sample[em.index][sel], 1].mean()
        # Seen at real time 10 - 2 * omega * rho: angle omega * (10 - 0.2 rho) = 1 - 0.02 rho.
        assert mean_angle == pytest.approx(omega * (10.0 + m * omega * rho), abs=0.003), rho
    # max_shift clamps; positive magnitude leads.
    clamp = builtin.time_shift_program(f, EffectContext(10.0, (-5, 15), {"magnitude": m, "max_shift": 0.1},
                                                        shade_uvx, dt=0.1))
    assert np.max(np.abs(clamp.time - f.time)) == pytest.approx(0.1)
    lead = builtin.time_shift_program(f, EffectContext(10.0, (-5, 15), {"magnitude": 2.0}, shade_uvx, dt=0.1))
    assert np.all(lead.time <= f.time)
    # bins follow the new times; visibility is per (sample, new bin)
    assert np.array_equal(shifted.bin, np.floor(shifted.time / 0.1).astype(np.int64))
    # the input stays as it was: the fields the shift replaces are new arrays, the others are the
    # input's own (views, nothing copied)
    before = {name: getattr(f, name).copy() for name in ("time", "duration", "bin", "visible")}
    again = builtin.time_shift_program(f, shift_ctx)
    for name, value in before.items():
        assert np.array_equal(getattr(f, name), value), name
        assert not np.shares_memory(getattr(again, name), getattr(f, name)), name
    for name in ("sample", "depth", "velocity", "segment"):
        assert np.shares_memory(getattr(again, name), getattr(f, name)), name


def _shift_chain(segs, dt, m=-1.0, max_shift=10.0):
    f = frags_from_segments(segs, dt)
    for i, s in enumerate(segs):
        f.facing[f.segment == i] = s.get("facing", 1)
    ctx = EffectContext(current_time=0.0, window=(-10.0, 10.0), params={"magnitude": m, "max_shift": max_shift},
                        shade=shade_uvx, dt=dt)
    return f, builtin.time_shift_program(f, ctx)


def _spans(sh, sel):
    sel = sel[np.argsort(sh.time[sel])]
    return sh.time[sel] - 0.5 * sh.duration[sel], sh.time[sel] + 0.5 * sh.duration[sel]


def test_time_shift_tiles_the_shifted_time_of_a_surface_whose_speed_changes():
    # One pixel sample covered on [0, 2] by a front (depth 5) and a back (depth 6) surface of one
    # closed object, meeting at silhouettes at both ends (equal speed there).  The front's speed grows
    # along the pass, so its fragments' midpoint shifts differ by 0.03 frames from bin to bin:
    # shifting each whole fragment by its own midpoint value left 0.03-frame gaps where an instant
    # found only the back face (the dark notches along the demo's bent rod).
    front = lambda t: np.array([0.5 + 0.3 * t, 0.0, 0.0])
    back = lambda t: np.array([0.5 + 0.3 * t + 0.2 * math.sin(0.5 * math.pi * t), 0.0, 0.0])
    segs = [dict(sample=0, t0=0.0, t1=2.0, depth=5.0, velocity=front, trace=0, facing=1),
            dict(sample=0, t0=0.0, t1=2.0, depth=6.0, velocity=back, trace=1, facing=-1)]
    f, sh = _shift_chain(segs, 0.1)
    fa, fb = _spans(sh, np.flatnonzero(f.facing > 0))
    ba, bb = _spans(sh, np.flatnonzero(f.facing < 0))
    # no gap and no overlap between consecutive shifted parts; t' = t + |v| is exact for a linear speed
    assert np.max(np.abs(fa[1:] - fb[:-1])) <= 1e-14 and np.max(np.abs(ba[1:] - bb[:-1])) <= 1e-14
    np.testing.assert_allclose(fa[1:], np.arange(1, 20) * 0.1 * 1.3 + 0.5, rtol=0, atol=1e-14)
    # the silhouettes: one surface point, one shift, the mean of the front's exact end value and the
    # back's linear extrapolation (off by 0.2 sin's curvature: 0.2 (pi/2)^2 * 0.05 * 0.15 / 2 = 1.9e-3
    # frames at most, half of it after the mean)
    assert ba[0] == fa[0] and bb[-1] == fb[-1]
    assert abs(fa[0] - 0.5) <= 1e-3 and abs(fb[-1] - 3.1) <= 1e-3
    # so at every instant the front face is the surface seen
    for q in np.linspace(fa[0], fb[-1], 2001):
        idx = fragments_at(sh, q)
        assert idx.shape[0] == 1 and sh.facing[idx[0]] == 1, q
    # durations are the shifted parts' lengths: the front stands for 3.1 - 0.5 frames of shifted time
    assert sh.duration[f.facing > 0].sum() == pytest.approx(fb[-1] - fa[0], abs=1e-13)


def test_time_shift_does_not_join_a_window_cut_at_two_points_of_different_speed():
    # A front and a back trace cut by the sampled window at t = 2 end together but are two surface
    # points (speeds 0.5 and 1.0): each keeps its own shift there.
    segs = [dict(sample=0, t0=0.0, t1=2.0, depth=5.0, velocity=lambda t: np.array([0.5, 0, 0]), trace=0),
            dict(sample=0, t0=0.0, t1=2.0, depth=6.0, velocity=lambda t: np.array([1.0, 0, 0]), trace=1,
                 facing=-1)]
    f, sh = _shift_chain(segs, 0.1)
    fa, fb = _spans(sh, np.flatnonzero(f.facing > 0))
    ba, bb = _spans(sh, np.flatnonzero(f.facing < 0))
    assert (fa[0], fb[-1]) == pytest.approx((0.5, 2.5), abs=1e-14)
    assert (ba[0], bb[-1]) == pytest.approx((1.0, 3.0), abs=1e-14)
    np.testing.assert_allclose(sh.duration, f.duration, rtol=0, atol=1e-15)


def _spinning_cylinder(nv=24, r=0.18, length=5.0, omega=0.3):
    """The demo's rod (tools/demo_scene.py): a closed 24-sided cylinder spinning at omega rad/frame
    about the view axis through its centre, sampled every quarter frame."""
    ang = 2 * np.pi * np.arange(nv) / nv
    ring = np.stack([r * np.cos(ang), r * np.sin(ang), np.zeros(nv)], 1)
    verts = np.concatenate([ring - [0, 0, length / 2], ring + [0, 0, length / 2],
                            [[0, 0, -length / 2], [0, 0, length / 2]]])
    faces = []
    for i in range(nv):
        j = (i + 1) % nv
        faces += [[i, j, nv + j], [i, nv + j, nv + i], [2 * nv, j, i], [2 * nv + 1, nv + i, nv + j]]
    times = np.arange(0.0, 12.0 + 1e-9, 0.25)
    pos = []
    for t in times:
        c, s = math.cos(omega * t), math.sin(omega * t)
        pos.append(verts @ np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]).T + [4.8, 0.0, 3.0])
    return MotionData("Rod", np.array(faces), times, np.array(pos))


def test_instant_after_time_shift_sees_the_front_of_the_closed_spinning_rod_everywhere():
    # The demo's rod at 160 x 90: TIME_SHIFT (magnitude -3, fast ends lag up to 2.25 frames) then
    # INSTANT.  The rod is closed, so wherever an instant meets its back face it meets its front
    # face nearer to the camera; before the shift kept each fragment's parts contiguous, 6 pixel
    # samples showed the back face through gaps of the front's shifted time.
    from motion_effects.tao.camera import Camera, look_at, perspective_frame
    from motion_effects.tao.fragments import make_fragments
    from motion_effects.tao.kernel import trace_object
    motion = _spinning_cylinder()
    cam = Camera(look_at((4.8, -17.0, 3.0), (4.8, 0.0, 3.0), up=(0, 0, 1)), 160, 90, perspective_frame(160, 90, 40.0))
    fx = [EffectInstance("TIME_SHIFT", window_past=6.0, params={"magnitude": -3.0, "max_shift": 6.0}),
          EffectInstance("INSTANT")]
    w = windows.required_windows(fx, 10.0, dt=0.1)
    f = make_fragments(trace_object(motion, cam, windows=w), [motion], cam, 0.1, windows=[w])
    sh = builtin.time_shift_program(f, make_context(fx[0], 10.0, shade_uvx, dt=0.1))
    a, b = sh.time - 0.5 * sh.duration, sh.time + 0.5 * sh.duration
    at_q = (a <= 10.0) & (b >= 10.0)
    seen_front = np.unique(sh.sample[at_q & (sh.facing > 0)])
    seen_back = np.unique(sh.sample[at_q & (sh.facing < 0)])
    assert seen_front.size > 150 and np.all(np.isin(seen_back, seen_front))
    em = run("INSTANT", sh, 10.0, windows.effect_window(fx[1], 10.0, 0.1))
    assert np.array_equal(np.sort(sh.sample[em.index]), seen_front) and np.all(sh.facing[em.index] == 1)


# ------------------------------------------------------------------------------------------------
# Windows and stacking

def test_effect_windows_and_required_windows():
    E = EffectInstance
    assert windows.effect_window(E("MOTION_BLUR", 2.0, 1.0), 10.0) == (8.0, 11.0)
    assert windows.effect_window(E("INSTANT", params={"time_offset": -3.0}), 10.0, dt=0.1) == (6.9, 7.1)
    fx = [E("MOTION_BLUR", 4.0, 0.0), E("TIME_SHIFT", params={"magnitude": -2.0, "max_shift": 5.0}),
          E("STROBOSCOPIC", 6.0, 0.0), E("INSTANT", params={"time_offset": 5.0})]
    # shift lag S = min(5, 2 * 1.5) = 3 widens the followers backwards
    assert windows.required_windows(fx, 100.0, max_speed=1.5, dt=0.0) == [(91.0, 100.0), (102.0, 105.0)]
    # without a known speed the lag is max_shift = 5; touching ranges merge
    assert windows.required_windows(fx, 100.0) == [(89.0, 105.0)]
    # INSTANT needs only its instant sampled, whatever dt: no extra TAO samples for the padding
    assert windows.required_windows([E("INSTANT", params={"time_offset": 1.0})], 14.0, dt=0.1) == [(15.0, 15.0)]
    fx[0].enabled = False
    lead = [E("TIME_SHIFT", params={"magnitude": 1.0, "max_shift": 2.0}), E("MOTION_BLUR", 1.0, 1.0)]
    assert windows.required_windows(lead, 0.0) == [(-1.0, 3.0)]
    assert windows.required_windows([E("MOTION_BLUR", 0, 0, enabled=False)], 0.0) == []
    with pytest.raises(ValueError, match="window_past"):
        windows.effect_window(E("MOTION_BLUR", -1.0, 0.0), 0.0)


def test_stacking_blur_plus_crisp_instant_and_shift_plus_strobe():
    f = _moving_bar(window=(-10.0, 1.0))
    fx = [EffectInstance("MOTION_BLUR", 4.0, 0.0), EffectInstance("INSTANT"),
          EffectInstance("TIME_SHIFT", params={"magnitude": -2.0}),
          EffectInstance("STROBOSCOPIC", 8.0, 0.0, params={"spacing": 2.5, "time_falloff": 0.0})]
    out = run_object_effects(f, fx, lambda inst: make_context(inst, 0.0, shade_uvx, dt=0.1))
    assert [inst.type_id for inst, _ in out] == ["MOTION_BLUR", "INSTANT", "STROBOSCOPIC"]
    blur, inst, strobe = (em for _, em in out)
    assert np.array_equal(blur.index, run("MOTION_BLUR", f, 0.0, (-4.0, 0.0)).index)
    assert np.array_equal(inst.index, fragments_at(f, 0.0))
    # Every point moves at 0.5, so the shift is a constant +1 frame: the strobe copies are the real
    # surfaces at T_k - 1.
    expect = np.sort(np.concatenate([at(f, -2.5 * k, (-8.0, 0.0), shift=1.0) for k in range(4)]))
    assert np.array_equal(strobe.index, expect)
    # Effects before the shift are unaffected by it; disabling drops one.
    fx[1].enabled = False
    out = run_object_effects(f, fx, lambda inst: make_context(inst, 0.0, shade_uvx, dt=0.1))
    assert [inst.type_id for inst, _ in out] == ["MOTION_BLUR", "STROBOSCOPIC"]


def test_every_effect_emits_only_inside_its_window():
    f = _moving_bar(window=(-10.0, 1.0))
    seed_fn = lambda times: np.stack([0.5 * np.asarray(times) - 0.5, 0 * times, 0 * times], axis=1)[:, None, :]
    cases = [("INSTANT", {"time_offset": -1.0}), ("MOTION_BLUR", {}), ("STROBOSCOPIC", {"spacing": 1.0}),
             ("SPEED_LINES", {"width": 0.5, "length": 50.0})]
    for tid, params in cases:
        inst = EffectInstance(tid, 3.0, 0.5, params=params)
        win = windows.effect_window(inst, 0.0, dt=0.1)
        em = run(tid, f, 0.0, win, params, seeds=seed_fn)
        assert len(em.index) > 0, tid
        assert np.all((f.time[em.index] >= win[0]) & (f.time[em.index] <= win[1])), tid
        assert em.color.shape == (len(em.index), 3) and np.all((em.coverage > 0) & (em.coverage <= 1))


# ------------------------------------------------------------------------------------------------
# End to end through the trace kernel and the fragment resampler

def _kernel_fragments(dt, window):
    """The DESIGN.md §8 oracle: unit square [-1,1]^2 at distance 5 sliding +4 in x over frames [0, 1],
    one pixel whose ray passes through (1.5, 0.3) on the square's plane: inside for tau in
    [0.125, 0.625]."""
    from motion_effects.tao.camera import Camera
    from motion_effects.tao.fragments import make_fragments
    from motion_effects.tao.kernel import trace_object

    base = np.array([[-1, -1, -5], [1, -1, -5], [1, 1, -5], [-1, 1, -5]], float)
    pos = np.stack([base, base + [4.0, 0.0, 0.0]])
    uvs = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], float)
    motion = MotionData("square", np.array([[0, 1, 2], [0, 2, 3]]), np.array([0.0, 1.0]), pos, uvs=uvs)
    u, v, h = 1.5 / 5.0, 0.3 / 5.0, 1e-3
    cam = Camera(np.eye(4), 1, 1, (u - h, v - h, u + h, v + h))
    seg = trace_object(motion, cam, 0, windows=[window])
    return make_fragments(seg, [motion], cam, dt, windows=[[window]]), motion


@pytest.mark.parametrize("dt", [0.1, 0.037, 0.25])
@pytest.mark.parametrize("window", [(0.0, 1.0), (0.2, 0.9), (0.3, 0.45)])
def test_end_to_end_box_blur_of_the_sliding_square(dt, window):
    f, _ = _kernel_fragments(dt, window)
    em = run("MOTION_BLUR", f, 0.5, window)
    inside = max(0.0, min(0.625, window[1]) - max(0.125, window[0]))
    assert coverage_per_sample(em, f, 1)[0] == pytest.approx(inside / (window[1] - window[0]), abs=1e-9)
    assert np.allclose(em.depth, 5.0, rtol=0, atol=1e-12)


def test_end_to_end_spike_instant_and_strobe_on_the_sliding_square():
    f, motion = _kernel_fragments(0.1, (0.0, 1.0))
    for q, n in ((0.124, 0), (0.125, 1), (0.3, 1), (0.625, 1), (0.626, 0)):
        em = run("INSTANT", f, q, (q - 0.1, q + 0.1))
        assert len(em.index) == n, q
        spike = run("MOTION_BLUR", f, q, (0.0, 1.0), {"weight": "SPIKE"})
        for name in ("index", "color", "coverage", "depth"):
            assert np.array_equal(getattr(em, name), getattr(spike, name)), (q, name)
    # Strobe copies at 0.5 - 0.2k for k = 0..2 inside [0.125, 0.625]: 0.5, 0.3, (0.1 is outside): two.
    em = run("STROBOSCOPIC", f, 0.5, (0.0, 0.5), {"spacing": 0.2, "time_falloff": 0.0})
    assert len(em.index) == 2
    a, b = f.time[em.index] - f.duration[em.index] / 2, f.time[em.index] + f.duration[em.index] / 2
    assert np.all((a <= [0.3 + 1e-12, 0.5 + 1e-12]) & (b >= [0.3 - 1e-12, 0.5 - 1e-12]))
    # A speed line from the vertex at (-1, 1): it passes y = 1, not the pixel's y = 0.3: nothing; a
    # width of 0.75 reaches it (distance 0.7) while the seed sweeps past x = 1.5 at t = 0.625.
    fn = seeds.make_seed_fn(motion, {"seed_mode": "VERTICES", "seed_vertices": (3,)})
    p = {"seed_mode": "VERTICES", "seed_vertices": (3,), "length": 1.0, "fade_head": 0.0, "fade_tail": 0.0}
    assert len(run("SPEED_LINES", f, 1.0, (0.0, 1.0), dict(p, width=0.5), seeds=fn).index) == 0
    em = run("SPEED_LINES", f, 1.0, (0.0, 1.0), dict(p, width=0.75), seeds=fn)
    assert len(em.index) == 1
    i = em.index[0]
    assert f.time[i] - f.duration[i] / 2 <= 0.625 + 1e-9 <= f.time[i] + f.duration[i] / 2 + 2e-9


def test_time_shift_keeps_a_trace_split_inside_a_bin_visible_and_blur_unchanged_at_zero_magnitude():
    # One pixel: a near trace crossing from face 0 to face 1 at t = 0.43 (inside bin 4 of dt = 0.1),
    # and a far static surface.
    segs = [dict(sample=0, t0=0.2, t1=0.43, depth=2.0, trace=7, face=0),
            dict(sample=0, t0=0.43, t1=0.8, depth=2.0, trace=7, face=1),
            dict(sample=0, t0=0.0, t1=1.0, depth=9.0, trace=8)]
    f = frags_from_segments(segs, 0.1, (0.0, 1.0))
    shifted = builtin.time_shift_program(f, EffectContext(0.5, (0.0, 1.0), {"magnitude": 0.0}, shade_uvx, dt=0.1))
    in_bin4 = (shifted.bin == 4) & (shifted.depth == 2.0)
    assert in_bin4.sum() == 2 and np.all(shifted.visible[in_bin4])
    assert not np.any(shifted.visible[(shifted.bin == 4) & (shifted.depth == 9.0)])
    blur = run("MOTION_BLUR", shifted, 0.5, (0.0, 1.0))
    near = shifted.depth[blur.index] == 2.0
    assert blur.coverage[near].sum() == pytest.approx(0.6, abs=1e-12)


def test_make_context_builds_window_params_and_seeds():
    m = _grid_motion()
    inst = EffectInstance("SPEED_LINES", 3.0, 0.0, params={"seed_count": 7})
    ctx = make_context(inst, 10.0, shade_uvx, dt=0.1, motion=m)
    assert ctx.window == (7.0, 10.0) and ctx.params["seed_count"] == 7 and ctx.params["width"] == 0.02
    assert ctx.seeds.count == 7 and ctx.seeds([9.0]).shape == (1, 7, 3)
    again = make_context(inst, 10.0, shade_uvx, dt=0.1, motion=m)
    assert ctx.rng_seed == again.rng_seed
    assert np.array_equal(ctx.seeds.faces, again.seeds.faces)
    with pytest.raises(EffectParamError, match="'SPEED_LINES', parameter 'seed_count'"):
        make_context(EffectInstance("SPEED_LINES", params={"seed_count": 0}), 0.0, shade_uvx)


@pytest.mark.parametrize("span", [0.6, 3.0])
def test_culled_seed_search_equals_brute_force(span):
    m = _grid_motion(n=4, times=(0.0, 1.0, 2.5, 4.0), shift=(0.7, -0.2, 0.3))
    fn = seeds.make_seed_fn(m, {"seed_mode": "AUTO", "seed_count": 9})
    rng = np.random.default_rng(5)
    n = 4000
    a = rng.uniform(-0.5, 4.5, n)
    # some parts span a sample time; with 3.0, parts of merged segments span up to all three intervals
    b = a + rng.uniform(0.0, span, n)
    pos = fn.positions_of(rng.uniform(0, 4, n), rng.integers(0, 9, n)) + rng.normal(0, 0.05, (n, 3))
    j0, d0, t0, s0 = speed_lines._nearest_seed(lambda t: fn(t), a, b, pos)          # generic callable
    j1, d1, t1, s1 = speed_lines._nearest_seed(fn, a, b, pos, margin=0.08)
    near = d0 < 0.08
    assert near.sum() > 200
    assert np.all((j1[~near] == -1) | (d1[~near] >= 0.08 - 1e-12))
    assert np.array_equal(j0[near], j1[near])
    assert np.allclose(d0[near], d1[near], rtol=0, atol=1e-13)
    assert np.allclose(t0[near], t1[near], rtol=0, atol=1e-13)
    assert np.allclose(s0[near], s1[near], rtol=0, atol=1e-12)


def test_compiled_seed_search_keeps_closed_boxes_nan_points_ties_and_static_seeds():
    from motion_effects.effects.seedpairs import nearest_seeds

    # two seeds on the same path (a tie: the lower index wins), one elsewhere; a point on the grown
    # box's closed corner is inside; a NaN point is outside every box
    ts = np.array([0.0, 1.0, 2.0])
    P = np.zeros((3, 3, 3))
    P[:, 0] = P[:, 1] = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]
    P[:, 2] = [[0.0, 5.0, 0.0], [1.0, 5.0, 0.0], [2.0, 5.0, 0.0]]
    a = np.array([0.25, 0.25, 0.25, 0.5])
    b = np.array([0.75, 0.75, 0.75, 1.5])       # the last part spans the sample time 1
    pos = np.array([[0.5, 0.1, 0.0], [1.0, 0.5, 0.5], [np.nan, 0.0, 0.0], [1.0, 0.0, 0.25]])
    j, d2, lam, spos = nearest_seeds(a, b, pos, P, ts, 0.5, 1e-12)
    assert j.tolist() == [0, 0, -1, 0]
    assert d2[0] == 0.1 * 0.1 and lam[0] == 0.5 and spos[0].tolist() == [0.5, 0.0, 0.0]
    # (1.0, 0.5, 0.5): the box of interval 0 grown by 0.5 reaches x 1.5, y and z 0.5 exactly
    assert d2[1] == 0.5 ** 2 + 0.25 ** 2 + 0.5 ** 2 and lam[1] == 1.0
    assert d2[2] == np.inf and lam[2] == 0.0
    assert d2[3] == 0.25 * 0.25 and lam[3] == 0.5 and spos[3].tolist() == [1.0, 0.0, 0.0]
    # a static object: its seeds held at their one position
    j, d2, lam, spos = nearest_seeds(a[:1], b[:1], np.array([[0.0, 4.8, 0.0]]), P[:1], ts[:1], 0.5, 0.0)
    assert j.tolist() == [2] and d2[0] == (5.0 - 4.8) ** 2 and spos[0].tolist() == [0.0, 5.0, 0.0]


def test_compiled_face_test_is_the_box_gap_test_of_every_stretch():
    from motion_effects.effects.seedpairs import faces_near_seeds

    rng = np.random.default_rng(4)
    m, nf, k = 9, 1000, 12
    # faces and seeds drifting a little around places of their own
    f_lo = rng.uniform(-3.0, 3.0, (1, nf, 3)) + rng.normal(0.0, 0.05, (m, nf, 3))
    f_hi = f_lo + rng.uniform(0.0, 0.4, (m, nf, 3))
    S = rng.uniform(-3.0, 3.0, (1, k, 3)) + rng.normal(0.0, 0.05, (m, k, 3))
    j0 = np.maximum(np.arange(m - 1) - 1, 0)
    j1 = np.minimum(np.arange(m - 1) + 3, m)
    reach2 = 0.3 ** 2
    want = np.zeros(nf, bool)
    for q in range(m - 1):
        fl, fh = f_lo[j0[q]:j1[q]].min(axis=0), f_hi[j0[q]:j1[q]].max(axis=0)
        sl, sh = S[j0[q]:j1[q]].min(axis=0), S[j0[q]:j1[q]].max(axis=0)
        gap = np.maximum(np.maximum(fl[:, None, :] - sh[None], sl[None] - fh[:, None, :]), 0.0)
        want |= (np.einsum("fkd,fkd->fk", gap, gap) <= reach2).any(axis=1)
    got = faces_near_seeds(f_lo, f_hi, S, j0.astype(np.int64), j1.astype(np.int64), reach2)
    assert 10 < want.sum() < nf and np.array_equal(got, want)


def test_speed_lines_after_a_time_shift_compare_seeds_at_the_real_time():
    # Everything moves at speed 1, so magnitude -2 shifts every fragment 2 frames later: the shifted
    # object's lines at frame 0 are the unshifted lines at frame -2, fragment for fragment.
    ys = [0.0, 0.01, 0.03]
    xs = [-0.5, -2.5, -5.0, -9.5]
    f, pix, seed_fn = _plane_under_seed(ys, xs)
    shifted = builtin.time_shift_program(f, EffectContext(0.0, (-10, 0), {"magnitude": -2.0}, shade_uvx, dt=0.05))
    assert np.allclose(shifted.source_time, f.time, rtol=0, atol=0)
    p = {"width": 0.02, "length": 8.0}
    got = run("SPEED_LINES", shifted, 0.0, (-10.0, 0.0), p, seeds=seed_fn)
    ref = run("SPEED_LINES", f, -2.0, (-12.0, -2.0), p, seeds=seed_fn)
    assert len(ref.index) > 0
    assert np.array_equal(got.index, ref.index)
    assert np.allclose(got.coverage, ref.coverage, rtol=0, atol=1e-12)
    assert set(pix[f.sample[got.index], 0]) == {-2.5, -5.0, -9.5}


def test_auto_seeds_stay_on_the_same_surface_points_across_frames():
    # Rigid motion: the windows of two frames start at different poses, the seeds are the same.
    a = _grid_motion(times=(0.0, 1.0), shift=(1.0, 0.5, 0.0))
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    pos_b = np.stack([a.positions[0] @ rot.T + [3.0, -2.0, 1.0], a.positions[1] @ rot.T + [3.5, -2.0, 1.0]])
    b = MotionData("grid", a.faces, np.array([5.0, 6.0]), pos_b, uvs=a.uvs)
    fa, ba = seeds.distribute_seeds(a, 20)
    fb, bb = seeds.distribute_seeds(b, 20)
    assert np.array_equal(fa, fb) and np.allclose(ba, bb, rtol=0, atol=1e-15)
    # Deforming: with a rest pose given, the deformation does not move the seeds on the surface.
    rest = a.positions[0]
    bent = a.positions * np.array([1.0, 1.0, 0.0]) + np.array([0.0, 0.0, 1.0]) * a.positions[..., :1] ** 2
    c = MotionData("grid", a.faces, a.times, bent, attributes={seeds.REST_ATTRIBUTE: rest})
    fc, bc = seeds.distribute_seeds(c, 20)
    assert np.array_equal(fa, fc) and np.array_equal(ba, bc)
    with pytest.raises(seeds.SeedError, match="rest_position"):
        seeds.distribute_seeds(MotionData("g", a.faces, a.times, a.positions,
                                          attributes={seeds.REST_ATTRIBUTE: rest[:, :2]}), 4)


# ------------------------------------------------------------------------------------------------
# Per-fragment parameters (what a linked node socket delivers: one value per input fragment)

PF_WINDOW = (-5.0, 0.5)
# Per pixel sample uv.x steps through 1, 1/2, 1/4, 1/8: scaling by a power of two is exact, so a
# coverage scaled by it keeps its order inside a (sample, seed) group bit for bit.
POW2 = (1.0, 0.5, 0.25, 0.125)


def _pf_frags(n_samples=24, dt=0.1):
    """Per pixel sample a near surface over [-4.5 + 0.05 s, 0.4] and a farther one over [-3, 0.3]
    (visible where the near one is absent), moving in x with their seeds; uv.x differs between the two
    surfaces of a sample, normals vary, so per-fragment values really differ inside a sample."""
    segs = []
    for s in range(n_samples):
        u = POW2[s % 4]
        nrm = np.array([0.3 * np.sin(s), 0.2 * np.cos(s), 1.0])
        for layer, (t0, t1, depth) in enumerate(((-4.5 + 0.05 * s, 0.4, 2.0), (-3.0, 0.3, 3.0))):
            segs.append(dict(sample=s, t0=t0, t1=t1, depth=depth, uv=(u * (1.0 - 0.25 * layer), 0.1 * layer + 0.01 * s),
                             trace=2 * s + layer, normal=nrm / np.linalg.norm(nrm),
                             position=lambda t, s=s, layer=layer: np.array([0.03 * s + 0.2 * t, 0.05 * layer, -2.0]),
                             velocity=lambda t, s=s: np.array([0.2, 0.01 * s, 0.0])))
    return frags_from_segments(segs, dt)


def _pf_seeds(times):
    """Three seeds riding along with samples 2, 9 and 17 (so speed lines hit their neighbours)."""
    times = np.asarray(times, dtype=np.float64)
    base = np.array([[0.06, 0.0, -2.0], [0.27, 0.0, -2.0], [0.51, 0.05, -2.0]])
    return base[None, :, :] + np.stack([0.2 * times, 0.0 * times, 0.0 * times], axis=1)[:, None, :]


# The seeds' UVs, where speed-line noise is sampled (effects.seeds.SeedFn.uv).
_pf_seeds.uv = np.array([[0.1, 0.2], [0.55, 0.3], [0.8, 0.9]])


def _pf_shade(fr):
    # Reads the normal too, so the tubular normal (tube_strength) shows in the color.
    return np.column_stack([fr.uv[:, 0], 0.5 + 0.5 * fr.normal[:, 0], fr.position[:, 0] * 0.1 + 0.5])


def _pf_textures(name, uv):
    assert name == "ramp.png"
    return np.column_stack([uv[:, 0], 0.5 * uv[:, 0], 0.25 + 0.0 * uv[:, 0], 0.5 + 0.5 * uv[:, 1]])


def _pf_run(type_id, frags, params):
    window = (-0.1, 0.1) if type_id == "INSTANT" else PF_WINDOW
    ctx = EffectContext(current_time=0.0, window=window, params=dict(params), shade=_pf_shade,
                        seeds=_pf_seeds if type_id == "SPEED_LINES" else None, textures=_pf_textures,
                        dt=0.1, rng_seed=7)
    return get_effect(type_id).program(frags, ctx)


_SL_BASE = {"width": 0.1, "length": 4.0, "fade_head": 0.2, "fade_tail": 0.3, "edge_softness": 0.3,
            "noise_amount": 0.5, "color_mode": "COLOR", "color": (0.2, 0.4, 0.9)}
# (effect, constant settings, the per-fragment parameters that matter in them)
PF_CASES = [
    ("INSTANT", {}, ["opacity"]),
    ("MOTION_BLUR", {"weight": "SPIKE", "spike_floor": 0.5, "spike_weight": 0.7, "normalize": True},
     ["spike_weight", "spike_floor", "opacity"]),
    ("MOTION_BLUR", {"weight": "SPIKE", "reference": "TRACE_END", "spike_floor": 0.3, "spike_weight": 0.7},
     ["spike_weight", "spike_floor", "blur_length", "blur_growth"]),
    ("MOTION_BLUR", {"weight": "RAMP", "reference": "TRACE_START"}, ["blur_length", "blur_growth"]),
    ("SPEED_LINES", _SL_BASE, ["width", "width_tail", "length", "gap", "fade_head", "fade_tail", "edge_softness",
                               "noise_amount", "noise_scale", "noise_speed", "opacity", "color"]),
    ("SPEED_LINES", {"width": 0.08, "length": 4.0, "tubular": True}, ["tube_strength"]),
    ("STROBOSCOPIC", {"spacing": 0.7, "angle_falloff": 0.5, "texture": "ramp.png", "texture_falloff": 0.6,
                      "color_mode": "COLOR", "color": (0.3, 0.6, 0.1)},
     ["time_falloff", "angle_falloff", "texture_falloff", "opacity", "color"]),
]
# Two valid values per parameter; the first is what the case's constant settings use.
PF_VALUES = {"opacity": (0.9, 0.4), "spike_weight": (0.7, 0.2), "spike_floor": (0.5, 0.0),
             "blur_length": (1.0, 2.5), "blur_growth": (1.0, 0.3), "width": (0.1, 0.16), "width_tail": (1.0, 2.0),
             "length": (4.0, 2.0), "gap": (0.0, 0.5), "fade_head": (0.2, 1.0), "fade_tail": (0.3, 1.0),
             "edge_softness": (0.3, 1.0), "tube_strength": (1.0, 0.4), "noise_amount": (0.5, 0.0),
             "noise_scale": (4.0, 9.0), "noise_speed": (0.2, 1.3), "color": ((0.2, 0.4, 0.9), (1.0, 0.5, 0.0)),
             "time_falloff": (0.8, 0.3), "angle_falloff": (0.5, 0.0), "texture_falloff": (0.6, 1.0)}


def _case_values(base, names):
    v = dict(base)
    for nm in names:
        v.setdefault(nm, PF_VALUES[nm][0])
    return v


def _array(nm, value, n):
    return np.tile(np.asarray(value, dtype=np.float64), (n, 1)) if np.ndim(value) else np.full(n, float(value))


def assert_emitted_equal(a, b):
    for f in ("index", "color", "coverage", "depth"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


def test_per_fragment_params_are_declared_once_and_the_cases_cover_them():
    fixed = {(d.type_id, p.name) for d in effect_types()[:5] for p in d.params
             if p.kind in ("FLOAT", "COLOR") and not p.per_fragment}
    assert fixed == {("INSTANT", "time_offset"), ("STROBOSCOPIC", "spacing"), ("TIME_SHIFT", "magnitude"),
                     ("TIME_SHIFT", "max_shift")}
    assert all(not p.per_fragment for d in effect_types()[:5] for p in d.params if p.kind not in ("FLOAT", "COLOR"))
    for d in effect_types()[:5]:
        want = {p.name for p in d.params if p.per_fragment}
        assert {nm for t, _, names in PF_CASES if t == d.type_id for nm in names} == want, d.type_id


@pytest.mark.parametrize("case", range(len(PF_CASES)))
def test_constant_per_fragment_arrays_give_bit_identical_output(case):
    type_id, base, names = PF_CASES[case]
    f = _pf_frags()
    values = _case_values(base, names)
    ref = _pf_run(type_id, f, values)
    assert ref.index.size > 15
    arrays = dict(values, **{nm: _array(nm, values[nm], len(f)) for nm in names})
    assert_emitted_equal(_pf_run(type_id, f, arrays), ref)


@pytest.mark.parametrize("case", range(len(PF_CASES)))
def test_per_sample_values_give_each_sample_the_result_of_its_own_constant(case):
    """Value v0 on even pixel samples, v1 on odd ones: each sample's emitted rows are exactly those
    of the run with its constant (every built-in decides per pixel sample)."""
    type_id, base, names = PF_CASES[case]
    f = _pf_frags()
    values = _case_values(base, names)
    odd = (f.sample % 2).astype(bool)
    for nm in names:
        v0, v1 = PF_VALUES[nm]
        r0 = _pf_run(type_id, f, dict(values, **{nm: v0}))
        r1 = _pf_run(type_id, f, dict(values, **{nm: v1}))
        arr = np.where(odd[:, None] if np.ndim(v0) else odd, _array(nm, v1, len(f)), _array(nm, v0, len(f)))
        got = _pf_run(type_id, f, dict(values, **{nm: arr}))
        k0, k1 = ~odd[r0.index], odd[r1.index]
        idx = np.concatenate([r0.index[k0], r1.index[k1]])
        order = np.argsort(idx, kind="stable")
        for fld in ("index", "color", "coverage", "depth"):
            want = np.concatenate([getattr(r0, fld)[k0], getattr(r1, fld)[k1]])[order]
            np.testing.assert_array_equal(getattr(got, fld), want, err_msg=f"{type_id} {nm} {fld}")
        # The parameter matters here: the two constants give different results on the odd samples.
        same = np.array_equal(r0.index[odd[r0.index]], r1.index[k1]) and \
            np.array_equal(r0.coverage[odd[r0.index]], r1.coverage[k1]) and \
            np.array_equal(r0.color[odd[r0.index]], r1.color[k1])
        assert not same, f"{type_id} {nm}: both values give the same result, the check would be empty"


@pytest.mark.parametrize("type_id", ["INSTANT", "MOTION_BLUR", "STROBOSCOPIC"])
def test_opacity_ramp_over_uv_scales_each_fragment(type_id):
    f = _pf_frags()
    base = {"STROBOSCOPIC": {"spacing": 0.7, "time_falloff": 0.5}, "MOTION_BLUR": {"weight": "RAMP"}}.get(type_id, {})
    ref = _pf_run(type_id, f, dict(base, opacity=1.0))
    got = _pf_run(type_id, f, dict(base, opacity=f.uv[:, 0].copy()))
    np.testing.assert_array_equal(got.index, ref.index)
    np.testing.assert_array_equal(got.coverage, ref.coverage * f.uv[ref.index, 0])
    np.testing.assert_array_equal(got.color, ref.color)
    assert np.unique(f.uv[ref.index, 0]).size >= 4


def test_speed_line_color_ramp_and_power_of_two_opacity_per_fragment():
    f = _pf_frags()
    ux = f.uv[:, 0]
    ref = _pf_run("SPEED_LINES", f, dict(_SL_BASE, opacity=1.0))
    ramp = np.column_stack([ux, 1.0 - ux, 0.5 + 0.0 * ux])
    got = _pf_run("SPEED_LINES", f, dict(_SL_BASE, opacity=ux.copy(), color=ramp))
    np.testing.assert_array_equal(got.index, ref.index)
    np.testing.assert_array_equal(got.color, ramp[ref.index])
    np.testing.assert_array_equal(got.coverage, ref.coverage * ux[ref.index])
    assert np.unique(ux[ref.index]).size >= 3


def test_per_fragment_array_errors_name_effect_parameter_and_fragment():
    f = _pf_frags()
    n = len(f)
    bad = np.full(n, 0.5)
    bad[3] = 1.5
    with pytest.raises(EffectParamError, match=r"effect 'INSTANT', parameter 'opacity': must be <= 1.0, got 1.5 "
                                               r"at fragment 3"):
        _pf_run("INSTANT", f, {"opacity": bad})
    bad[3] = -0.25
    with pytest.raises(EffectParamError, match=r"'MOTION_BLUR', parameter 'opacity': must be >= 0.0, got -0.25 at "
                                               r"fragment 3"):
        _pf_run("MOTION_BLUR", f, {"opacity": bad})
    bad[3] = np.nan
    with pytest.raises(EffectParamError, match=r"'STROBOSCOPIC', parameter 'time_falloff': must be finite, got nan"):
        _pf_run("STROBOSCOPIC", f, {"time_falloff": bad})
    col = np.full((n, 3), 0.5)
    col[7, 2] = -1.0
    with pytest.raises(EffectParamError, match=r"'SPEED_LINES', parameter 'color': must be >= 0.0, got -1.0 at "
                                               r"fragment 7, component 2"):
        _pf_run("SPEED_LINES", f, dict(_SL_BASE, color=col))
    with pytest.raises(EffectParamError, match=rf"'SPEED_LINES', parameter 'color': per-fragment values must have "
                                               rf"shape \({n}, 3\).*got \({n}, 2\)"):
        _pf_run("SPEED_LINES", f, dict(_SL_BASE, color=np.zeros((n, 2))))
    with pytest.raises(EffectParamError, match=rf"'SPEED_LINES', parameter 'width': .*shape \({n},\).*got \({n - 1},\)"):
        _pf_run("SPEED_LINES", f, dict(_SL_BASE, width=np.full(n - 1, 0.05)))
    for type_id, nm in (("STROBOSCOPIC", "spacing"), ("INSTANT", "time_offset"), ("TIME_SHIFT", "magnitude")):
        with pytest.raises(EffectParamError, match=rf"'{type_id}', parameter '{nm}': cannot vary per fragment"):
            _pf_run(type_id, f, {nm: np.full(n, 1.0)})
    # Normalising a spike whose floor and weight are both 0 at one fragment.
    w = np.full(n, 0.5)
    w[5] = 0.0
    with pytest.raises(EffectParamError, match=r"'normalize': the weight curve integrates to 0 at fragment 5"):
        _pf_run("MOTION_BLUR", f, {"weight": "SPIKE", "normalize": True, "spike_weight": w, "spike_floor": w})
    # The error carries the parameter, for the node compiler to name the socket.
    with pytest.raises(EffectParamError) as e:
        get_effect("INSTANT").resolve({"opacity": np.full(2, 2.0)}, 2)
    assert (e.value.effect, e.value.param) == ("INSTANT", "opacity")


# ------------------------------------------------------------------------------------------------
# What the programs read of the optional fragment attributes (EffectDecl.reads)

def _reads(type_id, params=None, shade=frozenset({"position", "normal"})):
    decl = get_effect(type_id)
    return decl.fragment_reads(decl.resolve(params or {}), shade)


def test_shade_reads_follow_the_material():
    from motion_effects.effects.builtin import shade_reads
    from motion_effects.effects.scene import Material
    assert shade_reads(Material()) == {"position", "normal"}
    assert shade_reads(Material(base_color_texture="checker.png")) == {"position", "normal", "uv"}
    assert shade_reads(Material(base_color_texture="checker.png", emission_only=True)) == set()


def test_builtin_reads_are_functions_of_their_parameters_and_shade():
    pnu = frozenset({"position", "normal", "uv"})
    none = frozenset()
    for tid in ("INSTANT", "MOTION_BLUR"):
        assert _reads(tid, shade=pnu) == pnu and _reads(tid, shade=none) == none
    assert _reads("MOTION_BLUR", {"reference": "TRACE_START", "weight": "SPIKE"}, shade=none) == none
    assert _reads("SPEED_LINES", shade=pnu) == pnu
    assert _reads("SPEED_LINES", shade=none) == {"position"}
    assert _reads("SPEED_LINES", {"tubular": True}, shade=none) == {"position", "normal", "velocity"}
    assert _reads("SPEED_LINES", {"tubular": True, "color_mode": "COLOR"}, shade=pnu) == {"position"}
    assert _reads("SPEED_LINES", {"noise_amount": 1.0, "use_hidden": True}, shade=none) == {"position"}
    assert _reads("STROBOSCOPIC", shade=none) == none
    assert _reads("STROBOSCOPIC", {"color_mode": "COLOR"}, shade=pnu) == none
    assert _reads("STROBOSCOPIC", {"angle_falloff": 0.5}, shade=none) == {"normal", "velocity"}
    assert _reads("STROBOSCOPIC", {"texture": "t.png"}, shade=none) == {"uv"}
    # a per-fragment falloff (what a linked socket would give) that is positive somewhere
    assert _reads("STROBOSCOPIC", {"angle_falloff": np.array([0.0, 0.2])}, shade=none) == {"normal", "velocity"}
    assert _reads("STROBOSCOPIC", {"angle_falloff": np.array([0.0, 0.0])}, shade=none) == none
    assert _reads("TIME_SHIFT", shade=pnu) == {"velocity"}
    # shade_reads None: whatever SHADE might read, i.e. all
    decl = get_effect("INSTANT")
    assert decl.fragment_reads(decl.resolve({})) == {"position", "normal", "uv", "velocity"}


def test_scripted_and_node_programs_default_to_every_attribute():
    from motion_effects.effects import nodegraph as ng
    from motion_effects.effects import scripted
    from motion_effects.effects.nodegraph import GraphDesc, LinkDesc as L, NodeDesc as N
    from motion_effects.tao.fragments import ATTRIBUTES
    everything = frozenset(ATTRIBUTES)
    assert get_effect("SCRIPTED").reads is None and _reads("SCRIPTED", shade=frozenset()) == everything
    decl = scripted.compile_effect_program("def program(frags, ctx):\n    return Emitted.empty()\n", "fx.py")
    assert decl.reads is None
    desc = GraphDesc([N("frag", "FRAGMENT"), N("fx", "EFFECT_INSTANT"), N("out", "OUTPUT")],
                     [L("frag", "visible", "fx", "opacity"), L("fx", "effect", "out", "effects")])
    e = ng.compile_graph(desc).effects[0]
    assert not e.trivial and e.as_decl().reads is None


@pytest.mark.parametrize("type_id, params", [
    ("INSTANT", {}), ("MOTION_BLUR", {"reference": "TRACE_END"}),
    ("SPEED_LINES", {"width": 0.02, "length": 8.0, "tubular": True}),
    ("SPEED_LINES", {"width": 0.02, "length": 8.0, "color_mode": "COLOR", "noise_amount": 0.5}),
    ("STROBOSCOPIC", {"spacing": 1.0, "angle_falloff": 0.6}),
])
def test_each_program_reads_nothing_beyond_its_declaration(type_id, params):
    """Fragments holding only the declared attributes (the others SkippedAttribute, which raises on
    any read) give exactly the Emitted of the full fragments."""
    from motion_effects.effects.builtin import shade_reads
    from motion_effects.effects.scene import Material
    from motion_effects.tao.fragments import ATTRIBUTES, SkippedAttribute

    f, _, seed_fn = _plane_under_seed([0.0, 0.01, -0.01, 0.2], [-3.0, -1.0])
    f.velocity = f.velocity + np.array([0.0, 0.3, -0.2])      # not parallel to the normal
    material = Material(base_color=(0.5, 0.4, 0.3))

    def shade(fr):
        return np.asarray(fr.position) * 0.1 + np.asarray(fr.normal)

    need = _reads(type_id, params, shade=shade_reads(material))
    lean = f.take(np.arange(len(f)))
    for name in ATTRIBUTES:
        if name not in need:
            setattr(lean, name, SkippedAttribute(name))
    ctx = EffectContext(current_time=0.0, window=(-10.0, 0.0), shade=shade, seeds=seed_fn, params=params)
    full = get_effect(type_id).program(f, ctx)
    got = get_effect(type_id).program(lean, ctx)
    assert full.index.size > 0
    for k in ("index", "color", "coverage", "depth"):
        assert np.array_equal(getattr(full, k), getattr(got, k)), k
