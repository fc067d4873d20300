"""Camera: frames, transforms, pixel samples and the homogeneous convention (DESIGN.md §3)."""
import numpy as np
import pytest

from motion_effects.tao.camera import Camera, look_at, ortho_frame, perspective_frame


def test_perspective_frame_matches_blender_sensor_fit_and_shift():
    # 50 mm lens, 36 mm sensor: half width 0.36 on z = -1; 16:9 gives half height 0.2025
    np.testing.assert_allclose(perspective_frame(1920, 1080), (-0.36, -0.2025, 0.36, 0.2025), rtol=1e-15)
    np.testing.assert_allclose(perspective_frame(1080, 1920), (-0.2025, -0.36, 0.2025, 0.36), rtol=1e-15)
    np.testing.assert_allclose(perspective_frame(1920, 1080, fit="VERTICAL"), (-0.64, -0.36, 0.64, 0.36),
                               rtol=1e-15)
    # shift is in units of the fitted frame dimension: the width 0.72 under AUTO here ...
    np.testing.assert_allclose(perspective_frame(1920, 1080, shift=(0.1, -0.5)),
                               (-0.288, -0.5625, 0.432, -0.1575), rtol=1e-14)
    # ... and the height 0.72 under VERTICAL on the same landscape image (not the larger width 1.28)
    np.testing.assert_allclose(perspective_frame(1920, 1080, fit="VERTICAL", shift=(0.1, -0.5)),
                               (-0.568, -0.72, 0.712, 0.0), rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(ortho_frame(100, 50, 4.0), (-2.0, -1.0, 2.0, 1.0), rtol=0)


def test_look_at_axes_and_camera_space():
    m = look_at((0.0, -10.0, 0.0), (0.0, 0.0, 0.0))
    np.testing.assert_allclose(m[:3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-15)
    cam = Camera(m, 4, 4, (-1, -1, 1, 1))
    np.testing.assert_allclose(cam.to_camera([0.0, 0.0, 0.0]), [0, 0, -10], atol=1e-14)
    np.testing.assert_allclose(cam.to_camera([1.0, 0.0, 2.0]), [1, 2, -10], atol=1e-14)
    # looking straight down the up axis uses the fallback
    m2 = look_at((0, 0, 5), (0, 0, 0))
    np.testing.assert_allclose(m2[:3, :3].T @ m2[:3, :3], np.eye(3), atol=1e-15)
    np.testing.assert_allclose(m2[:3, 2], [0, 0, 1], atol=1e-15)


def test_to_camera_is_exact_for_huge_coordinates():
    big = 2.0 ** 27
    m = np.eye(4)
    m[:3, 3] = (big + 0.5, -big, 3.0)
    cam = Camera(m, 2, 2, (-1, -1, 1, 1))
    np.testing.assert_array_equal(cam.to_camera([big + 0.75, -big + 1.0, 0.0]), [0.25, 1.0, -3.0])


def test_scale_is_removed_and_shear_rejected():
    m = look_at((1, 2, 3), (0, 0, 0))
    m[:3, :3] *= 2.5
    cam = Camera(m, 2, 2, (-1, -1, 1, 1))
    np.testing.assert_allclose(cam.rotation.T @ cam.rotation, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(cam.origin, [1, 2, 3])
    sheared = np.eye(4)
    sheared[0, 1] = 0.3
    with pytest.raises(ValueError, match="shear"):
        Camera(sheared, 2, 2, (-1, -1, 1, 1))


@pytest.mark.parametrize("kw, msg", [
    (dict(width=0), "resolution"), (dict(height=-3), "resolution"), (dict(samples=0), "samples"),
    (dict(frame=(1, -1, -1, 1)), "u1 > u0"), (dict(frame=(-1, -1, np.inf, 1)), "finite"),
    (dict(frame=(-1, 1)), r"\(u0, v0, u1, v1\)"), (dict(projection="PANO"), "PERSP"),
    (dict(clip_start=-1.0), "clip_start"), (dict(clip_start=5.0, clip_end=1.0), "clip_start"),
    (dict(matrix_world=np.zeros((4, 4))), "non-degenerate"),
    (dict(matrix_world=np.full((4, 4), np.nan)), "finite"),
])
def test_bad_camera_names_the_problem(kw, msg):
    args = dict(matrix_world=np.eye(4), width=4, height=3, frame=(-1, -1, 1, 1))
    args.update(kw)
    with pytest.raises(ValueError, match=msg):
        Camera(**args)


def test_pixel_centres_directions_and_row_order():
    cam = Camera(np.eye(4), 4, 2, (-2.0, -1.0, 2.0, 1.0))
    pos = cam.sample_positions()
    assert pos.shape == (8, 2)
    np.testing.assert_array_equal(pos[0], [0.5, 0.5])      # row 0 is the bottom row
    np.testing.assert_array_equal(pos[5], [1.5, 1.5])      # p = row * width + column
    d = cam.sample_directions()
    np.testing.assert_array_equal(d[0], [-1.5, -0.5, -1.0])
    np.testing.assert_array_equal(d[7], [1.5, 0.5, -1.0])
    # a point along each direction projects back onto its pixel sample
    np.testing.assert_allclose(cam.project(d * 3.0), pos, atol=1e-14)


def test_project_perspective_and_behind_the_eye():
    cam = Camera(np.eye(4), 1920, 1080, perspective_frame(1920, 1080))
    px = cam.project(np.array([[0.72, 0.0, -2.0], [0.0, 0.0, -5.0], [0.0, 0.0, 1.0]]))
    np.testing.assert_allclose(px[0], [1920.0, 540.0], atol=1e-9)
    np.testing.assert_allclose(px[1], [960.0, 540.0], atol=1e-9)
    assert not np.all(np.isfinite(px[2]))


def test_ortho_homogeneous_and_rays():
    m = np.eye(4)
    m[:3, 3] = (10.0, 0.0, 0.0)
    cam = Camera(m, 2, 1, (-1.0, -0.5, 1.0, 0.5), projection="ORTHO")
    h = cam.to_homogeneous(np.array([[0.3, 0.2, -7.0]]))
    np.testing.assert_array_equal(h, [[0.3, 0.2, -1.0]])
    np.testing.assert_allclose(cam.project(np.array([0.5, 0.0, -100.0])), [1.5, 0.5], atol=1e-15)
    o, d = cam.world_rays()
    np.testing.assert_allclose(o, [[9.5, 0.0, 0.0], [10.5, 0.0, 0.0]], atol=1e-15)
    np.testing.assert_allclose(d, [[0, 0, -1], [0, 0, -1]], atol=1e-15)
    # a persp camera's rays start at the eye with unit directions along D
    cam = Camera(m, 2, 1, (-1.0, -0.5, 1.0, 0.5))
    o, d = cam.world_rays()
    np.testing.assert_allclose(o, [[10, 0, 0], [10, 0, 0]], atol=0)
    np.testing.assert_allclose(d[0], np.array([-0.5, 0.0, -1.0]) / np.sqrt(1.25), atol=1e-15)
    assert cam.to_homogeneous(np.array([1.0, 2.0, -3.0])).tolist() == [1.0, 2.0, -3.0]


def test_stratified_samples_deterministic_and_in_their_strata():
    cam = Camera(np.eye(4), 3, 2, (-1, -1, 1, 1), samples=4, seed=11)
    off = cam.sample_offsets()
    assert off.shape == (6, 4, 2)
    cells = np.array([[0, 0], [0.5, 0], [0, 0.5], [0.5, 0.5]])
    assert np.all(off >= cells) and np.all(off < cells + 0.5)
    np.testing.assert_array_equal(off, Camera(np.eye(4), 3, 2, (-1, -1, 1, 1), samples=4, seed=11).sample_offsets())
    assert not np.array_equal(off, Camera(np.eye(4), 3, 2, (-1, -1, 1, 1), samples=4, seed=12).sample_offsets())
    assert cam.n_pixel_samples == 24
    pos = cam.sample_positions()
    # sample p = (row * width + column) * samples + s
    np.testing.assert_array_equal(pos[(1 * 3 + 2) * 4 + 3], [2.0, 1.0] + off[5, 3])
    # three samples on a 2x2 grid: rows = ceil(3 / 2)
    off3 = Camera(np.eye(4), 1, 1, (-1, -1, 1, 1), samples=3).sample_offsets()
    assert np.all(off3[0, 2] >= [0, 0.5]) and np.all(off3[0, 2] < [0.5, 1.0])
