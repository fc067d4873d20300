"""SHADE and image textures: exact values where the answer is known."""
import numpy as np
import pytest

from motion_effects.effects.scene import Light, Material
from motion_effects.effects.shade import shade, spot_mask
from motion_effects.effects.textures import TextureCache, TextureError, srgb_to_linear
from motion_effects.tao.camera import Camera, look_at, perspective_frame
from motion_effects.tao.soa import Fragments


def _camera(eye=(0.0, 0.0, 5.0)):
    return Camera(look_at(eye, (0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0)), 4, 4, perspective_frame(4, 4))


def _frags(positions, normals, uv=None):
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    f = Fragments.empty(p.shape[0])
    f.facing[:] = 1
    f.position = p
    f.normal = np.broadcast_to(np.asarray(normals, dtype=np.float64), p.shape).copy()
    if uv is not None:
        f.uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    return f


def test_emission_only_is_exactly_emission_times_strength():
    f = _frags([[0, 0, 0], [1, 2, 3]], [0, 0, 1])
    m = Material(base_color=(0.9, 0.1, 0.3), emission=(0.25, 0.5, 2.0), emission_strength=3.0, emission_only=True)
    lights = [Light("SUN", direction=(0, 0, -1), energy=5.0)]
    out = shade(f, m, lights, (0.7, 0.7, 0.7), _camera())
    assert np.array_equal(out, np.array([[0.75, 1.5, 6.0]] * 2))


def test_sun_lambert_at_normal_incidence():
    f = _frags([[0, 0, 0]], [0, 0, 1])
    m = Material(base_color=(0.5, 0.25, 1.0), specular=0.0)
    out = shade(f, m, [Light("SUN", direction=(0, 0, -1), energy=3.0, color=(1.0, 0.5, 2.0))], (0, 0, 0), _camera())
    np.testing.assert_allclose(out[0], np.array([0.5, 0.25 * 0.5, 1.0 * 2.0]) * 3.0 / np.pi, rtol=1e-15)


def test_sun_cosine_and_world_ambient_and_emission_add():
    f = _frags([[0, 0, 0]], [0, 0, 1])
    m = Material(base_color=(0.5, 0.5, 0.5), specular=0.0, emission=(0.1, 0.2, 0.3), emission_strength=2.0)
    d = np.array([0.0, -np.sin(np.pi / 3), -np.cos(np.pi / 3)])  # 60 degrees off the normal
    out = shade(f, m, [Light("SUN", direction=tuple(d), energy=2.0)], (0.2, 0.4, 0.6), _camera())
    expect = 0.5 * 2.0 * 0.5 / np.pi + 0.5 * np.array([0.2, 0.4, 0.6]) + np.array([0.2, 0.4, 0.6])
    np.testing.assert_allclose(out[0], expect, rtol=1e-14)


def test_point_light_inverse_square_in_blender_watts():
    f = _frags([[0, 0, 0]], [0, 0, 1])
    m = Material(base_color=(1.0, 1.0, 1.0), specular=0.0)
    out = shade(f, m, [Light("POINT", position=(0, 0, 2.0), energy=100.0)], (0, 0, 0), _camera())
    # I = P / 4 pi, E = I / d^2, L = E / pi
    np.testing.assert_allclose(out[0], 100.0 / (4 * np.pi) / 4.0 / np.pi, rtol=1e-14)


def test_back_face_is_shaded_like_the_front():
    m = Material(base_color=(1.0, 1.0, 1.0), specular=0.0)
    sun = [Light("SUN", direction=(0, 0, -1), energy=1.0)]
    front = shade(_frags([[0, 0, 0]], [0, 0, 1]), m, sun, (0, 0, 0), _camera())
    f = _frags([[0, 0, 0]], [0, 0, -1])
    f.facing[:] = -1
    back = shade(f, m, sun, (0, 0, 0), _camera())
    assert np.array_equal(front, back)


