"""effects/shade_kernels.py against the numpy formulas of effects/shade.py they replace, bit for bit
(sign of zero included), on random input with edge values (zeros, -0.0, NaN, inf, tiny and huge)."""
from __future__ import annotations

import numpy as np
import pytest

from motion_effects.effects import shade_kernels as K


def _unit_numpy(v):
    n = np.sqrt(np.einsum("...i,...i->...", v, v))
    with np.errstate(divide="ignore"):
        inv = np.where(n > 0, 1.0 / n, 0.0)
    return v * inv[..., None], n


def _rows(rng, n, edges=True):
    v = rng.standard_normal((n, 3)) * 10.0 ** rng.integers(-6, 6, (n, 3))
    if edges and n >= 8:
        v[0] = 0.0
        v[1] = (-0.0, 0.0, -0.0)
        v[2] = (np.nan, 1.0, 0.0)
        v[3] = (np.inf, 0.0, 1.0)
        v[4] = (1e-200, -1e-200, 0.0)
        v[5] = (1e200, 1e200, -1e200)
        v[6] = (0.0, -1.0, 0.0)
        v[7] = (-0.0, 0.0, 2.0)
    return v


def _same(got, want):
    got, want = np.asarray(got), np.asarray(want)
    assert got.shape == want.shape and got.dtype == want.dtype
    np.testing.assert_array_equal(got, want)
    assert np.array_equal(np.signbit(got), np.signbit(want))


SIZES = [1, 2, 3, 5, 7, 8, 9, 64, 1001, 40000]


@pytest.mark.parametrize("n", SIZES)
def test_unit_rows_are_shades_unit(n):
    rng = np.random.default_rng(n)
    v = _rows(rng, n)
    assert K.contiguous_rows(v)
    with np.errstate(invalid="ignore", over="ignore"):
        want = _unit_numpy(v)
    got = K.unit_rows(v)
    _same(got[0], want[0])
    _same(got[1], want[1])


def test_contiguous_rows_refuses_other_layouts():
    v = np.zeros((4, 6))
    assert not K.contiguous_rows(v[:, ::2])
    assert not K.contiguous_rows(np.zeros((4, 3), np.float32))
    assert not K.contiguous_rows(np.broadcast_to(np.zeros(3), (4, 3)))
    assert not K.contiguous_rows(np.zeros((4, 2)))
    assert K.contiguous_rows(np.zeros((0, 3)))


@pytest.mark.parametrize("n", SIZES)
def test_view_dirs_are_unit_of_the_difference(n):
    rng = np.random.default_rng(100 + n)
    p = _rows(rng, n)
    origin = np.array([0.5, -3.0, 7.25])
    with np.errstate(invalid="ignore", over="ignore"):
        want = _unit_numpy(origin - p)[0]
        strided = np.repeat(p, 2, axis=0)[::2]           # positions of any layout
        got = K.view_dirs(origin, p)
        got_s = K.view_dirs(origin, strided)
    _same(got, want)
    _same(got_s, want)


@pytest.mark.parametrize("n", SIZES)
def test_dot_rows_are_einsum(n):
    rng = np.random.default_rng(200 + n)
    a, b = _rows(rng, n), _rows(rng, n)[::-1].copy()
    with np.errstate(invalid="ignore", over="ignore"):
        _same(K.dot_rows(a, b), np.einsum("ij,ij->i", a, b))


def _light_numpy(nrm, l, v):
    cos_nl = np.einsum("ij,ij->i", nrm, l)
    h, _ = _unit_numpy(l + v)
    return cos_nl, np.einsum("ij,ij->i", nrm, h), np.einsum("ij,ij->i", h, v)


@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("one", [True, False])
def test_light_terms_are_shades_dots(n, one):
    rng = np.random.default_rng(300 + n + one)
    with np.errstate(invalid="ignore", over="ignore"):
        nrm = _unit_numpy(_rows(rng, n))[0]
        v = _unit_numpy(_rows(rng, n, edges=False))[0]
        if one:        # a sun: its one direction broadcast, as shade.light_irradiance returns it
            l = np.broadcast_to(_unit_numpy(np.array([0.3, 0.5, -0.8]))[0], (n, 3))
        else:
            l = _unit_numpy(_rows(rng, n))[0]
        want = _light_numpy(nrm, l, v)
        got = K.light_terms(nrm, l, v)
    for g, w in zip(got, want):
        _same(g, w)


@pytest.mark.parametrize("n", SIZES)
def test_add_lobes_is_the_masked_sum(n):
    rng = np.random.default_rng(400 + n)
    out = rng.random((n, 3))
    out[rng.random((n, 3)) < 0.1] = -0.0
    e = rng.random((n, 3)) * 3.0
    e[rng.random((n, 3)) < 0.1] = 0.0
    cos_nl = rng.standard_normal(n)
    cos_nl[rng.random(n) < 0.1] = 0.0
    lit = cos_nl > 0.0
    f = rng.random((n, 3))
    f[rng.random((n, 3)) < 0.05] = np.inf
    with np.errstate(divide="ignore", invalid="ignore"):
        want = out + np.where(lit[:, None], e / np.where(lit, cos_nl, 1.0)[:, None] * f, 0.0)
        got = out.copy()
        K.add_lobes(got, lit, e, cos_nl, f)
    _same(got, want)
