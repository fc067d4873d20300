"""Shadows (effects/shadows.py, DESIGN.md §5): exact answers for hard shadows, the occluder posed at
the fragment's time, no self-shadowing acne, soft-shadow sampling, and shadows off."""
import math

import numpy as np
import pytest

from motion_effects.effects import builtin  # noqa: F401  (registers the built-in effects)
from motion_effects.effects import shadows
from motion_effects.effects.render import render
from motion_effects.effects.scene import (EffectInstance, Light, Material, ObjectSnapshot, RenderSettings,
                                          SceneSnapshot)
from motion_effects.effects.shadows import (ShadowScene, concentric_disk, cone_directions, pilot_strata, share_strata,
                                           strata_order, strata_points, stratified_points)
from motion_effects.tao.camera import Camera
from motion_effects.tao.motion import MotionData
from motion_effects.tao.soa import Fragments

GREY = Material(shader="DIFFUSE", base_color=(0.5, 0.5, 0.5))
N = 16                                       # pixels across the 2 x 2 view


def _grid(name, x0, x1, y0, y1, z, n=8, times=(0.0,), dx=None):
    """A flat n x n grid of quads (two triangles each) at height z; dx (per time) shifts it in x."""
    xs, ys = np.linspace(x0, x1, n + 1), np.linspace(y0, y1, n + 1)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    p = np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], axis=1)
    faces = []
    for i in range(n):
        for j in range(n):
            a, b, c, d = i * (n + 1) + j, (i + 1) * (n + 1) + j, (i + 1) * (n + 1) + j + 1, i * (n + 1) + j + 1
            faces += [(a, b, c), (a, c, d)]
    pos = np.repeat(p[None], len(times), axis=0)
    if dx is not None:
        pos[:, :, 0] += np.asarray(dx, dtype=np.float64)[:, None]
    return MotionData(name, np.array(faces, np.int32), np.array(times, np.float64), pos,
                      normals=np.tile(np.array([0.0, 0.0, 1.0]), (len(times), p.shape[0], 1)))


def _camera(samples=1):
    """Orthographic, looking straight down at the plane z = 0 from z = 0.5 (an occluder at z = 1 is
    behind it, so it is never seen, only its shadow)."""
    m = np.eye(4)
    m[2, 3] = 0.5
    return Camera(m, N, N, (-1.0, -1.0, 1.0, 1.0), projection="ORTHO", clip_start=0.1, samples=samples)


def _sun(tilt=0.0, angle=0.0, energy=3.0):
    """A sun whose light travels down and toward +x by `tilt` (radians)."""
    return Light("SUN", direction=(math.sin(tilt), 0.0, -math.cos(tilt)), energy=energy, angle=angle)


def _scene(objects, lights, frame=0.0, **settings):
    return SceneSnapshot(camera=_camera(), objects=objects, lights=lights,
                         settings=RenderSettings(frame=frame, world_color=(0.0, 0.0, 0.0), **settings))


def _luma(img):
    return img[:, :, 0]


def test_half_covered_plane_is_shadowed_exactly_where_the_occluder_projects():
    """A plane [-1, 1]^2 under a square occluder at height 1 covering x < 0; the sun tilted so that
    tan(tilt) = 1/4: the shadow's edge lies at x = 1/4 exactly, so the shadowed fraction of the
    plane is (1 + 1/4) / 2 = 10 of 16 pixel columns (box filter, pixel centres)."""
    plane = ObjectSnapshot("plane", _grid("plane", -1, 1, -1, 1, 0.0), material=GREY)
    occ = ObjectSnapshot("occluder", _grid("occluder", -4, 0, -4, 4, 1.0, n=2), material=GREY)
    tilt = math.atan(0.25)
    on = render(_scene([plane, occ], [_sun(tilt)]), dtype=np.float64)["Combined"]
    off = render(_scene([plane, occ], [_sun(tilt)], shadows=False), dtype=np.float64)["Combined"]
    x = -1.0 + (np.arange(N) + 0.5) * (2.0 / N)             # pixel centres (columns)
    shadowed = x < 0.25
    assert shadowed.sum() == 10
    # the unshadowed light: Lambert albedo / pi x sun strength x cos(tilt), exactly as without shadows
    expect = 0.5 / math.pi * 3.0 * math.cos(tilt)
    np.testing.assert_allclose(_luma(off), expect, rtol=1e-12)
    assert np.all(_luma(on)[:, shadowed] == 0.0)
    assert np.array_equal(_luma(on)[:, ~shadowed], _luma(off)[:, ~shadowed])
    assert np.isclose(np.mean(_luma(on) == 0.0), 10 / 16)


def test_shadows_off_is_the_unshadowed_image_bit_for_bit_and_casts_no_rays(monkeypatch):
    plane = ObjectSnapshot("plane", _grid("plane", -1, 1, -1, 1, 0.0), material=GREY)
    occ = ObjectSnapshot("occluder", _grid("occluder", -4, 0, -4, 4, 1.0, n=2), material=GREY)
    stats_off = {}
    off = render(_scene([plane, occ], [_sun()], shadows=False), dtype=np.float64, stats=stats_off)
    assert "n_shadow_rays" not in stats_off
    # the same plane alone (nothing to shadow it): shadows on changes no bit (visibility exactly 1,
    # no acne), with every ray cast, and with none (its faces free: nothing can block them)
    lights = [_sun(0.3), Light("POINT", position=(0.3, 0.2, 2.0), energy=50.0, radius=0.2),
              Light("POINT", position=(-0.4, 0.1, 1.5), energy=30.0, radius=0.3, soft_falloff=True)]
    alone_off = render(_scene([plane], lights, shadows=False), dtype=np.float64)
    for free in (False, True):
        monkeypatch.setattr(shadows, "FREE_FACES", free)
        stats_on = {}
        alone = render(_scene([plane], lights), dtype=np.float64, stats=stats_on)
        assert (stats_on["n_shadow_rays"] > 0) == (not free)
        for name in off:
            assert np.array_equal(alone[name], alone_off[name]), (name, free)
    np.testing.assert_allclose(_luma(off["Combined"]), 0.5 / math.pi * 3.0, rtol=1e-12)


