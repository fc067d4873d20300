"""effects/sorting.py: each compiled helper against the numpy formula it replaces, on random input
with ties (the same permutation, the same integers, the same floats)."""
from __future__ import annotations

import numpy as np
import pytest

from motion_effects.effects import shadows
from motion_effects.effects.composite import EmittedSet, front_to_back_order
from motion_effects.effects.sorting import (lex_order, share_counts, srgb_to_linear_inplace, surface_links,
                                            surface_order)
from motion_effects.effects.textures import TextureCache, srgb_to_linear


def _keys(rng, n, n_major, n_minor, spread=0):
    major = rng.integers(0, n_major, n) * (spread or 1) - 7
    minor = rng.integers(0, n_minor, n).astype(np.float64) * 0.25 - 1.0
    return major.astype(np.int64), minor


@pytest.mark.parametrize("n,n_major,n_minor,spread", [
    (1, 1, 1, 0), (2, 1, 1, 0), (50, 3, 4, 0), (5000, 400, 6, 0),     # runs above the insertion size
    (20000, 20000, 3, 0), (3000, 50, 1000, 0),
    (4000, 300, 5, 1 << 40),                                          # a span far beyond n: numpy's sort
])
def test_lex_order_is_lexsort(n, n_major, n_minor, spread):
    rng = np.random.default_rng(n + n_major)
    major, minor = _keys(rng, n, n_major, n_minor, spread)
    np.testing.assert_array_equal(lex_order(major, minor), np.lexsort((minor, major)))


def test_lex_order_special_floats():
    rng = np.random.default_rng(3)
    vals = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 1.0, -1.0, 5e-324])
    for n_major in (1, 2, 40):
        n = 3000
        major = rng.integers(0, n_major, n).astype(np.int64)
        minor = vals[rng.integers(0, vals.size, n)]
        np.testing.assert_array_equal(lex_order(major, minor), np.lexsort((minor, major)))


def test_lex_order_empty_and_mismatch():
    assert lex_order(np.zeros(0, np.int64), np.zeros(0)).shape == (0,)
    with pytest.raises(ValueError):
        lex_order(np.zeros(3, np.int64), np.zeros(2))


@pytest.mark.parametrize("n,n_sample,n_obj,n_surf,n_t,spread", [
    (1, 1, 1, 1, 1, 0), (2, 1, 1, 1, 1, 0), (60, 3, 2, 3, 4, 0),
    (6000, 40, 2, 5, 7, 0),            # runs far above the insertion size: the merge sort
    (20000, 20000, 1, 3, 3, 0), (5000, 200, 3, 40, 1000, 0),
    (4000, 300, 2, 4, 5, 1 << 40),     # a sample span far beyond n: numpy's stable sort first
])
def test_surface_order_is_lexsort(n, n_sample, n_obj, n_surf, n_t, spread):
    rng = np.random.default_rng(n + n_sample + n_surf)
    sample = (rng.integers(0, n_sample, n) * (spread or 1) - 3).astype(np.int64)
    obj = rng.integers(0, n_obj, n).astype(np.int32)
    surf = rng.integers(-n_surf, n_surf, n).astype(np.int64)     # negative: segments of no trace
    t = rng.integers(0, n_t, n).astype(np.float64) * 0.125 - 2.0
    np.testing.assert_array_equal(surface_order(sample, obj, surf, t), np.lexsort((t, surf, obj, sample)))


def test_surface_order_special_floats_and_errors():
    rng = np.random.default_rng(5)
    vals = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 1.0, -1.0, 5e-324])
    n = 4000
    sample = rng.integers(0, 7, n).astype(np.int64)
    obj = rng.integers(0, 2, n)
    surf = rng.integers(0, 3, n)
    t = vals[rng.integers(0, vals.size, n)]
    np.testing.assert_array_equal(surface_order(sample, obj, surf, t), np.lexsort((t, surf, obj, sample)))
    assert surface_order(np.zeros(0, np.int64), np.zeros(0), np.zeros(0), np.zeros(0)).shape == (0,)
    with pytest.raises(ValueError):
        surface_order(np.zeros(3, np.int64), np.zeros(3), np.zeros(2), np.zeros(3))


def _links_numpy(order, sample, obj, surf, t, a, b, shift, tol):
    """The time shift's link and free-end passes as they were (numpy), for surface_links."""
    n = order.shape[0]
    sa, sb = shift.copy(), shift.copy()
    k0, k1 = order[:-1], order[1:]
    link = (sample[k0] == sample[k1]) & (obj[k0] == obj[k1]) & (surf[k0] == surf[k1]) & (np.abs(b[k0] - a[k1]) <= tol)
    k0, k1 = k0[link], k1[link]
    gap = t[k1] - t[k0]
    ok = gap > 0
    slope = np.divide(shift[k1] - shift[k0], gap, out=np.zeros(gap.shape), where=ok)
    s_mid = np.where(ok, shift[k0] + slope * (b[k0] - t[k0]), 0.5 * (shift[k0] + shift[k1]))
    sb[k0] = s_mid
    sa[k1] = s_mid
    has_next = np.zeros(n, bool)
    has_prev = np.zeros(n, bool)
    has_next[k0] = True
    has_prev[k1] = True
    last = has_prev & ~has_next
    first = has_next & ~has_prev
    prev_slope = np.zeros(n)
    next_slope = np.zeros(n)
    prev_slope[k1] = slope
    next_slope[k0] = slope
    sb[last] = shift[last] + prev_slope[last] * (b[last] - t[last])
    sa[first] = shift[first] - next_slope[first] * (t[first] - a[first])
    return sa, sb, has_next, has_prev


