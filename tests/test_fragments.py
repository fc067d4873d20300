"""Fragments: resampling trace segments on the time grid (DESIGN.md §4) with exact attributes.

The analytic case: the square [-1,1]^2 at z = -5 (camera at the origin looking down -z) slides +4 in x
over the interval t in [10, 12].  The ray through (1.5, 0.3, -5) is inside for tau in [0.125, 0.625]:
on face 0 = (0,1,2) (below the diagonal y = x) while x_local = 1.5 - 4 tau >= 0.3, i.e. tau <= 0.3,
then on face 1 = (0,2,3).  Every attribute at time t is known in closed form.
"""
import numpy as np
import pytest

from motion_effects.tao.camera import Camera, look_at
from motion_effects.tao.fragments import _directions, interpolate_positions, make_fragments, mark_visible
from motion_effects.tao.motion import MotionData
from motion_effects.tao.soa import CROSS_EDGE, Fragments, Segments

SQ = np.array([[-1, -1, -5], [1, -1, -5], [1, 1, -5], [-1, 1, -5]], float)
FACES = [[0, 1, 2], [0, 2, 3]]
UVS = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], float)


def ray_camera(u=0.3, v=0.06, ortho=False):
    """1x1 camera at the origin whose only pixel sample has direction (u, v, -1)."""
    return Camera(np.eye(4), 1, 1, (u - 0.1, v - 0.01, u + 0.1, v + 0.01),
                  projection="ORTHO" if ortho else "PERSP")


def sliding_square(z=-5.0, name="Square", uvs=True, normals=None):
    p0 = SQ.copy()
    p0[:, 2] = z
    p1 = p0 + (4, 0, 0)
    return MotionData(name, FACES, [10.0, 12.0], np.stack([p0, p1]), uvs=UVS if uvs else None, normals=normals)


def _bins(a, b, dt):
    """Numpy reference for tao.fragments._bin_range: first and last bin touched per piece [a, b]."""
    klo = np.floor(a / dt)
    # the division may round across an edge: make k*dt <= a < (k+1)*dt hold for the products we use
    klo -= (klo * dt > a)
    klo += ((klo + 1.0) * dt <= a)
    khi = np.ceil(b / dt) - 1.0
    khi += ((khi + 1.0) * dt < b)
    khi -= (khi * dt >= b)
    khi = np.maximum(khi, klo)
    return klo, khi


def segments(rows, obj=0, sample=0):
    """rows: (face, interval, tau0, tau1, t0, t1)."""
    s = Segments.empty(len(rows))
    for n, (f, i, a, b, t0, t1) in enumerate(rows):
        s.face[n], s.interval[n], s.tau0[n], s.tau1[n], s.t0[n], s.t1[n] = f, i, a, b, t0, t1
    s.obj[:] = obj
    s.sample[:] = sample
    s.facing[:] = 1
    s.kind0[:] = CROSS_EDGE
    s.kind1[:] = CROSS_EDGE
    s.trace[:] = 7
    return s


SQUARE_SEGS = [(0, 0, 0.125, 0.3, 10.25, 10.6), (1, 0, 0.3, 0.625, 10.6, 11.25)]


def expected_square(t):
    """Closed-form barycentrics (per face corner order) and uv of the ray point at time t."""
    tau = (t - 10.0) / 2.0
    x = 1.5 - 4 * tau
    y = np.full_like(x, 0.3)
    on0 = x >= y
    bary = np.where(on0[:, None],
                    np.stack([(1 - x) / 2, (x - y) / 2, (y + 1) / 2], 1),
                    np.stack([(1 - y) / 2, (x + 1) / 2, (y - x) / 2], 1))
    uv = np.stack([(x + 1) / 2, (y + 1) / 2], 1)
    return bary, uv


def test_square_fragment_times_durations_and_bins():
    fr = make_fragments(segments(SQUARE_SEGS), [sliding_square()], ray_camera(), 0.25)
    np.testing.assert_array_equal(fr.bin, [41, 42, 42, 43, 44])
    np.testing.assert_array_equal(fr.segment, [0, 0, 1, 1, 1])
    np.testing.assert_array_equal(fr.face, [0, 0, 1, 1, 1])
    np.testing.assert_allclose(fr.time, [10.375, 10.55, 10.675, 10.875, 11.125], rtol=0, atol=1e-14)
    np.testing.assert_allclose(fr.duration, [0.25, 0.1, 0.15, 0.25, 0.25], rtol=0, atol=1e-14)
    assert abs(fr.duration.sum() - 1.0) < 1e-14
    np.testing.assert_array_equal(fr.trace, 7)
    np.testing.assert_array_equal(fr.facing, 1)
    np.testing.assert_array_equal(fr.sample, 0)
    # one surface (trace 7): both of its fragments in bin 42 are visible, they tile its time there
    np.testing.assert_array_equal(fr.visible, True)


@pytest.mark.parametrize("ortho", [False, True])
def test_square_attributes_are_exact(ortho):
    cam = ray_camera(1.5, 0.3, ortho=True) if ortho else ray_camera()
    fr = make_fragments(segments(SQUARE_SEGS), [sliding_square()], cam, 0.25)
    bary, uv = expected_square(fr.time)
    np.testing.assert_allclose(fr.bary, bary, rtol=0, atol=1e-13)
    np.testing.assert_allclose(fr.uv, uv, rtol=0, atol=1e-13)
    np.testing.assert_allclose(fr.position, np.tile([1.5, 0.3, -5.0], (5, 1)), rtol=0, atol=1e-13)
    np.testing.assert_allclose(fr.depth, 5.0, rtol=0, atol=1e-13)
    np.testing.assert_allclose(fr.velocity, np.tile([2.0, 0.0, 0.0], (5, 1)), rtol=0, atol=1e-13)
    np.testing.assert_allclose(fr.normal, np.tile([0.0, 0.0, 1.0], (5, 1)), rtol=0, atol=1e-15)