def test_a_moving_occluder_shadows_each_fragment_where_it_was_at_the_fragments_time():
    """The occluder's edge is at x = -0.5, 0.1 and 0.5 at its samples 6, 8 and 10.  The plane shown
    at frame 6 (Instant, offset -4) is shadowed up to x = -0.5, at frame 8 up to 0.1, at frame 10
    up to 0.5; at frame 7.6 by the occluder at its nearest sample (8): shadows are cast by the
    scene posed at the TAO's sample times."""
    occ_motion = _grid("occluder", -4, 0, -4, 4, 1.0, n=2, times=(6.0, 8.0, 10.0), dx=(-0.5, 0.1, 0.5))
    x = -1.0 + (np.arange(N) + 0.5) * (2.0 / N)
    for offset, edge in ((-4.0, -0.5), (0.0, 0.5), (-2.0, 0.1), (-2.4, 0.1)):
        plane = ObjectSnapshot("plane", _grid("plane", -1, 1, -1, 1, 0.0, times=(5.0, 11.0)), material=GREY,
                               effects=[EffectInstance("INSTANT", window_past=5.0, window_future=1.0,
                                                       params={"time_offset": offset})])
        occ = ObjectSnapshot("occluder", occ_motion, material=GREY,
                             effects=[EffectInstance("MOTION_BLUR", window_past=4.0)])
        img = render(_scene([plane, occ], [_sun()], frame=10.0), dtype=np.float64)["Combined"]
        dark = _luma(img) == 0.0
        assert np.array_equal(dark, np.broadcast_to(x < edge, dark.shape)), (offset, edge)


def _frags(motion, points_xy, time=0.0):
    """Fragments on the flat grid `motion` (z = const) at the given (x, y), found by face search."""
    p = motion.positions[0]
    f = motion.faces
    rows = []
    for q in points_xy:
        for k, tri in enumerate(f):
            a, b, c = p[tri, :2]
            m = np.array([b - a, c - a]).T
            l1, l2 = np.linalg.solve(m, np.asarray(q) - a)
            if l1 >= -1e-12 and l2 >= -1e-12 and l1 + l2 <= 1 + 1e-12:
                rows.append((k, (1 - l1 - l2, l1, l2)))
                break
    n = len(rows)
    fr = Fragments.empty(n)
    fr.face[:] = [r[0] for r in rows]
    fr.bary[:] = [r[1] for r in rows]
    fr.time[:] = time
    fr.sample[:] = np.arange(n)
    return fr


def test_soft_shadow_of_an_area_light_is_the_visible_fraction_of_the_light():
    """A 1 x 1 square area light at height 2 facing down over a plane; an occluder at height 1
    covering x < 0.  Directly below the occluder's edge (x = 0) the light is seen half, the weights
    symmetric about the edge: visibility 1/2 exactly for an even grid of samples.  Far outside the
    penumbra (|x| > 0.25 + margin) it is 0 or 1."""
    plane = _grid("plane", -1, 1, -1, 1, 0.0)
    occ = _grid("occluder", -4, 0, -4, 4, 1.0, n=2)
    sc = ShadowScene([(0, plane), (1, occ)], origin=(0.0, 0.0, 0.5), frame=0.0, samples=16)
    light = Light("AREA", position=(0.0, 0.0, 2.0), direction=(0.0, 0.0, -1.0), size=1.0, size_y=1.0)
    fr = _frags(plane, [(0.0, 0.1), (-0.5, 0.0), (0.5, 0.0), (0.1, 0.0), (-0.1, 0.0)])
    fr.obj[:] = 0
    v = sc.visibility(fr, 0, light)
    # the light's shadow boundary: the rays from x through the occluder edge at height 1 reach the
    # light at 2x - ... -> umbra for x < -0.25, fully lit for x > 0.25
    assert v[1] == 0.0 and v[2] == 1.0
    assert 0.0 < v[4] < v[0] < v[3] < 1.0
    # at x = 0 every sample at light-x = u sees past the edge exactly when u > 0: half the strata
    # (the per-fragment shift keeps one sample per stratum), equal weights on both sides up to the
    # shift, so the fraction is within one stratum's share of 1/2
    assert abs(v[0] - 0.5) <= 0.25 / 2 + 1e-12


def test_sampling_patterns_are_stratified_and_deterministic():
    keys = np.arange(50, dtype=np.uint64)
    u = stratified_points(50, 16, keys)
    assert u.shape == (50, 16, 2)
    cells = np.floor(u * 4).astype(int)
    for k in range(50):           # one point per cell of the 4 x 4 grid
        assert len({(a, b) for a, b in cells[k]}) == 16
    assert np.array_equal(u, stratified_points(50, 16, keys))
    d = concentric_disk(u)
    assert np.all(np.hypot(d[..., 0], d[..., 1]) <= 1.0 + 1e-12)
    axis = np.tile([0.0, 0.0, 1.0], (50, 1))
    cos_max = np.full(50, math.cos(0.1))
    w = cone_directions(axis, cos_max, u)
    np.testing.assert_allclose(np.linalg.norm(w, axis=-1), 1.0, rtol=1e-12)
    assert np.all(w[..., 2] >= math.cos(0.1) - 1e-12)