@pytest.mark.parametrize("n_surfaces", [1, 7, 400])
def test_surface_links_are_the_numpy_passes(n_surfaces):
    """Surfaces of abutting parts (a shared end is one float), some parts of zero length (equal
    midpoints), gaps, NaN shifts; the same sa, sb and marks as the numpy passes."""
    rng = np.random.default_rng(n_surfaces)
    rows = []
    for k in range(n_surfaces):
        m = int(rng.integers(1, 9))
        cuts = np.cumsum(rng.choice([0.0, 0.05, 0.1, 0.25], m + 1)) + rng.uniform(0, 3)
        if rng.random() < 0.3:
            cuts[m // 2 + 1:] += 0.01          # a gap: no link there
        for i in range(m):
            rows.append((k % 5, k % 2, k, cuts[i], cuts[i + 1]))
    sample, obj, surf, a, b = (np.array(c) for c in zip(*rows))
    perm = rng.permutation(sample.shape[0])
    sample, obj, surf, a, b = (x[perm] for x in (sample, obj, surf, a, b))
    sample, obj, surf = sample.astype(np.int64), obj.astype(np.int64), surf.astype(np.int64)
    t = 0.5 * (a + b)
    shift = rng.normal(0.0, 2.0, t.shape[0])
    shift[rng.random(t.shape[0]) < 0.05] = np.nan
    order = surface_order(sample, obj, surf, t)
    tol = 1e-9
    sa, sb = shift.copy(), shift.copy()
    has_next = np.zeros(t.shape[0], bool)
    has_prev = np.zeros(t.shape[0], bool)
    surface_links(order, sample, obj, surf, t, a, b, shift, tol, sa, sb, has_next, has_prev)
    want = _links_numpy(order, sample, obj, surf, t, a, b, shift, tol)
    for got, ref in zip((sa, sb, has_next, has_prev), want):
        np.testing.assert_array_equal(got, ref)
    assert has_next.any() and (~has_next).any()


def _share_numpy(sample, time, k):
    """share_strata as it was: numpy's lexsort, repeat and scatter."""
    n = sample.shape[0]
    order = np.lexsort((time, sample))
    s = sample[order]
    starts = np.flatnonzero(np.r_[True, s[1:] != s[:-1]])
    counts = np.diff(np.r_[starts, n])
    rank_sorted = np.arange(n) - np.repeat(starts, counts)
    per = np.repeat(-(-k // counts), counts)
    rank = np.empty(n, np.int64)
    rank[order] = rank_sorted
    n_strata = np.empty(n, np.int64)
    n_strata[order] = per
    return n_strata, (rank * n_strata) % k


@pytest.mark.parametrize("k", [1, 4, 16, 64])
def test_share_strata_is_the_numpy_formula(k):
    rng = np.random.default_rng(k)
    for n_samples, n in ((1, 1), (3, 40), (500, 4000), (3000, 3000)):
        sample = rng.integers(1000, 1000 + n_samples, n).astype(np.int64)
        time = rng.integers(0, 9, n) * 0.125 + 20.0          # ties in time too
        got = shadows.share_strata(sample, time, k)
        want = _share_numpy(sample, time, k)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
        np.testing.assert_array_equal(share_counts(sample, time, k)[1], want[1])


def test_srgb_inplace_is_srgb_to_linear():
    rng = np.random.default_rng(5)
    x = np.concatenate([rng.random(200_000) * 1.4 - 0.2, [0.04045, np.nextafter(0.04045, 1.0), 0.0, -0.0,
                                                          1.0, np.inf, -np.inf, np.nan, 1e300]])
    with np.errstate(over="ignore"):
        want = srgb_to_linear(x)
    for nch, nc in ((1, 1), (3, 3), (4, 3), (4, 2)):
        m = x.size - x.size % nch
        arr = np.ascontiguousarray(x[:m].reshape(-1, nch))
        got = arr.copy()
        srgb_to_linear_inplace(got, nc)
        np.testing.assert_array_equal(got[:, nc:], arr[:, nc:])           # the rest untouched
        expect = want[:m].reshape(-1, nch)[:, :nc]
        # the same operations: identical bits below the threshold, and the same pow above it
        # (numpy and numba both call the C library's pow here: bit-identical on this platform; at
        # most one ulp apart where numpy brings its own vectorised pow)
        low = ~(arr[:, :nc] > 0.04045)
        np.testing.assert_array_equal(got[:, :nc][low], expect[low])
        np.testing.assert_array_max_ulp(got[:, :nc][~low], expect[~low], maxulp=1)
    with pytest.raises(ValueError):
        srgb_to_linear_inplace(np.zeros((3, 3), np.float32), 3)


def test_texture_lookup_decodes_like_srgb_to_linear(tmp_path):
    """TextureCache.lookup on an sRGB image: the compiled decode gives srgb_to_linear of the
    linear (undecoded) lookup."""
    import OpenImageIO as oiio
    rng = np.random.default_rng(7)
    img = (rng.random((16, 16, 4)) * 255).astype(np.uint8)
    path = str(tmp_path / "tex.png")
    out = oiio.ImageOutput.create(path)
    out.open(path, oiio.ImageSpec(16, 16, 4, "uint8"))
    out.write_image(img)
    out.close()
    uv = rng.random((5000, 2)) * 3 - 1
    duv = rng.random((5000, 4)) * 0.2
    srgb = TextureCache(colorspace="SRGB")
    lin = TextureCache(colorspace="LINEAR")
    for nc in (3, 4):
        got = srgb.lookup(path, uv, nchannels=nc, duv=duv)
        raw = lin.lookup(path, uv, nchannels=nc, duv=duv)
        assert got.shape == (5000, nc)
        c = min(nc, 3)
        np.testing.assert_array_max_ulp(got[:, :c], srgb_to_linear(raw[:, :c]), maxulp=1)
        np.testing.assert_array_equal(got[:, c:], raw[:, c:])


def _full_order(em):
    """front_to_back_order as one nine-key lexsort (its definition)."""
    c = em.color
    return np.lexsort((c[:, 2], c[:, 1], c[:, 0], em.coverage, em.time, em.obj, em.layer, em.depth, em.sample))


def test_front_to_back_order_is_the_nine_key_lexsort():
    rng = np.random.default_rng(11)
    for n, n_samples, n_depths in ((1, 1, 1), (200, 20, 3), (30000, 5000, 7), (30000, 300, 2000)):
        em = EmittedSet(sample=rng.integers(0, n_samples, n).astype(np.int64),
                        depth=rng.integers(0, n_depths, n) * 0.5 + 1.0,
                        coverage=rng.integers(0, 3, n) / 2.0,
                        color=rng.integers(0, 2, (n, 3)).astype(np.float64),
                        layer=rng.integers(0, 2, n).astype(np.int32), obj=rng.integers(0, 2, n).astype(np.int32),
                        time=rng.integers(0, 3, n).astype(np.float64))
        np.testing.assert_array_equal(front_to_back_order(em), _full_order(em))


def _em(rng, n, n_samples, depths, layers, objs, times, coverages=(0.0, 0.5, 1.0), colors=(0.0, 1.0)):
    pick = lambda vals, size: np.asarray(vals)[rng.integers(0, len(vals), size)]
    return EmittedSet(sample=rng.integers(0, n_samples, n).astype(np.int64), depth=pick(depths, n).astype(np.float64),
                      coverage=pick(coverages, n).astype(np.float64),
                      color=pick(colors, (n, 3)).astype(np.float64),
                      layer=pick(layers, n).astype(np.int32), obj=pick(objs, n).astype(np.int32),
                      time=pick(times, n).astype(np.float64))


@pytest.mark.parametrize("case", ["flat", "layers", "edge_ints", "signed_zeros", "all_tied", "few_ties"])
def test_tied_runs_order_is_the_nine_key_lexsort(case):
    """The tied runs of equal (sample, depth) ordered by the packed (run, layer, object) key and time,
    then coverage and colour where those tie too: the nine-key lexsort's permutation itself, on input
    where (nearly) every fragment ties, with edge values of every key."""
    rng = np.random.default_rng(hash(case) % (1 << 32))
    big = np.iinfo(np.int32)
    n = 20000
    if case == "flat":           # one object at one depth (the accuracy report's square)
        em = _em(rng, n, 4000, [5.0], [1], [0], rng.integers(0, 50, 60) * 0.125)
    elif case == "layers":
        em = _em(rng, n, 500, [1.0, 2.0], [-1, 0, 3, 4], [0, 1, 2, 7], [0.0, 0.5, 1.0])
    elif case == "edge_ints":     # layer and object numbers at the ends of int32: the packed key cannot fit
        em = _em(rng, n, 300, [2.0], [big.min, big.max, 0], [big.min, -1, big.max], [0.0, 1.0])
    elif case == "signed_zeros":  # -0.0 == 0.0 for every float key, as np.lexsort has it
        em = _em(rng, n, 200, [0.0, -0.0, 1.0], [0, 1], [0, 1], [0.0, -0.0, np.finfo(float).tiny, 1.0],
                 coverages=(0.0, -0.0, 1.0), colors=(0.0, -0.0, 5e-324, 1e300))
    elif case == "all_tied":      # every key equal: the input order
        em = _em(rng, n, 1, [3.0], [2], [5], [0.25], coverages=(0.5,), colors=(0.25,))
    else:
        em = _em(rng, n, 20000, rng.random(50), [0, 1], [0, 1, 2], rng.random(1000))
    np.testing.assert_array_equal(front_to_back_order(em), _full_order(em))
    if case == "all_tied":
        np.testing.assert_array_equal(front_to_back_order(em), np.arange(n))
