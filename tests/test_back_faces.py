"""Back faces of closed opaque meshes are not traced (tao.kernel.prepare_object(cull_back=),
effects/render.py CULL_BACK_FACES): the image is the same bit for bit, the segments fewer."""
import numpy as np
import pytest

from motion_effects.bench import scenes
from motion_effects.effects import render as render_module
from motion_effects.effects.render import render
from motion_effects.effects.scene import EffectInstance, Material
from motion_effects.tao.camera import Camera, look_at, perspective_frame
from motion_effects.tao.kernel import trace_object
from motion_effects.tao.kernel.boxes import _back_throughout
from motion_effects.tao.kernel.driver import _back_sign, _closed_oriented, prepare_object
from motion_effects.tao.motion import MotionData

from test_piece_readers import SCENES

CUBE_V = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)])
# outward-facing quads of the cube above, split into triangles
_Q = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
CUBE_F = np.array([t for a, b, c, d in _Q for t in ((a, b, c), (a, c, d))])


def test_closed_oriented_meshes_are_recognised():
    assert _closed_oriented(CUBE_F)
    assert _closed_oriented(CUBE_F[:, ::-1])           # inward, still consistent
    flipped = CUBE_F.copy()
    flipped[3] = flipped[3, ::-1]
    assert not _closed_oriented(flipped)               # one face the other way round
    assert not _closed_oriented(CUBE_F[:-1])           # a hole
    assert not _closed_oriented(np.concatenate([CUBE_F, CUBE_F[:2]]))   # edges used by three faces
    degenerate = CUBE_F.copy()
    degenerate[0] = (0, 0, 1)
    assert not _closed_oriented(degenerate)
    verts, faces, _ = scenes.uv_sphere(1.0, 12, 6)
    assert _closed_oriented(faces)


def _cam(width=64, height=48, eye=(0.0, -8.0, 0.0), clip_start=0.1):
    return Camera(look_at(eye, (0.0, 0.0, 0.0), up=(0, 0, 1)), width, height, perspective_frame(width, height),
                  clip_start=clip_start)


def _sign(faces, verts, cam):
    pts = cam.to_camera(verts[None])
    return _back_sign(faces, pts, -pts[..., 2], cam.clip_start)


def test_the_back_sign_follows_the_orientation_and_refuses_the_near_plane():
    cam = _cam()
    # the faces above point outwards: the signed volume is 8 > 0, so back faces have det > 0
    assert _sign(CUBE_F, CUBE_V, cam) == 1.0
    assert _sign(CUBE_F[:, ::-1], CUBE_V, cam) == -1.0
    assert _sign(CUBE_F, CUBE_V, _cam(eye=(0.0, -1.05, 0.0))) == 0.0    # the near plane cuts the cube
    assert _sign(CUBE_F, CUBE_V, _cam(eye=(0.0, -0.5, 0.0))) == 0.0     # the eye inside
    assert _sign(CUBE_F, CUBE_V * [1.0, 1.0, 0.0], cam) == 0.0          # flat: no volume


def test_a_face_is_culled_only_when_it_faces_away_over_the_whole_interval():
    # one triangle in the plane y = 0 seen from the eye at the origin looking along +y
    # (camera-space coordinates are given directly): det(a, b, c) is its orientation seen from there
    faces = np.array([[0, 1, 2]], np.int32)

    def tri(y0, y1, flip_mid=False):
        a = np.array([[-1.0, y0, -1.0], [1.0, y0, -1.0], [0.0, y0, 1.0]])
        b = np.array([[-1.0, y1, -1.0], [1.0, y1, -1.0], [0.0, y1, 1.0]])
        return np.array([a, b])

    H = tri(5.0, 6.0)
    d = np.linalg.det(H[0])
    assert d != 0.0
    s = float(np.sign(d))
    assert _back_throughout(H, faces, 0, 0, s)           # facing away at both ends and between
    assert not _back_throughout(H, faces, 0, 0, -s)      # facing the eye
    # the triangle turns over inside the interval: vertex c swings from +z to -z through the plane
    # of a and b's line (det changes sign), so it is not culled
    turn = H.copy()
    turn[1, 2] = (0.0, 6.0, -1.0 - 1.0)                 # below a and b at the end
    assert np.sign(np.linalg.det(turn[1])) == -s
    assert not _back_throughout(turn, faces, 0, 0, s)
    # edge-on at the start (c on the line through a and b: det exactly 0): not culled
    edge = H.copy()
    edge[0, 2] = (0.0, 5.0, -1.0)
    assert not _back_throughout(edge, faces, 0, 0, s)


def test_a_culled_face_faces_away_at_every_instant_of_its_interval():
    # random moving triangles: whenever _back_throughout says so, det(a, b, c)(tau) has that sign
    # at every tau tried (the Bernstein bound is sound); and it says so for most that do
    rng = np.random.default_rng(11)
    faces = np.array([[0, 1, 2]], np.int32)
    taus = np.linspace(0.0, 1.0, 201)
    said = agree = 0
    for _ in range(3000):
        H = rng.normal(size=(2, 3, 3)) + [0.0, 6.0, 0.0]
        H[1] = H[0] + 0.3 * rng.normal(size=(3, 3))
        d = np.array([np.linalg.det(H[0] + t * (H[1] - H[0])) for t in taus])
        for s in (1.0, -1.0):
            if _back_throughout(H, faces, 0, 0, s):
                said += 1
                assert np.all(s * d > 0), (H, s)
            elif np.all(s * d > 1e-3):
                agree += 1
    assert said > 1000 and agree < 0.2 * said, (said, agree)