@pytest.mark.parametrize("scale", [1e-3, 1.0, 1e3])
def test_no_self_shadowing_on_a_tilted_plane_far_from_the_origin(scale):
    """A plane tilted 30 degrees, 1000 scene units from the camera, lit at a grazing 80 degrees:
    every ray leaves its own float32 triangle (the error-bound offset), none is occluded."""
    plane = _grid("plane", -1, 1, -1, 1, 0.0, n=32)
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    rot = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    far = np.array([0.0, 0.0, -1000.0])
    pos = (plane.positions[0] @ rot.T + far / scale) * scale
    m = MotionData("plane", plane.faces, plane.times, pos[None])
    sc = ShadowScene([(0, m)], origin=(0.0, 0.0, 0.0), frame=0.0)
    fr = _frags(plane, [(x, y) for x in np.linspace(-0.9, 0.9, 13) for y in np.linspace(-0.9, 0.9, 13)])
    fr.obj[:] = 0
    n = rot @ np.array([0.0, 0.0, 1.0])
    grazing = math.radians(80)
    tangent = rot @ np.array([1.0, 0.0, 0.0])
    to_light = math.cos(grazing) * n + math.sin(grazing) * tangent
    sun = Light("SUN", direction=tuple(-to_light), energy=1.0)
    assert np.all(sc.visibility(fr, 0, sun) == 1.0)
    # and from the other side the plane itself is in the way of nothing: a light behind it is
    # blocked only by the plane when rays cross it, which they do not from the lit side
    point = Light("POINT", position=tuple((rot @ np.array([0.0, 0.0, 0.3]) + far / scale) * scale), energy=1.0)
    assert np.all(sc.visibility(fr, 0, point) == 1.0)


def test_a_large_area_light_near_a_surface_gives_its_exact_irradiance():
    """A 2 x 2 square area light 1 above a point, facing it: irradiance = P / A x the form factor of
    the square, 4 x the corner formula (1 / 2 pi) [a / sqrt(1 + a^2) atan(b / sqrt(1 + a^2)) + (a <-> b)]
    with a = b = 1, i.e. 0.435 of what a small source at its centre gives.  SHADE's small-source
    value times the factor shadows return is that, to the sampling's accuracy (256 stratified)."""
    plane = _grid("plane", -1, 1, -1, 1, 0.0)
    sc = ShadowScene([(0, plane)], origin=(0.0, 0.0, 0.5), frame=0.0, samples=256)
    power = 50.0
    light = Light("AREA", position=(0.0, 0.0, 1.0), direction=(0.0, 0.0, -1.0), size=2.0, size_y=2.0, energy=power)
    fr = _frags(plane, [(0.0, 0.0), (1e-3, -1e-3)])
    fr.obj[:] = 0
    up = np.tile([0.0, 0.0, 1.0], (len(fr), 1))
    factor = sc.visibility(fr, 0, light, normals=up)
    small = power / math.pi / 1.0 ** 2                  # I = P cos / pi on the axis, d = 1
    corner = (1.0 / (2.0 * math.pi)) * 2.0 * (1.0 / math.sqrt(2.0)) * math.atan(1.0 / math.sqrt(2.0))
    exact = power / 4.0 * 4.0 * corner
    np.testing.assert_allclose(factor * small, exact, rtol=2e-3)
    assert abs(exact / small - 0.435) < 1e-3


def test_soft_falloff_is_a_disk_facing_the_point():
    """A point or spot light with a radius and Soft Falloff (Cycles samples a disk of that radius
    facing the point): its unshadowed irradiance is the small source's x d^2 / (d^2 + r^2) exactly
    (the disk's cone: pi sin^2 cos / (pi r^2)); without Soft Falloff (a sphere), the small source's."""
    from motion_effects.effects.shade import light_irradiance
    p = np.array([[0.0, 0.0, 0.0], [0.5, -0.2, 0.0]])
    up = np.tile([0.0, 0.0, 1.0], (2, 1))
    for typ in ("POINT", "SPOT"):
        kw = dict(position=(0.1, 0.2, 1.5), direction=(0.0, 0.0, -1.0), energy=40.0, spot_size=2.5, spot_blend=0.0)
        sphere, _ = light_irradiance(Light(typ, radius=0.6, **kw), p, up)
        disk, _ = light_irradiance(Light(typ, radius=0.6, soft_falloff=True, **kw), p, up)
        small, _ = light_irradiance(Light(typ, radius=0.0, **kw), p, up)
        d2 = np.sum((p - np.array(kw["position"])) ** 2, axis=1)
        np.testing.assert_allclose(disk, small * (d2 / (d2 + 0.36))[:, None], rtol=1e-15)
        assert np.array_equal(sphere, small)


