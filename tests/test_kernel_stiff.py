"""Stiff cases for the trace kernel (DESIGN.md §8): ties on shared edges and vertices, edge-on and
grazing rays, huge coordinates, 10^6 tiny intervals, degenerate faces, the camera plane, orthographic
rays, closed meshes, 180-degree rotations, and random scenes against the brute-force reference."""
import numpy as np
import pytest

from motion_effects.tao.camera import Camera, look_at
from motion_effects.tao.kernel import trace_object
from motion_effects.tao.motion import MotionData
from motion_effects.tao.soa import CROSS_WINDOW

from reference_tracer import trace_reference
from test_kernel import SQUARE, SQUARE_FACES, grid_camera, pixel_camera, square_motion, trace_intervals


def per_sample_coverage(seg, n, facing=None):
    m = np.ones(len(seg), bool) if facing is None else (seg.facing == facing)
    return np.bincount(seg.sample[m], weights=(seg.t1 - seg.t0)[m], minlength=n)


def assert_tiles(seg, sample, t_lo, t_hi):
    """The segments of `sample` tile [t_lo, t_hi] exactly: no overlap, no gap (bitwise abutment)."""
    k = np.nonzero(seg.sample == sample)[0]
    k = k[np.argsort(seg.t0[k], kind="stable")]
    assert seg.t0[k[0]] == t_lo and seg.t1[k[-1]] == t_hi, (sample, seg.t0[k], seg.t1[k])
    assert np.array_equal(seg.t1[k[:-1]], seg.t0[k[1:]]), (sample, seg.t0[k], seg.t1[k], seg.face[k])


def fan_grid(n_cells, spacing, z=-5.0, offset=(0.0, 0.0)):
    """A triangulated (n_cells x n_cells) grid of quads with alternating diagonals, vertices on a
    lattice of the given spacing centred on the axis."""
    k = np.arange(n_cells + 1) - n_cells / 2
    xs, ys = np.meshgrid(k * spacing + offset[0], k * spacing + offset[1], indexing="xy")
    verts = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)], axis=1)
    faces = []
    w = n_cells + 1
    for r in range(n_cells):
        for c in range(n_cells):
            a, b, cc, d = r * w + c, r * w + c + 1, (r + 1) * w + c + 1, (r + 1) * w + c
            if (r + c) % 2:
                faces += [[a, b, cc], [a, cc, d]]
            else:
                faces += [[a, b, d], [b, cc, d]]
    return verts, np.array(faces)


# ------------------------------------------------------------------------------------------------
# ties
# ------------------------------------------------------------------------------------------------
def test_ray_on_shared_diagonal_claimed_once_static():
    m = square_motion([(0, 0, 0)], [0.0], base=SQUARE * 5.0)  # diagonal under every (i, i) pixel
    cam = grid_camera(8)
    seg = trace_object(m, cam, windows=[(0.0, 1.0)])
    cov = per_sample_coverage(seg, cam.n_pixel_samples)
    assert np.array_equal(cov, np.ones(64))
    assert len(seg) == 64
    diag = np.array([(r * 8 + r) for r in range(8)])
    assert np.all(np.isin(diag, seg.sample))


@pytest.mark.parametrize("moving", [False, True])
def test_lattice_of_rays_on_vertices_and_edges_claimed_once(moving):
    # every ray lies on a mesh vertex, the midpoint of a mesh edge, or a quad centre (on a diagonal);
    # moving: the mesh slides exactly one lattice cell in x, so rays cross edges at exact roots
    cam = grid_camera(16, half=1.0)  # directions -1 + (i + 0.5) / 8
    spacing = 5.0 * 0.25            # lattice cells of two pixels at depth 5
    verts, faces = fan_grid(14, spacing, offset=(-5 * 0.0625, -5 * 0.0625))
    if moving:
        pos = np.stack([verts, verts + [spacing, 0.0, 0.0], verts + [spacing, spacing, 0.0]])
        times = [0.0, 1.0, 2.0]
    else:
        pos = verts[None]
        times = [0.0]
    m = MotionData("lattice", faces, times, pos)
    win = [(0.0, 2.0)]
    seg = trace_object(m, cam, windows=win)
    assert np.all(np.isfinite(seg.bary0)) and np.all(np.isfinite(seg.depth1))
    for p in range(cam.n_pixel_samples):
        assert_tiles(seg, p, 0.0, 2.0)
    assert np.all(seg.facing == 1)
    if moving:
        # one connected trace per ray across all the edges it crosses
        for p in range(cam.n_pixel_samples):
            assert len(set(seg.trace[seg.sample == p])) == 1