def test_windows_clip_segments_and_drop_outside():
    fr = make_fragments(segments(SQUARE_SEGS), [sliding_square()], ray_camera(), 0.25,
                        windows=[[(10.4, 10.9)]])
    np.testing.assert_array_equal(fr.bin, [41, 42, 42, 43])
    np.testing.assert_allclose(fr.time, [10.45, 10.55, 10.675, 10.825], rtol=0, atol=1e-14)
    np.testing.assert_allclose(fr.duration, [0.1, 0.1, 0.15, 0.15], rtol=0, atol=1e-14)
    # two ranges, one of them missing both segments
    fr = make_fragments(segments(SQUARE_SEGS), [sliding_square()], ray_camera(), 0.25,
                        windows=[[(0, 1), (11.0, 20.0), (10.3, 10.35)]])
    np.testing.assert_allclose(fr.time, [10.325, 11.125], rtol=0, atol=1e-14)
    np.testing.assert_array_equal(fr.segment, [0, 1])
    # None means the whole segment for that object
    fr = make_fragments(segments(SQUARE_SEGS), [sliding_square()], ray_camera(), 0.25, windows=[None])
    assert len(fr) == 5


def test_barycentrics_are_exact_when_moving_in_depth():
    """A tilted triangle moving toward the camera: the attributes match an independent ray-triangle
    intersection at the fragment time (linear interpolation between segment ends would not)."""
    p0 = np.array([[-2.0, -2.0, -6.0], [3.0, -1.0, -9.0], [0.0, 3.0, -7.0]])
    p1 = p0 + (0.5, 0.2, 3.0)
    times = [0.0, 1.0]
    m = MotionData("Tri", [[0, 1, 2]], times, np.stack([p0, p1]),
                   uvs=np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]]),
                   normals=np.stack([np.tile([0.0, 0.0, 1.0], (3, 1)), np.tile([0.0, 1.0, 1.0], (3, 1))]))
    cam = Camera(look_at((0.3, 0.1, 2.0), (0.2, 0.0, -5.0), (0, 1, 0)), 3, 2,
                 (-0.05, -0.04, 0.05, 0.04))
    segs = segments([(0, 0, 0.0, 1.0, 0.0, 1.0)] * 6)
    segs.sample[:] = np.arange(6)
    fr = make_fragments(segs, [m], cam, 0.125)
    assert len(fr) == 6 * 8
    orig, dirs = cam.world_rays()
    for n in range(len(fr)):
        t = fr.time[n]
        a, b, c = interpolate_positions(m, np.array([t]))[0]
        o, d = orig[fr.sample[n]], dirs[fr.sample[n]]
        # Moller-Trumbore
        e1, e2 = b - a, c - a
        pv = np.cross(d, e2)
        inv = 1.0 / np.dot(e1, pv)
        tv = o - a
        u = np.dot(tv, pv) * inv
        qv = np.cross(tv, e1)
        v = np.dot(d, qv) * inv
        dist = np.dot(e2, qv) * inv
        hit = o + dist * d
        np.testing.assert_allclose(fr.bary[n], [1 - u - v, u, v], rtol=0, atol=1e-12)
        np.testing.assert_allclose(fr.position[n], hit, rtol=0, atol=1e-12)
        np.testing.assert_allclose(fr.depth[n], -cam.to_camera(hit)[2], rtol=0, atol=1e-12)
        np.testing.assert_allclose(fr.uv[n], [u, v], rtol=0, atol=1e-12)
        nrm = np.array([0.0, t, 1.0]) / np.hypot(t, 1.0)
        np.testing.assert_allclose(fr.normal[n], nrm, rtol=0, atol=1e-12)
        np.testing.assert_allclose(fr.velocity[n], [0.5, 0.2, 3.0], rtol=0, atol=1e-12)


def test_geometric_normal_and_no_uv():
    m = sliding_square(uvs=False)
    fr = make_fragments(segments(SQUARE_SEGS), [m], ray_camera(), 0.25)
    np.testing.assert_array_equal(fr.uv, 0.0)
    np.testing.assert_allclose(fr.normal, np.tile([0, 0, 1.0], (5, 1)), atol=1e-15)


def test_static_object_has_zero_velocity():
    m = MotionData("Still", FACES, [3.0], SQ[None] + (1.0, 0, 0))
    # ray (0.3, 0.06) hits (1.5, 0.3, -5): local x = 0.5 >= y = 0.3, face 0
    fr = make_fragments(segments([(0, 0, 0.0, 0.0, 10.0, 10.5)]), [m], ray_camera(), 0.25)
    np.testing.assert_array_equal(fr.bin, [40, 41])
    np.testing.assert_array_equal(fr.velocity, 0.0)
    np.testing.assert_allclose(fr.bary, np.tile([0.25, 0.1, 0.65], (2, 1)), atol=1e-13)
    np.testing.assert_allclose(fr.depth, 5.0, atol=1e-13)


def test_visibility_nearest_across_objects_exactly_one_per_bin():
    near = sliding_square(z=-5.0, name="Near")
    far = MotionData("Far", FACES, [0.0], (SQ * (3, 3, 1) + (0, 0, -1))[None])     # z = -6, covers the ray
    s_near = segments(SQUARE_SEGS, obj=0)
    s_far = segments([(0, 0, 0.0, 0.0, 10.0, 11.5)], obj=1)
    s_far.trace[:] = 8
    fr = make_fragments(Segments.concat([s_far, s_near]), [near, far], ray_camera(), 0.25)
    for k in np.unique(fr.bin):
        sel = fr.bin == k
        vis = np.nonzero(sel & fr.visible)[0]
        assert np.unique(fr.obj[vis]).size == 1 and np.unique(fr.trace[vis]).size == 1
        assert fr.depth[vis].min() == fr.depth[sel].min()
        # the visible surface's fragments tile the bin's time it covers
        assert abs(fr.duration[vis].sum() - 0.25) < 1e-14
    far_vis = fr.bin[(fr.obj == 1) & fr.visible]
    np.testing.assert_array_equal(far_vis, [40, 45])
    np.testing.assert_allclose(fr.depth[fr.obj == 1], 6.0, atol=1e-13)