def test_a_spot_with_a_radius_softens_its_cone_edge_through_its_rays():
    """A spot of radius 0.3 (60 degree cone, blend 0) 1 above a plane: with soft shadows its cone is
    taken from each sampled point of the light, so the edge is soft: lit a little outside the cone
    its centre sees (where the hard spot gives exactly 0), a little dimmed inside it, and exactly
    the hard spot's value well inside (every ray in the cone, nothing blocks)."""
    from motion_effects.effects.shade import light_irradiance
    plane = _grid("plane", -2, 2, -2, 2, 0.0)
    sc = ShadowScene([(0, plane)], origin=(0.0, 0.0, 0.5), frame=0.0, samples=64)
    half = math.radians(30.0)
    edge = math.tan(half)                               # the cone's edge on the plane, from the centre
    spot = Light("SPOT", position=(0.0, 0.0, 1.0), direction=(0.0, 0.0, -1.0), energy=50.0, radius=0.3,
                 spot_size=2.0 * half, spot_blend=0.0)
    hard = Light("SPOT", position=(0.0, 0.0, 1.0), direction=(0.0, 0.0, -1.0), energy=50.0, radius=0.0,
                 spot_size=2.0 * half, spot_blend=0.0)
    fr = _frags(plane, [(0.05, 0.0), (edge - 0.05, 0.0), (edge + 0.05, 0.0)])
    fr.obj[:] = 0
    fr.position = np.column_stack([[0.05, edge - 0.05, edge + 0.05], np.zeros(3), np.zeros(3)])
    up = np.tile([0.0, 0.0, 1.0], (3, 1))
    assert sc.cone_per_ray(spot) and not sc.cone_per_ray(hard)
    vis = sc.visibility(fr, 0, spot, normals=up)
    e_open, _ = light_irradiance(spot, fr.position, up, cone=False)
    e_hard, _ = light_irradiance(hard, fr.position, up)
    soft = e_open[:, 0] * vis
    assert soft[0] == e_hard[0, 0]                                  # well inside: exactly the hard spot
    assert 0.05 * e_hard[1, 0] < soft[1] < 0.95 * e_hard[1, 0]      # just inside: dimmed
    assert e_hard[2, 0] == 0.0 and soft[2] > 0.02 * e_hard[1, 0]    # just outside: lit


def test_strata_points_are_the_grid_points_of_the_chosen_strata():
    keys = np.arange(7, dtype=np.uint64) * np.uint64(977)
    full = stratified_points(7, 16, keys)
    strata = np.array([[0, 5, 15], [3, 3, 8], [1, 2, 4], [9, 10, 11], [12, 0, 6], [7, 14, 13], [2, 2, 2]])
    np.testing.assert_array_equal(strata_points(strata, 4, keys), np.take_along_axis(full, strata[..., None], 1))