def test_sliding_along_the_shared_diagonal_claimed_once():
    # the diagonal edge stays under the rays (u, u) while the square slides along it: E == 0 for the
    # whole interval, decided by the tie rule for all of it
    m = square_motion([(0, 0, 0), (1.25, 1.25, 0)], [0.0, 1.0], base=SQUARE * 5.0)
    cam = grid_camera(8, half=0.5)
    seg = trace_object(m, cam)
    for r in range(8):
        assert_tiles(seg, r * 8 + r, 0.0, 1.0)
        assert len(seg.face[seg.sample == r * 8 + r]) == 1


# ------------------------------------------------------------------------------------------------
# edge-on, grazing
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("moving", [False, True])
def test_square_seen_edge_on_no_hit_no_nan(moving):
    base = np.array([[-1.0, 0.0, 1.0], [1.0, 0.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 0.0, -1.0]])
    offs = [(0, 0, 0), (0.5, 0, -2)] if moving else [(0, 0, 0)]
    m = square_motion(offs, [0.0, 1.0][:len(offs)], base=base)
    for u in (0.0, 0.125, -0.1, 0.15):
        cam = pixel_camera([(u, 0.0)])
        assert cam.sample_directions()[0, 1] == 0.0
        seg = trace_object(m, cam, windows=[(0.0, 1.0)])
        assert len(seg) == 0


def test_grazing_corner_touches_ray_for_an_instant():
    # corner (1, 1) moves along (1, -1) * 2 through (2, 0): the ray through (2, 0, -5) is inside only
    # at t = 0.5 (x >= 2 needs t >= 0.5, y <= 0 ... needs t <= 0.5): zero covered time, no NaN
    m = square_motion([(0, 0, 0), (2, -2, 0)], [0.0, 1.0])
    cam = pixel_camera([(0.4, 0.0)])
    seg = trace_object(m, cam)
    assert np.all(np.isfinite(seg.t0)) and np.all(np.isfinite(seg.bary0))
    assert float(np.sum(seg.t1 - seg.t0)) == 0.0
    # a ray just inside the path: covered for a short, exactly known time (x >= 1.999..., y)
    cam = pixel_camera([(0.375, -0.0625)])  # (1.875, -0.3125): t >= 0.4375 and t <= 0.65625
    seg = trace_object(m, cam)
    (t0, t1, total), = trace_intervals(seg)
    assert abs(t0 - 0.4375) < 1e-15 and abs(t1 - 0.65625) < 1e-15


# ------------------------------------------------------------------------------------------------
# big coordinates, many intervals
# ------------------------------------------------------------------------------------------------
def test_translated_by_2_pow_27_same_answers():
    big = np.array([2.0 ** 27, -(2.0 ** 27), 2.0 ** 27])
    for offs, ray, expect in [([(0, 0, 0), (4, 0, 0)], (0.3, 0.06), (0.125, 0.625)),
                              ([(0, 0, 0), (0, 0, 2)], (0.25, 0.0), (0.5, 1.0))]:
        pos = np.stack([SQUARE + [0.0, 0.0, -5.0] + np.asarray(o, float) + big for o in offs])
        m = MotionData("far", SQUARE_FACES, [0.0, 1.0], pos)
        cam = pixel_camera([ray], origin=big)
        seg = trace_object(m, cam)
        (t0, t1, total), = trace_intervals(seg)
        assert abs(t0 - expect[0]) < 1e-7 and abs(t1 - expect[1]) < 1e-7
        assert abs(total - (expect[1] - expect[0])) < 1e-7


