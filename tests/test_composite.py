"""Compositing (paper §4.6) and the pixel filter."""
import numpy as np
import pytest

from motion_effects.effects.composite import (CompositeError, Compositor, EmittedSet, composite,
                                              over_background, rgba)
from motion_effects.effects.filter import blackman_harris, blackman_harris_filter, box_filter, pixel_filter
from motion_effects.tao.camera import Camera, look_at, perspective_frame


def _set(sample, depth, coverage, color, layer=None, obj=None, time=None):
    n = len(sample)
    return EmittedSet(np.asarray(sample, np.int64), np.asarray(depth, float), np.asarray(coverage, float),
                      np.asarray(color, float).reshape(n, 3),
                      np.zeros(n, np.int32) if layer is None else np.asarray(layer, np.int32),
                      np.zeros(n, np.int32) if obj is None else np.asarray(obj, np.int32),
                      np.zeros(n) if time is None else np.asarray(time, float))


def test_opaque_front_fragment_hides_the_rest():
    em = _set([0, 0, 0], [5.0, 1.0, 3.0], [0.5, 1.0, 0.7], [[1, 0, 0], [0, 1, 0], [0, 0, 1]])
    rgb, alpha, near = composite(em, 1)
    assert np.array_equal(rgb[0], [0.0, 1.0, 0.0])
    assert alpha[0] == 1.0 and near[0] == 1.0


def test_last_fragment_is_trimmed_and_coverage_never_exceeds_one():
    em = _set([0, 0, 0], [1.0, 2.0, 3.0], [0.5, 0.25, 0.5], [[1, 0, 0], [0, 1, 0], [0, 0, 1]])
    rgb, alpha, _ = composite(em, 1)
    np.testing.assert_allclose(rgb[0], [0.5, 0.25, 0.25], rtol=0, atol=0)
    assert alpha[0] == 1.0
    rng = np.random.default_rng(3)
    n = 20000
    em = _set(rng.integers(0, 50, n), rng.random(n), rng.random(n), rng.random((n, 3)))
    _, alpha, _ = composite(em, 50)
    assert np.all(alpha <= 1.0) and np.all(alpha >= 0.0)
    np.testing.assert_allclose(alpha, 1.0, atol=1e-15)  # ~400 fragments of mean 0.5 per sample


def test_composite_does_not_depend_on_fragment_order():
    rng = np.random.default_rng(7)
    n = 5000
    depth = np.round(rng.random(n) * 8) / 8  # many exact depth ties
    em = _set(rng.integers(0, 40, n), depth, rng.random(n) * 0.3, rng.random((n, 3)),
              layer=rng.integers(0, 3, n), obj=rng.integers(0, 2, n), time=np.round(rng.random(n) * 4))
    ref = composite(em, 40)
    for seed in range(3):
        perm = np.random.default_rng(seed).permutation(n)
        shuffled = EmittedSet(*(getattr(em, f)[perm] for f in
                                ("sample", "depth", "coverage", "color", "layer", "obj", "time")))
        got = composite(shuffled, 40)
        for a, b in zip(ref, got):
            assert np.array_equal(a, b)


def test_empty_background_alpha():
    em = _set([1], [2.0], [0.25], [[1.0, 1.0, 1.0]])
    rgb, alpha, near = composite(em, 3)
    assert np.array_equal(alpha, [0.0, 0.25, 0.0])
    assert near[0] == np.inf and near[1] == 2.0
    world = (0.1, 0.2, 0.4)
    opaque = over_background(rgb, alpha, world, transparent=False)
    np.testing.assert_allclose(opaque[0], [0.1, 0.2, 0.4, 1.0], rtol=0)
    np.testing.assert_allclose(opaque[1], [0.25 + 0.75 * 0.1, 0.25 + 0.75 * 0.2, 0.25 + 0.75 * 0.4, 1.0], rtol=1e-15)
    clear = over_background(rgb, alpha, world, transparent=True)
    assert np.array_equal(clear[0], [0, 0, 0, 0]) and np.array_equal(clear[1], [0.25, 0.25, 0.25, 0.25])