@pytest.mark.parametrize("name", ["strobe", "fig1", "issue"])
def test_the_image_is_the_same_without_back_faces(name, monkeypatch):
    sc = SCENES[name]()
    monkeypatch.setattr(render_module, "CULL_BACK_FACES", False)
    st_all = {}
    every = render(sc, stats=st_all, dtype=np.float64)
    monkeypatch.setattr(render_module, "CULL_BACK_FACES", True)
    st = {}
    got = render(sc, stats=st, dtype=np.float64)
    for layer in every:
        np.testing.assert_array_equal(every[layer], got[layer], err_msg=layer)
    assert st["n_emitted"] == st_all["n_emitted"] > 0
    assert st["n_segments"] < 0.85 * st_all["n_segments"], (st["n_segments"], st_all["n_segments"])


def test_an_object_that_shows_hidden_parts_keeps_its_back_faces(monkeypatch):
    # speed lines with Use Hidden, a see-through material, a time shift: every piece is traced
    counts = []
    for change in ("none", "use_hidden", "alpha", "time_shift"):
        sc = SCENES["fig1"]()
        ob = sc.objects[0]
        if change == "use_hidden":
            ob.effects[0].params = dict(ob.effects[0].params, use_hidden=True)
        elif change == "alpha":
            ob.material = Material(base_color=(0.8, 0.15, 0.1), alpha=0.5)
        elif change == "time_shift":
            ob.effects.insert(0, EffectInstance("TIME_SHIFT", params={"magnitude": 0.0}))
        st = {}
        render(sc, stats=st)
        counts.append(st["n_segments"])
    # the same pieces as traced with back faces (Use Hidden, alpha), more than without; a time
    # shift also traces everywhere over its windows (no need-driven regions): more still
    assert counts[0] < 0.85 * counts[1] and counts[1] == counts[2] < counts[3], counts


def test_trace_object_culls_only_when_asked():
    cam = _cam(96, 54)
    verts, faces, _ = scenes.uv_sphere(1.0, 16, 8)
    times = np.linspace(0.0, 2.0, 9)
    pos = np.array([verts + [0.5 * t - 0.5, 0.0, 0.0] for t in times])
    motion = MotionData("ball", faces, times, pos)
    full = trace_object(motion, cam, windows=[(0.0, 2.0)], end_attributes=False)
    prep = prepare_object(motion, cam, windows=[(0.0, 2.0)], end_attributes=False, cull_back=True)
    assert prep.cull != 0.0
    culled = trace_object(motion, cam, prepared=prep)
    assert 0.3 * len(full) < len(culled) < 0.75 * len(full)
    # what was left out faces away from the eye: every segment kept is one of the full trace
    key = lambda s: set(zip(s.sample.tolist(), s.face.tolist(), s.t0.tolist(), s.t1.tolist()))
    assert key(culled) <= key(full)
    # and every segment facing the eye is kept
    front = full.take(np.flatnonzero(full.facing == np.bincount(culled.facing + 1).argmax() - 1))
    assert key(front) <= key(culled)


def test_shading_in_runs_of_rows_gives_the_same_colours(monkeypatch):
    # effects/render.py shades at most about SHADE_ROWS fragments per SHADE call (a band's
    # temporaries bounded), cut between pixel samples (they share a soft light's strata): the same
    # image as one call, bit for bit, on a lit, shadowed scene with a soft sun
    sc = SCENES["issue"]()
    sc.lights[0].angle = 0.2
    whole = render(sc, dtype=np.float64)
    calls = []
    real = render_module.shade

    def counting(fr, *a, **k):
        calls.append(np.asarray(fr.sample).copy())
        return real(fr, *a, **k)

    monkeypatch.setattr(render_module, "SHADE_ROWS", 997)
    monkeypatch.setattr(render_module, "shade", counting)
    runs = render(sc, dtype=np.float64)
    assert len(calls) > 10 and max(len(c) for c in calls) < 997 + 64
    # no pixel sample in two calls of one effect's run
    for a, b in zip(calls[:-1], calls[1:]):
        if len(a) and len(b) and b[0] > a[-1]:
            assert not np.intersect1d(a, b).size
    for layer in whole:
        np.testing.assert_array_equal(whole[layer], runs[layer], err_msg=layer)
    # and the runs themselves: whole pixel samples, every row once, each run in its rows' order
    rng = np.random.default_rng(2)
    smp = np.repeat(np.arange(50), np.arange(50) % 7 + 1)
    monkeypatch.setattr(render_module, "SHADE_ROWS", 20)
    for s in (smp, rng.permutation(smp)):
        fr = type("F", (), {"sample": s, "take": None, "__len__": lambda self, n=s.shape[0]: n})()
        runs = render_module._shade_runs(fr)
        rows = [np.arange(s.shape[0])[r] for r in runs]
        assert np.array_equal(np.sort(np.concatenate(rows)), np.arange(s.shape[0]))
        for r in rows:
            assert 0 < r.shape[0] <= 20 + 7 and np.all(np.diff(r) > 0)
        for a, b in zip(rows[:-1], rows[1:]):
            assert not np.intersect1d(s[a], s[b]).size
