"""Sample-time selection (paper §4.1): windows, uniform and adaptive placement, static/rigid detection.

Adaptive placement is checked against the exact turning angle of a vertex on a circle: for samples at
rotation angles th_{i-1} < th_i < th_{i+1} the chords turn by (th_{i+1} - th_{i-1}) / 2 at sample i.
"""
import math

import numpy as np
import pytest

from motion_effects.tao.motion import MotionData
from motion_effects.tao.sampling import (adaptive_times, classify_motion, merge_windows, reduce_static,
                                         rigid_matrices, uniform_times)


def circle(omega_deg, radius=1.0, center=(0.0, 0.0, 0.0)):
    """positions_at callback: one vertex rotating about z at omega degrees per frame."""
    w = math.radians(omega_deg)
    calls = []

    def positions_at(t):
        calls.append(np.array(t))
        p = np.zeros((t.shape[0], 1, 3))
        p[:, 0, 0] = center[0] + radius * np.cos(w * t)
        p[:, 0, 1] = center[1] + radius * np.sin(w * t)
        p[:, 0, 2] = center[2]
        return p
    positions_at.calls = calls
    return positions_at


def test_merge_windows_sorts_and_merges_overlapping_and_touching():
    assert merge_windows([(3, 4), (0, 1), (0.5, 2), (2, 2.5)]) == [(0.0, 2.5), (3.0, 4.0)]
    assert merge_windows([(1, 5), (2, 3)]) == [(1.0, 5.0)]
    assert merge_windows([(2, 2)]) == [(2.0, 2.0)]
    assert merge_windows([]) == []
    # the one union: empty ranges raise (naming what) or, asked to, are dropped
    assert merge_windows([(3, 1), (0, 1)], empty="drop") == [(0.0, 1.0)]
    with pytest.raises(ValueError, match="object 'Ball': windows: range \\(3.0, 1.0\\) has hi < lo"):
        merge_windows([(3, 1)], what="object 'Ball': windows")


@pytest.mark.parametrize("bad, msg", [([(2, 1)],"hi < lo"), ([(0, float("nan"))], "not finite"),
                                      ([(0, 1, 2)], "pair"), (None, "None")])
def test_merge_windows_rejects_bad_ranges(bad, msg):
    with pytest.raises(ValueError, match=msg):
        merge_windows(bad)


def test_uniform_times_single_range_exact():
    t = uniform_times([(0, 10)], 11)
    np.testing.assert_array_equal(t, np.arange(11.0))
    t = uniform_times([(0.1, 0.7)], 7)
    assert t[0] == 0.1 and t[-1] == 0.7 and t.shape == (7,)


def test_uniform_times_distributes_by_length_with_both_ends():
    # lengths 1 and 2, 8 samples = 6 intervals: 2 and 4 (largest remainder)
    t = uniform_times([(2, 4), (0, 1)], 8)
    np.testing.assert_array_equal(t, [0, 0.5, 1, 2, 2.5, 3, 3.5, 4])


def test_uniform_times_zero_length_range_gets_one_sample():
    np.testing.assert_array_equal(uniform_times([(5, 5)], 1), [5.0])
    np.testing.assert_array_equal(uniform_times([(5, 5), (0, 1)], 3), [0, 1, 5])


def test_uniform_times_too_few_samples_is_an_error():
    with pytest.raises(ValueError, match="at least 4"):
        uniform_times([(0, 1), (2, 3)], 3)
    with pytest.raises(ValueError, match="empty"):
        uniform_times([], 3)


def test_adaptive_linear_and_static_motion_keep_only_range_ends():
    def linear(t):
        p = np.zeros((t.shape[0], 2, 3))
        p[:, 0, 0] = 3.0 * t          # moving on a straight line
        p[:, 1] = (1.0, 2.0, 3.0)     # static vertex: zero-length steps count as alpha = 0
        return p
    np.testing.assert_array_equal(adaptive_times([(0, 63)], linear), [0.0, 63.0])
    np.testing.assert_array_equal(adaptive_times([(0, 4), (10, 12)], linear, n_candidates=16),
                                  [0.0, 4.0, 10.0, 12.0])


def test_adaptive_refines_fast_rotation_to_exact_half_spacing():
    # candidates 0..8 step 1 at 15 deg/frame: alpha = 15 deg > 10 everywhere; one split of every
    # interval gives alpha = 7.5 deg, inside [1, 10], so placement stops at step 0.5
    f = circle(15.0)
    t = adaptive_times([(0, 8)], f, n_candidates=9)
    np.testing.assert_allclose(t, np.arange(0, 8.5, 0.5), rtol=0, atol=0)


