"""effects/shadernodes.py: each shader node against Blender's formula (Cycles' SVM) at values whose
results are known exactly, and their use in effects.shade."""
import numpy as np
import pytest

from motion_effects.effects import shadernodes as sn
from motion_effects.effects.scene import Light, Material
from motion_effects.effects.shade import shade
from motion_effects.tao.camera import Camera, look_at, perspective_frame


class _Frags:
    """What the nodes read of fragments: face and barycentrics (and what shade reads)."""

    def __init__(self, face, bary, position=None, normal=None):
        self.face = np.asarray(face, np.int32)
        self.bary = np.asarray(bary, np.float64)
        n = self.face.shape[0]
        self.position = np.zeros((n, 3)) if position is None else np.asarray(position, np.float64)
        self.normal = np.tile([0.0, 0.0, 1.0], (n, 1)) if normal is None else np.asarray(normal, np.float64)
        self.uv = np.zeros((n, 2))
        self.facing = np.ones(n, np.int8)

    def __len__(self):
        return self.face.shape[0]


def _env(n=1):
    return sn.Env(_Frags(np.zeros(n), np.tile([1.0, 0.0, 0.0], (n, 1))))


def _val(node, n=1):
    return node.evaluate(_env(n))


A = (0.2, 0.6, 0.8)
B = (0.5, 0.25, 0.0)
# lerp(a, blend(a, b), 0.5) and Cycles' own formulas at t = 0.5, worked by hand
MIX_EXPECTED = {
    "MIX": (0.35, 0.425, 0.4),
    "ADD": (0.45, 0.725, 0.8),
    "SUBTRACT": (-0.05, 0.475, 0.8),
    "MULTIPLY": (0.15, 0.375, 0.4),
    "SCREEN": (0.4, 0.65, 0.8),
    "DIFFERENCE": (0.25, 0.475, 0.8),
    "DARKEN": (0.2, 0.425, 0.4),
    "LIGHTEN": (0.35, 0.6, 0.8),
    "DIVIDE": (0.3, 1.5, 0.8),                 # b = 0: a unchanged
    "OVERLAY": (0.2, 0.5, 0.7),                # a < 0.5: a (1 - t + 2 t b); else 1 - (1 - t + 2 t (1 - b)) (1 - a)
    "LINEAR_LIGHT": (0.2, 0.35, 0.3),          # a + t (2 b - 1)
    "DODGE": (0.2 / 0.75, 0.6 / 0.875, 0.8),   # a / (1 - t b)
    "BURN": (0.0, 0.36, 0.6),                  # clamp(1 - (1 - a) / (1 - t + t b))
    "EXCLUSION": (0.35, 0.575, 0.8),           # max(lerp(a, a + b - 2 a b, t), 0)
    "SOFT_LIGHT": (0.5 * 0.2 + 0.5 * (0.8 * 0.5 * 0.2 + 0.2 * 0.6),
                   0.5 * 0.6 + 0.5 * (0.4 * 0.25 * 0.6 + 0.6 * 0.7), 0.5 * 0.8 + 0.5 * (0.2 * 0.0 * 0.8 + 0.8 * 0.8)),
}


@pytest.mark.parametrize("blend", sorted(MIX_EXPECTED))
def test_mix_blend_modes_follow_cycles(blend):
    node = sn.Mix(blend, sn.Value(0.5), sn.Value(A), sn.Value(B))
    np.testing.assert_allclose(_val(node)[0], MIX_EXPECTED[blend], rtol=0, atol=1e-15)


def test_mix_clamps_factor_and_result_when_asked():
    over = sn.Mix("MIX", sn.Value(1.5), sn.Value(A), sn.Value(B), clamp_factor=True)
    np.testing.assert_allclose(_val(over)[0], B, atol=1e-15)
    free = sn.Mix("MIX", sn.Value(1.5), sn.Value(A), sn.Value(B), clamp_factor=False)
    np.testing.assert_allclose(_val(free)[0], (0.65, 0.075, -0.4), atol=1e-15)
    clamped = sn.Mix("ADD", sn.Value(1.0), sn.Value(A), sn.Value((0.9, 0.9, 0.9)), clamp_result=True)
    np.testing.assert_allclose(_val(clamped)[0], (1.0, 1.0, 1.0), atol=0)


