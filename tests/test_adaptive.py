"""Adaptive fragments (tao.fragments.make_fragments(adapt=), effects.adapt, effects.render): a
piece is cut into the fewest equal parts that keep the texture travel, the normal's turn and the
length under their tolerances, never more than its bins; the images stay those of the grid."""
from __future__ import annotations

import math

import numpy as np
import pytest

from motion_effects.effects import builtin  # noqa: F401  (registers the built-in effects)
from motion_effects.effects import render as render_module
from motion_effects.effects import shadernodes as sn
from motion_effects.effects.adapt import NORMAL_TOLERANCE, TEXEL_TOLERANCE, texel_uvs
from motion_effects.effects.render import render
from motion_effects.effects.scene import (EffectInstance, Light, Material, MaterialSlots, ObjectSnapshot,
                                          RenderSettings, SceneSnapshot)
from motion_effects.tao.camera import Camera
from motion_effects.tao.fragments import Adapt, interpolate_positions, make_fragments
from motion_effects.tao.kernel import trace_object
from motion_effects.tao.motion import MotionData

QUAD = [[0, 1, 2], [0, 2, 3]]
QUAD_UV = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], float)
SPEED = 1.5
WINDOW = (0.25, 1.75)


def _square(speed=SPEED, times=(0.0, 2.0), uvs=QUAD_UV):
    verts = np.array([[-1, -1, -5], [1, -1, -5], [1, 1, -5], [-1, 1, -5]], float)
    return MotionData("Square", QUAD, list(times), np.stack([verts + (speed * t, 0, 0) for t in times]), uvs=uvs)


def _camera(n=12, half=0.3, samples=1):
    return Camera(np.eye(4), n, n, (-half, -half, half, half), samples=samples)


def _fragments(motion, adapt, dt=0.01, cam=None, window=WINDOW, grid=None):
    cam = cam or _camera()
    seg = trace_object(motion, cam, 0, [window])
    return seg, make_fragments(seg, [motion], cam, dt, windows=[[window]], adapt=adapt, grid=grid)


def _by_sample(fr, sel=None):
    sel = np.ones(len(fr), bool) if sel is None else sel
    return np.bincount(fr.sample[sel], weights=fr.duration[sel], minlength=int(fr.sample.max()) + 1)


def test_texture_travel_sets_the_parts_exactly():
    # u runs 0 -> 1 over the square's width of 2, which slides at SPEED: at a fixed pixel sample the
    # texture moves under it at SPEED / 2 u per frame, times 8 texels: 6 texels per frame, so a piece
    # of length L gets ceil(6 L) parts (of at most 1/6 frame), unless that reaches its bins
    texels = 8.0
    m = _square()
    seg, grid = _fragments(m, None)
    _, fr = _fragments(m, [Adapt(texel_uvs=QUAD_UV[None] * texels)])
    rate = SPEED / 2.0 * texels / TEXEL_TOLERANCE
    assert np.all(fr.duration <= 1.0 / rate + 1e-12)
    # the same visible time per sample as the grid (the parts tile each piece)
    np.testing.assert_allclose(_by_sample(fr, fr.visible), _by_sample(grid, grid.visible), rtol=0, atol=1e-12)
    # per segment: ceil(rate * length) equal parts, for every segment shorter than its bins would be
    for s in np.unique(fr.segment):
        sel = fr.segment == s
        length = fr.duration[sel].sum()
        n_bins = int((grid.segment == s).sum())
        want = max(1, math.ceil(rate * length - 1e-9))
        assert sel.sum() == (want if want < n_bins else n_bins), (s, sel.sum(), want, n_bins)
        np.testing.assert_allclose(fr.duration[sel], length / sel.sum(), rtol=1e-12)
    assert len(fr) < 0.35 * len(grid)


