"""effects/bsdf_kernels.py: the compiled dielectric passes of the Principled BSDF give the numbers
effects/bsdf.py's numpy gives (its set-up, direct light and ambient parts; and SHADE through them),
on random input with edge values, for every case the compiled path takes."""
from __future__ import annotations

import itertools

import numpy as np
import pytest

from motion_effects.effects import bsdf
from motion_effects.effects.bsdf import Principled
from motion_effects.effects.scene import Light, Material
from motion_effects.effects.shade import shade
from motion_effects.tao.camera import Camera, look_at, perspective_frame
from motion_effects.tao.soa import Fragments

N = 3000
EDGES = np.array([0.0, -0.0, 1.0, -1.0, 1.5, -0.3, 1e-300, 0.5, 1.0 - 1e-16, 2e-6])


def _inputs(seed):
    rng = np.random.default_rng(seed)
    mu = rng.random(N) * 1.2 - 0.1
    cos_nl = rng.random(N) * 2.0 - 1.0
    cos_nh = rng.random(N) * 2.4 - 1.2
    cos_hv = rng.random(N) * 2.0 - 1.0
    for a in (mu, cos_nl, cos_nh, cos_hv):
        a[:EDGES.size] = rng.permutation(EDGES)
    base = rng.random((N, 3)) * 1.2 - 0.1
    return mu, cos_nl, cos_nh, cos_hv, base


def _both(monkeypatch, mu, base, cosines, **par):
    out = []
    for compiled in (True, False):
        monkeypatch.setattr(bsdf, "COMPILED", compiled)
        b = Principled(mu, base, **par)
        d, g = b.ambient_parts()
        out.append((b._fast, b.mu, b.diffuse, b.direct(*cosines), d, g))
    return out


CASES = list(itertools.product((0.0, 0.001, 0.3, 0.5, 1.0),                # roughness (0: the mirror limit)
                               (1.5, 0.7, 3.0),                            # IOR
                               (0.5, 0.2, 1.0, 3.0),                       # Specular IOR Level
                               ((1.0, 1.0, 1.0), (0.2, 0.8, 1.5)),         # Specular Tint
                               (0.0, 0.4),                                 # Transmission
                               (True, False)))                             # Multiscatter GGX


@pytest.mark.parametrize("rough,ior,level,tint,transmission,multiscatter", CASES[::3] + CASES[1::7])
def test_compiled_dielectric_is_the_numpy_bsdf(monkeypatch, rough, ior, level, tint, transmission, multiscatter):
    mu, cos_nl, cos_nh, cos_hv, base = _inputs(int(rough * 1000 + ior * 10 + level))
    for b in (base, base[7]):                      # per fragment (a texture) and one colour
        (fast, *got), (slow, *want) = _both(monkeypatch, mu, b, (cos_nl, cos_nh, cos_hv), roughness=rough,
                                             ior=ior, specular_level=level, specular_tint=tint,
                                             transmission=transmission, multiscatter=multiscatter)
        assert fast and not slow
        for x, y in zip(got, want):
            np.testing.assert_array_equal(x, np.broadcast_to(y, np.shape(x)))


@pytest.mark.parametrize("par", [dict(metallic=0.3), dict(roughness=np.linspace(0, 1, N)), dict(ior=1.0),
                                 dict(specular_level=0.0), dict(specular_tint=np.ones((N, 3)))])
def test_other_cases_keep_the_numpy_bsdf(monkeypatch, par):
    """A metal part, parameters per fragment, no specular layer, a tint per fragment: numpy, as before."""
    mu, cos_nl, cos_nh, cos_hv, base = _inputs(1)
    (fast, *got), (slow, *want) = _both(monkeypatch, mu, base, (cos_nl, cos_nh, cos_hv), **par)
    assert not fast and not slow
    for x, y in zip(got, want):
        np.testing.assert_array_equal(x, y)


def test_a_nan_view_cosine_keeps_the_numpy_bsdf(monkeypatch):
    mu, *_, base = _inputs(2)
    mu[5] = np.nan
    errors = []
    for compiled in (True, False):
        monkeypatch.setattr(bsdf, "COMPILED", compiled)
        with pytest.raises(IndexError) as err:      # numpy's table read at a NaN index, both ways
            Principled(mu, base)
        errors.append(type(err.value))
    assert errors[0] is errors[1]


def test_shade_with_the_compiled_bsdf_is_numpys(monkeypatch):
    """SHADE of fragments on a sphere under a sun, a point light and the world, textured-like base
    colour per fragment and a constant one: the compiled BSDF changes no number."""
    rng = np.random.default_rng(4)
    n = 4000
    normal = rng.normal(size=(n, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    f = Fragments.empty(n)
    f.facing[:] = np.where(rng.random(n) < 0.2, -1, 1)
    f.position = normal * 1.0
    f.normal = normal
    cam = Camera(look_at((0.0, 0.0, 5.0), (0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0)), 4, 4, perspective_frame(4, 4))
    lights = [Light("SUN", direction=(0.3, -0.2, -0.9), energy=3.0),
              Light("POINT", position=(2.0, 1.0, 3.0), energy=100.0)]
    for mat in (Material(base_color=(0.8, 0.3, 0.1), roughness=0.4),
                Material(base_color=(0.2, 0.5, 0.9), roughness=0.5, ior=1.45, specular=0.7,
                         specular_tint=(1.0, 0.9, 0.8))):
        outs = []
        for compiled in (True, False):
            monkeypatch.setattr(bsdf, "COMPILED", compiled)
            outs.append(shade(f, mat, lights, (0.05, 0.05, 0.06), cam))
        np.testing.assert_array_equal(outs[0], outs[1])
        assert np.all(np.isfinite(outs[0])) and outs[0].max() > 0