def test_hue_saturation_value_mixes_keep_what_cycles_keeps():
    red, grey = (1.0, 0.0, 0.0), (0.5, 0.5, 0.5)
    # HUE / COLOR take b's hue only when b has saturation: a grey b leaves a as it is
    np.testing.assert_array_equal(_val(sn.Mix("HUE", sn.Value(1.0), sn.Value(red), sn.Value(grey)))[0], red)
    np.testing.assert_allclose(_val(sn.Mix("HUE", sn.Value(1.0), sn.Value(red), sn.Value((0.0, 0.2, 0.0))))[0],
                               (0.0, 1.0, 0.0), atol=1e-15)
    np.testing.assert_allclose(_val(sn.Mix("VALUE", sn.Value(0.5), sn.Value(red), sn.Value(grey)))[0],
                               (0.75, 0.0, 0.0), atol=1e-15)
    np.testing.assert_allclose(_val(sn.Mix("SATURATION", sn.Value(1.0), sn.Value(red), sn.Value(grey)))[0],
                               (1.0, 1.0, 1.0), atol=1e-15)


def test_color_ramp_interpolations():
    els = ((0.0, (0.0, 0.0, 0.0, 1.0)), (1.0, (1.0, 0.5, 0.0, 0.5)))
    lin = sn.ColorRamp(els, "LINEAR", sn.Value(0.25))
    np.testing.assert_allclose(_val(lin)[0], (0.25, 0.125, 0.0), atol=1e-15)
    alpha = sn.ColorRamp(els, "LINEAR", sn.Value(0.25), output="ALPHA")
    assert alpha.kind == "FLOAT" and _val(alpha)[0] == 0.875
    np.testing.assert_array_equal(_val(sn.ColorRamp(els, "CONSTANT", sn.Value(0.5)))[0], (0.0, 0.0, 0.0))
    ease = 0.25 * 0.25 * (3.0 - 2.0 * 0.25)
    np.testing.assert_allclose(_val(sn.ColorRamp(els, "EASE", sn.Value(0.25)))[0], (ease, 0.5 * ease, 0.0), atol=1e-15)
    np.testing.assert_array_equal(_val(sn.ColorRamp(els, "LINEAR", sn.Value(-3.0)))[0], (0.0, 0.0, 0.0))


def test_math_is_blenders_safe_math():
    def m(op, a, b=0.0, c=0.0, clamp=False):
        return float(_val(sn.Math(op, sn.Value(a), sn.Value(b), sn.Value(c), clamp))[0])

    assert m("MULTIPLY_ADD", 2.0, 3.0, 4.0) == 10.0
    assert m("DIVIDE", 1.0, 0.0) == 0.0
    assert m("POWER", -8.0, 1.0 / 3.0) == 0.0
    assert m("POWER", -2.0, 3.0) == -8.0
    assert m("SQRT", -4.0) == 0.0
    assert m("MODULO", -7.0, 3.0) == -1.0
    assert m("ADD", 0.7, 0.6, clamp=True) == 1.0
    assert m("SUBTRACT", 0.2, 0.6, clamp=True) == 0.0


def test_hue_saturation_node_follows_svm_node_hsv():
    red = sn.Value((1.0, 0.0, 0.0))

    def hsv(h=0.5, s=1.0, v=1.0, f=1.0, color=red):
        return _val(sn.HueSaturation(sn.Value(h), sn.Value(s), sn.Value(v), sn.Value(f), color))[0]

    np.testing.assert_array_equal(hsv(), (1.0, 0.0, 0.0))                 # neutral: unchanged
    np.testing.assert_allclose(hsv(h=0.5 + 1.0 / 3.0), (0.0, 1.0, 0.0), atol=1e-12)   # a third round: green
    np.testing.assert_array_equal(hsv(s=0.0), (1.0, 1.0, 1.0))            # no saturation: grey at value 1
    np.testing.assert_array_equal(hsv(s=3.0), (1.0, 0.0, 0.0))            # saturation clamped to 1
    np.testing.assert_array_equal(hsv(v=0.5), (0.5, 0.0, 0.0))
    np.testing.assert_array_equal(hsv(s=0.0, f=0.5), (1.0, 0.5, 0.5))     # half way to the adjusted colour


