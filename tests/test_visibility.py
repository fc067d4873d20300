"""Exact visibility (tao/visibility.py, DESIGN.md §4): per pixel sample, the nearest surface as a
function of time, across objects and within one object, and its tie rule; with closed-form weight
integration the blur no longer depends on dt.  Every expected value is analytic.

Geometry: camera at the origin looking down -z; the pixel sample with direction (u, v, -1) meets the
plane z = -5 at (5u, 5v).
"""
import numpy as np
import pytest

from motion_effects.effects import builtin  # noqa: F401  (registers the built-in effects)
from motion_effects.effects.render import render
from motion_effects.effects.scene import EffectInstance, Material, ObjectSnapshot, RenderSettings, SceneSnapshot
from motion_effects.tao.camera import Camera
from motion_effects.tao.fragments import make_fragments
from motion_effects.tao.kernel import trace_object
from motion_effects.tao.motion import MotionData
from motion_effects.tao.soa import Segments
from motion_effects.tao.visibility import DEPTH_TIE

QUAD = [[0, 1, 2], [0, 2, 3]]


def quad(x0, x1, y0, y1, z=-5.0):
    return np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], float)


def sliding(name, verts, speed, times):
    """verts translated by speed * t along x at each time."""
    return MotionData(name, QUAD, list(times), np.stack([verts + (speed * t, 0.0, 0.0) for t in times]))


def grid_camera(n=12, half=0.3):
    return Camera(np.eye(4), n, n, (-half, -half, half, half))


def traced(motions, cam, window):
    segs = [trace_object(m, cam, o, [window]) for o, m in enumerate(motions)]
    return Segments.concat(segs)


def visible_time(fr, n_samples, obj):
    sel = fr.visible & (fr.obj == obj)
    return np.bincount(fr.sample[sel], weights=fr.duration[sel], minlength=n_samples)


def overlap(lo, hi, a, b):
    return np.maximum(np.minimum(hi, b) - np.maximum(lo, a), 0.0)


# -- two coplanar objects sharing an edge, sliding together -------------------------------------------

SPEED = 1.5
WINDOW = (0.25, 1.75)


def halves():
    left = sliding("Left", quad(-1.0, 0.0, -1.0, 1.0), SPEED, [0.0, 2.0])
    right = sliding("Right", quad(0.0, 1.0, -1.0, 1.0), SPEED, [0.0, 2.0])
    return left, right


def halves_coverage(cam):
    """Analytic time each half covers each sample inside WINDOW: left x in [-1, 0] while
    5u - s t in [-1, 0]; right while in [0, 1]."""
    d = cam.sample_directions()
    x, inside = 5 * d[:, 0], np.abs(5 * d[:, 1]) < 1
    lo, hi = WINDOW
    left = overlap(lo, hi, x / SPEED, (x + 1) / SPEED)
    right = overlap(lo, hi, (x - 1) / SPEED, x / SPEED)
    return np.where(inside, left, 0.0), np.where(inside, right, 0.0)


@pytest.mark.parametrize("dt", [0.2, 0.0125])
def test_two_objects_sharing_an_edge_tile_the_time_exactly(dt):
    cam = grid_camera()
    left, right = halves()
    seg = traced([left, right], cam, WINDOW)
    fr = make_fragments(seg, [left, right], cam, dt, windows=[[WINDOW], [WINDOW]])
    want_l, want_r = halves_coverage(cam)
    assert (want_l > 0).sum() > 10 and (want_r > 0).sum() > 10 and ((want_l > 0) & (want_r > 0)).sum() > 10
    np.testing.assert_allclose(visible_time(fr, cam.n_pixel_samples, 0), want_l, rtol=0, atol=1e-12)
    np.testing.assert_allclose(visible_time(fr, cam.n_pixel_samples, 1), want_r, rtol=0, atol=1e-12)


