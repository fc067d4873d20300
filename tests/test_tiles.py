"""Bounded memory (issue 18 item 1): the renderer works in bands of pixel rows from kernel to
filter (effects/render.py), and the image equals the untiled render bit for bit."""
import math

import numpy as np
import pytest

from motion_effects.bench import scenes
from motion_effects.effects.limits import LimitError, check_object
from motion_effects.effects.render import render
from motion_effects.effects.scene import EffectInstance, Material, ObjectSnapshot
from motion_effects.effects.windows import required_windows
from motion_effects.tao.camera import Camera, look_at, perspective_frame
from motion_effects.tao.kernel import TraceCancelled, trace_object
from motion_effects.tao.motion import MotionData

UNBOUNDED = None


def _ball_scene(width=96, height=54, spp=4, filt="BOX", fw=1.5, extra_static=True):
    """bench/scenes.fig1_ball at a small size, with speed lines, blur, strobe and a time shift, and a
    still object without effects (the instant render) crossing the path."""
    sc = scenes.fig1_ball(width=width, height=height, spp=spp, tao_samples=64)
    ball = sc.objects[0]
    ball.effects = [EffectInstance("SPEED_LINES", window_past=10.0, params={"length": 8.0, "width": 0.08,
                                                                           "seed_count": 12}, name="Lines"),
                    EffectInstance("MOTION_BLUR", window_past=2.0, name="Blur"),
                    EffectInstance("TIME_SHIFT", params={"magnitude": -0.3, "max_shift": 1.0}, name="Shift"),
                    EffectInstance("STROBOSCOPIC", window_past=6.0, params={"spacing": 2.0}, name="Strobe")]
    if extra_static:
        verts, faces, _ = scenes.uv_sphere(0.6, 12, 8)
        still = MotionData("Still", faces, np.array([16.0]), (verts + [0.5, -1.5, -0.3])[None])
        sc.objects.append(ObjectSnapshot("Still", still, material=Material(base_color=(0.2, 0.5, 0.9))))
    sc.settings.filter = filt
    sc.settings.filter_width = fw
    return sc


def _render(sc, budget, **kw):
    sc.settings.memory_budget = budget
    stats = {}
    out = render(sc, stats=stats, dtype=np.float64, **kw)
    return out, stats


def _assert_bit_identical(a, b):
    assert a.keys() == b.keys()
    for name in a:
        assert np.array_equal(a[name], b[name]), name


def test_tiled_equals_untiled_bit_for_bit_box():
    sc = _ball_scene()
    ref, one = _render(sc, UNBOUNDED)
    assert one["bands"] == 1 and one["n_emitted"] > 0
    budget = one["peak_bytes"] // 5
    got, many = _render(sc, budget)
    print("bands", many["bands"], "peak", many["peak_bytes"], "budget", budget, "untiled peak", one["peak_bytes"])
    assert many["bands"] >= 4
    assert many["peak_bytes"] <= budget
    for k in ("n_emitted:SPEED_LINES", "n_emitted:STROBOSCOPIC", "n_emitted:MOTION_BLUR", "n_instant_hits"):
        assert many[k] == one[k] > 0, k
    _assert_bit_identical(ref, got)