def test_mark_visible_tie_break_is_lowest_index():
    fr = Fragments.empty(4)
    fr.sample[:] = [0, 0, 1, 0]
    fr.bin[:] = [2, 2, 2, 3]
    fr.depth[:] = [1.0, 1.0, 0.5, 9.0]
    fr.trace[:] = [0, 1, 2, 3]
    mark_visible(fr)
    np.testing.assert_array_equal(fr.visible, [True, False, True, True])
    fr.depth[:] = [1.0, 0.999, 0.5, 9.0]
    mark_visible(fr)
    np.testing.assert_array_equal(fr.visible, [False, True, True, True])


def test_mark_visible_whole_nearest_trace_in_the_bin():
    fr = Fragments.empty(7)
    fr.sample[:] = [0, 0, 0, 0, 0, 0, 0]
    fr.bin[:] = [5, 5, 5, 5, 5, 5, 6]
    fr.obj[:] = [0, 0, 1, 0, 1, 0, 1]
    fr.trace[:] = [4, 4, 4, 9, -1, -1, 4]
    fr.segment[:] = [0, 1, 2, 3, 4, 5, 6]
    fr.depth[:] = [2.0, 2.5, 1.9, 3.0, 9.0, 9.0, 5.0]
    mark_visible(fr)
    # nearest in bin 5: object 1's trace 4 (depth 1.9), not object 0's trace 4 (same id, other object)
    np.testing.assert_array_equal(fr.visible, [False, False, True, False, False, False, True])
    fr.depth[2] = 2.1
    mark_visible(fr)
    np.testing.assert_array_equal(fr.visible, [True, True, False, False, False, False, True])
    # trace -1: each segment is its own surface
    fr.depth[:] = [9, 9, 9, 9, 1.0, 1.0, 5.0]
    mark_visible(fr)
    np.testing.assert_array_equal(fr.visible, [False, False, False, False, True, False, True])


def test_durations_telescope_on_awkward_grids():
    rng = np.random.default_rng(3)
    n = 500
    t0 = rng.uniform(0.0, 100.0, n)
    t1 = t0 + rng.uniform(0.0, 3.0, n)
    t1[:5] = t0[:5]                                     # zero-length segments keep one fragment
    s = segments([(0, 0, 0.0, 0.0, a, b) for a, b in zip(t0, t1)])
    m = MotionData("Still", FACES, [0.0], SQ[None])
    for dt in (0.1, 1.0 / 3.0, 0.7, 5.0):
        fr = make_fragments(s, [m], ray_camera(), dt)
        total = np.bincount(fr.segment, weights=fr.duration, minlength=n)
        np.testing.assert_allclose(total, t1 - t0, rtol=0, atol=1e-12)
        assert np.all(fr.duration >= 0)
        assert np.all(fr.time >= fr.bin * dt - 1e-12) and np.all(fr.time <= (fr.bin + 1) * dt + 1e-12)
        assert np.bincount(fr.segment, minlength=n)[:5].tolist() == [1] * 5
        # a segment's fragments are consecutive and in time order; their bins do not decrease and skip
        # none (the overlapping copies of one face here are cut where visibility changes, so two
        # fragments of one segment may share a bin)
        same = fr.segment[1:] == fr.segment[:-1]
        assert np.all(np.isin(np.diff(fr.bin)[same], (0, 1)))
        assert np.all(np.diff(fr.time)[same] > 0)
        # the visible parts tile the union of the segments' times once: one copy at any time
        vis_total = fr.duration[fr.visible].sum()
        ends = np.sort(np.concatenate([t0, t1]))
        union = sum(b - a for a, b in zip(ends[:-1], ends[1:])
                    if np.any((t0 <= a) & (t1 >= b) & (t1 > t0)))
        assert abs(vis_total - union) < 1e-9


def test_directions_match_the_camera_bitwise():
    for spp in (1, 4):
        cam = Camera(np.eye(4), 7, 5, (-0.4, -0.3, 0.4, 0.3), samples=spp, seed=5)
        idx = np.array([0, 3, 34 * spp - 1, 17], dtype=np.int64)
        np.testing.assert_array_equal(_directions(cam, idx), cam.sample_directions()[idx])


def test_interpolate_positions_linear_and_clamped():
    m = sliding_square()
    p = interpolate_positions(m, np.array([9.0, 10.0, 10.5, 12.0, 13.0]))
    np.testing.assert_allclose(p[:, 0, 0], [-1.0, -1.0, 0.0, 3.0, 3.0], rtol=0, atol=1e-15)
    static = MotionData("S", FACES, [2.0], SQ[None])
    np.testing.assert_array_equal(interpolate_positions(static, np.array([0.0, 5.0])), np.stack([SQ, SQ]))