def test_million_tiny_intervals_abut_exactly():
    n = 1_000_000
    times = np.arange(n + 1) / n
    pos = SQUARE[None] + np.array([0.0, 0.0, -5.0]) + (4.0 * times)[:, None, None] * np.array([1.0, 0.0, 0.0])
    m = MotionData("fine", SQUARE_FACES, times, pos)
    cam = pixel_camera([(0.3, 0.06)])
    runs = {}
    for merge in (False, True):
        stats = {}
        seg = trace_object(m, cam, stats=stats, merge=merge)
        k = np.argsort(seg.t0, kind="stable")
        assert np.array_equal(seg.t1[k[:-1]], seg.t0[k[1:]])
        assert abs(float(np.sum(seg.t1 - seg.t0)) - 0.5) < 1e-12
        assert abs(seg.t0[k[0]] - 0.125) < 1e-12 and abs(seg.t1[k[-1]] - 0.625) < 1e-12
        assert len(np.unique(seg.trace)) == 1
        assert stats["segments"] == len(seg)
        runs[merge] = seg
    one, merged = runs[False], runs[True]
    # one segment per interval without merging; merged, each segment stands for a run of them
    assert len(one) >= 500_000 and np.array_equal(one.interval, one.interval1)
    assert len(merged) < len(one) // 100
    assert int(np.sum(merged.interval1 - merged.interval + 1)) == len(one)
    # merging only drops interior sample-time ends: every merged end is an end of the unmerged trace
    assert np.isin(merged.t0, one.t0).all() and np.isin(merged.t1, one.t1).all()
    assert merged.tau1[merged.interval1 > merged.interval].max() <= 1.0


# ------------------------------------------------------------------------------------------------
# degenerate faces, camera plane, orthographic
# ------------------------------------------------------------------------------------------------
def test_degenerate_faces_no_crash_no_nan():
    verts = np.array([[-1.0, -1.0, -5.0], [1.0, -1.0, -5.0], [1.0, 1.0, -5.0], [0.0, 0.0, -5.0],
                      [3.0, 3.0, -5.0]])
    faces = np.array([[0, 1, 2], [0, 0, 1], [0, 3, 2], [1, 1, 1], [0, 2, 4]])  # [0,3,2], [0,2,4]: collinear
    # the good face's vertex 2 collapses onto vertex 0 at t = 1 (zero area at the end)
    v1 = verts.copy()
    v1[2] = v1[0]
    m = MotionData("degenerate", faces, [0.0, 1.0], np.stack([verts, v1]))
    cam = grid_camera(9, half=0.4)
    seg = trace_object(m, cam)
    for f in ("tau0", "tau1", "t0", "t1", "depth0", "depth1", "bary0", "bary1"):
        assert np.all(np.isfinite(getattr(seg, f))), f
    assert set(seg.face.tolist()) <= {0}
    assert np.all(seg.t1 >= seg.t0)


def test_triangle_crossing_the_camera_plane():
    # a wall x = 1 reaching behind the camera; without the near test, rays with u < 0 would "hit" the
    # part behind the eye
    tri = np.array([[1.0, -100.0, -100.0], [1.0, 100.0, -100.0], [1.0, 0.0, 100.0]])
    m = MotionData("wall", [[0, 1, 2]], [0.0], tri[None])
    cam = Camera(np.eye(4), 16, 4, (-2.0, -0.5, 2.0, 0.5), clip_start=1.0)
    seg = trace_object(m, cam, windows=[(0.0, 1.0)])
    u = cam.sample_directions()[:, 0]
    hit = np.zeros(cam.n_pixel_samples, bool)
    hit[seg.sample] = True
    assert np.array_equal(hit, (u > 0) & (1.0 / np.maximum(u, 1e-300) > 1.0))
    assert np.allclose(seg.depth0, 1.0 / u[seg.sample], rtol=1e-13)
    # moving wall x = 1 -> 3: the ray u = 1.5 is at depth (1 + 2t) / 1.5 > 1 from t = 0.25 on
    m = MotionData("wall", [[0, 1, 2]], [0.0, 1.0], np.stack([tri, tri + [2.0, 0.0, 0.0]]))
    cam = pixel_camera([(1.5, 0.0)], clip_start=1.0)
    seg = trace_object(m, cam)
    (t0, t1, total), = trace_intervals(seg)
    assert abs(t0 - 0.25) < 1e-14 and t1 == 1.0
    first = np.argmin(seg.t0)
    assert seg.kind0[first] == CROSS_WINDOW
    assert abs(seg.depth0[first] - 1.0) < 1e-13