def test_layer_alone_and_held_out():
    # layer 1 (red, depth 1, coverage 0.5) in front of layer 0 (green, depth 2, opaque)
    em = _set([0, 0], [2.0, 1.0], [1.0, 0.5], [[0, 1, 0], [1, 0, 0]], layer=[0, 1])
    c = Compositor(em, 1)
    rgb, alpha, _ = c.layer_composite(0)
    assert np.array_equal(rgb[0], [0, 1, 0]) and alpha[0] == 1.0
    rgb, alpha, _ = c.layer_composite(0, holdout=True)
    assert np.array_equal(rgb[0], [0, 0.5, 0]) and alpha[0] == 0.5
    rgb, alpha, _ = c.layer_composite(1, holdout=True)
    assert np.array_equal(rgb[0], [0.5, 0, 0]) and alpha[0] == 0.5


def test_zero_coverage_fragment_does_not_set_depth():
    em = _set([0, 0], [1.0, 2.0], [0.0, 0.5], [[1, 1, 1], [1, 1, 1]])
    assert composite(em, 1)[2][0] == 2.0


def test_bad_emitted_values_are_reported():
    with pytest.raises(CompositeError, match="coverage"):
        composite(_set([0], [1.0], [1.5], [[1, 1, 1]]), 1)
    with pytest.raises(CompositeError, match="depth"):
        composite(_set([0], [np.nan], [0.5], [[1, 1, 1]]), 1)
    with pytest.raises(CompositeError, match="sample"):
        composite(_set([4], [1.0], [0.5], [[1, 1, 1]]), 2)


def _camera(w=5, h=3, spp=4):
    return Camera(look_at((0, 0, 5), (0, 0, 0), up=(0, 1, 0)), w, h, perspective_frame(w, h), samples=spp, seed=2)


def test_box_filter_over_4spp_is_the_mean():
    cam = _camera()
    vals = np.random.default_rng(0).random((cam.n_pixel_samples, 4))
    out = pixel_filter(vals, cam, "BOX")
    assert out.shape == (3, 5, 4)
    expect = vals.reshape(3, 5, 4, 4).mean(axis=2)
    np.testing.assert_allclose(out, expect, rtol=1e-15)
    # pixel (row 1, col 2) takes samples ((1 * 5 + 2) * 4 + s)
    np.testing.assert_allclose(out[1, 2], vals[28:32].mean(axis=0), rtol=1e-15)


def test_blackman_harris_window_and_normalised_weights():
    assert blackman_harris(0.0, 1.5) == pytest.approx(1.0, abs=1e-15)
    assert blackman_harris(0.75, 1.5) == 0.0
    assert blackman_harris(0.7499999, 1.5) < 1e-4
    np.testing.assert_allclose(blackman_harris(np.array([-0.3]), 2.0), blackman_harris(np.array([0.3]), 2.0))
    cam = _camera(spp=9)
    # a constant image stays exactly constant (weights normalised, also at the borders)
    const = np.tile([0.2, 0.4, 0.6, 1.0], (cam.n_pixel_samples, 1))
    np.testing.assert_allclose(blackman_harris_filter(const, cam, 1.5), const[:15].reshape(3, 5, 4), rtol=1e-14)
    # and a pixel is the weighted mean of the samples that reach it
    vals = np.random.default_rng(1).random((cam.n_pixel_samples, 1))
    pos = cam.sample_positions()
    out = blackman_harris_filter(vals, cam, 2.0)
    cx, cy = 2.5, 1.5
    wt = blackman_harris(cx - pos[:, 0], 2.0) * blackman_harris(cy - pos[:, 1], 2.0)
    assert np.count_nonzero(wt) > 9  # neighbours contribute
    np.testing.assert_allclose(out[1, 2, 0], (wt @ vals[:, 0]) / wt.sum(), rtol=1e-13)