def test_bad_inputs_name_the_problem():
    s = segments(SQUARE_SEGS)
    with pytest.raises(ValueError, match="dt"):
        make_fragments(s, [sliding_square()], ray_camera(), 0.0)
    with pytest.raises(ValueError, match="one MotionData per object"):
        make_fragments(s, [], ray_camera(), 0.25)
    bad = segments([(5, 0, 0.0, 1.0, 10.0, 11.0)])
    with pytest.raises(ValueError, match="'Square'.*face 5"):
        make_fragments(bad, [sliding_square()], ray_camera(), 0.25)
    bad = segments([(0, 3, 0.0, 1.0, 10.0, 11.0)])
    with pytest.raises(ValueError, match="'Square'.*interval 3"):
        make_fragments(bad, [sliding_square()], ray_camera(), 0.25)
    bad = segments([(0, -1, 0.0, 1.0, 10.0, 11.0)])      # interval1 (0) would hide it
    with pytest.raises(ValueError, match="interval -1 is negative"):
        make_fragments(bad, [sliding_square()], ray_camera(), 0.25)
    bad = segments([(0, 0, 0.0, 1.0, 10.0, 11.0)])
    bad.interval1[:] = 2                                  # a merged segment ending past the samples
    with pytest.raises(ValueError, match="'Square'.*interval 2"):
        make_fragments(bad, [sliding_square()], ray_camera(), 0.25)
    with pytest.raises(ValueError, match="raise the trace sampling distance"):
        make_fragments(segments([(0, 0, 0.0, 1.0, 0.0, 1e6)]), [sliding_square()], ray_camera(), 1e-3)


def test_empty_segments_give_empty_fragments():
    fr = make_fragments(Segments.empty(0), [], ray_camera(), 0.5)
    assert len(fr) == 0 and fr.visible.shape == (0,)


# -- end to end through the trace kernel ----------------------------------------------------------

def test_kernel_square_fragments_match_the_closed_form():
    from motion_effects.tao.kernel import trace_object
    m = sliding_square()
    cam = ray_camera()
    seg = trace_object(m, cam, 0)
    fr = make_fragments(seg, [m], cam, 0.25)
    order = np.argsort(fr.time)
    np.testing.assert_array_equal(fr.bin[order], [41, 42, 42, 43, 44])
    np.testing.assert_allclose(fr.time[order], [10.375, 10.55, 10.675, 10.875, 11.125], rtol=0, atol=1e-13)
    np.testing.assert_allclose(fr.duration[order], [0.25, 0.1, 0.15, 0.25, 0.25], rtol=0, atol=1e-13)
    assert abs(fr.duration.sum() - 1.0) < 1e-14
    bary, uv = expected_square(fr.time)
    np.testing.assert_allclose(fr.bary, bary, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fr.uv, uv, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fr.position, np.tile([1.5, 0.3, -5.0], (5, 1)), rtol=0, atol=1e-12)
    np.testing.assert_allclose(fr.velocity, np.tile([2.0, 0.0, 0.0], (5, 1)), rtol=0, atol=1e-12)
    assert np.all(fr.visible) and np.all(fr.facing == 1)
    assert np.unique(fr.trace).size == 1
    # at the segment ends the exact barycentrics agree with the kernel's own
    for s in range(len(seg)):
        one = segments([(seg.face[s], seg.interval[s], seg.tau0[s], seg.tau0[s], seg.t0[s], seg.t0[s])])
        f0 = make_fragments(one, [m], cam, 0.25)
        np.testing.assert_allclose(f0.bary[0], seg.bary0[s], rtol=0, atol=1e-12)
        np.testing.assert_allclose(f0.depth[0], seg.depth0[s], rtol=0, atol=1e-12)


def test_kernel_box_blur_is_exactly_time_inside_over_window():
    """Sliding square seen by a 16x16 grid: per pixel, the visible fragments' durations add up to
    the analytic time inside, [(5u - 1)/s, (5u + 1)/s] clipped to the window, for |5v| < 1."""
    from motion_effects.tao.kernel import trace_object
    s_speed, t_end = 1.5, 2.0
    p0 = SQ.copy()
    m = MotionData("Slide", FACES, [0.0, 1.0, 2.0], np.stack([p0, p0 + (1.5, 0, 0), p0 + (3.0, 0, 0)]))
    cam = Camera(np.eye(4), 16, 16, (-0.3, -0.3, 0.3, 0.3))
    window = [(0.25, 1.75)]
    seg = trace_object(m, cam, 0, window)
    fr = make_fragments(seg, [m], cam, 0.1, windows=[window])
    got = np.bincount(fr.sample, weights=fr.duration * fr.visible, minlength=cam.n_pixel_samples)
    d = cam.sample_directions()
    lo = np.clip((5 * d[:, 0] - 1) / s_speed, 0.25, 1.75)
    hi = np.clip((5 * d[:, 0] + 1) / s_speed, 0.25, 1.75)
    want = np.where(np.abs(5 * d[:, 1]) < 1, hi - lo, 0.0)
    assert want.max() > 1.0 and (want == 0).sum() > 10
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert t_end == m.times[-1]


def test_kernel_rotating_triangle_attributes_match_ray_casting():
    """A triangle turning in depth over three samples: every fragment's barycentrics are inside the
    triangle and its position/depth/uv equal an independent ray-triangle hit at the fragment time."""
    from motion_effects.tao.kernel import trace_object
    base = np.array([[-1.5, -1.0, 0.0], [1.5, -1.2, 0.3], [0.0, 1.6, -0.2]])
    times = np.array([0.0, 1.0, 2.0])
    pos = []
    for t in times:
        a = 0.6 * t
        r = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        pos.append(base @ r.T + (0.0, 0.0, -6.0))
    m = MotionData("Turn", [[0, 1, 2]], times, np.stack(pos), uvs=np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]]))
    cam = Camera(look_at((0.2, 0.1, 1.0), (0.0, 0.0, -6.0), (0, 1, 0)), 12, 10, (-0.25, -0.2, 0.25, 0.2))
    seg = trace_object(m, cam, 0)
    fr = make_fragments(seg, [m], cam, 0.1)
    assert len(fr) > 200
    assert np.all(fr.bary > -1e-9)
    orig, dirs = cam.world_rays()
    P = interpolate_positions(m, fr.time)
    a, b, c = P[:, 0], P[:, 1], P[:, 2]
    o, d = orig[fr.sample], dirs[fr.sample]
    e1, e2 = b - a, c - a
    pv = np.cross(d, e2)
    inv = 1.0 / np.einsum("ij,ij->i", e1, pv)
    tv = o - a
    u = np.einsum("ij,ij->i", tv, pv) * inv
    qv = np.cross(tv, e1)
    v = np.einsum("ij,ij->i", d, qv) * inv
    hit = o + (np.einsum("ij,ij->i", e2, qv) * inv)[:, None] * d
    np.testing.assert_allclose(fr.bary, np.stack([1 - u - v, u, v], 1), rtol=0, atol=1e-10)
    np.testing.assert_allclose(fr.position, hit, rtol=0, atol=1e-10)
    np.testing.assert_allclose(fr.depth, -cam.to_camera(hit)[:, 2], rtol=0, atol=1e-10)
    np.testing.assert_allclose(fr.uv, np.stack([u, v], 1), rtol=0, atol=1e-10)
    # durations of each segment telescope
    total = np.bincount(fr.segment, weights=fr.duration, minlength=len(seg))
    np.testing.assert_allclose(total, seg.t1 - seg.t0, rtol=0, atol=1e-13)