def test_a_texture_finer_than_the_bins_keeps_the_grid_bit_for_bit():
    m = _square()
    _, grid = _fragments(m, None, dt=0.1)
    _, fr = _fragments(m, [Adapt(texel_uvs=QUAD_UV[None] * 1e6)], dt=0.1)
    for name in ("sample", "segment", "bin", "time", "duration", "bary", "depth", "position", "normal", "uv",
                 "visible"):
        np.testing.assert_array_equal(getattr(fr, name), getattr(grid, name), err_msg=name)


def test_nothing_changing_gives_one_fragment_per_piece_and_cuts_are_kept():
    m = _square()
    seg, fr = _fragments(m, [Adapt(cuts=[0.9, 1.3])])
    # a flat untextured square: one part between cuts, so the fragments end exactly at 0.9 and 1.3
    lo, hi = fr.time - 0.5 * fr.duration, fr.time + 0.5 * fr.duration
    for c in (0.9, 1.3):
        assert not np.any((lo < c - 1e-12) & (hi > c + 1e-12)), c
    n_cut = sum(int(((seg.t0 < c) & (seg.t1 > c)).sum()) for c in (0.9, 1.3))
    assert len(fr) == len(seg) + n_cut


def test_max_length_bounds_every_fragment():
    _, fr = _fragments(_square(), [Adapt(max_length=0.3)])
    assert fr.duration.max() <= 0.3 + 1e-12 and fr.duration.max() > 0.25


def test_the_normal_turns_at_most_the_tolerance_along_a_fragment():
    # a square tilting about the y axis by 60 degrees over 2 frames (41 samples): its face normal
    # turns 30 degrees per frame, so a fragment lasts at most 5 / 30 frame
    verts = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    times = np.linspace(0.0, 2.0, 41)
    pos = []
    for t in times:
        a = math.radians(30.0 * t - 30.0)
        rot = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
        pos.append(verts @ rot.T + (0, 0, -5))
    m = MotionData("Tilt", QUAD, times, np.array(pos))
    seg, fr = _fragments(m, [Adapt(angle=NORMAL_TOLERANCE)], cam=_camera(8, 0.1))
    _, grid = _fragments(m, None, cam=_camera(8, 0.1))
    assert len(fr) < 0.5 * len(grid)
    # the face normal at both ends of each fragment, from the TAO's own positions
    ends = []
    f = np.asarray(m.faces)[fr.face]
    rows = np.arange(len(fr))
    for t in (fr.time - 0.5 * fr.duration, fr.time + 0.5 * fr.duration):
        p = interpolate_positions(m, t)
        n = np.cross(p[rows, f[:, 1]] - p[rows, f[:, 0]], p[rows, f[:, 2]] - p[rows, f[:, 0]])
        ends.append(n / np.linalg.norm(n, axis=1, keepdims=True))
    first, ends = ends
    turn = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", first, ends), -1.0, 1.0)))
    # the parts share the piece's turn evenly; the normal of a triangle lerped between TAO samples
    # turns a little unevenly in time (here by 5e-6 relative)
    assert turn.max() <= math.degrees(NORMAL_TOLERANCE) * (1.0 + 1e-4)
    assert turn.max() > 0.5 * math.degrees(NORMAL_TOLERANCE)


def test_parts_the_grid_claims_keep_the_grid():
    m = _square()
    seg, grid = _fragments(m, None, dt=0.05)
    asked = []

    def claim(o, sample, a, b):
        asked.append(o)
        return sample % 2 == 0           # even pixel samples keep the grid

    _, fr = _fragments(m, [Adapt()], dt=0.05, grid=claim)
    assert asked == [0]
    for s in range(len(seg)):
        a, b = fr.segment == s, grid.segment == s
        if seg.sample[s] % 2 == 0:
            np.testing.assert_array_equal(fr.time[a], grid.time[b])
            np.testing.assert_array_equal(fr.duration[a], grid.duration[b])
        else:
            assert a.sum() == 1
    assert sum(int((grid.segment == s).sum()) > 1 for s in range(len(seg)) if seg.sample[s] % 2) > 10