def test_spot_cone_mask():
    spot = Light("SPOT", position=(0, 0, 0), direction=(0, 0, -1), spot_size=np.pi / 2, spot_blend=0.0)
    dirs = np.array([[0, 0, -1.0], [np.sin(0.7), 0, -np.cos(0.7)], [np.sin(0.9), 0, -np.cos(0.9)]])
    assert np.array_equal(spot_mask(spot, dirs), [1.0, 1.0, 0.0])  # half angle pi/4 = 0.785


def test_unknown_light_type_is_named():
    with pytest.raises(ValueError, match="'LAMP'"):
        shade(_frags([[0, 0, 0]], [0, 0, 1]), Material(), [Light("LAMP")], (0, 0, 0), _camera())


def _write(path, pixels_top_first, fmt="float"):
    import OpenImageIO as oiio
    h, w, c = pixels_top_first.shape
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), oiio.ImageSpec(w, h, c, fmt))
    assert out.write_image(np.ascontiguousarray(pixels_top_first))
    out.close()


def test_texture_texel_centres_and_v_flip(tmp_path):
    # 4 x 2 image; file row 0 is the TOP row.  Texel (i, j) from the bottom-left has value i + 10 j.
    w, h = 4, 2
    img = np.zeros((h, w, 3), np.float32)
    for j in range(h):
        for i in range(w):
            img[h - 1 - j, i] = (i + 10 * j, 0.5, 0.25)
    path = tmp_path / "grid.exr"
    _write(path, img)
    tex = TextureCache()
    ii, jj = np.meshgrid(np.arange(w), np.arange(h))
    uv = np.stack([(ii.ravel() + 0.5) / w, (jj.ravel() + 0.5) / h], axis=1)
    got = tex.rgb(str(path), uv)
    np.testing.assert_allclose(got[:, 0], ii.ravel() + 10 * jj.ravel(), atol=1e-5)
    np.testing.assert_allclose(got[:, 1:], np.broadcast_to([0.5, 0.25], (uv.shape[0], 2)), atol=1e-6)
    # periodic wrap (Blender's REPEAT)
    np.testing.assert_allclose(tex.rgb(str(path), uv + 1.0)[:, 0], got[:, 0], atol=1e-4)


def test_8bit_texture_is_decoded_from_srgb(tmp_path):
    img = np.full((2, 2, 3), 128, np.uint8)
    path = tmp_path / "grey.png"
    _write(path, img, "uint8")
    got = TextureCache().rgb(str(path), np.array([[0.25, 0.25]]))
    np.testing.assert_allclose(got[0], srgb_to_linear(np.full(3, 128 / 255.0)), atol=1e-6)


def test_shade_uses_texture_by_uv(tmp_path):
    img = np.zeros((1, 2, 3), np.float32)
    img[0, 0] = (1.0, 0.0, 0.0)
    img[0, 1] = (0.0, 0.0, 1.0)
    path = tmp_path / "two.exr"
    _write(path, img)
    m = Material(base_color=(0.3, 0.3, 0.3), base_color_texture=str(path), specular=0.0)
    f = _frags([[0, 0, 0], [0, 0, 0]], [0, 0, 1], uv=[[0.25, 0.5], [0.75, 0.5]])
    out = shade(f, m, [], (1.0, 1.0, 1.0), _camera())
    np.testing.assert_allclose(out, [[1, 0, 0], [0, 0, 1]], atol=1e-6)


def test_missing_texture_names_the_file_and_falls_back(tmp_path):
    missing = str(tmp_path / "nope.png")
    with pytest.raises(TextureError, match="nope.png"):
        TextureCache().rgb(missing, np.zeros((1, 2)))
    m = Material(base_color=(0.3, 0.6, 0.9), base_color_texture=missing, specular=0.0)
    warnings = []
    out = shade(_frags([[0, 0, 0]], [0, 0, 1]), m, [], (1.0, 1.0, 1.0), _camera(), warnings=warnings)
    np.testing.assert_allclose(out[0], [0.3, 0.6, 0.9], rtol=1e-15)
    assert len(warnings) == 1 and "nope.png" in warnings[0]