def test_adaptive_respects_max_samples_largest_alpha_then_earliest():
    t = adaptive_times([(0, 8)], circle(15.0), n_candidates=9, max_samples=12)
    np.testing.assert_array_equal(t, [0, 0.5, 1, 1.5, 2, 2.5, 3, 4, 5, 6, 7, 8])


def test_adaptive_coarsens_slow_rotation_and_keeps_every_alpha_above_threshold():
    omega = 0.3
    f = circle(omega)
    t = adaptive_times([(0, 63)], f, n_candidates=64)
    assert t[0] == 0 and t[-1] == 63 and np.all(np.diff(t) > 0)
    assert len(t) < 64
    alpha = (t[2:] - t[:-2]) * omega / 2            # exact turning angle, degrees
    assert np.all(alpha >= 1.0 - 1e-9)
    assert np.all(alpha <= 10.0)
    # every time is one of the candidates (coarsening only removes); deterministic
    assert np.all(np.isin(t, np.arange(64.0)))
    np.testing.assert_array_equal(t, adaptive_times([(0, 63)], circle(omega), n_candidates=64))


def test_adaptive_ranges_are_refined_independently():
    t = adaptive_times([(10, 14), (0, 4)], circle(15.0), n_candidates=10)
    # 10 candidates over lengths 4 + 4: 5 per range at step 1; both refined to step 0.5
    np.testing.assert_allclose(t, np.r_[np.arange(0, 4.5, 0.5), np.arange(10, 14.5, 0.5)], rtol=0, atol=0)


def test_adaptive_vertex_subset_ignores_other_vertices():
    circ = circle(15.0)

    def two(t):
        p = np.zeros((t.shape[0], 2, 3))
        p[:, 0] = circ(t)[:, 0]
        p[:, 1, 0] = np.abs(t - 4.3)   # a kink the subset does not look at
        return p
    t = adaptive_times([(0, 8)], two, n_candidates=9, vertex_subset=[0])
    np.testing.assert_allclose(t, np.arange(0, 8.5, 0.5), rtol=0, atol=0)


def test_adaptive_kink_terminates_and_concentrates_samples_at_the_corner():
    def kink(t):
        p = np.zeros((t.shape[0], 1, 3))
        p[:, 0, 0] = t
        p[:, 0, 1] = np.abs(t - 4.3)   # 90 degree corner at t = 4.3
        return p
    t = adaptive_times([(0, 8)], kink, n_candidates=9, max_samples=256)
    assert len(t) < 60
    assert t[0] == 0 and t[-1] == 8 and np.all(np.diff(t) > 0)
    near = t[np.abs(t - 4.3) < 0.5]
    assert len(near) >= 8
    assert np.min(np.abs(t - 4.3)) < 1.0 / 256 * 2


def test_adaptive_bad_callback_and_parameters():
    with pytest.raises(ValueError, match="must return"):
        adaptive_times([(0, 1)], lambda t: np.zeros((3, 1, 3)))
    with pytest.raises(ValueError, match="NaN"):
        adaptive_times([(0, 1)], lambda t: np.full((t.shape[0], 1, 3), np.nan))
    with pytest.raises(ValueError, match="coarsen_deg < refine_deg"):
        adaptive_times([(0, 1)], circle(1.0), coarsen_deg=10, refine_deg=5)
    with pytest.raises(ValueError, match="max_samples"):
        adaptive_times([(0, 1)], circle(1.0), n_candidates=300)


def _rot(axis, ang):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(ang) * k + (1 - math.cos(ang)) * k @ k


def _rigid_case(scale=None):
    rng = np.random.default_rng(1)
    local = rng.normal(size=(20, 3))
    mats = np.zeros((5, 4, 4))
    for i in range(5):
        r = _rot((1, 2, 3), 0.4 * i)
        if scale is not None:
            r = r @ np.diag(scale[i])
        mats[i, :3, :3] = r
        mats[i, :3, 3] = (i, -2 * i, 100.0)
        mats[i, 3, 3] = 1
    pos = np.einsum("tij,vj->tvi", mats[:, :3, :3], local) + mats[:, None, :3, 3]
    return local, mats, pos