def test_bad_adapt_values_are_refused():
    with pytest.raises(ValueError, match="texel_uvs"):
        Adapt(texel_uvs=np.zeros((2, 3)))
    with pytest.raises(ValueError, match="angle"):
        Adapt(angle=float("nan"))
    with pytest.raises(ValueError, match="max_length"):
        Adapt(max_length=0.0)
    with pytest.raises(ValueError, match="faces"):
        _fragments(_square(), [Adapt(texel_uvs=np.zeros((1, 5, 3, 2)))])


# -- what a material lets adapt (effects.adapt.texel_uvs) --------------------------------------------

class _Sizes:
    def levels(self, path):
        return [np.zeros((16, 32, 3))]        # 32 x 16 texels


def test_texel_uvs_of_materials():
    m = _square()
    plain = texel_uvs(Material(), m, _Sizes())
    assert plain.shape == (0, 2, 3, 2)
    tex = texel_uvs(Material(base_color_texture="a.png"), m, _Sizes())
    np.testing.assert_array_equal(tex[0], QUAD_UV * [32.0, 16.0] / TEXEL_TOLERANCE)
    corner = sn.Corner(QUAD_UV, "VECTOR", slice(0, 2), "UVMap")
    node = sn.Mix("MIX", sn.Value(0.5), sn.ImageTexture("b.png", corner, uvs=QUAD_UV), sn.Value((1.0, 0.0, 0.0)))
    assert texel_uvs(Material(inputs={"base_color": node}), m, _Sizes()).shape == (1, 2, 3, 2)
    # a Math node can make edges of any frequency: the object keeps the grid
    wave = sn.Math("SINE", sn.Separate("RGB", corner, 0), sn.Value(0.0), sn.Value(0.0))
    assert texel_uvs(Material(inputs={"roughness": wave}), m, _Sizes()) is False
    # slots: each face its own material's texture, zero elsewhere
    slots = MaterialSlots([Material(), Material(base_color_texture="a.png")], [0, 1])
    got = texel_uvs(slots, m, _Sizes())
    assert got.shape == (1, 2, 3, 2) and not got[0, 0].any() and got[0, 1].any()


# -- through the renderer ------------------------------------------------------------------------------

def _scene(material, effects, dt, n=24, spp=1, lights=True):
    cam = Camera(np.eye(4), n, n, (-0.3, -0.3, 0.3, 0.3), samples=spp)
    obj = ObjectSnapshot("Square", _square(), material=material, effects=list(effects))
    lit = [Light("SUN", direction=(0.3, 0.2, -1.0), energy=2.0)] if lights else []
    c = 0.5 * (WINDOW[0] + WINDOW[1])
    return SceneSnapshot(cam, [obj], lights=lit, settings=RenderSettings(frame=c, dt=dt, filter="BOX", filter_width=1.0,
                                                                         world_color=(0.0, 0.0, 0.0), transparent=True))


def _blur(weight="BOX"):
    half = 0.5 * (WINDOW[1] - WINDOW[0])
    return EffectInstance("MOTION_BLUR", window_past=half, window_future=half, params={"weight": weight})


@pytest.mark.parametrize("weight", ["BOX", "RAMP"])
def test_a_lit_blur_is_the_same_for_any_dt(weight):
    """A lit, untextured square: its shading does not change along a trace, so one fragment per
    piece (or per occluder time step) and the same image for a bin of 0.0125 and one as long as the
    window; the grid of 0.0125 gives it too."""
    mat = Material(base_color=(0.8, 0.2, 0.1))
    imgs = []
    for dt in (0.0125, 1.5):
        st = {}
        imgs.append(render(_scene(mat, [_blur(weight)], dt), stats=st, dtype=np.float64)["Combined"])
        assert st["n_adaptive_objects"] == 1 and st["n_lean_objects"] == 0
        assert st["n_fragments"] <= 2 * st["n_segments"]
    np.testing.assert_allclose(imgs[0], imgs[1], rtol=0, atol=1e-12)
    assert imgs[0][..., 3].max() > 0.5 and imgs[0][..., 0].max() > 0.05