def test_uv_footprint_of_a_square_seen_head_on():
    from motion_effects.effects.shade import uv_footprint
    from motion_effects.tao.camera import ortho_frame
    from motion_effects.tao.motion import MotionData
    base = np.array([[-2, -1, 0], [1, -1, 0], [1, 3, 0], [-2, 3, 0]], float)
    uvs = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], float)
    m = MotionData("sq", np.array([[0, 1, 2], [0, 2, 3]]), np.array([0.0, 1.0]),
                   np.stack([base, base + [0.5, 0, 0]]), uvs=uvs)
    for spp in (1, 4):
        cam = Camera(look_at((0, 0, 10), (0, 0, 0), up=(0, 1, 0)), 8, 8, ortho_frame(8, 8, 8.0),
                     projection="ORTHO", samples=spp)
        f = Fragments.empty(2)
        f.face[:] = (0, 1)
        f.time[:] = (0.25, 0.75)
        d = uv_footprint(f, m, cam)
        # one pixel = one unit; u = (x + 2) / 3, v = (y + 1) / 4 on both faces, at any time
        np.testing.assert_allclose(d, np.tile([1 / 3, 0, 0, 1 / 4], (2, 1)) / np.sqrt(spp), atol=1e-15)


def test_minified_lookup_averages_texels(tmp_path):
    n = 64
    i = np.arange(n)
    img = np.repeat((((i[:, None] + i[None, :]) % 2).astype(np.float32))[:, :, None], 3, axis=2)
    path = tmp_path / "fine.exr"
    _write(path, img)
    tex = TextureCache()
    uv = np.array([[0.5 / n, 0.5 / n], [0.37, 0.61]])
    sharp = tex.rgb(str(path), uv)
    # the bottom-left texel is file row n - 1, column 0: value (n - 1) % 2 = 1
    np.testing.assert_allclose(sharp[0], 1.0, atol=1e-6)
    wide = tex.rgb(str(path), uv, duv=np.tile([0.25, 0.0, 0.0, 0.25], (2, 1)))  # 16 texels per sample
    np.testing.assert_allclose(wide, 0.5, atol=0.02)


def test_spot_inside_cone_equals_point_and_area_on_axis():
    f = _frags([[0, 0, 0]], [0, 0, 1])
    m = Material(base_color=(1.0, 1.0, 1.0), specular=0.0)
    cam = _camera()
    point = shade(f, m, [Light("POINT", position=(0, 0, 2.0), energy=50.0)], (0, 0, 0), cam)
    spot = shade(f, m, [Light("SPOT", position=(0, 0, 2.0), direction=(0, 0, -1), energy=50.0,
                              spot_size=1.0, spot_blend=0.5)], (0, 0, 0), cam)
    assert np.array_equal(point, spot)
    # area: I(phi) = P cos(phi) / pi; on its axis at distance 2: E = P / pi / 4, L = E / pi
    area = shade(f, m, [Light("AREA", position=(0, 0, 2.0), direction=(0, 0, -1), energy=50.0)], (0, 0, 0), cam)
    np.testing.assert_allclose(area[0], 50.0 / np.pi / 4 / np.pi, rtol=1e-15)
    # facing away from the surface: nothing
    back = shade(f, m, [Light("AREA", position=(0, 0, 2.0), direction=(0, 0, 1), energy=50.0)], (0, 0, 0), cam)
    assert np.all(back == 0)


def test_ggx_peak_of_a_sun_mirrored_into_the_eye():
    # eye straight above, sun straight down: n.v = n.l = n.h = 1, so G2 = 1, D = 1 / (pi a2) and the
    # dielectric Fresnel is F0 = ((1.5 - 1) / (1.5 + 1))^2 = 0.04: the lobe is F0 / (4 pi a2) x E
    f = _frags([[0, 0, 0]], [0, 0, 1])
    m = Material(base_color=(0.0, 0.0, 0.0), specular=0.5, roughness=0.5, multiscatter=False)
    out = shade(f, m, [Light("SUN", direction=(0, 0, -1), energy=2.0)], (0, 0, 0), _camera())
    np.testing.assert_allclose(out[0], 0.04 / (4 * np.pi * 0.5 ** 4) * 2.0, rtol=1e-13)
    # Specular IOR Level scales F0 (0.25 halves it), the IOR sets it
    m2 = Material(base_color=(0.0, 0.0, 0.0), specular=0.25, roughness=0.5, multiscatter=False, ior=2.0)
    out2 = shade(f, m2, [Light("SUN", direction=(0, 0, -1), energy=2.0)], (0, 0, 0), _camera())
    np.testing.assert_allclose(out2[0], (1.0 / 9.0) * 0.5 / (4 * np.pi * 0.5 ** 4) * 2.0, rtol=1e-13)


