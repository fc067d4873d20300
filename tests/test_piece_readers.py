"""Fragments only of what the effects read (EffectDecl.faces, effects.render._piece_readers,
make_fragments(keep=)): Speed Lines make fragments of the faces that come near their seeds, Motion
Blur of the visible parts in its window; the pieces nobody reads still count for visibility; the
image is the one of all fragments, bit for bit."""

import numpy as np
import pytest

from motion_effects.bench import scenes
from motion_effects.effects import render as render_module
from motion_effects.effects.api import EmitInputs, get_effect
from motion_effects.effects.builtin.speed_lines import _speed_lines_faces
from motion_effects.effects.render import render
from motion_effects.effects.scene import EffectInstance, Light, Material, ObjectSnapshot, RenderSettings, SceneSnapshot
from motion_effects.effects.seeds import make_seed_fn
from motion_effects.tao.camera import Camera, look_at, perspective_frame
from motion_effects.tao.fragments import make_fragments
from motion_effects.tao.kernel import trace_object
from motion_effects.tao.motion import MotionData
from motion_effects.tao.soa import Segments


def _issue_ball(width, height, spp):
    verts, faces, _ = scenes.uv_sphere(1.0, 32, 20)
    times, pos = scenes.issue18_roll(verts, per_frame=2)
    effects = [EffectInstance("SPEED_LINES", window_past=20.0, params={"width": 0.05}, name="Lines"),
               EffectInstance("MOTION_BLUR", window_past=2.0, name="Blur")]
    ball = ObjectSnapshot("Ball", MotionData("Ball", faces, times, pos), material=Material(base_color=(0.8, 0.3, 0.1)),
                          effects=effects)
    cam = Camera(look_at((0.0, -16.0, 0.0), (0.0, 0.0, 0.0), up=(0, 0, 1)), width, height,
                 perspective_frame(width, height), samples=spp)
    return SceneSnapshot(cam, [ball], lights=[Light("SUN", direction=(0.3, 0.6, -1.0), energy=3.0)],
                         settings=RenderSettings(frame=30.0, dt=0.1, world_color=(0.05, 0.05, 0.05)))


def _strobe_ball():
    """fig1's ball with speed lines, a blur and stroboscopic copies (each copy: the fragments holding
    its instant, hidden ones too), and a still object without effects in front."""
    sc = scenes.fig1_ball(width=160, height=90, spp=2, tao_samples=64)
    sc.objects[0].effects = [
        EffectInstance("SPEED_LINES", window_past=10.0, params={"length": 8.0, "width": 0.08, "seed_count": 12}),
        EffectInstance("MOTION_BLUR", window_past=2.0),
        EffectInstance("STROBOSCOPIC", window_past=6.0, params={"spacing": 2.0}),
        EffectInstance("INSTANT", params={"time_offset": -1.0})]
    return sc


SCENES = {
    "strobe": _strobe_ball,
    # speed lines + instant, rigid
    "fig1": lambda: scenes.fig1_ball(width=160, height=90, spp=2, tao_samples=64),
    # speed lines + instant on a skinned, deforming mesh
    "fox": lambda: scenes.fox_run(width=160, height=90, spp=2),
    # speed lines + a lit blur of the issue's rolling ball
    "issue": lambda: _issue_ball(120, 68, 2),
}


@pytest.mark.parametrize("name", sorted(SCENES))
def test_the_image_of_all_fragments_from_fewer(name, monkeypatch):
    sc = SCENES[name]()
    # the back faces' hidden pieces traced too (tests/test_back_faces.py leaves them out): the
    # fragments counted here are all of those the kernel gives
    monkeypatch.setattr(render_module, "CULL_BACK_FACES", False)
    monkeypatch.setattr(render_module, "PIECE_READERS", False)
    every, st_all = {}, {}
    every = render(sc, stats=st_all, dtype=np.float64)
    monkeypatch.setattr(render_module, "PIECE_READERS", True)
    st = {}
    got = render(sc, stats=st, dtype=np.float64)
    assert every.keys() == got.keys()
    for layer in every:
        np.testing.assert_array_equal(every[layer], got[layer], err_msg=layer)
    assert st["n_emitted"] == st_all["n_emitted"] > 0
    assert st["n_fragments"] < 0.6 * st_all["n_fragments"], (st["n_fragments"], st_all["n_fragments"])