def test_the_grid_switch_gives_the_same_lit_image(monkeypatch):
    mat = Material(base_color=(0.8, 0.2, 0.1))
    a = render(_scene(mat, [_blur()], 0.0125), dtype=np.float64)["Combined"]
    monkeypatch.setattr(render_module, "ADAPTIVE_FRAGMENTS", False)
    st = {}
    b = render(_scene(mat, [_blur()], 0.0125), stats=st, dtype=np.float64)["Combined"]
    assert st.get("n_adaptive_objects", 0) == 0 and st["n_fragments"] > 10 * st["n_segments"]
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_node_programs_and_time_shifts_keep_the_grid():
    mat = Material(base_color=(0.8, 0.2, 0.1))
    shift = EffectInstance("TIME_SHIFT", window_past=0.5, window_future=0.5)
    st = {}
    render(_scene(mat, [shift, _blur()], 0.05), stats=st, dtype=np.float64)
    assert st.get("n_adaptive_objects", 0) == 0


def test_a_blurred_closed_mesh_leaves_its_hidden_parts_out_with_the_same_image(monkeypatch):
    """A rolling sphere under Motion Blur: its back is hidden, and nothing reads it; the fragments
    are only the visible parts and the image is the one made with the hidden parts kept."""
    from motion_effects.bench import scenes
    from motion_effects.tao.camera import look_at, perspective_frame
    verts, faces, _ = scenes.uv_sphere(1.0, 16, 10)
    times = np.linspace(0.0, 4.0, 9)
    pos = []
    for t in times:
        a = -0.4 * t
        rot = np.array([[math.cos(a), 0.0, math.sin(a)], [0.0, 1.0, 0.0], [-math.sin(a), 0.0, math.cos(a)]])
        pos.append(verts @ rot.T + [0.4 * t - 0.8, 0.0, 0.0])
    ball = MotionData("Ball", faces, times, np.array(pos))
    cam = Camera(look_at((0.0, -8.0, 0.0), (0.0, 0.0, 0.0), up=(0, 0, 1)), 40, 30, perspective_frame(40, 30))
    obj = ObjectSnapshot("Ball", ball, material=Material(base_color=(0.6, 0.5, 0.4)),
                         effects=[EffectInstance("MOTION_BLUR", window_past=1.0)])
    scene = SceneSnapshot(cam, [obj], lights=[Light("SUN", direction=(0.3, 0.6, -1.0), energy=3.0)],
                          settings=RenderSettings(frame=3.0, dt=0.05, world_color=(0.05, 0.05, 0.08)))
    spy = []
    real = render_module.make_fragments

    def spying(*args, **kw):
        fr = real(*args, **kw)
        spy.append(fr)
        return fr

    monkeypatch.setattr(render_module, "make_fragments", spying)
    lean = render(scene, dtype=np.float64)
    assert spy and all(bool(fr.visible.all()) for fr in spy)
    n_lean = sum(len(fr) for fr in spy)
    spy.clear()
    monkeypatch.setattr(render_module, "VISIBLE_ONLY", frozenset())
    monkeypatch.setattr(render_module, "PIECE_READERS", False)   # (it would leave them out too)
    monkeypatch.setattr(render_module, "CULL_BACK_FACES", False)  # (and so would this)
    kept = render(scene, dtype=np.float64)
    assert not all(bool(fr.visible.all()) for fr in spy) and sum(len(fr) for fr in spy) > 1.5 * n_lean
    for name in kept:
        np.testing.assert_array_equal(lean[name], kept[name], err_msg=name)
