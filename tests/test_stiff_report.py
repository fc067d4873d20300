"""Stiff cases of the accuracy report (docs/ACCURACY.md) that no other test covered: coincident
objects through the whole renderer, and motion of hundreds of pixels per TAO interval.  The
constructions are bench/accuracy.py's own, so the report and the test measure the same thing."""
import numpy as np

from motion_effects.bench.accuracy import fast_motion_coverage, sliding_square_render
from motion_effects.effects import builtin  # noqa: F401  (registers the built-in effects)


def test_coincident_objects_count_once():
    # two identical sliding squares (different colours) in the same place: visibility is per pixel
    # sample and time bin across objects with the lower object index winning a depth tie, so the
    # box blur's alpha is one object's (time inside) / window, not twice it, and the colour is the
    # first object's alone
    alone, expect = sliding_square_render()
    both, expect2 = sliding_square_render(extra_objects=[(0.1, 0.9, 0.3)])
    assert np.array_equal(expect, expect2) and expect.max() == 0.5
    a = both["Combined"][:, :, 3]
    assert np.abs(a - expect).max() < 1e-12
    np.testing.assert_allclose(both["Combined"][:, :, :3], expect[:, :, None] * np.array([2.0, 1.0, 0.5]),
                               rtol=0, atol=1e-12)
    assert np.abs(both["Combined"] - alone["Combined"]).max() < 1e-12


def test_extremely_fast_motion_exact_coverage():
    # the square crosses ~920 pixels in one frame (two TAO intervals of ~460 pixels each): every
    # pixel on its path is covered for exactly width / speed = 2 / 36 frame, none is skipped
    err, cov = fast_motion_coverage(1024)
    assert err < 1e-12
    assert np.count_nonzero(cov > 0) > 900
    assert np.all(cov <= 2.0 / 36.0 + 1e-12)