def test_visibility_compiled_and_sorting_paths_agree():
    import motion_effects.tao.fragments as F
    rng = np.random.default_rng(9)
    n = 5000
    fr = Fragments.empty(n)
    fr.sample[:] = rng.integers(0, 40, n)
    fr.bin[:] = rng.integers(-5, 30, n)
    fr.obj[:] = rng.integers(0, 3, n)
    fr.trace[:] = rng.integers(-1, 4, n)
    fr.segment[:] = np.arange(n)
    fr.depth[:] = rng.integers(0, 6, n).astype(float)     # many exact ties
    mark_visible(fr)
    fast = fr.visible.copy()
    old = F._MAX_SCRATCH_BINS
    try:
        F._MAX_SCRATCH_BINS = 0
        mark_visible(fr)
    finally:
        F._MAX_SCRATCH_BINS = old
    np.testing.assert_array_equal(fast, fr.visible)
    # brute force
    surf = np.where(fr.trace >= 0, fr.trace, -1 - fr.segment)
    want = np.zeros(n, bool)
    for key in set(zip(fr.sample.tolist(), fr.bin.tolist())):
        idx = np.nonzero((fr.sample == key[0]) & (fr.bin == key[1]))[0]
        w = idx[np.argmin(fr.depth[idx])]                  # argmin: first (lowest index) minimum
        want[idx] = (fr.obj[idx] == fr.obj[w]) & (surf[idx] == surf[w])
    np.testing.assert_array_equal(fast, want)


def test_objects_without_segments_may_have_no_motion_or_window():
    """As the renderer calls it: motions[o] None and windows[o] None for objects that are not traced."""
    s = segments(SQUARE_SEGS, obj=2)
    fr = make_fragments(s, [None, None, sliding_square()], ray_camera(), 0.25, windows=[None, None, [(10.0, 11.0)]])
    np.testing.assert_array_equal(fr.obj, 2)
    np.testing.assert_allclose(fr.duration.sum(), 0.75, rtol=0, atol=1e-14)
    with pytest.raises(ValueError, match="object 0 has segments but no MotionData"):
        make_fragments(segments(SQUARE_SEGS, obj=0), [None], ray_camera(), 0.25)
    with pytest.raises(ValueError, match="one entry \\(or None\\) per object"):
        make_fragments(s, [None, None, sliding_square()], ray_camera(), 0.25, windows=[None])


def test_rows_select_segments_without_copying_them():
    from dataclasses import fields
    from motion_effects.tao.kernel import trace_object
    m = sliding_square()
    cam = Camera(np.eye(4), 4, 4, (-0.4, -0.3, 0.4, 0.3))
    seg = trace_object(m, cam, 0)
    full = make_fragments(seg, [m], cam, 0.25, windows=[[(10.1, 11.6)]])
    got_total = 0
    for lo, hi in ((0, 6), (6, 10), (10, 16)):
        rows = np.flatnonzero((seg.sample >= lo) & (seg.sample < hi))
        assert rows.size > 0
        part = make_fragments(seg, [m], cam, 0.25, windows=[[(10.1, 11.6)]], rows=rows)
        ref = make_fragments(seg.take(rows), [m], cam, 0.25, windows=[[(10.1, 11.6)]])
        assert len(part) == len(ref) > 0
        for f in fields(Fragments):
            want = rows[ref.segment] if f.name == "segment" else getattr(ref, f.name)
            assert np.array_equal(getattr(part, f.name), want), f.name
        # the same rows of the whole-frame fragments: fragments of one sample never depend on others
        mine = np.flatnonzero((full.sample >= lo) & (full.sample < hi))
        for f in fields(Fragments):
            assert np.array_equal(getattr(part, f.name), getattr(full, f.name)[mine]), f.name
        got_total += len(part)
    assert got_total == len(full)
    with pytest.raises(ValueError, match="rows"):
        make_fragments(seg, [m], cam, 0.25, rows=np.array([len(seg)]))


# -- the compiled resampling passes against pure-numpy references; attribute subsets ------------


@pytest.fixture(scope="module")
def ball_fragments():
    """The Table 1 ball at 48x27 (merged multi-interval segments, several bins each), clipped to two
    windows so segments give several pieces; all attributes."""
    from motion_effects.bench import scenes
    from motion_effects.tao.kernel import trace_object
    snap = scenes.fig1_ball(width=48, height=27, tao_samples=40)
    m = snap.objects[0].motion
    seg = trace_object(m, snap.camera)
    windows = [[(1.03, 6.0), (9.5, 14.27)]]
    return seg, m, snap.camera, windows, make_fragments(seg, [m], snap.camera, 0.1, windows=windows)