@pytest.mark.parametrize("dt", [0.2, 0.0125])
def test_box_blur_layer_of_each_half_is_its_analytic_coverage(dt):
    """Through render(): red left half, green right half, emission only, box blur over the window,
    one sample per pixel at its centre, box filter: R and G are each object's coverage."""
    cam = grid_camera()
    left, right = halves()
    c, half = 0.5 * (WINDOW[0] + WINDOW[1]), 0.5 * (WINDOW[1] - WINDOW[0])
    objs = []
    for m, col in ((left, (1.0, 0.0, 0.0)), (right, (0.0, 1.0, 0.0))):
        fx = [EffectInstance("MOTION_BLUR", window_past=half, window_future=half, params={"weight": "BOX"})]
        objs.append(ObjectSnapshot(m.name, m, material=Material(emission=col, emission_strength=1.0, emission_only=True),
                                   effects=fx))
    snap = SceneSnapshot(cam, objs, settings=RenderSettings(frame=c, dt=dt, filter="BOX", filter_width=1.0,
                                                            world_color=(0.0, 0.0, 0.0), transparent=True))
    out = render(snap, dtype=np.float64)["Combined"]
    want_l, want_r = halves_coverage(cam)
    L = WINDOW[1] - WINDOW[0]
    np.testing.assert_allclose(out[:, :, 0].ravel(), want_l / L, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out[:, :, 1].ravel(), want_r / L, rtol=0, atol=1e-9)


# -- box and ramp blur of one sliding square, dt the whole window ----------------------------------------

@pytest.mark.parametrize("weight", ["BOX", "RAMP"])
def test_box_and_ramp_blur_exact_with_dt_the_whole_window(weight):
    cam = grid_camera()
    sq = sliding("Square", quad(-1.0, 1.0, -1.0, 1.0), SPEED, [0.0, 2.0])
    lo, hi = WINDOW
    L = hi - lo
    c, half = 0.5 * (lo + hi), 0.5 * L
    fx = [EffectInstance("MOTION_BLUR", window_past=half, window_future=half, params={"weight": weight})]
    obj = ObjectSnapshot("Square", sq, material=Material(emission=(1.0, 1.0, 1.0), emission_strength=1.0,
                                                         emission_only=True), effects=fx)
    stats = {}
    snap = SceneSnapshot(cam, [obj], settings=RenderSettings(frame=c, dt=L, filter="BOX", filter_width=1.0,
                                                             world_color=(0.0, 0.0, 0.0), transparent=True))
    out = render(snap, stats=stats, dtype=np.float64)["Combined"][:, :, 0].ravel()
    d = cam.sample_directions()
    x = 5 * d[:, 0]
    a = np.clip((x - 1) / SPEED, lo, hi)
    b = np.clip((x + 1) / SPEED, lo, hi)
    x0, x1 = (a - lo) / L, (b - lo) / L
    want = (x1 - x0) if weight == "BOX" else (x1 ** 2 - x0 ** 2)     # RAMP: w(x) = 2x
    want = np.where(np.abs(5 * d[:, 1]) < 1, want, 0.0)
    assert 0 < want.max() <= 1.0 and (want == 0).sum() > 10
    np.testing.assert_allclose(out, want, rtol=0, atol=1e-9)
    # dt the whole window: at most two fragments per segment (one bin edge inside the window)
    assert stats["n_fragments"] <= 2 * stats["n_segments"]


# -- depths that cross --------------------------------------------------------------------------------

T_END = 3.0
RATE = 0.7


def crossing_motions(one_object):
    """A big quad moving away, z = -4 - RATE t, and a static big quad tilted to z = -5 + 0.5 x: along
    the ray (u, v, -1) their depths are 4 + RATE t and 5 / (1 + 0.5 u), equal at
    t* = (5 / (1 + 0.5 u) - 4) / RATE."""
    mover = np.stack([quad(-20, 20, -20, 20, z=-4.0 - RATE * t) for t in (0.0, T_END)])
    tilted = quad(-20, 20, -20, 20)
    tilted[:, 2] = -5.0 + 0.5 * tilted[:, 0]
    if one_object:
        faces = QUAD + [[4, 5, 6], [4, 6, 7]]
        pos = np.concatenate([mover, np.stack([tilted, tilted])], axis=1)
        return [MotionData("Both", faces, [0.0, T_END], pos)]
    return [MotionData("Mover", QUAD, [0.0, T_END], mover), MotionData("Tilted", QUAD, [0.0], tilted[None])]