def test_blackman_harris_from_one_cosine_is_the_three_cosine_window():
    """The filter's window takes cos 2a and cos 3a from cos a (Chebyshev): the 4-term Blackman-Harris
    window as Cycles defines it, to 1e-15 over its support, exactly 0 outside, and the compiled
    splat's weight is the numpy one's."""
    from motion_effects.effects.filter import _bh
    rng = np.random.default_rng(7)
    for width in (0.5, 1.5, 2.0, 4.5):
        x = np.concatenate([rng.uniform(-0.5 * width, 0.5 * width, 20000), [0.0, 0.5 * width, -0.5 * width]])
        a = 2.0 * np.pi * x / width
        three = 0.35875 + 0.48829 * np.cos(a) + 0.14128 * np.cos(2.0 * a) + 0.01168 * np.cos(3.0 * a)
        three = np.where(np.abs(x) < 0.5 * width, three, 0.0)
        got = blackman_harris(x, width)
        assert np.max(np.abs(got - three)) <= 1e-15, width
        assert got[-1] == 0.0 and got[-2] == 0.0 and got[-3] == pytest.approx(1.0, abs=1e-15)
        compiled = np.array([_bh(v, width) for v in x[:500]])
        assert np.max(np.abs(compiled - got[:500])) <= 1e-16, width

def test_single_centre_sample_filters_to_itself():
    cam = _camera(spp=1)
    vals = np.random.default_rng(4).random((cam.n_pixel_samples, 3))
    np.testing.assert_allclose(blackman_harris_filter(vals, cam, 1.5), box_filter(vals, cam), rtol=1e-15)


def test_unknown_filter_is_named():
    with pytest.raises(ValueError, match="GAUSSIAN"):
        pixel_filter(np.zeros((60, 1)), _camera(), "GAUSSIAN")


def test_two_stage_sort_equals_the_full_key_sort():
    from motion_effects.effects.composite import _full_key_order, front_to_back_order
    rng = np.random.default_rng(11)
    n = 3000
    em = _set(rng.integers(0, 30, n), np.round(rng.random(n) * 4) / 4, np.round(rng.random(n), 1),
              np.round(rng.random((n, 3)), 1), layer=rng.integers(0, 3, n), obj=rng.integers(0, 2, n),
              time=np.round(rng.random(n) * 3))
    full = _full_key_order(em, np.arange(n))
    two = front_to_back_order(em)
    keys = lambda o: np.stack([em.sample[o], em.depth[o], em.layer[o], em.obj[o], em.time[o], em.coverage[o],
                               em.color[o, 0], em.color[o, 1], em.color[o, 2]], axis=1)
    assert np.array_equal(keys(two), keys(full))


def _reference_scan(em, n_samples, include, contribute):
    """The composite as a plain per-fragment loop in the nine-key order (the module doc's definition)."""
    c = em.color
    order = np.lexsort((c[:, 2], c[:, 1], c[:, 0], em.coverage, em.time, em.obj, em.layer, em.depth, em.sample))
    rgb, alpha, acc = np.zeros((n_samples, 3)), np.zeros(n_samples), np.zeros(n_samples)
    near = np.full(n_samples, np.inf)
    for i in order:
        if not include[i]:
            continue
        p = em.sample[i]
        room = 1.0 - acc[p]
        cov = em.coverage[i]
        if room <= 0.0 or cov <= 0.0:
            continue
        if cov >= room:
            cov, acc[p] = room, 1.0
        else:
            acc[p] += cov
        if contribute[i]:
            alpha[p] += cov
            rgb[p] += cov * em.color[i]
            if near[p] == np.inf:
                near[p] = em.depth[i]
    return rgb, np.minimum(alpha, 1.0), near