def test_share_strata_gives_each_pixel_sample_every_stratum_once_spread():
    # pixel sample 4 has 16 fragments (a blur), 9 has 5, 2 has one (an instant image)
    sample = np.array([4] * 16 + [9] * 5 + [2])
    time = np.r_[np.linspace(1.0, 0.0, 16), np.arange(5.0), 0.0]
    n_strata, first = share_strata(sample, time, 16)
    assert n_strata.tolist() == [1] * 16 + [4] * 5 + [16]
    # the blur's fragments, in time order, take positions 0..15 of strata_order: all 16 strata once
    by_time = np.argsort(time[:16])
    assert first[:16][by_time].tolist() == list(range(16))
    order = strata_order(16)
    assert sorted(order.tolist()) == list(range(16))
    # runs of consecutive positions spread over the 4 x 4 grid: each run of 4 hits every row once
    for r in range(4):
        assert sorted(order[4 * r:4 * r + 4] // 4) == [0, 1, 2, 3]
    # 5 fragments x 4 strata: positions 0, 4, 8, 12, 0 (wrapping)
    assert first[16:21].tolist() == [0, 4, 8, 12, 0]
    assert first[21] == 0


def _edge_scene(samples=16):
    plane = _grid("plane", -1, 1, -1, 1, 0.0)
    occ = _grid("occluder", -4, 0, -4, 4, 1.0, n=2)
    sc = ShadowScene([(0, plane), (1, occ)], origin=(0.0, 0.0, 0.5), frame=0.0, samples=samples)
    light = Light("AREA", position=(0.0, 0.0, 2.0), direction=(0.0, 0.0, -1.0), size=1.0, size_y=1.0)
    return plane, sc, light


def test_the_fragments_of_one_pixel_sample_share_the_light_and_cast_its_rays_once():
    """16 fragments of one pixel sample under the occluder's edge (a blur over time of one point):
    one ray each, 16 in all, and their mean is the half-seen light (within one stratum's share, as
    the 16 rays of a single fragment are).  The same 16 fragments in 16 pixel samples: 16 strata
    each, of which the 8 pilots agree for none (the edge halves the light), so 256 rays."""
    plane, sc, light = _edge_scene()
    fr = _frags(plane, [(0.0, 0.05)] * 16)
    fr.obj[:] = 0
    fr.time[:] = np.linspace(0.0, 1e-6, 16)     # distinct times, the same point and snap time
    fr.sample[:] = 3
    v = sc.visibility(fr, 0, light)
    assert sc.n_rays == 16
    assert set(np.unique(v).tolist()) <= {0.0, 1.0}
    assert abs(v.mean() - 0.5) <= 0.25 / 2 + 1e-12
    plane, sc, light = _edge_scene()
    fr.sample[:] = np.arange(16)
    v_each = sc.visibility(fr, 0, light)
    assert sc.n_rays == 256 and sc.n_mixed == 16
    assert np.all(np.abs(v_each - 0.5) <= 0.25 / 2 + 1e-12)


def test_pilot_rays_decide_a_fully_lit_or_fully_hidden_light_alone():
    """Fragments far outside the penumbra (wholly lit at x = 0.5, wholly hidden at x = -0.5), each the
    only fragment of its pixel sample: 8 pilot rays each, none mixed, and the exact 1 and 0."""
    plane, sc, light = _edge_scene()
    fr = _frags(plane, [(0.5, 0.0), (-0.5, 0.0), (0.6, 0.2), (-0.6, -0.2)])
    fr.obj[:] = 0
    v = sc.visibility(fr, 0, light)
    assert v.tolist() == [1.0, 0.0, 1.0, 0.0]
    assert sc.n_rays == 4 * 8 and sc.n_mixed == 0
    assert pilot_strata(16).tolist() == [0, 2, 5, 7, 8, 10, 13, 15]
    assert pilot_strata(9) is None


def _sun_rays_numpy(p, ng, off, strata, m, keys, add0, add1, axis, e1, e2, cos_max):
    """effects.shadowrays.sun_rays as the numpy chain it replaces: strata_points, the soft sun's
    _light_rays (cone_directions about the axis, per row) and _cast's float32 rays."""
    from motion_effects.effects.shadows import _float32_rays
    assert (add0, add1) == (shadows._stream(0), shadows._stream(1))
    u = strata_points(strata, m, keys)
    n = p.shape[0]
    dirs = cone_directions(np.ascontiguousarray(np.broadcast_to(axis, (n, 3))), np.full(n, cos_max), u)
    org, d, far, ok = _float32_rays(p, ng, off, dirs, np.full(strata.shape, np.inf))
    assert np.all(far == np.float32(3.0e38))
    return org, d, ok


@pytest.mark.parametrize("direction,angle", [((0.3, -0.2, -0.9), 0.05), ((0.0, 0.0, 1.0), 0.3),
                                             ((0.0, 0.0, -1.0), 0.0092), ((1.0, 0.0, 0.0), 1.0),
                                             ((-0.6, 0.8, 0.0), 2.0)])
def test_compiled_sun_rays_are_the_numpy_chain_bit_for_bit(direction, angle):
    """sun_rays against strata_points + cone_directions + _cast's float32 rays, on random points,
    normals, offsets, keys and strata (a few points not finite): the same float32 rays."""
    from motion_effects.effects.shadows import _frame, _stream
    from motion_effects.effects.shadowrays import sun_rays
    rng = np.random.default_rng(int(angle * 1000))
    n, m = 4000, 4
    p = rng.normal(size=(n, 3)) * 50.0
    p[:3] = [np.nan, np.inf, -np.inf]
    ng = shadows._unit(rng.normal(size=(n, 3)))
    ng[5] = 0.0
    off = rng.random(n) * 1e-3
    keys = rng.integers(0, 2 ** 64 - 1, n, dtype=np.uint64, endpoint=True)
    strata = rng.integers(0, m * m, (n, 5))
    axis1 = shadows._unit(-np.asarray(direction, dtype=np.float64)[None, :])
    e1, e2 = _frame(axis1)
    # the broadcast axis and frame are the per-row ones the numpy chain computes
    axis_n = shadows._unit(-np.broadcast_to(np.asarray(direction, dtype=np.float64), (n, 3)))
    f1, f2 = _frame(axis_n)
    assert np.array_equal(axis_n, np.broadcast_to(axis1, (n, 3)))
    assert np.array_equal(f1, np.broadcast_to(e1, (n, 3))) and np.array_equal(f2, np.broadcast_to(e2, (n, 3)))
    cos_max = math.cos(0.5 * angle)
    got = sun_rays(p, ng, off, strata, m, keys, _stream(0), _stream(1), axis1[0], e1[0], e2[0], cos_max)
    want = _sun_rays_numpy(p, ng, off, strata, m, keys, _stream(0), _stream(1), axis1[0], e1[0], e2[0], cos_max)
    np.testing.assert_array_equal(got[2], want[2])
    assert not got[2][:3 * 5].any() and got[2][3 * 5:].all()
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])


def test_a_soft_sun_gives_the_numpy_chains_visibility(monkeypatch):
    """ShadowScene.visibility for a soft sun over the occluder's edge, fragments alone (pilots, then
    the mixed ones' other strata) and sharing pixel samples: the compiled rays give exactly what
    the numpy chain gives, ray counts included."""
    from motion_effects.effects import shadowrays
    plane = _grid("plane", -1, 1, -1, 1, 0.0)
    occ = _grid("occluder", -4, 0, -4, 4, 1.0, n=2)
    sun = _sun(tilt=0.1, angle=0.4)
    xs = np.linspace(-0.6, 0.6, 41)
    fr = _frags(plane, [(x, 0.3 * x) for x in xs])
    fr.obj[:] = 0
    fr.sample[:] = np.arange(len(fr)) // 3 * (np.arange(len(fr)) % 2)     # some alone, some shared
    fr.time[:] = np.arange(len(fr)) * 1e-3
    results = []
    for fn in (shadowrays.sun_rays, _sun_rays_numpy):
        monkeypatch.setattr(shadows, "sun_rays", fn)
        sc = ShadowScene([(0, plane), (1, occ)], origin=(0.0, 0.0, 0.5), frame=0.0, samples=16)
        results.append((sc.visibility(fr, 0, sun), sc.n_rays, sc.n_mixed))
    (v0, r0, m0), (v1, r1, m1) = results
    np.testing.assert_array_equal(v0, v1)
    assert (r0, m0) == (r1, m1) and m0 > 0
    assert v0.min() == 0.0 and v0.max() == 1.0 and np.any((v0 > 0) & (v0 < 1))