def _reference_fragments(seg, m, camera, dt, windows):
    """Pure numpy: pieces, bins (the numpy _bins), rows in segment then time order, time, duration,
    and bary and depth from the edge functions at tau, the interval found by searchsorted."""
    from motion_effects.tao.fragments import _pieces
    from motion_effects.tao.motion import edges_of
    idx, a, b = _pieces(seg.t0, seg.t1, seg.obj, windows, 1)
    klo, khi = _bins(a, b, dt)
    cnt = (khi - klo).astype(np.int64) + 1
    p = np.repeat(np.arange(idx.shape[0]), cnt)
    kf = klo[p] + (np.arange(p.shape[0]) - np.repeat(np.cumsum(cnt) - cnt, cnt))
    lo = np.maximum(a[p], kf * dt)
    hi = np.minimum(b[p], (kf + 1.0) * dt)
    t = 0.5 * (lo + hi)
    s = idx[p]
    times = m.times
    ia = seg.interval[s].astype(np.int64)
    ib = np.maximum(seg.interval1[s], seg.interval[s]).astype(np.int64)
    i0 = np.clip(np.searchsorted(times, t, side="right") - 1, ia, ib)
    tau = (t - times[i0]) / (times[i0 + 1] - times[i0])
    one = ia == ib
    tlo = np.where(one, np.minimum(seg.tau0[s], seg.tau1[s]), np.where(i0 == ia, seg.tau0[s], 0.0))
    thi = np.where(one, np.maximum(seg.tau0[s], seg.tau1[s]), np.where(i0 == ib, seg.tau1[s], 1.0))
    tau = np.minimum(np.maximum(tau, tlo), thi)
    cam = camera.to_camera(m.positions)
    d = _directions(camera, seg.sample[s])
    faces = m.faces[seg.face[s]]
    _, _, signs = edges_of(m.faces)
    sg = signs[seg.face[s]]

    def h(v, x):
        c0 = cam[i0, v, x]
        return c0 + tau * (cam[i0 + 1, v, x] - c0)

    def edge(va, vb):
        j, k = np.minimum(va, vb), np.maximum(va, vb)
        hj0, hj1, hj2, hk0, hk1, hk2 = h(j, 0), h(j, 1), h(j, 2), h(k, 0), h(k, 1), h(k, 2)
        return d[:, 0] * (hj1 * hk2 - hj2 * hk1) + d[:, 1] * (hj2 * hk0 - hj0 * hk2) + d[:, 2] * (hj0 * hk1 - hj1 * hk0)

    v0, v1, v2 = faces[:, 0], faces[:, 1], faces[:, 2]
    e = np.stack([sg[:, 0] * edge(v1, v2), sg[:, 1] * edge(v2, v0), sg[:, 2] * edge(v0, v1)], 1)
    esum = e[:, 0] + e[:, 1] + e[:, 2]
    assert np.all(esum != 0.0)
    bary = e / esum[:, None]
    depth = -(bary[:, 0] * h(v0, 2) + bary[:, 1] * h(v1, 2) + bary[:, 2] * h(v2, 2))
    return dict(segment=s, bin=kf.astype(np.int64), time=t, duration=hi - lo, bary=bary, depth=depth,
                sample=seg.sample[s], trace=seg.trace[s], face=seg.face[s], multi=ib > ia, n_bins=cnt)


def _bits(x):
    return np.ascontiguousarray(x).view(np.uint8)


def test_compiled_resampling_matches_a_numpy_reference_bitwise(ball_fragments):
    seg, m, camera, windows, fr = ball_fragments
    ref = _reference_fragments(seg, m, camera, 0.1, windows)
    # the case the incremental interval search is for: merged segments over several intervals,
    # resampled into several bins
    assert np.any(ref["multi"] & (ref["n_bins"][np.repeat(np.arange(len(ref["n_bins"])), ref["n_bins"])] > 2))
    assert len(fr) == ref["time"].shape[0] > 1000
    for name in ("segment", "bin", "time", "duration", "bary", "depth", "sample", "trace", "face"):
        np.testing.assert_array_equal(_bits(getattr(fr, name)), _bits(ref[name]), err_msg=name)


def test_visibility_by_pieces_equals_mark_visible_and_the_sorting_path(ball_fragments):
    import motion_effects.tao.fragments as F
    seg, m, camera, windows, fr = ball_fragments
    assert 0 < fr.visible.sum() < len(fr)
    again = fr.take(np.arange(len(fr)))
    mark_visible(again)                       # one run per fragment, not per piece
    np.testing.assert_array_equal(again.visible, fr.visible)
    old = F._MAX_SCRATCH_BINS
    try:
        F._MAX_SCRATCH_BINS = 0               # the lexsort path, in make_fragments and mark_visible
        slow = make_fragments(seg, [m], camera, 0.1, windows=windows)
    finally:
        F._MAX_SCRATCH_BINS = old
    np.testing.assert_array_equal(slow.visible, fr.visible)


@pytest.mark.parametrize("attributes", [(), ("position",), ("normal", "uv"), ("velocity", "position"),
                                        ("position", "normal", "uv", "velocity")])
def test_attribute_subsets_keep_every_computed_bit(ball_fragments, attributes):
    from motion_effects.tao.fragments import ATTRIBUTES, SkippedAttribute
    seg, m, camera, windows, full = ball_fragments
    fr = make_fragments(seg, [m], camera, 0.1, windows=windows, attributes=set(attributes))
    for name in ("sample", "obj", "face", "segment", "trace", "bin", "time", "duration", "bary", "depth",
                 "facing", "visible") + tuple(attributes):
        np.testing.assert_array_equal(_bits(getattr(fr, name)), _bits(getattr(full, name)), err_msg=name)
    for name in ATTRIBUTES:
        assert isinstance(getattr(fr, name), SkippedAttribute) == (name not in attributes)
    skipped = sum(getattr(full, n).nbytes for n in ATTRIBUTES if n not in attributes)
    assert fr.nbytes() == full.nbytes() - skipped