def test_rigid_matrices_recover_the_true_transforms():
    local, mats, pos = _rigid_case()
    m = rigid_matrices(local, pos)
    np.testing.assert_allclose(m, mats, atol=1e-12)
    assert classify_motion(pos, local) == "RIGID"
    assert classify_motion(pos) == "RIGID"            # rigid relative to the first sample


def test_rigid_matrices_with_animated_scale_use_an_affine_fit():
    local, mats, pos = _rigid_case(scale=[(1, 1, 1), (2, 1, 1), (1, 3, 1), (1, 1, 0.5), (2, 2, 2)])
    np.testing.assert_allclose(rigid_matrices(local, pos), mats, atol=1e-11)


def test_rigid_planar_mesh_and_deforming_mesh():
    sq = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    pos = np.stack([sq @ _rot((0, 1, 0), a).T + (a, 0, 0) for a in (0.0, 0.5, 1.0)])
    m = rigid_matrices(sq, pos)
    assert m is not None
    np.testing.assert_allclose(np.einsum("tij,vj->tvi", m[:, :3, :3], sq) + m[:, None, :3, 3], pos, atol=1e-12)
    bent = pos.copy()
    bent[1, 0, 2] += 0.01
    assert rigid_matrices(sq, bent) is None
    assert classify_motion(bent) == "DEFORMING"


def test_classify_static_within_tolerance():
    p = np.tile(np.array([[1e6, 2.0, 3.0], [0.0, 1.0, 0.0]]), (4, 1, 1))
    assert classify_motion(p) == "STATIC"
    p[2, 1, 0] += 1e-7            # 1e-13 of the coordinate scale 1e6: still static
    assert classify_motion(p) == "STATIC"
    p[2, 1, 0] += 1.0
    assert classify_motion(p) != "STATIC"


def test_reduce_static_keeps_one_sample_and_leaves_moving_objects():
    faces = [[0, 1, 2]]
    pos = np.tile(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float), (4, 1, 1))
    m = MotionData("Still", faces, [1.0, 2.0, 3.0, 4.0], pos, normals=np.tile([0, 0, 1.0], (4, 3, 1)))
    r = reduce_static(m)
    assert r.n_samples == 1 and r.is_static
    np.testing.assert_array_equal(r.times, [1.0])
    np.testing.assert_array_equal(r.positions[0], pos[0])
    assert r.normals.shape == (1, 3, 3)
    moving = pos.copy()
    moving[3, 0, 0] = 0.5
    m2 = MotionData("Moving", faces, [1.0, 2.0, 3.0, 4.0], moving)
    assert reduce_static(m2) is m2


def test_reduce_static_keeps_a_rigid_object_in_the_rigid_form():
    local = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    mats = np.tile(np.eye(4), (4, 1, 1))
    mats[:, :3, 3] = (2.0, -1.0, 0.5)                       # placed, not moving
    m = MotionData.rigid("Still", [[0, 1, 2]], [1.0, 2.0, 3.0, 4.0], local, mats,
                         local_normals=np.tile([0, 0, 1.0], (3, 1)), uvs=np.zeros((1, 3, 2)))
    r = reduce_static(m)
    assert r.is_rigid and r.n_samples == 1 and r.matrices.shape == (1, 4, 4)
    np.testing.assert_array_equal(r.positions, m.positions[:1])
    np.testing.assert_array_equal(r.normals, m.normals[:1])
    np.testing.assert_array_equal(r.local_positions, local)
    assert r.uvs is m.uvs
    mats[3, :3, 3] += (0.0, 0.0, 1.0)
    moving = MotionData.rigid("Moving", [[0, 1, 2]], [1.0, 2.0, 3.0, 4.0], local, mats)
    assert reduce_static(moving) is moving


def test_adaptive_min_samples_stops_coarsening():
    def linear(t):
        p = np.zeros((t.shape[0], 1, 3))
        p[:, 0, 0] = t
        return p
    t = adaptive_times([(0, 9)], linear, n_candidates=10, min_samples=6)
    assert len(t) == 6 and t[0] == 0 and t[-1] == 9
    assert np.all(np.isin(t, np.arange(10.0)))


def test_adaptive_too_few_candidates_still_gets_every_range_end():
    t = adaptive_times([(0, 1), (3, 4), (6, 6)], circle(0.1), n_candidates=2)
    np.testing.assert_array_equal(t, [0, 1, 3, 4, 6])
    with pytest.raises(ValueError, match="raise max_samples"):
        adaptive_times([(0, 1), (3, 4)], circle(0.1), n_candidates=2, max_samples=3, min_samples=2)