def test_a_time_shift_or_a_program_of_ones_own_reads_everything():
    verts, faces, _ = scenes.uv_sphere(1.0, 8, 6)
    m = MotionData("B", faces, [0.0, 1.0], np.stack([verts, verts + 0.1]))
    obj = ObjectSnapshot("B", m)
    lines = EffectInstance("SPEED_LINES", window_past=1.0)
    shift = EffectInstance("TIME_SHIFT", params={"magnitude": -0.3, "max_shift": 1.0})
    cam = Camera(look_at((0.0, -8.0, 0.0), (0.0, 0.0, 0.0), up=(0, 0, 1)), 16, 16, perspective_frame(16, 16))
    assert render_module._piece_readers([(0, obj, [shift, lines], "WORLD")], 1.0, 0.1, cam, {}) is None
    keep = render_module._piece_readers([(0, obj, [lines], "WORLD")], 1.0, 0.1, cam, {})
    assert keep is not None
    n = 5
    face, sample = np.zeros(n, np.int64), np.arange(n)
    a, b = np.full(n, 0.5), np.full(n, 0.6)
    vis = np.array([True, False, True, False, True])
    # face 0 is the seed's or not: whatever it is, hidden pieces are never read (use_hidden off)
    assert not keep(0, face, sample, a, b, vis)[~vis].any()
    # outside every window: not read
    assert not keep(0, face, sample, a + 5.0, b + 5.0, vis).any()


def _strip(n_quads=6, x0=-3.0):
    """A static strip of quads [x0 + i, x0 + i + 1] x [0, 1] at z = 0 (two triangles each), vertex 2 * k
    at (x0 + k, 0, 0)."""
    xs = x0 + np.arange(n_quads + 1, dtype=float)
    verts = np.array([[x, y, 0.0] for x in xs for y in (0.0, 1.0)])
    faces = []
    for i in range(n_quads):
        a, b, c, d = 2 * i, 2 * i + 2, 2 * i + 3, 2 * i + 1
        faces += [[a, b, c], [a, c, d]]
    return MotionData("Strip", faces, [0.0, 4.0], np.stack([verts, verts]))


@pytest.mark.parametrize("width, quads", [(0.3, {2, 3}), (1.5, {1, 2, 3, 4}), (2.5, {0, 1, 2, 3, 4, 5})])
def test_speed_line_faces_are_those_within_the_width_of_the_seed(width, quads):
    """The seed at vertex 6, (0, 0, 0): quad i spans x in [i - 3, i - 2], so its distance to the seed
    is max(0, i - 3, 2 - i); the faces of the quads within the width are kept, exactly."""
    m = _strip()
    decl = get_effect("SPEED_LINES")
    params = decl.resolve({"seed_mode": "VERTICES", "seed_vertices": (6,), "width": width, "length": 3.0})
    seeds = make_seed_fn(m, params)
    cam = Camera(look_at((0.0, 0.5, 8.0), (0.0, 0.5, 0.0)), 16, 16, perspective_frame(16, 16))
    inp = EmitInputs(current_time=4.0, window=(0.0, 4.0), camera=cam, dt=0.1, motion=m, seeds=seeds)
    faces, visible_only = _speed_lines_faces(params, inp)
    assert visible_only
    want = np.zeros(m.n_faces, bool)
    for i in quads:
        want[2 * i:2 * i + 2] = True
    np.testing.assert_array_equal(faces, want)
    hidden = decl.resolve({"seed_mode": "VERTICES", "seed_vertices": (6,), "width": width, "use_hidden": True})
    assert _speed_lines_faces(hidden, inp)[1] is False
    none = decl.resolve({"seed_mode": "VERTICES", "seed_vertices": (6,), "width": width, "length": 0.0})
    assert not _speed_lines_faces(none, inp)[0].any()


def test_dropped_pieces_still_hide_what_is_behind_them():
    """A square in front of another: keep() drops all of the front one's pieces; the back one's
    fragments are those of keep=None, bit for bit, hidden where the front one covers them."""
    cam = Camera(np.eye(4), 8, 8, (-0.3, -0.3, 0.3, 0.3))
    quad = [[0, 1, 2], [0, 2, 3]]

    def square(z, half):
        v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]], float)
        return v

    front = MotionData("Front", quad, [0.0, 1.0], np.stack([square(-4.0, 0.5) + [-0.6, 0, 0], square(-4.0, 0.5) + [0.6, 0, 0]]))
    back = MotionData("Back", quad, [0.0], square(-5.0, 20.0)[None])
    window = (0.0, 1.0)
    seg = Segments.concat([trace_object(front, cam, 0, [window]), trace_object(back, cam, 1, [window])])
    motions = [front, back]
    ref = make_fragments(seg, motions, cam, 0.1, windows=[[window]] * 2)

    def keep(o, face, sample, a, b, visible):
        return np.zeros(face.shape[0], bool) if o == 0 else None

    got = make_fragments(seg, motions, cam, 0.1, windows=[[window]] * 2, keep=keep)
    assert (got.obj == 1).all() and len(got) == int((ref.obj == 1).sum())
    sel = np.flatnonzero(ref.obj == 1)
    for field in ("sample", "time", "duration", "depth", "visible", "face", "segment"):
        np.testing.assert_array_equal(getattr(got, field), getattr(ref, field)[sel], err_msg=field)
    assert (~got.visible).any() and got.visible.any()