@pytest.mark.parametrize("one_object", [False, True])
@pytest.mark.parametrize("dt", [0.25, 0.01])
def test_crossing_depths_switch_at_the_exact_time(one_object, dt):
    cam = grid_camera(8, 0.2)
    motions = crossing_motions(one_object)
    window = (0.0, T_END)
    seg = traced(motions, cam, window)
    fr = make_fragments(seg, motions, cam, dt, windows=[[window]] * len(motions))
    u = cam.sample_directions()[:, 0]
    t_star = (5.0 / (1.0 + 0.5 * u) - 4.0) / RATE
    assert np.all((t_star > 0.3) & (t_star < 2.7))
    # the mover is in front before t*, the tilted quad after; which surface is which: by depth slope
    a = fr.time - 0.5 * fr.duration
    b = fr.time + 0.5 * fr.duration
    n = cam.n_pixel_samples
    vis = fr.visible
    first = np.full(n, np.inf)
    np.minimum.at(first, fr.sample[vis], a[vis])
    last = np.full(n, -np.inf)
    np.maximum.at(last, fr.sample[vis], b[vis])
    np.testing.assert_allclose(first, 0.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(last, T_END, rtol=0, atol=1e-12)
    mover = fr.face < 2 if one_object else fr.obj == 0
    end_mover = np.full(n, -np.inf)
    np.maximum.at(end_mover, fr.sample[vis & mover], b[vis & mover])
    start_tilted = np.full(n, np.inf)
    np.minimum.at(start_tilted, fr.sample[vis & ~mover], a[vis & ~mover])
    np.testing.assert_allclose(end_mover, t_star, rtol=0, atol=1e-9)
    np.testing.assert_allclose(start_tilted, t_star, rtol=0, atol=1e-9)
    # visible time tiles the window exactly: no gap, no overlap
    total = np.bincount(fr.sample[vis], weights=fr.duration[vis], minlength=n)
    np.testing.assert_allclose(total, T_END, rtol=0, atol=1e-12)
    # nothing is deleted: every piece's fragments, visible or not, still tile the segment
    per_seg = np.bincount(fr.segment, weights=fr.duration, minlength=len(seg))
    np.testing.assert_allclose(per_seg, seg.t1 - seg.t0, rtol=0, atol=1e-12)
    # the visible fragment is the nearest at its time: the mover's depth there is below the tilted one's
    tilted_depth = 5.0 / (1.0 + 0.5 * u)
    np.testing.assert_array_less(fr.depth[vis & mover], tilted_depth[fr.sample[vis & mover]] + 1e-12)
    np.testing.assert_array_less(tilted_depth[fr.sample[vis & ~mover]], 4.0 + RATE * fr.time[vis & ~mover] + 1e-12)


# -- the tie rule -----------------------------------------------------------------------------------

def test_coplanar_overlap_goes_to_the_lower_object_then_the_lower_row():
    """Two coplanar squares sliding together, one larger: where both cover a sample the lower object
    index is visible (whatever order the segments come in); where only the larger covers, it is."""
    cam = grid_camera()
    small = sliding("Small", quad(-1.0, 1.0, -1.0, 1.0), SPEED, [0.0, 2.0])
    big = sliding("Big", quad(-1.5, 1.5, -1.5, 1.5), SPEED, [0.0, 2.0])
    for first in (0, 1):
        motions = [big, small] if first == 0 else [small, big]     # object 0 is `first`'s square
        segs = [trace_object(m, cam, o, [WINDOW]) for o, m in enumerate(motions)]
        seg = Segments.concat(segs[::-1])          # object 1's rows first: the rule is not row order
        fr = make_fragments(seg, motions, cam, 0.1, windows=[[WINDOW], [WINDOW]])
        d = cam.sample_directions()
        x, y = 5 * d[:, 0], 5 * d[:, 1]
        lo, hi = WINDOW

        def cover(h):
            return np.where(np.abs(y) < h, overlap(lo, hi, (x - h) / SPEED, (x + h) / SPEED), 0.0)

        n = cam.n_pixel_samples
        t0 = visible_time(fr, n, 0)
        t1 = visible_time(fr, n, 1)
        if first == 0:      # big is object 0: it wins everywhere
            np.testing.assert_allclose(t0, cover(1.5), rtol=0, atol=1e-12)
            np.testing.assert_allclose(t1, 0.0, rtol=0, atol=0)
        else:               # small is object 0: its time, and big's outside it
            np.testing.assert_allclose(t0, cover(1.0), rtol=0, atol=1e-12)
            np.testing.assert_allclose(t1, cover(1.5) - cover(1.0), rtol=0, atol=1e-12)
        assert (cover(1.0) > 0).sum() > 10


def test_depths_within_the_tie_tolerance_are_a_tie():
    """A square 1e-14 (relative) nearer than another is a tie: the lower object still wins; 1e-9
    nearer is nearer."""
    cam = grid_camera(4, 0.1)
    for gap, winner in ((5.0 * DEPTH_TIE * 1e-2, 0), (5.0e-9, 1)):
        a = sliding("A", quad(-2, 2, -2, 2, z=-5.0), 0.0, [0.0, 2.0])
        b = sliding("B", quad(-2, 2, -2, 2, z=-5.0 + gap), 0.0, [0.0, 2.0])
        seg = traced([a, b], cam, WINDOW)
        fr = make_fragments(seg, [a, b], cam, 0.5, windows=[[WINDOW], [WINDOW]])
        n = cam.n_pixel_samples
        np.testing.assert_allclose(visible_time(fr, n, winner), WINDOW[1] - WINDOW[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(visible_time(fr, n, 1 - winner), 0.0, rtol=0, atol=0)


# -- one closed mesh: the back is hidden by the front ------------------------------------------------------

def test_closed_mesh_shows_its_front_and_keeps_the_back_hidden():
    from motion_effects.bench import scenes
    snap = scenes.fig1_ball(width=48, height=27, tao_samples=40)
    m = snap.objects[0].motion
    seg = trace_object(m, snap.camera)
    fr = make_fragments(seg, [m], snap.camera, 0.1)
    assert np.all(fr.facing[fr.visible] == 1)
    back = fr.facing == -1
    assert back.sum() > 1000 and not np.any(fr.visible & back)
    # every front piece is visible whole (nothing cuts a closed convex mesh's front)
    front = fr.facing == 1
    np.testing.assert_array_equal(fr.visible[front], True)


# -- lean fragments ------------------------------------------------------------------------------------

def _square_snapshot(weight, dt, material, extra_effects=()):
    cam = grid_camera()
    sq = sliding("Square", quad(-1.0, 1.0, -1.0, 1.0), SPEED, [0.0, 2.0])
    lo, hi = WINDOW
    c, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    fx = [EffectInstance("MOTION_BLUR", window_past=half, window_future=half, params={"weight": weight})]
    fx += list(extra_effects)
    obj = ObjectSnapshot("Square", sq, material=material, effects=fx)
    return SceneSnapshot(cam, [obj], settings=RenderSettings(frame=c, dt=dt, filter="BOX", filter_width=1.0,
                                                             world_color=(0.0, 0.0, 0.0), transparent=True))


EMIT = Material(emission=(1.0, 1.0, 1.0), emission_strength=1.0, emission_only=True)


@pytest.mark.parametrize("weight", ["BOX", "RAMP"])
def test_lean_fragments_one_per_segment_and_the_same_image(weight):
    """Emission-only blur: one fragment per segment whatever dt, and the image of the dt grid."""
    imgs = []
    for dt in (0.0125, 0.3):
        stats = {}
        imgs.append(render(_square_snapshot(weight, dt, EMIT), stats=stats, dtype=np.float64)["Combined"])
        assert stats["n_lean_objects"] == 1
        assert stats["n_fragments"] == stats["n_segments"]
    np.testing.assert_allclose(imgs[0], imgs[1], rtol=0, atol=1e-12)


def test_attribute_reads_or_mixed_windows_are_not_lean():
    # a lit square reads its normal and position: not lean; its fragments adapt instead (nothing it
    # reads changes along a piece: one each, tests/test_adaptive.py), and with that off keep the grid
    lit = Material(base_color=(0.8, 0.2, 0.1))
    stats = {}
    render(_square_snapshot("BOX", 0.05, lit), stats=stats, dtype=np.float64)
    assert stats["n_lean_objects"] == 0 and stats["n_adaptive_objects"] == 1
    assert stats["n_fragments"] == stats["n_segments"]
    stats = {}
    other = EffectInstance("MOTION_BLUR", window_past=0.2, window_future=0.0, params={"weight": "BOX"})
    render(_square_snapshot("BOX", 0.05, EMIT, [other]), stats=stats, dtype=np.float64)
    assert stats["n_lean_objects"] == 0