def test_orthographic_camera():
    m = square_motion([(0, 0, 0), (4, 0, 0)], [0.0, 1.0])
    cam = pixel_camera([(1.5, 0.3)], projection="ORTHO")
    seg = trace_object(m, cam)
    (t0, t1, total), = trace_intervals(seg)
    assert abs(t0 - 0.125) < 1e-15 and abs(t1 - 0.625) < 1e-15
    assert np.allclose(seg.depth0, 5.0, atol=1e-14)
    # a tilted square: depth follows the real camera-space z (5 + x / 2 at x = 0.5 -> 5.25)
    tilt = SQUARE.copy()
    tilt[:, 2] = -0.5 * tilt[:, 0]
    m = square_motion([(0, 0, 0)], [0.0], base=tilt)
    cam = pixel_camera([(0.5, 0.25)], projection="ORTHO")
    seg = trace_object(m, cam, windows=[(0.0, 1.0)])
    assert len(seg) == 1 and abs(seg.depth0[0] - 5.25) < 1e-14


# ------------------------------------------------------------------------------------------------
# closed meshes, rotations
# ------------------------------------------------------------------------------------------------
def _cube():
    v = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)])
    q = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    f = []
    for a, b, c, d in q:
        f += [[a, b, c], [a, c, d]]
    return v, np.array(f)


def _rot(axis, ang):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(ang) * k + (1 - np.cos(ang)) * k @ k


def test_closed_cube_front_and_back_coverage_equal():
    v, f = _cube()
    # outward orientation check: the first face's normal points away from the centre
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    assert np.all(np.einsum("ij,ij->i", n, v[f].mean(axis=1)) > 0)
    times = np.linspace(0.0, 4.0, 5)
    pos = np.stack([v @ _rot((1, 2, 0.5), 0.7 * t).T + [0.4 * t, -0.2 * t, -8.0 + 0.5 * t] for t in times])
    m = MotionData("cube", f, times, pos)
    cam = Camera(np.eye(4), 100, 100, (-0.3, -0.3, 0.3, 0.3), samples=10, seed=3)
    seg = trace_object(m, cam)
    nps = cam.n_pixel_samples
    assert nps == 100_000
    front = per_sample_coverage(seg, nps, 1)
    back = per_sample_coverage(seg, nps, -1)
    assert front.max() > 0
    assert np.max(np.abs(front - back)) < 1e-12
    assert np.count_nonzero(front) > 10_000


def test_rotation_180_in_plane_in_one_interval():
    # vertices pass through the centre at t = 1/2 (the square collapses to a point): a ray at
    # (px, py) with m = max |p| is inside for |1 - 2t| >= m
    offs_rot = -SQUARE  # 180 degrees about the square's centre, linearly interpolated
    pos = np.stack([SQUARE + [0, 0, -5.0], offs_rot + [0, 0, -5.0]])
    m = MotionData("spin", SQUARE_FACES, [0.0, 1.0], pos)
    cam = pixel_camera([(0.1, 0.05)])  # p = (0.5, 0.25), m = 0.5
    seg = trace_object(m, cam)
    iv = trace_intervals(seg)
    assert len(iv) == 2
    assert abs(iv[0][0]) == 0.0 and abs(iv[0][1] - 0.25) < 1e-15
    assert abs(iv[1][0] - 0.75) < 1e-15 and iv[1][1] == 1.0
    assert np.all(seg.facing == 1)
    cam = pixel_camera([(0.0, 0.0)])  # through the centre: a double root at 1/2, covered throughout
    seg = trace_object(m, cam)
    assert abs(float(np.sum(seg.t1 - seg.t0)) - 1.0) < 1e-15
    assert np.all(np.isfinite(seg.bary0)) and np.all(np.isfinite(seg.bary1))