class _Frags:
    """The fragment fields ShadowScene reads, as plain arrays."""

    def __init__(self, **fields):
        self.__dict__.update(fields)

    def __len__(self):
        return self.obj.shape[0]


def _old_hard_visibility(sc, frags, light_index, light, mask):
    """ShadowScene.visibility for a light without size as it was before ShadowScene._hard: a group
    per (snap time, object) from _groups, and _rays of each bounded slice of it."""
    n = len(frags)
    vis = np.ones(n)
    idx = np.flatnonzero(mask)
    obj = np.asarray(frags.obj)[idx]
    k_time = sc.snap(np.asarray(frags.time)[idx])
    for k, i, c, pick in shadows._groups(k_time, obj, np.ones(idx.size, np.int64)):
        scene, posed, _ = sc._scene(int(k))
        g = sc.by_index.get(int(i))
        if g is None:
            continue
        rows = idx[pick]
        for c0 in range(0, rows.size, shadows.RAYS_PER_CALL):
            part = rows[c0:c0 + shadows.RAYS_PER_CALL]
            vis[part] = sc._rays(scene, posed[g], sc.objects[g][1], frags, part, light_index, light)
    return vis


@pytest.mark.parametrize("light", [Light("SUN", direction=(0.35, 0.2, -0.9), energy=3.0),
                                   Light("POINT", position=(0.2, -0.1, 1.6), energy=50.0),
                                   Light("SUN", direction=(0.0, 0.0, -1.0), angle=0.2, energy=3.0)])
def test_hard_visibility_is_the_group_loop_it_replaces_bit_for_bit(light, monkeypatch):
    """ShadowScene._hard (one counting sort, one fused compiled pass per run of rays) gives exactly
    the visibility of the per-group _rays loop before it, on random fragments of two moving
    occluders and a still floor, with an object index no occluder has, runs longer than one call's
    rays, and fragments masked out; the sized sun with one shadow sample takes the same path."""
    monkeypatch.setattr(shadows, "RAYS_PER_CALL", 700)
    times = (0.0, 0.5, 1.0)
    floor = _grid("Floor", -1.5, 1.5, -1.5, 1.5, 0.0, n=12)
    wave = _grid("Wave", -0.6, 0.6, -0.6, 0.6, 0.5, n=10, times=times, dx=(0.0, 0.3, 0.7))
    wave.positions[:, :, 2] += 0.2 * np.sin(4.0 * wave.positions[:, :, 0])
    slab = _grid("Slab", -0.2, 0.4, -1.0, 0.2, 0.9, n=4, times=(0.25, 0.75), dx=(-0.4, 0.4))
    sc = ShadowScene([(0, floor), (1, wave), (3, slab)], np.array([0.1, -0.2, 0.5]), 0.5, samples=1)
    rng = np.random.default_rng(2)
    n = 6000
    obj = rng.choice(np.array([0, 1, 3, 5], np.int32), n, p=[0.6, 0.2, 0.15, 0.05])
    n_faces = {0: floor.faces.shape[0], 1: wave.faces.shape[0], 3: slab.faces.shape[0], 5: 1}
    face = np.array([rng.integers(0, n_faces[int(o)]) for o in obj], np.int32)
    bary = rng.random((n, 3))
    bary /= bary.sum(axis=1, keepdims=True)
    bary[:5] = [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (0.5, 0.5, 0.0), (-0.0, 0.5, 0.5)]
    time = np.round(rng.random(n) * 1.4 - 0.2, 3)
    time[5:9] = (0.125, 0.375, np.nan, 0.25)         # ties between snap times, a NaN time
    frags = _Frags(obj=obj, face=face, bary=bary, time=time, sample=rng.integers(0, 500, n))
    mask = rng.random(n) < 0.9
    want = _old_hard_visibility(sc, frags, 0, light, mask)
    got = sc.visibility(frags, 0, light, mask)
    assert 0.05 < np.mean(got[mask] == 0.0) < 0.95      # both shadowed and lit fragments
    np.testing.assert_array_equal(got, want)
    assert np.all(got[~mask] == 1.0)


def _sphere(name, centre, radius, n_lat=10, n_lon=16, times=(0.0,), dx=None):
    """A closed UV sphere (outward triangles) at centre; dx (per time) shifts it in x."""
    rows = [np.array([[0.0, 0.0, radius]])]
    for i in range(1, n_lat):
        th = math.pi * i / n_lat
        ph = 2.0 * math.pi * np.arange(n_lon) / n_lon
        rows.append(np.stack([radius * math.sin(th) * np.cos(ph), radius * math.sin(th) * np.sin(ph),
                              np.full(n_lon, radius * math.cos(th))], axis=1))
    rows.append(np.array([[0.0, 0.0, -radius]]))
    p = np.concatenate(rows) + np.asarray(centre, dtype=np.float64)
    bottom = p.shape[0] - 1
    faces = [(0, 1 + j, 1 + (j + 1) % n_lon) for j in range(n_lon)]
    for i in range(n_lat - 2):
        r0, r1 = 1 + i * n_lon, 1 + (i + 1) * n_lon
        for j in range(n_lon):
            a, b, c, d = r0 + j, r1 + j, r1 + (j + 1) % n_lon, r0 + (j + 1) % n_lon
            faces += [(a, b, c), (a, c, d)]
    r0 = 1 + (n_lat - 2) * n_lon
    faces += [(r0 + j, bottom, r0 + (j + 1) % n_lon) for j in range(n_lon)]
    pos = np.repeat(p[None], len(times), axis=0)
    if dx is not None:
        pos[:, :, 0] += np.asarray(dx, dtype=np.float64)[:, None]
    return MotionData(name, np.array(faces, np.int32), np.array(times, np.float64), pos)