@pytest.mark.parametrize("holdout", [False, True])
def test_layer_composites_and_rgba_equal_the_reference(holdout):
    """Every layer's composite (the empty ones without a scan) and its RGBA plane (the scan's own
    array, no copy) equal the per-fragment loop, bit for bit; an empty layer is zeros with no depth."""
    rng = np.random.default_rng(21)
    n, n_samples = 4000, 300
    em = _set(rng.integers(0, n_samples, n), np.round(rng.random(n) * 4) / 4, np.round(rng.random(n), 1),
              rng.random((n, 3)), layer=rng.choice([0, 2], n), obj=rng.integers(0, 3, n), time=rng.random(n))
    comp = Compositor(em, n_samples)
    for li in (0, 1, 2):
        mine = em.layer == li
        want = _reference_scan(em, n_samples, np.ones(n, bool) if holdout else mine, mine)
        rgb, alpha, near = comp.layer_composite(li, holdout=holdout)
        np.testing.assert_array_equal(rgb, want[0])
        np.testing.assert_array_equal(alpha, want[1])
        np.testing.assert_array_equal(near, want[2])
        plane = rgba(rgb, alpha)
        np.testing.assert_array_equal(plane, np.concatenate([want[0], want[1][:, None]], axis=1))
        assert plane.shape == (n_samples, 4)
        if li == 1:      # empty: a read-only broadcast of zeros, no memory
            assert not plane.any() and np.isinf(near).all()
            assert plane.strides == (0, 0) and not plane.flags.writeable
    # a subset holding every fragment is the full composite's scan itself (made once, read-only)
    full = comp.composite()
    every = comp.subset_composite(np.ones(n, bool), holdout=holdout)
    assert every[0].base is full[0].base and not full[0].flags.writeable
    want = _reference_scan(em, n_samples, np.ones(n, bool), np.ones(n, bool))
    for got, exp in zip(every, want):
        np.testing.assert_array_equal(got, exp)
    # constant columns stay a broadcast: of the one value, or of the row when its values differ
    n = 7
    one = rgba(np.broadcast_to(np.float64(-0.0), (n, 3)), np.broadcast_to(np.float64(-0.0), (n,)))
    assert one.strides == (0, 0) and np.signbit(one).all() and one.shape == (n, 4)
    mixed = rgba(np.broadcast_to(np.float64(0.0), (n, 3)), np.broadcast_to(np.float64(-0.0), (n,)))
    assert mixed.strides == (0, 8)
    np.testing.assert_array_equal(np.signbit(mixed), np.tile([False, False, False, True], (n, 1)))
    f32 = rgba(np.broadcast_to(np.float32(0.0), (n, 3)), np.broadcast_to(np.float32(0.0), (n,)))
    assert f32.dtype == np.float32 and f32.strides == (0, 0) and not f32.any()
    nan = rgba(np.broadcast_to(np.float64(np.nan), (n, 3)), np.broadcast_to(np.float64(np.nan), (n,)))
    assert nan.shape == (n, 4) and np.isnan(nan).all()
    row = rgba(np.broadcast_to(np.array([1.0, 2.0, 3.0]), (n, 3)), np.broadcast_to(np.float64(0.5), (n,)))
    np.testing.assert_array_equal(row, np.tile([1.0, 2.0, 3.0, 0.5], (n, 1)))
    # arrays that are not one array's columns are copied side by side
    a, b = rng.random((5, 3)), rng.random(5)
    np.testing.assert_array_equal(rgba(a, b), np.concatenate([a, b[:, None]], axis=1))
    four = rng.random((5, 4))
    np.testing.assert_array_equal(rgba(four[:, 1:], four[:, 0]), np.concatenate([four[:, 1:], four[:, :1]], axis=1))


def test_over_background_is_rgb_plus_remaining_coverage_times_world():
    rng = np.random.default_rng(4)
    rgb, alpha = rng.random((1000, 3)), rng.random(1000)
    alpha[:3] = (0.0, 1.0, 0.5)
    world = (0.05, 0.25, 3.0)
    got = over_background(rgb, alpha, world, transparent=False)
    np.testing.assert_array_equal(got[:, :3], rgb + (1.0 - alpha)[:, None] * np.asarray(world))
    np.testing.assert_array_equal(got[:, 3], 1.0)
    for w in (0.5, [0.5]):      # a grey world colour broadcasts as numpy does
        np.testing.assert_array_equal(over_background(rgb, alpha, w, transparent=False)[:, :3],
                                      rgb + (1.0 - alpha)[:, None] * np.asarray(w))
    view = np.concatenate([rgb, alpha[:, None]], axis=1)       # the scan's columns
    np.testing.assert_array_equal(over_background(view[:, :3], view[:, 3], world, transparent=False)[:, :3],
                                  rgb + (1.0 - alpha)[:, None] * np.asarray(world))
    got = over_background(rgb, alpha, world, transparent=True)
    np.testing.assert_array_equal(got, np.concatenate([rgb, alpha[:, None]], axis=1))