def test_rgb_hsv_round_trip():
    rng = np.random.default_rng(3)
    rgb = rng.random((200, 3)) * 2.0
    rgb[:10] = rgb[:10, :1]                                  # greys: s = 0
    np.testing.assert_allclose(sn.hsv_to_rgb(sn.rgb_to_hsv(rgb)), rgb, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(sn.rgb_to_hsv(np.array([[0.0, 0.0, 1.0]]))[0], (2.0 / 3.0, 1.0, 1.0), atol=1e-15)


def test_implicit_conversions_are_blenders():
    assert float(_val(sn.as_kind(sn.Value((1.0, 0.0, 0.0)), "FLOAT"))[0]) == 0.2126       # luminance
    assert float(_val(sn.as_kind(sn.Value((0.3, 0.6, 0.9), "VECTOR"), "FLOAT"))[0]) == pytest.approx(0.6, abs=1e-15)
    np.testing.assert_array_equal(_val(sn.as_kind(sn.Value(0.25), "COLOR"))[0], (0.25, 0.25, 0.25))


def test_corner_data_is_interpolated_by_barycentrics():
    data = np.arange(2 * 3 * 4, dtype=np.float64).reshape(2, 3, 4)
    fr = _Frags([1, 0], [[0.2, 0.3, 0.5], [1.0, 0.0, 0.0]])
    col = sn.Corner(data, "COLOR", slice(0, 3)).evaluate(sn.Env(fr))
    np.testing.assert_allclose(col[0], 0.2 * data[1, 0, :3] + 0.3 * data[1, 1, :3] + 0.5 * data[1, 2, :3], atol=1e-14)
    np.testing.assert_array_equal(col[1], data[0, 0, :3])
    alpha = sn.Corner(data, "FLOAT", slice(3, 4)).evaluate(sn.Env(fr))
    np.testing.assert_allclose(alpha, [0.2 * 15 + 0.3 * 19 + 0.5 * 23, 3.0], atol=1e-14)
    uv = sn.Corner(data[..., :2], "VECTOR", slice(0, 2)).evaluate(sn.Env(fr))
    assert uv.shape == (2, 3) and np.all(uv[:, 2] == 0.0)


def test_constant_folds_only_trees_without_per_fragment_leaves():
    tree = sn.Math("MULTIPLY_ADD", sn.Value(0.2), sn.Value(0.5), sn.Value(0.3))
    assert tree.constant() == pytest.approx(0.4, abs=1e-16)
    ramp = sn.ColorRamp(((0.0, (0, 0, 0, 1)), (1.0, (1, 1, 1, 1))), "LINEAR", tree)
    assert ramp.constant() == pytest.approx((0.4, 0.4, 0.4), abs=1e-16)
    attr = sn.Corner(np.zeros((1, 3, 4)), "COLOR", slice(0, 3))
    assert sn.Mix("MIX", sn.Value(0.5), attr, sn.Value(A)).constant() is None


def test_image_texture_reads_by_the_given_uvs(tmp_path):
    import OpenImageIO as oiio
    path = str(tmp_path / "t.exr")
    px = np.array([[[0.1, 0.2, 0.3, 0.5], [0.4, 0.5, 0.6, 1.0]],
                   [[0.7, 0.8, 0.9, 1.0], [0.0, 0.1, 0.2, 0.25]]], np.float32)   # rows top down
    out = oiio.ImageOutput.create(path)
    out.open(path, oiio.ImageSpec(2, 2, 4, oiio.FLOAT))
    out.write_image(px)
    out.close()
    uvs = np.array([[[0.25, 0.75], [0.75, 0.25], [0.25, 0.25]]])      # one triangle, texel centres
    fr = _Frags([0, 0, 0], np.eye(3))
    vec = sn.Corner(uvs, "VECTOR", slice(0, 2))
    col = sn.ImageTexture(path, vec).evaluate(sn.Env(fr))
    np.testing.assert_allclose(col, px[[0, 1, 1], [0, 1, 0], :3], atol=1e-7)
    alpha = sn.ImageTexture(path, vec, output="ALPHA").evaluate(sn.Env(fr))
    np.testing.assert_allclose(alpha, [0.5, 0.25, 1.0], atol=1e-7)


def test_shade_with_a_constant_base_color_node_equals_the_value():
    cam = Camera(look_at((0.0, -4.0, 0.0), (0.0, 0.0, 0.0)), 8, 8, perspective_frame(8, 8))
    rng = np.random.default_rng(1)
    n = 50
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    fr = _Frags(np.zeros(n), np.tile([1.0, 0.0, 0.0], (n, 1)), rng.random((n, 3)) - 0.5, nrm)
    lights = [Light("SUN", direction=(0.3, 0.5, -0.8), energy=3.0)]
    plain = shade(fr, Material(base_color=A, emission=B, emission_strength=2.0), lights, (0.1, 0.1, 0.1), cam)
    nodes = shade(fr, Material(emission_strength=2.0, inputs={"base_color": sn.Value(A), "emission": sn.Value(B)}),
                  lights, (0.1, 0.1, 0.1), cam)
    np.testing.assert_allclose(nodes, plain, rtol=1e-15, atol=1e-15)
    grey = shade(fr, Material(base_color=(0.5, 0.5, 0.5)), lights, (0.1, 0.1, 0.1), cam)
    assert not np.allclose(grey, plain)


def test_normal_map_follows_svm_node_normal_map():
    """Tangent (1, 0, 0) with sign s, normal (0, 0, 1): N = normalize(x T + y s (n x T) + z n) from
    c = 2 (colour - 0.5), x and y scaled by strength, z mixed from 1 by strength."""
    fr = _Frags([0], [[1.0, 0.0, 0.0]])

    def nm(color, strength=1.0, sign=1.0):
        tangents = np.tile([1.0, 0.0, 0.0, sign], (1, 3, 1))
        return sn.NormalMap(sn.Value(strength), sn.Value(color), tangents).evaluate(sn.Env(fr))[0]

    np.testing.assert_allclose(nm((0.5, 0.5, 1.0)), (0.0, 0.0, 1.0), atol=1e-15)
    np.testing.assert_allclose(nm((1.0, 0.5, 0.5)), (1.0, 0.0, 0.0), atol=1e-15)
    np.testing.assert_allclose(nm((1.0, 0.5, 0.5), strength=0.5), (2 ** -0.5, 0.0, 2 ** -0.5), atol=1e-15)
    np.testing.assert_allclose(nm((0.5, 1.0, 0.5)), (0.0, 1.0, 0.0), atol=1e-15)
    np.testing.assert_allclose(nm((0.5, 1.0, 0.5), sign=-1.0), (0.0, -1.0, 0.0), atol=1e-15)
    np.testing.assert_allclose(nm((0.5, 0.5, 0.5)), (0.0, 0.0, 1.0), atol=1e-15)   # zero: the own normal


def test_separate_and_combine_color_are_cycles():
    c = sn.Value((0.2, 0.4, 0.6), "COLOR")
    # HSL by hand: max 0.6 (blue), min 0.2, l 0.4, s 0.4 / 0.8, h (r - g) / 0.4 + 4 = 3.5 sixths
    want = {"RGB": (0.2, 0.4, 0.6), "HSV": (7.0 / 12.0, 2.0 / 3.0, 0.6), "HSL": (7.0 / 12.0, 0.5, 0.4)}
    for mode, hsx in want.items():
        got = [float(_val(sn.Separate(mode, c, k))[0]) for k in range(3)]
        np.testing.assert_allclose(got, hsx, atol=1e-15, err_msg=mode)
        back = sn.Combine(mode, *(sn.Value(x, "FLOAT") for x in hsx))
        np.testing.assert_allclose(_val(back)[0], (0.2, 0.4, 0.6), atol=1e-15, err_msg=mode)
    # grey and red: the achromatic case, and a hue at 0
    np.testing.assert_allclose(sn.rgb_to_hsl(np.array([[0.3, 0.3, 0.3], [1.0, 0.0, 0.0]])),
                               [[0.0, 0.0, 0.3], [0.0, 1.0, 0.5]], atol=1e-15)
    # no clamping: Combine RGB of out-of-range values keeps them; Combine XYZ is a vector
    v = sn.Combine("RGB", sn.Value(-1.0, "FLOAT"), sn.Value(2.5, "FLOAT"), sn.Value(0.0, "FLOAT"), kind="VECTOR")
    assert v.kind == "VECTOR" and _val(v)[0].tolist() == [-1.0, 2.5, 0.0]
    assert float(_val(sn.Separate("RGB", v, 1))[0]) == 2.5


def _bump_case(facing=1, invert=False, strength=1.0, distance=0.5):
    """A triangle (0,0,0), (2,0,0), (0,1,0) in the plane z = 0, normal +z, with a height linear over
    it, h = 0.3 x + 0.2 y, as per-corner data; fragments at three points inside it."""
    import types
    corners = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    height = sn.Corner((0.3 * corners[:, 0] + 0.2 * corners[:, 1])[None, :, None], "FLOAT", slice(0, 1), "h")
    bary = np.array([[0.6, 0.2, 0.2], [0.2, 0.7, 0.1], [1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0]])
    fr = _Frags(np.zeros(3), bary, position=bary @ corners)
    fr.facing[:] = facing
    fr.time = np.zeros(3)
    motion = types.SimpleNamespace(times=np.array([0.0]), positions=corners[None], faces=np.array([[0, 1, 2]]))
    node = sn.Bump(sn.Value(strength, "FLOAT"), sn.Value(distance, "FLOAT"), height, invert=invert)
    return node.evaluate(sn.Env(fr, motion=motion))


@pytest.mark.parametrize("invert", [False, True])
def test_bump_of_a_linear_height_is_the_surface_gradient(invert):
    """For a height linear over the triangle Cycles' finite differences are exact: the normal is
    normalize(N - distance grad h) (distance negated by Invert), whatever the step."""
    d = -0.5 if invert else 0.5
    want = np.array([-0.3 * d, -0.2 * d, 1.0]) / np.sqrt(1.0 + 0.13 * d * d)
    np.testing.assert_allclose(_bump_case(invert=invert), np.tile(want, (3, 1)), atol=1e-12)


def test_bump_strength_back_faces_and_a_flat_height():
    n = np.array([0.0, 0.0, 1.0])
    full = np.array([-0.15, -0.1, 1.0]) / np.sqrt(1.0 + 0.13 * 0.25)
    half = 0.3 * full + 0.7 * n
    np.testing.assert_allclose(_bump_case(strength=0.3), np.tile(half / np.linalg.norm(half), (3, 1)), atol=1e-12)
    np.testing.assert_allclose(_bump_case(strength=-2.0), np.tile(n, (3, 1)), atol=1e-15)     # clamped to 0
    # a back face: evaluated on the flipped normal as Cycles does; returned in the fragment's own
    # orientation (SHADE flips it), so the seen normal is -(N + d grad h) normalised
    back = np.array([0.15, 0.1, 1.0]) / np.sqrt(1.0 + 0.13 * 0.25)
    np.testing.assert_allclose(_bump_case(facing=-1), np.tile(back, (3, 1)), atol=1e-12)
    np.testing.assert_allclose(_bump_case(distance=0.0), np.tile(n, (3, 1)), atol=1e-15)


def test_triangle_edges_are_posed_at_the_fragment_time():
    import types
    p0 = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    motion = types.SimpleNamespace(times=np.array([1.0, 3.0]), positions=np.stack([p0, 3.0 * p0 + 1.0]),
                                   faces=np.array([[0, 1, 2]]))
    fr = types.SimpleNamespace(face=np.zeros(2, np.int32), time=np.array([2.0, 5.0]))
    e1, e2 = sn.triangle_edges(fr, motion)
    np.testing.assert_allclose(e1, [[2.0, 0.0, 0.0], [3.0, 0.0, 0.0]], atol=1e-15)    # halfway; held after
    np.testing.assert_allclose(e2, [[0.0, 2.0, 0.0], [0.0, 3.0, 0.0]], atol=1e-15)