@pytest.mark.parametrize("light", [Light("SUN", direction=(0.35, 0.2, -0.9), energy=3.0),
                                   Light("SUN", direction=(0.3, -0.1, -0.9), angle=0.1, energy=3.0),
                                   Light("SUN", direction=(1.0, 0.0, -1e-3), energy=3.0),
                                   Light("POINT", position=(-2.5, -0.5, 2.0), energy=50.0)])
def test_free_faces_skip_rays_without_changing_any_answer(light, monkeypatch):
    """Rays from free faces (ShadowScene._free_faces: every occluder provably out of their reach)
    are not cast and read 1, as the rays would: a moving convex ball above a floor, a slab that
    shadows part of the ball and of the floor, a second floor coplanar with the first, random
    fragments on all of them, hard and soft suns (one at grazing incidence) and a point light.
    Equal, bit for bit, to casting every ray; the ball's lit side is free, the slab's shadow on
    the ball is still cast and found."""
    monkeypatch.setattr(shadows, "RAYS_PER_CALL", 900)
    times = (0.0, 0.5, 1.0)
    floor = _grid("Floor", -2.0, 0.0, -2.0, 2.0, 0.0, n=6)
    floor2 = _grid("Floor2", 0.0, 2.0, -2.0, 2.0, 0.0, n=5)
    ball = _sphere("Ball", (0.0, 0.0, 0.7), 0.5, times=times, dx=(-0.3, 0.0, 0.3))
    slab = _grid("Slab", 0.1, 0.9, -0.6, 0.6, 1.6, n=2)
    objs = [(0, floor), (1, floor2), (2, ball), (4, slab)]
    rng = np.random.default_rng(5)
    n = 9000
    obj = rng.choice(np.array([0, 1, 2, 4], np.int32), n, p=[0.2, 0.2, 0.5, 0.1])
    n_faces = {0: floor.faces.shape[0], 1: floor2.faces.shape[0], 2: ball.faces.shape[0], 4: slab.faces.shape[0]}
    face = np.array([rng.integers(0, n_faces[int(o)]) for o in obj], np.int32)
    bary = rng.random((n, 3))
    bary /= bary.sum(axis=1, keepdims=True)
    bary[:3] = [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.5, 0.5)]
    frags = _Frags(obj=obj, face=face, bary=bary, time=np.round(rng.random(n), 2),
                   sample=rng.integers(0, 700, n))
    mask = rng.random(n) < 0.95
    got = {}
    for free in (False, True):
        monkeypatch.setattr(shadows, "FREE_FACES", free)
        sc = ShadowScene(objs, np.array([0.2, -3.0, 1.0]), 0.5, samples=16)
        got[free] = (sc.visibility(frags, 0, light, mask), sc.n_rays, sc.n_free)
    # a group too small to be worth the test (FREE_FACE_RAYS) casts its rays: the same answers
    monkeypatch.setattr(shadows, "FREE_FACE_RAYS", 1e6)
    sc = ShadowScene(objs, np.array([0.2, -3.0, 1.0]), 0.5, samples=16)
    untested = sc.visibility(frags, 0, light, mask)
    assert sc.n_free == 0 and sc.n_rays == got[False][1]
    np.testing.assert_array_equal(untested, got[False][0])
    np.testing.assert_array_equal(got[True][0], got[False][0])
    assert got[False][2] == 0 and got[True][2] > 0.1 * n       # about half the ball's fragments: its lit side
    assert got[True][1] < got[False][1]
    on_ball = mask & (obj == 2)
    if light.type == "SUN" and light.direction[0] < 1.0:
        assert np.any(got[True][0][on_ball] < 1.0)      # the slab's shadow on the ball, still cast


def test_no_face_is_free_when_an_occluder_sits_just_above_its_plane(monkeypatch):
    """A stiff case: a sheet lying 1e-4 above the floor's plane (a few ray offsets: no plane test may
    clear it) over part of the floor, under a sun straight above: the floor's rays there are cast
    and blocked, exactly as without free faces; no floor face is free (the sheet is above every
    floor face's plane, and no plane of the sheet has the floor above it)."""
    floor = _grid("Floor", -1.0, 1.0, -1.0, 1.0, 0.0, n=4)
    sheet = _grid("Sheet", -0.5, 0.5, -0.5, 0.5, 1e-4, n=1)
    fr = _frags(floor, [(0.0, 0.0), (0.8, 0.8), (-0.9, 0.1)])
    fr.obj[:] = 0
    sun = Light("SUN", direction=(0.0, 0.0, -1.0), energy=3.0)
    out = {}
    for free in (False, True):
        monkeypatch.setattr(shadows, "FREE_FACES", free)
        sc = ShadowScene([(0, floor), (1, sheet)], np.array([0.0, -3.0, 1.0]), 0.0, samples=1)
        out[free] = (sc.visibility(fr, 0, sun), sc.n_free)
    np.testing.assert_array_equal(out[True][0], out[False][0])
    assert out[True][0][0] == 0.0 and out[True][0][1] == 1.0
    assert out[True][1] == 0