def test_metal_peak_is_the_base_colour_at_normal_incidence():
    f = _frags([[0, 0, 0]], [0, 0, 1])
    m = Material(base_color=(0.9, 0.5, 0.2), metallic=1.0, roughness=0.3, multiscatter=False,
                 specular_tint=(0.5, 0.5, 0.5))
    out = shade(f, m, [Light("SUN", direction=(0, 0, -1), energy=1.0)], (0, 0, 0), _camera())
    np.testing.assert_allclose(out[0], np.array([0.9, 0.5, 0.2]) / (4 * np.pi * 0.3 ** 4), rtol=1e-13)


@pytest.mark.parametrize("rough", [0.05, 0.3, 0.7, 1.0])
def test_white_furnace_of_a_multiscatter_white_metal_is_one(rough):
    # F0 = 1: Fss = Fms = 1, and the multiscatter gain 1 / E exactly restores the lost energy
    d = np.array([[0.0, np.sin(a), np.cos(a)] for a in (0.0, 0.6, 1.2, 1.5)])
    f = _frags(np.zeros((4, 3)), d)
    m = Material(base_color=(1.0, 1.0, 1.0), metallic=1.0, roughness=rough)
    out = shade(f, m, [], (1.0, 1.0, 1.0), Camera(look_at((0, 0, 5), (0, 0, 0), up=(0, 1, 0)), 4, 4,
                                                    perspective_frame(4, 4), projection="ORTHO"))
    np.testing.assert_allclose(out, 1.0, atol=1e-12)


@pytest.mark.parametrize("rough,metallic", [(0.3, 0.0), (0.6, 0.0), (1.0, 0.0), (0.4, 1.0)])
def test_lobe_albedo_tables_agree_with_integrating_the_lobe(rough, metallic):
    # the uniform-world (ambient) glossy albedo comes from tables; the direct-light lobe integrated
    # over the hemisphere of light directions must give the same number
    from motion_effects.effects.bsdf import Principled
    mu = np.array([0.9, 0.5])
    base = np.array([0.9, 0.6, 0.3])
    b = Principled(mu, base, metallic=metallic, roughness=rough)
    n_t, n_p = 400, 400
    th = (np.arange(n_t) + 0.5) / n_t * (np.pi / 2)
    ph = (np.arange(n_p) + 0.5) / n_p * (2 * np.pi)
    T, P = np.meshgrid(th, ph, indexing="ij")
    l = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    dw = (np.sin(T) * (np.pi / 2 / n_t) * (2 * np.pi / n_p)).ravel()
    got = []
    for k, m in enumerate(mu):
        v = np.array([np.sqrt(1 - m * m), 0.0, m])
        h = l + v
        h /= np.linalg.norm(h, axis=1, keepdims=True)
        one = Principled(np.full(l.shape[0], m), base, metallic=metallic, roughness=rough)
        one.diffuse[:] = 0.0
        f = one.direct(l[:, 2], h[:, 2], h @ v)
        got.append((f * dw[:, None]).sum(axis=0))
    _, glossy = b.ambient_parts()
    np.testing.assert_allclose(np.array(got), glossy, rtol=0.01)


def test_diffuse_weight_is_what_the_specular_layer_leaves():
    from motion_effects.effects.bsdf import Principled
    b = Principled(np.array([1.0]), np.array([1.0, 1.0, 1.0]), roughness=0.5)
    assert 0.9 < b.diffuse[0, 0] < 0.97            # about 1 - F0 - some of the Fresnel rise
    none = Principled(np.array([1.0]), np.array([1.0, 1.0, 1.0]), roughness=0.5, specular_level=0.0)
    assert np.array_equal(none.diffuse, [[1.0, 1.0, 1.0]])
    metal = Principled(np.array([1.0]), np.array([1.0, 1.0, 1.0]), roughness=0.5, metallic=0.25)
    np.testing.assert_allclose(metal.diffuse, 0.75 * b.diffuse, rtol=1e-15)