def test_rotation_180_about_vertical_axis_flips_facing():
    # x -> -x linearly: edge-on at t = 1/2, front before, back after; a ray at px is inside for
    # |1 - 2t| >= |px|
    flip = SQUARE * [-1.0, 1.0, 1.0]
    pos = np.stack([SQUARE + [0, 0, -5.0], flip + [0, 0, -5.0]])
    m = MotionData("flip", SQUARE_FACES, [0.0, 1.0], pos)
    cam = pixel_camera([(0.1, 0.125)])  # px = 0.5
    seg = trace_object(m, cam)
    fr = seg.facing == 1
    assert abs(seg.t0[fr].min()) == 0.0 and abs(seg.t1[fr].max() - 0.25) < 1e-15
    assert abs(seg.t0[~fr].min() - 0.75) < 1e-15 and seg.t1[~fr].max() == 1.0
    cam = pixel_camera([(0.0, 0.125)])  # px = 0: front until 1/2, back after
    seg = trace_object(m, cam)
    fr = seg.facing == 1
    assert abs(float(np.sum((seg.t1 - seg.t0)[fr])) - 0.5) < 1e-15
    assert abs(float(np.sum((seg.t1 - seg.t0)[~fr])) - 0.5) < 1e-15


# ------------------------------------------------------------------------------------------------
# random scenes against the reference
# ------------------------------------------------------------------------------------------------
def _compare_with_reference(m, cam, tol=1e-9):
    seg = trace_object(m, cam)
    ref = trace_reference(m, cam)
    got = {}
    for k in range(len(seg)):
        got.setdefault((int(seg.sample[k]), int(seg.face[k])), []).append(
            (seg.t0[k], seg.t1[k], int(seg.facing[k])))
    keys = set(got) | set(ref)
    n_checked = 0
    for key in keys:
        for fa in (1, -1):
            a = sum(t1 - t0 for t0, t1, x in got.get(key, []) if x == fa)
            b = sum(t1 - t0 for t0, t1, x in ref.get(key, []) if x == fa)
            assert abs(a - b) < tol, (key, fa, got.get(key), ref.get(key))
            n_checked += 1
        # every end found by the kernel is a state change found by the reference
        ends_ref = sorted({x for t0, t1, _ in ref.get(key, []) for x in (t0, t1)})
        for t0, t1, _ in got.get(key, []):
            for x in (t0, t1):
                assert min(abs(x - y) for y in ends_ref) < tol, (key, x, ends_ref)
    return n_checked


@pytest.mark.parametrize("seed,projection", [(1, "PERSP"), (2, "PERSP"), (3, "ORTHO")])
def test_random_scenes_match_reference(seed, projection):
    rng = np.random.default_rng(seed)
    n_tri, n_t = 4, 3
    base = rng.uniform(-1.5, 1.5, (n_tri, 3, 3)) + [0.0, 0.0, -6.0]
    pos = [base]
    for _ in range(n_t - 1):
        move = rng.uniform(-0.8, 0.8, (n_tri, 1, 3)) + rng.uniform(-0.4, 0.4, (n_tri, 3, 3))
        pos.append(pos[-1] + move)
    pos = np.stack(pos).reshape(n_t, n_tri * 3, 3)
    faces = np.arange(n_tri * 3).reshape(n_tri, 3)
    m = MotionData("random", faces, np.array([0.0, 1.0, 2.5]), pos)
    frame = (-0.35, -0.3, 0.35, 0.3) if projection == "PERSP" else (-2.0, -1.8, 2.0, 1.8)
    cam = Camera(look_at((0.1, -0.2, 0.3), (0.0, 0.0, -6.0), up=(0, 1, 0)), 9, 8, frame,
                 projection=projection, samples=2, seed=seed)
    assert _compare_with_reference(m, cam) > 100


def test_windows_validation_names_object():
    m = square_motion([(0, 0, 0), (4, 0, 0)], [0.0, 1.0], name="Cube.001")
    cam = pixel_camera([(0.3, 0.06)])
    with pytest.raises(ValueError, match="Cube.001"):
        trace_object(m, cam, windows=[(2.0, 1.0)])
    with pytest.raises(ValueError, match="Cube.001"):
        trace_object(m, cam, windows=[(0.0, float("nan"))])