def test_free_faces_follow_a_shared_scene_from_one_shadow_sample_to_many(monkeypatch):
    """A scene shared by renders of other shadow samples (the viewport's steps, F12's preview:
    effects.render's reuse) keeps free faces per light as its rays are spread: a floor beside a wall
    and a point light of radius 0.3 whose centre is 0.1 short of the wall's plane.  With one ray to
    the centre the wall's plane clears the floor (free); with the sphere sampled, rays to its far
    side cross the plane and some hit the wall, so the floor is cast again: the answers of a fresh
    scene with every ray cast, with a penumbra on the floor."""
    floor = _grid("Floor", -2.0, 0.4, -1.0, 1.0, 0.0, n=4)
    wall = _grid("Wall", 0.2, 3.0, -2.0, 2.0, 0.5, n=3)
    wall.positions[:] = wall.positions[..., [2, 1, 0]]          # the plane x = 0.5, z from 0.2 to 3
    light = Light("POINT", position=(0.4, 0.0, 1.5), energy=50.0, radius=0.3)
    rng = np.random.default_rng(11)
    xy = np.column_stack([rng.uniform(-1.9, 0.35, 400), rng.uniform(-0.9, 0.9, 400)])
    fr = _frags(floor, xy)
    fr.obj[:] = 0
    origin = np.array([0.0, -4.0, 1.0])
    sc = ShadowScene([(0, floor), (1, wall)], origin, 0.0, samples=1)
    hard = sc.visibility(fr, 0, light)
    assert sc.n_free == len(fr) and np.all(hard == 1.0)        # the centre: cleared by the wall's plane
    sc.samples = 16
    soft = sc.visibility(fr, 0, light)
    monkeypatch.setattr(shadows, "FREE_FACES", False)
    fresh = ShadowScene([(0, floor), (1, wall)], origin, 0.0, samples=16).visibility(fr, 0, light)
    np.testing.assert_array_equal(soft, fresh)
    assert np.any(fresh < 1.0)


def test_thinned_snap_times_keep_the_frame_and_the_ends_within_the_count():
    times = np.linspace(0.0, 6.0, 61)
    for m, frame in ((10, 6.0), (10, 3.05), (3, 2.0), (2, 1.0), (1, 4.0), (61, 3.0), (100, 3.0)):
        got = shadows._thinned(times, m, frame)
        assert got.size <= m and np.all(np.isin(got, times)) and np.all(np.diff(got) > 0), (m, frame)
        assert times[np.argmin(np.abs(times - frame))] in got, (m, frame)    # the frame's own time
        if m >= 3:
            assert got[0] == times[0] and got[-1] == times[-1], (m, frame)
    assert np.array_equal(shadows._thinned(times, 61, 3.0), times)
    assert np.array_equal(shadows._thinned(times, 1, 4.0), [4.0])


def test_a_heavy_deforming_occluder_builds_each_snap_scene_once_a_frame(monkeypatch):
    """Snap scenes (one per TAO sample time) that would not all fit the scene cache are thinned to
    what fits, so SHADE's calls, each walking its fragments' snap times in order, reuse them instead
    of rebuilding every one in every call (a 122k-triangle wave sampled 60 times in its frame built
    960 scenes a frame, 50 of its 62 seconds; docs/PERFORMANCE.md).  Here a 128-triangle occluder
    moving over 41 samples, the plane's blur shaded in several calls (chunks), the cache held to
    10 scenes' worth."""
    times = np.linspace(6.0, 10.0, 41)
    occ = ObjectSnapshot("occluder", _grid("occluder", -4, 0, -4, 4, 1.0, n=8, times=tuple(times),
                                           dx=np.linspace(-0.5, 0.5, 41)),
                         material=GREY, effects=[EffectInstance("MOTION_BLUR", window_past=4.0)])
    plane = ObjectSnapshot("plane", _grid("plane", -1, 1, -1, 1, 0.0, times=(5.0, 11.0)), material=GREY,
                           effects=[EffectInstance("MOTION_BLUR", window_past=4.0)])
    sc = _scene([plane, occ], [_sun(tilt=0.2)], frame=10.0)
    n_tri = 2 * 8 * 8 * 2
    full = {}
    ref = render(sc, stats=full, dtype=np.float64, chunk_segments=16)["Combined"]
    assert full["n_chunks"] > 2 and full["n_shadow_scenes"] <= 41      # every scene fits: built once
    monkeypatch.setattr(shadows, "MAX_TRIANGLES", 10 * n_tri)
    thinned = shadows._thinned
    monkeypatch.setattr(shadows, "_thinned", lambda t, m, frame: t)      # as before: every sample time
    before = {}
    render(sc, stats=before, dtype=np.float64, chunk_segments=16)
    assert before["n_shadow_scenes"] > 2 * 41                            # rebuilt call after call
    monkeypatch.setattr(shadows, "_thinned", thinned)
    thin = {}
    img = render(sc, stats=thin, dtype=np.float64, chunk_segments=16)["Combined"]
    assert thin["n_shadow_scenes"] <= 10
    # the occluder posed at the nearest of 10 times instead of 41: at any instant its shadow is
    # where it was at most half the wider spacing (0.45 of the window's 4 frames) away, so the
    # blurred shadow moves a little (measured: 0.058 at most, 0.0037 on average, of a lit 0.45)
    d = np.abs(_luma(img) - _luma(ref))
    assert d.max() < 0.1 and d.mean() < 0.01, (d.max(), d.mean())
    assert float(_luma(ref).max()) > 0.3
