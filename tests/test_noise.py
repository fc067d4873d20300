"""effects/noise.py: deterministic, bounded, continuous, seed- and time-dependent."""
import subprocess
import sys

import numpy as np
import pytest

from motion_effects.effects import noise

PTS = np.random.default_rng(7).uniform(-40.0, 40.0, (20000, 3))


def test_noise_is_deterministic_across_calls_and_processes():
    a = noise.noise3(PTS, 1.7, seed=3)
    b = noise.noise3(PTS.copy(), 1.7, seed=3)
    assert np.array_equal(a, b)
    # A fresh interpreter (new hash salt, new numpy state) gives bit-identical values.
    code = ("import numpy as np, sys; sys.path.insert(0, 'tests'); import conftest; "
            "from motion_effects.effects import noise; "
            "p = np.array([[0.3, -1.2, 5.5], [100.25, 3.0, -7.75]]); "
            "print(repr(noise.noise3(p, 1.7, 3).tolist()), repr(noise.noise4(p, [0.5, 9.0], 2.0, 0.5, 11).tolist()))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=str(
        __import__("pathlib").Path(__file__).resolve().parents[1]))
    assert out.returncode == 0, out.stderr
    p = np.array([[0.3, -1.2, 5.5], [100.25, 3.0, -7.75]])
    mine = repr(noise.noise3(p, 1.7, 3).tolist()) + " " + repr(noise.noise4(p, [0.5, 9.0], 2.0, 0.5, 11).tolist())
    assert out.stdout.strip() == mine


def test_noise_range_and_lattice_values():
    for v in (noise.noise3(PTS, 1.0, 0), noise.noise4(PTS, PTS[:, 0], 0.7, 1.3, 5),
              noise.fbm3(PTS, 0.5, 1, octaves=5), noise.fbm4(PTS, 2.0, 0.5, 1.0, 2, octaves=3)):
        assert np.all((v >= 0.0) & (v <= 1.0))
        assert v.std() > 0.03  # it actually varies
        assert abs(v.mean() - 0.5) < 0.05
    # The mapping to [0, 1] relies on the sqrt(N)/2 bound of unit-gradient noise: the raw signed
    # noise must respect it (the final clip is only for rounding), and reach a good part of it.
    for dim in (3, 4):
        q = np.random.default_rng(dim).uniform(-30, 30, (50000, dim))
        raw = noise._gradient_noise(q, 3)
        assert np.max(np.abs(raw)) <= np.sqrt(dim) / 2
        assert np.max(np.abs(raw)) > 0.5 * np.sqrt(dim) / 2
    # Gradient noise vanishes on the lattice: exactly 0.5 there.
    lattice = np.array([[0, 0, 0], [3, -2, 7], [-100, 5, 1]], float)
    assert np.array_equal(noise.noise3(lattice, 1.0, 9), [0.5, 0.5, 0.5])
    assert np.array_equal(noise.noise4(lattice, [1.0, -3.0, 0.0], 1.0, 1.0, 9), [0.5, 0.5, 0.5])


def test_noise_depends_on_seed_and_time_and_is_continuous():
    a = noise.noise3(PTS, 1.0, 0)
    assert np.mean(np.abs(a - noise.noise3(PTS, 1.0, 1))) > 0.03
    t0 = noise.noise4(PTS, 0.3, 1.0, 1.0, 0)
    assert np.mean(np.abs(t0 - noise.noise4(PTS, 2.3, 1.0, 1.0, 0))) > 0.03
    # C1 interpolant with unit gradients: |grad| <= some small constant, so a 1e-6 step changes < 1e-5.
    step = noise.noise3(PTS + 1e-6, 1.0, 0)
    assert np.max(np.abs(step - a)) < 1e-5
    assert np.max(np.abs(noise.noise4(PTS, 0.3 + 1e-6, 1.0, 1.0, 0) - t0)) < 1e-5
    # scale is a frequency: noise3(p, s) == noise3(p * s, 1)
    assert np.array_equal(noise.noise3(PTS, 2.0, 4), noise.noise3(PTS * 2.0, 1.0, 4))


def test_noise_bad_input_is_reported():
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        noise.noise3(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="finite"):
        noise.noise3(np.array([[np.nan, 0, 0]]))
    with pytest.raises(ValueError, match="octaves"):
        noise.fbm3(PTS[:3], octaves=0)