def test_uv_and_given_normals_subsets_on_the_square():
    """Object uvs and normals (the ball has neither): with only uv, or only normal, the same bits."""
    nrm = np.zeros((2, 4, 3))
    nrm[..., 2] = 1.0
    nrm[1, :, 0] = 0.5
    m = sliding_square(normals=nrm)
    cam = ray_camera()
    seg = segments(SQUARE_SEGS)
    full = make_fragments(seg, [m], cam, 0.1)
    for want in (("uv",), ("normal",)):
        fr = make_fragments(seg, [m], cam, 0.1, attributes=want)
        np.testing.assert_array_equal(_bits(getattr(fr, want[0])), _bits(getattr(full, want[0])))
    assert np.ptp(full.normal[:, 0]) > 0 and np.ptp(full.uv[:, 0]) > 0


def test_reading_a_skipped_attribute_fails_clearly():
    from motion_effects.effects.scene import Material
    from motion_effects.effects.shade import shade
    from motion_effects.tao.fragments import SkippedAttribute, SkippedAttributeError
    m = sliding_square()
    cam = ray_camera()
    fr = make_fragments(segments(SQUARE_SEGS), [m], cam, 0.1, attributes={"uv"})
    assert len(fr) == 12 and fr.uv.shape == (12, 2)
    reads = [lambda: np.asarray(fr.position), lambda: fr.position + 1.0, lambda: 1.0 - fr.velocity,
             lambda: fr.normal.shape, lambda: fr.normal.sum(), lambda: len(fr.velocity),
             lambda: np.linalg.norm(fr.velocity, axis=1), lambda: fr.position == 0, lambda: bool(fr.normal),
             lambda: np.einsum("nd,nd->n", fr.normal, fr.uv), lambda: list(fr.position),
             lambda: fr.position[0] * 2, lambda: fr.position.__setitem__(0, 1.0),
             lambda: np.concatenate([fr.position, np.zeros((1, 3))]),
             lambda: shade(fr, Material(), [], (0.1, 0.1, 0.1), cam)]
    for read in reads:
        with pytest.raises(SkippedAttributeError, match="'(position|normal|velocity)' was not computed"):
            read()
    # take and concat keep it skipped (the renderer takes an object's fragments)
    sub = fr.take(fr.time > 10.5)
    assert isinstance(sub.position, SkippedAttribute) and len(sub) == int((fr.time > 10.5).sum())
    both = Fragments.concat([fr, sub])
    assert isinstance(both.normal, SkippedAttribute) and both.uv.shape == (len(fr) + len(sub), 2)
    # replacing a skipped field with real values works as for any field
    sub.normal = np.zeros((len(sub), 3))
    assert sub.normal.shape == (len(sub), 3)
    with pytest.raises(ValueError, match="unknown attribute.*'depth'.*position, normal, uv, velocity"):
        make_fragments(segments(SQUARE_SEGS), [m], cam, 0.1, attributes={"depth"})


def test_visibility_does_not_depend_on_the_thread_count(ball_fragments, monkeypatch):
    """The counting sort runs one histogram per thread chunk; one chunk must give the same bits.  The
    fixture is small enough to run on one thread (serial_below): SERIAL_WORK = 0 makes it parallel."""
    from dataclasses import fields

    from motion_effects.tao import _numba
    from motion_effects.tao._numba import numba
    seg, m, camera, windows, fr = ball_fragments
    assert numba.get_num_threads() > 1 or numba.config.NUMBA_NUM_THREADS == 1
    assert len(seg) < _numba.SERIAL_WORK
    monkeypatch.setattr(_numba, "SERIAL_WORK", 0)
    par = make_fragments(seg, [m], camera, 0.1, windows=windows)
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = make_fragments(seg, [m], camera, 0.1, windows=windows)
        again = par.take(np.arange(len(par)))
        mark_visible(again)
    finally:
        numba.set_num_threads(before)
    np.testing.assert_array_equal(one.visible, par.visible)
    np.testing.assert_array_equal(again.visible, par.visible)
    for f in fields(Fragments):
        if isinstance(getattr(fr, f.name), np.ndarray):
            np.testing.assert_array_equal(_bits(getattr(one, f.name)), _bits(getattr(par, f.name)), err_msg=f.name)
            np.testing.assert_array_equal(_bits(getattr(fr, f.name)), _bits(getattr(par, f.name)), err_msg=f.name)


def test_serial_below_sets_one_thread_for_small_work_only_on_this_thread():
    import threading
    from motion_effects.tao._numba import SERIAL_WORK, numba, serial_below
    before = numba.get_num_threads()
    if before < 2:
        pytest.skip("numba runs with one thread here")
    seen = []
    with serial_below(SERIAL_WORK - 1):
        assert numba.get_num_threads() == 1
        th = threading.Thread(target=lambda: seen.append(numba.get_num_threads()))
        th.start()
        th.join()
        with serial_below(0):       # nested: stays one, and the outer restores
            assert numba.get_num_threads() == 1
        assert numba.get_num_threads() == 1
    assert numba.get_num_threads() == before
    assert seen == [before]                   # another thread keeps its count
    with serial_below(SERIAL_WORK):
        assert numba.get_num_threads() == before
    with serial_below(5, limit=5):
        assert numba.get_num_threads() == before
    with pytest.raises(RuntimeError):
        with serial_below(1):
            raise RuntimeError("restored on an error too")
    assert numba.get_num_threads() == before