def _ref_bilinear(img_bottom_up, u, v):
    """Periodic bilinear of a (h, w) array at (u, v), written out texel by texel."""
    h, w = img_bottom_up.shape
    x, y = u * w - 0.5, v * h - 0.5
    i, j = int(np.floor(x)), int(np.floor(y))
    fx, fy = x - i, y - j
    t = lambda a, b: float(img_bottom_up[b % h, a % w])  # noqa: E731
    return ((1 - fy) * ((1 - fx) * t(i, j) + fx * t(i + 1, j))
            + fy * ((1 - fx) * t(i, j + 1) + fx * t(i + 1, j + 1)))


def _grid_image(w, h):
    # texel (i, j) from the bottom-left: i + 10 j, distinct and exactly representable in float32
    jj, ii = np.mgrid[0:h, 0:w]
    return (ii + 10.0 * jj).astype(np.float64)


def test_bilinear_between_texels_and_across_the_wrap(tmp_path):
    w, h = 4, 2
    bottom_up = _grid_image(w, h)
    path = tmp_path / "grid.exr"
    _write(path, np.repeat(bottom_up[::-1, :, None], 3, axis=2).astype(np.float32))
    uv = np.array([[0.25, 0.5], [0.3, 0.4], [0.95, 0.9], [0.02, 0.1], [-0.6, 1.7]])
    got = TextureCache().rgb(str(path), uv)
    want = [_ref_bilinear(bottom_up, *p) for p in uv]
    np.testing.assert_allclose(got[:, 0], want, rtol=0, atol=1e-12)
    # x = 0.25 * 4 - 0.5 = 0.5, y = 0.5 * 2 - 0.5 = 0.5: the mean of texels (0,0), (1,0), (0,1), (1,1)
    assert got[0, 0] == 0.25 * (0 + 1 + 10 + 11)


def test_mip_pyramid_is_box_filtered_even_and_odd():
    from motion_effects.effects.textures import build_pyramid
    img = _grid_image(8, 4)[:, :, None]
    lv = build_pyramid(img)
    assert [x.shape[:2] for x in lv] == [(4, 8), (2, 4), (1, 2), (1, 1)]
    # level 1 texel (i, j) = mean of level-0 texels (2i..2i+1, 2j..2j+1) = 2i + 0.5 + 10 (2j + 0.5)
    jj, ii = np.mgrid[0:2, 0:4]
    np.testing.assert_array_equal(lv[1][:, :, 0], 2 * ii + 0.5 + 10 * (2 * jj + 0.5))
    assert lv[-1][0, 0, 0] == img.mean()
    # odd width 5 -> 2: each output texel is the box over 2.5 input texels
    row = np.array([[1.0, 2.0, 4.0, 8.0, 16.0]])[:, :, None]
    l1 = build_pyramid(row)[1][0, :, 0]
    np.testing.assert_allclose(l1, [(1 + 2 + 0.5 * 4) / 2.5, (0.5 * 4 + 8 + 16) / 2.5], rtol=1e-7)