# ---- the root of one edge quadratic in its bracket (DESIGN.md §3: q = -(b + sign(b) sqrt(D)) / 2,
# r1 = q / a, r2 = c / q; each bracket holds one of them, chosen from the signs of a and b)
def _exact_roots(a, b, c):
    """Real roots of a t^2 + b t + c (a != 0) from the exact float inputs, to 60 digits."""
    from decimal import Decimal, getcontext
    getcontext().prec = 60
    A, B, C = Decimal(a), Decimal(b), Decimal(c)
    disc = B * B - 4 * A * C
    if disc < 0:
        return None
    sq = disc.sqrt()
    r = sorted(((-B - sq) / (2 * A), (-B + sq) / (2 * A)))
    return float(r[0]), float(r[1])


@pytest.mark.parametrize("a, b, c, lo, hi, which, root", [
    (1.0, -0.75, 0.125, 0.0, 0.375, -1, 0.25),    # (t - 1/4)(t - 1/2): vertex 3/8 inside, left bracket
    (1.0, -0.75, 0.125, 0.375, 1.0, 1, 0.5),      # ... right bracket
    (-1.0, 0.75, -0.125, 0.0, 0.375, -1, 0.25),   # the same, negated
    (-1.0, 0.75, -0.125, 0.375, 1.0, 1, 0.5),
    (1.0, -3.5, 1.5, 0.0, 1.0, 0, 0.5),           # (t - 1/2)(t - 3): vertex 7/4 right of [0, 1]
    (1.0, 1.5, -1.0, 0.0, 1.0, 0, 0.5),           # (t + 2)(t - 1/2): vertex -3/4 left of it
    (-1.0, -1.5, 1.0, 0.0, 1.0, 0, 0.5),
    (4.0, 0.0, -1.0, 0.0, 1.0, 0, 0.5),           # b = 0: roots -1/2 and 1/2
    (-4.0, 0.0, 1.0, 0.0, 1.0, 0, 0.5),
    (0.0, 2.0, -1.0, 0.0, 1.0, 0, 0.5),           # a = 0: linear
    (0.0, 0.0, -1.0, 0.0, 1.0, 0, 0.5),           # constant (a sign change only by rounding): midpoint
])
def test_root_in_its_bracket_exact(a, b, c, lo, hi, which, root):
    from motion_effects.tao.kernel.roots import _root
    assert _root(a, b, c, lo, hi, np.int64(which)) == root


def test_root_random_quadratics_within_ulps_of_exact():
    """Random quadratics (magnitudes over 12 decades, near-double roots included), bracketed as
    _edge_signs brackets them: every root is in its bracket and within 4 ulps of the exact root
    (clamped to the bracket), for the vertex inside (0, 1) (both brackets) and outside (monotone)."""
    from motion_effects.tao.kernel.roots import _root
    rng = np.random.default_rng(7)
    checked = {-1: 0, 0: 0, 1: 0}
    for i in range(6000):
        scale = 10.0 ** rng.uniform(-6, 6)
        r0, r1 = rng.uniform(-1.5, 2.5, 2)
        if i % 4 == 0:
            r1 = r0 + 10.0 ** rng.uniform(-12, -4)     # nearly a double root
        a = scale * rng.choice([-1.0, 1.0])
        b, c = -a * (r0 + r1), a * r0 * r1
        ex = _exact_roots(a, b, c)
        if ex is None:
            continue
        e0, e1 = c, (a + b) + c
        interior = b != 0.0 and (a > 0.0) != (b > 0.0) and abs(b) < 2.0 * abs(a)
        cases = []
        if interior:
            tv = -b / (2.0 * a)
            ev = (a * tv + b) * tv + c
            if np.sign(e0) * np.sign(ev) < 0:
                cases.append((0.0, tv, -1, ex[0]))
            if np.sign(ev) * np.sign(e1) < 0:
                cases.append((tv, 1.0, 1, ex[1]))
        elif np.sign(e0) * np.sign(e1) < 0:
            inside = [x for x in ex if 0.0 <= x <= 1.0]
            cases.append((0.0, 1.0, 0, inside[0] if len(inside) == 1 else min(ex, key=lambda x: abs(x - 0.5))))
        for lo, hi, which, want in cases:
            got = _root(a, b, c, lo, hi, np.int64(which))
            want = min(max(want, lo), hi)
            assert lo <= got <= hi, (a, b, c, lo, hi, which, got)
            assert abs(got - want) <= 4 * np.spacing(max(abs(want), 1e-300)), (a, b, c, which, got, want)
            checked[which] += 1
    assert min(checked.values()) > 300, checked