def test_make_fragments_refuses_more_than_max_bytes():
    """The exact count is known before any allocation: over max_bytes is a FragmentBudgetError that
    says how many fragments and bytes; at exactly the need it renders."""
    from motion_effects.tao.fragments import FragmentBudgetError

    seg, m, cam = segments(SQUARE_SEGS), sliding_square(), ray_camera()
    n = len(make_fragments(seg, [m], cam, 0.01))
    need = n * (90 + 24 + 24 + 16 + 24)
    assert len(make_fragments(seg, [m], cam, 0.01, max_bytes=need)) == n
    with pytest.raises(FragmentBudgetError, match=f"would make {n} fragments") as err:
        make_fragments(seg, [m], cam, 0.01, max_bytes=need - 1)
    assert (err.value.n_fragments, err.value.nbytes) == (n, need)
    # only the attributes asked for count
    assert len(make_fragments(seg, [m], cam, 0.01, attributes=(), max_bytes=n * 90)) == n


def test_take_lazy_gives_take_field_by_field_copying_only_what_is_read():
    """Fragments.take_lazy (SHADE's subsets): every field equals take()'s, for a mask, an index
    array and a slice, taken again from its result; a field is copied only when read; a field
    assigned on the result is what a later take of it holds; a skipped field stays skipped."""
    from motion_effects.tao.soa import SkippedAttribute, take_rows
    rng = np.random.default_rng(3)
    n = 40
    fr = Fragments.empty(n)
    for f in ("sample", "face", "segment", "trace", "bin"):
        setattr(fr, f, rng.integers(0, 1000, n).astype(getattr(fr, f).dtype))
    for f in ("time", "duration", "depth"):
        setattr(fr, f, rng.random(n))
    fr.bary, fr.position = rng.random((n, 3)), rng.random((n, 3))
    fr.normal = SkippedAttribute("normal")
    mask = rng.random(n) < 0.5
    idx = np.flatnonzero(rng.random(n) < 0.6)[::-1].copy()
    for index in (mask, idx, slice(3, 31, 2)):
        lazy, eager = fr.take_lazy(index), fr.take(index)
        assert "time" not in vars(lazy) or isinstance(index, slice)
        assert len(lazy) == len(eager)
        again_index = np.arange(len(eager))[::3]
        lazy2, eager2 = lazy.take_lazy(again_index), eager.take(again_index)
        assert np.array_equal(lazy2.depth, eager2.depth)
        lazy.depth = lazy.depth * 2.0                   # assigned: seen by a take after it
        eager_depth = eager.depth * 2.0
        lazy3 = lazy.take_lazy(again_index)
        for f in ("sample", "obj", "face", "segment", "trace", "bin", "time", "duration", "bary",
                  "position", "uv", "velocity", "facing", "visible"):
            assert np.array_equal(getattr(lazy, f), getattr(eager, f)), f
            assert np.array_equal(getattr(lazy2, f), getattr(eager2, f)), f
            assert getattr(lazy, f).dtype == getattr(eager, f).dtype
        assert np.array_equal(lazy.depth, eager_depth)
        assert np.array_equal(lazy3.depth, eager_depth[again_index])
        assert isinstance(lazy.normal, SkippedAttribute) and isinstance(lazy2.normal, SkippedAttribute)
    read = fr.take_lazy(idx)
    _ = read.time
    assert set(vars(read)) == {"_lazy", "time"}         # only what was read was copied
    assert np.array_equal(take_rows(fr, idx).face, fr.face[idx])
    with pytest.raises(AttributeError):
        _ = read.not_a_field


def test_face_edge_signs_are_edges_of_signs():
    from motion_effects.tao.fragments import _face_edge_signs
    from motion_effects.tao.motion import edges_of
    rng = np.random.default_rng(5)
    faces = rng.integers(0, 40, (300, 3))
    faces[:5, 1] = faces[:5, 0]                  # degenerate corners too
    got = _face_edge_signs(faces)
    want = edges_of(faces)[2]
    assert got.dtype == want.dtype == np.int8 and np.array_equal(got, want)
    assert set(np.unique(got)) == {-1, 1}


def test_fragments_grouped_by_object_are_the_same_rows_in_object_order():
    """make_fragments(by_object=True): the fragments of the default call, stably partitioned by
    object (each object's rows in their order), so the renderer takes an object's fragments as a
    slice of views (effects.render._object_rows) instead of copying each field it reads."""
    from motion_effects.effects.render import _object_rows
    near = sliding_square(z=-5.0, name="Near")
    far = MotionData("Far", FACES, [0.0], (SQ * (3, 3, 1) + (0, 0, -1))[None])
    s_near = segments(SQUARE_SEGS, obj=0)
    s_far = segments([(0, 0, 0.0, 0.0, 10.0, 11.5)], obj=1)
    s_far.trace[:] = 8
    seg = Segments.concat([s_far, s_near])
    plain = make_fragments(seg, [near, far], ray_camera(), 0.25)
    grouped = make_fragments(seg, [near, far], ray_camera(), 0.25, by_object=True)
    # the default order interleaves the objects (by time on the sample), so the test means something
    assert np.any(np.diff(plain.obj) < 0)
    order = np.argsort(plain.obj, kind="stable")
    assert np.all(np.diff(grouped.obj) >= 0)
    for f in ("segment", "sample", "obj", "face", "trace", "facing", "bin", "time", "duration", "visible",
              "bary", "depth", "position", "normal", "uv", "velocity"):
        assert np.array_equal(getattr(grouped, f), getattr(plain, f)[order]), f
    for o in (0, 1):
        rows = _object_rows(grouped, o)
        assert np.shares_memory(rows.time, grouped.time)           # a view, nothing copied
        lazy = _object_rows(plain, o)                              # ungrouped: a lazy take
        assert not np.shares_memory(lazy.time, plain.time)
        for f in ("segment", "time", "duration", "visible", "depth", "bin"):
            assert np.array_equal(getattr(rows, f), getattr(plain, f)[plain.obj == o]), f
            assert np.array_equal(getattr(lazy, f), getattr(plain, f)[plain.obj == o]), f