def test_trilinear_lookup_mixes_two_levels_by_footprint(tmp_path):
    w, h = 8, 4
    bottom_up = _grid_image(w, h)
    path = tmp_path / "grid8.exr"
    _write(path, np.repeat(bottom_up[::-1, :, None], 3, axis=2).astype(np.float32))
    tex = TextureCache()
    jj, ii = np.mgrid[0:2, 0:4]
    level1 = 2 * ii + 0.5 + 10 * (2 * jj + 0.5)
    level2 = np.array([[np.mean(bottom_up[:, :4]), np.mean(bottom_up[:, 4:])]])
    uv = np.array([[0.3, 0.45], [0.8125, 0.125], [0.07, 0.9]])
    for lod in (0.0, 0.25, 1.0, 1.5, 2.0):
        # footprint 2**lod level-0 texels along x (the longer axis), a quarter of it along y
        f = 2.0 ** lod
        duv = np.tile([f / w, 0.0, 0.0, 0.25 * f / h], (uv.shape[0], 1))
        got = tex.rgb(str(path), uv, duv=duv)[:, 0]
        lo = int(np.floor(lod))
        fr = lod - lo
        levels = [bottom_up, level1, level2]
        want = [(1 - fr) * _ref_bilinear(levels[lo], *p) + (fr * _ref_bilinear(levels[lo + 1], *p) if fr else 0.0)
                for p in uv]
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9, err_msg=f"lod {lod}")
    # beyond the coarsest level: the 1 x 1 mean everywhere
    far = tex.rgb(str(path), uv, duv=np.tile([1.0, 0.0, 0.0, 1.0], (uv.shape[0], 1)))[:, 0]
    np.testing.assert_allclose(far, bottom_up.mean(), rtol=1e-7)


def test_bilinear_matches_openimageio_texture_system(tmp_path):
    import OpenImageIO as oiio
    rng = np.random.default_rng(7)
    img = rng.integers(0, 256, (16, 24, 3)).astype(np.uint8)
    path = str(tmp_path / "noise.png")
    _write(path, img, "uint8")
    uv = rng.uniform(-1.0, 2.0, (500, 2))
    ts = oiio.TextureSystem(False)
    opt = oiio.TextureOpt()
    opt.interpmode = oiio.InterpMode.Bilinear
    opt.swrap = opt.twrap = oiio.Wrap.Periodic
    ref = np.array([ts.texture(path, opt, float(s), float(1.0 - t), 0.0, 0.0, 0.0, 0.0, 3) for s, t in uv])
    got = TextureCache().rgb(path, uv)
    # OIIO filters in float32; both decode sRGB after filtering
    np.testing.assert_allclose(got, srgb_to_linear(ref), atol=2e-5)


def test_uv_footprint_in_perspective_and_behind_the_eye():
    from motion_effects.effects.shade import uv_footprint
    from motion_effects.tao.motion import MotionData
    base = np.array([[-2, -1, 0], [1, -1, 0], [1, 3, 0], [-2, 3, 0]], float)
    uvs = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], float)
    # at time 1 the square is 4 units nearer the eye (z = 4), at time 2 behind it (z = 12)
    m = MotionData("sq", np.array([[0, 1, 2], [0, 2, 3]]), np.array([0.0, 1.0, 2.0]),
                   np.stack([base, base + [0, 0, 4.0], base + [0, 0, 12.0]]), uvs=uvs)
    cam = Camera(look_at((0, 0, 10), (0, 0, 0), up=(0, 1, 0)), 8, 6, perspective_frame(8, 6))
    u0, v0, u1, v1 = cam.frame
    f = Fragments.empty(4)
    f.face[:] = (0, 1, 0, 1)
    f.time[:] = (0.0, 0.5, 1.0, 2.0)
    d = uv_footprint(f, m, cam)
    for r, dist in enumerate((10.0, 8.0, 6.0)):
        # a plane facing the eye at distance dist: one pixel spans (u1 - u0) dist / W world units
        px_x, px_y = (u1 - u0) * dist / 8, (v1 - v0) * dist / 6
        np.testing.assert_allclose(d[r], [px_x / 3, 0.0, 0.0, px_y / 4], rtol=1e-12, atol=1e-15)
    assert np.array_equal(d[3], np.zeros(4))


def test_compiled_lookup_equals_the_numpy_reference(tmp_path):
    rng = np.random.default_rng(3)
    img = rng.random((12, 20, 4)).astype(np.float32)
    path = str(tmp_path / "rgba.exr")
    _write(path, img)
    tex = TextureCache()
    n = 2000
    uv = rng.uniform(0.0, 1.0, (n, 2))
    duv = rng.normal(0.0, 0.05, (n, 4)) * rng.choice([0.0, 0.1, 1.0, 10.0], (n, 1))
    duv[:5] = np.nan   # non-finite derivatives: a level-0 lookup
    ref = tex._lookup_numpy(tex.levels(path), uv, duv)
    np.testing.assert_allclose(tex.lookup(path, uv, duv=duv), ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tex.lookup(path, uv), tex._lookup_numpy(tex.levels(path), uv, None), rtol=0, atol=1e-12)
    # far outside [0, 1) the periodic wrap gives the same texels (up to the rounding of u - floor(u))
    far = tex.lookup(path, uv + [[-7.0, 3.0]], duv=duv)
    np.testing.assert_allclose(far, ref, rtol=0, atol=1e-5)
    bad = tex.lookup(path, np.array([[np.nan, np.inf]]))
    np.testing.assert_allclose(bad, tex.lookup(path, np.zeros((1, 2))), rtol=0, atol=0)