def _edge_signs_reference(a, b, c, e1, tie):
    """What _edge_signs returned before its one-test shortcut for the usual constant case, in plain
    Python (roots from the compiled _root): with the vertex inside (0, 1) a cut at each bracket whose
    end signs differ strictly, and at the vertex where the sign on its two sides differs; else one
    bracket."""
    from motion_effects.tao.kernel.roots import _root

    def sgn(x):
        return 1 if x > 0.0 else (-1 if x < 0.0 else 0)
    sc, s1 = sgn(c), sgn(e1)
    if not (a != 0.0 and b != 0.0 and (a > 0.0) != (b > 0.0) and abs(b) < 2.0 * abs(a)):
        if sc * s1 < 0:
            return 1, _root(a, b, c, 0.0, 1.0, np.int64(0)), 0.0, sc, s1, 0
        return 0, 0.0, 0.0, (sc if sc != 0 else (s1 if s1 != 0 else tie)), 0, 0
    tv = -b / (2.0 * a)
    sv = sgn((a * tv + b) * tv + c)
    cuts, signs = [], []
    if sc * sv < 0:
        cuts.append(_root(a, b, c, 0.0, tv, np.int64(-1)))
        signs += [sc, sv]
    else:
        signs.append(sc if sc != 0 else (sv if sv != 0 else tie))
    right = sv if sv != 0 else (s1 if s1 != 0 else tie)
    if right != signs[-1]:
        cuts.append(tv)
        signs.append(right)
    if sv * s1 < 0:
        cuts.append(_root(a, b, c, tv, 1.0, np.int64(1)))
        signs.append(s1)
    n = len(cuts)
    cuts += [0.0] * (2 - n)
    signs += [0] * (3 - len(signs))
    return n, cuts[0], cuts[1], signs[0], signs[1], signs[2]


def test_edge_signs_shortcut_is_the_general_answer():
    """_edge_signs answers c e1 > 0 with the vertex outside (0, 1) in one test: on random and
    boundary coefficients (zeros, |b| = 2|a| exactly, products that underflow or overflow, e1 not
    a + b + c) its answer is the general logic's, bit for bit, and the shortcut is taken often."""
    from motion_effects.tao.kernel.roots import _edge_signs
    from numba import njit

    call = njit(lambda a, b, c, e1, tie: _edge_signs(a, b, c, e1, tie))
    rng = np.random.default_rng(11)
    vals = [0.0, -0.0, 1.0, -1.0, 0.5, -2.0, 2.0, 1e-300, -1e-300, 5e-324, 1e300, -1e300, 3.0, -0.25]
    cases = [(a, b, c, e1) for a in vals[:9] for b in vals[:9] for c in vals[2:6] for e1 in vals[2:6]]
    cases += [(a, 2.0 * a, c, e1) for a in (1.0, -3.0, 1e-200) for c in (1.0, -1.0) for e1 in (1.0, -1.0)]
    cases += [(a, -2.0 * a, c, e1) for a in (1.0, -3.0, 1e-200) for c in (1.0, -1.0) for e1 in (1.0, -1.0)]
    for _ in range(20000):
        a, b, c = rng.normal(size=3) * 10.0 ** rng.uniform(-8, 8, 3)
        e1 = (a + b) + c if rng.random() < 0.8 else rng.normal()
        cases.append((a, b, c, e1))
    constant = 0
    for a, b, c, e1 in cases:
        for tie in (-1, 1):
            got = tuple(call(a, b, c, e1, tie))
            want = _edge_signs_reference(a, b, c, e1, tie)
            assert got == want, (a, b, c, e1, tie, got, want)
            constant += got[0] == 0 and c * e1 > 0.0
    assert constant > 10000, constant