def test_shipped_bsdf_tables_are_the_quadrature():
    from motion_effects.effects import bsdf
    fresh = bsdf.compute_tables()
    shipped = bsdf.tables()
    assert sorted(fresh) == sorted(shipped)
    for k in fresh:
        np.testing.assert_allclose(shipped[k], fresh[k], rtol=0, atol=1e-12, err_msg=k)
    # a mirror-smooth lobe loses nothing (single scattering is exact there); a rough one does
    assert abs(fresh["E"][-1, 0] - 1.0) < 1e-3 and abs(fresh["Eavg"][0] - 1.0) < 1e-3
    assert fresh["E"][-1, -1] < 0.5 and fresh["Eavg"][-1] < 0.6


def _per_fragment_case(n=7):
    rng = np.random.default_rng(20)
    mu = rng.uniform(0.05, 1.0, n)
    base = rng.uniform(0.0, 1.0, (n, 3))
    rough = np.array([0.0, 0.002, 0.05, 0.3, 0.55, 0.8, 1.0])[:n]
    metallic = np.array([0.0, 1.0, 0.3, 0.0, 1.0, 0.6, 0.0])[:n]
    level = np.array([0.5, 0.0, 0.2, 1.0, 0.5, 0.0, 0.8])[:n]
    ior = np.array([1.5, 1.33, 0.8, 2.2, 1.0, 1.45, 1.5])[:n]
    tint = rng.uniform(0.3, 1.0, (n, 3))
    cos_nl = rng.uniform(-0.2, 1.0, n)
    cos_nh = rng.uniform(0.3, 1.0, n)
    cos_hv = rng.uniform(0.1, 1.0, n)
    return mu, base, rough, metallic, level, ior, tint, (cos_nl, cos_nh, cos_hv)


@pytest.mark.parametrize("multiscatter", [True, False])
def test_per_fragment_parameters_equal_one_bsdf_per_fragment(multiscatter):
    """Roughness, Metallic, Specular IOR Level, IOR and Specular Tint driven per fragment (a texture
    into those inputs) give at each fragment exactly what one BSDF with that fragment's values gives:
    direct light and both ambient parts, across the mirror limit, metal, no specular layer, IOR 1."""
    from motion_effects.effects.bsdf import Principled
    mu, base, rough, metallic, level, ior, tint, cosines = _per_fragment_case()
    b = Principled(mu, base, metallic=metallic, roughness=rough, ior=ior, specular_level=level,
                   specular_tint=tint, multiscatter=multiscatter)
    direct = b.direct(*cosines)
    diffuse, glossy = b.ambient_parts()
    for k in range(mu.shape[0]):
        one = Principled(mu[k:k + 1], base[k], metallic=float(metallic[k]), roughness=float(rough[k]),
                         ior=float(ior[k]), specular_level=float(level[k]), specular_tint=tint[k],
                         multiscatter=multiscatter)
        np.testing.assert_allclose(direct[k], one.direct(*(c[k:k + 1] for c in cosines))[0], rtol=1e-12, atol=1e-15)
        d1, g1 = one.ambient_parts()
        np.testing.assert_allclose(diffuse[k], d1[0], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(glossy[k], g1[0], rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("sky", [False, True])
def test_per_fragment_inputs_reach_the_bsdf_through_shade(sky):
    """A Material whose Roughness and Metallic are shader nodes (effects.shadernodes) shades each
    fragment as the Material with that fragment's values (under a uniform world and an environment's
    spherical harmonics); a constant node equals the plain value."""
    from motion_effects.effects import shadernodes as sn
    from motion_effects.effects.world import World
    world = (0.05, 0.05, 0.05)
    if sky:
        world = World(sh=np.linspace(-0.2, 0.6, 27).reshape(9, 3) * [[1.0, 0.8, 0.5]])
    n = 5
    f = _frags(np.stack([np.linspace(-0.5, 0.5, n), np.zeros(n), np.zeros(n)], axis=1), [0.0, 0.3, 1.0])
    f.normal /= np.linalg.norm(f.normal, axis=1, keepdims=True)
    f.face = np.arange(n, dtype=np.int32)
    f.bary = np.tile([1.0, 0.0, 0.0], (n, 1))
    r = np.array([0.1, 0.3, 0.5, 0.7, 0.9])
    m = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    corner = lambda v: sn.Corner(np.repeat(v[:, None, None], 3, axis=1), "FLOAT", slice(0, 1), "v")   # noqa: E731
    lights = [Light("SUN", direction=(0.3, 0.2, -1.0), energy=3.0)]
    cam = _camera()
    mat = Material(base_color=(0.8, 0.4, 0.2), inputs={"roughness": corner(r), "metallic": corner(m)})
    got = shade(f, mat, lights, world, cam)
    for k in range(n):
        want = shade(f.take(np.array([k])), Material(base_color=(0.8, 0.4, 0.2), roughness=r[k], metallic=m[k]),
                     lights, world, cam)
        np.testing.assert_allclose(got[k], want[0], rtol=1e-12)
    const = Material(base_color=(0.8, 0.4, 0.2), inputs={"roughness": sn.Value(0.4, "FLOAT")})
    np.testing.assert_allclose(shade(f, const, lights, world, cam),
                               shade(f, Material(base_color=(0.8, 0.4, 0.2), roughness=0.4), lights,
                                     world, cam), rtol=1e-12)


def test_bump_shadowing_is_cycles_term():
    """Cycles' bump_shadowing_term with the smooth normal +z, a bumped normal 30 degrees toward +x
    and lights 60 and 100 degrees from +z toward +x (the latter below the smooth surface, above the
    bumped one); worked by hand."""
    from motion_effects.effects.shade import bump_shadowing
    d = np.radians(30.0)
    smooth = np.tile([0.0, 0.0, 1.0], (3, 1))
    normal = np.array([[np.sin(d), 0.0, np.cos(d)]] * 2 + [[0.0, 0.0, 1.0]])
    phi = np.radians([60.0, 100.0, 100.0])
    l = np.stack([np.sin(phi), np.zeros(3), np.cos(phi)], axis=1)
    # 4.5: rejected below the smooth surface (all lobes); diffuse x G1(tan^2(30) / 8, cos 60)
    every, diffuse = bump_shadowing(smooth, normal, l, "4.5", True)
    g1 = 1.0 / (1.0 + 0.5 * (np.sqrt(1.0 + (1.0 / 24.0) * 3.0) - 1.0))
    np.testing.assert_allclose(every, [1.0, 0.0, 1.0], atol=0)
    np.testing.assert_allclose((every * diffuse)[:2], [g1, 0.0], rtol=1e-14)
    assert diffuse[2] == 1.0 and every[2] == 1.0          # the normal not replaced: no term
    every, diffuse = bump_shadowing(smooth, normal, l, "4.5", False)
    np.testing.assert_allclose(diffuse, 1.0, atol=0)
    # 4.2: g = cos 60 / (cos 30 cos 30) = 2/3 -> g + g^2 - g^3 = 22/27; below: 0; diffuse only
    every, diffuse = bump_shadowing(smooth, normal, l, "4.2", True)
    np.testing.assert_allclose(every, 1.0, atol=0)
    np.testing.assert_allclose(diffuse, [22.0 / 27.0, 0.0, 1.0], rtol=1e-14)
    _, diffuse = bump_shadowing(smooth, normal, l, "4.2", False)
    np.testing.assert_allclose(diffuse, [1.0, 0.0, 1.0], rtol=1e-14)
