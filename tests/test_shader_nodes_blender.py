"""Reading shader nodes from Blender materials (engine/shading.py): what is evaluated becomes an
effects.shadernodes tree, constant trees fold, anything else is one warning naming the material and
the node with the value used; image sequences give the current frame's file."""
import types

import numpy as np
import pytest

import bpy  # noqa: F401
from blender_util import addon, empty_scene, new_material, write_movie  # noqa: F401

from motion_effects.effects import shadernodes as sn
from motion_effects.engine import images, shading


class _Corners(types.SimpleNamespace):
    """Fragments as the shader nodes read them: face and barycentrics."""

    def __len__(self):
        return len(self.face)


def _tree(name):
    """A new material's (material, node tree, Principled BSDF)."""
    mat = new_material(name)
    return mat, mat.node_tree, mat.node_tree.nodes["Principled BSDF"]


def _attribute(nt, layer, name=None):
    node = nt.nodes.new("ShaderNodeVertexColor")
    node.layer_name = layer
    if name:
        node.name = name
    return node


def _read(mat, corners=None, frame=None):
    warnings = []
    m = shading.read_material(mat, False, warn=warnings.append, corners=corners, frame=frame)
    return m, warnings


def test_unevaluated_node_is_one_warning_with_the_inputs_own_value(empty_scene):
    mat, nt, bsdf = _tree("Noisy")
    bsdf.inputs["Base Color"].default_value = (0.25, 0.5, 0.75, 1.0)
    noise = nt.nodes.new("ShaderNodeTexNoise")
    noise.name = "Clouds"
    nt.links.new(noise.outputs["Color"], bsdf.inputs["Base Color"])
    m, warnings = _read(mat)
    assert m.base_color == (0.25, 0.5, 0.75) and "base_color" not in m.inputs
    assert len(warnings) == 1
    assert "node 'Clouds'" in warnings[0] and "ShaderNodeTexNoise" in warnings[0]
    assert "'Base Color'" in warnings[0] and "(0.25, 0.5, 0.75)" in warnings[0]


def test_constant_trees_fold_and_varying_inputs_are_per_fragment(empty_scene):
    """A constant tree folds to its value; what varies over the surface is evaluated per fragment
    on every Principled input SHADE takes per fragment (Metallic here), and is one warning with the
    input's own value on the single-valued ones (Transmission Weight)."""
    mat, nt, bsdf = _tree("Folded")
    math = nt.nodes.new("ShaderNodeMath")
    math.operation = "MULTIPLY"
    math.inputs[0].default_value, math.inputs[1].default_value = 0.5, 0.6
    nt.links.new(math.outputs[0], bsdf.inputs["Roughness"])
    rgb = nt.nodes.new("ShaderNodeRGB")
    rgb.outputs[0].default_value = (0.1, 0.2, 0.3, 1.0)
    nt.links.new(rgb.outputs[0], bsdf.inputs["Base Color"])
    attr = _attribute(nt, "Col", "Paint")
    nt.links.new(attr.outputs["Alpha"], bsdf.inputs["Metallic"])
    nt.links.new(attr.outputs["Alpha"], bsdf.inputs["Transmission Weight"])
    data = np.zeros((1, 3, 4))
    data[0, :, 3] = (0.2, 0.5, 0.9)
    m, warnings = _read(mat, {("COLOR", "Col"): data})
    assert m.roughness == pytest.approx(0.3, abs=1e-7)
    assert m.base_color == pytest.approx((0.1, 0.2, 0.3), abs=1e-7) and set(m.inputs) == {"metallic"}
    fr = _Corners(face=np.zeros(2, np.int32), bary=np.array([[1.0, 0.0, 0.0], [0.0, 0.5, 0.5]]))
    np.testing.assert_allclose(m.inputs["metallic"].evaluate(sn.Env(fr)), [0.2, 0.7], atol=1e-12)
    assert len(warnings) == 1      # its own value (0) is taken: nothing approximated
    assert any("'Transmission Weight'" in w and "varies over the surface" in w for w in warnings)
    assert m.metallic == 0.0 and m.transmission == 0.0


def test_color_nodes_become_a_per_fragment_tree(empty_scene):
    mat, nt, bsdf = _tree("Tree")
    attr = _attribute(nt, "Col")
    hsv = nt.nodes.new("ShaderNodeHueSaturation")
    reroute = nt.nodes.new("NodeReroute")
    nt.links.new(attr.outputs["Color"], hsv.inputs["Color"])
    nt.links.new(hsv.outputs["Color"], reroute.inputs[0])
    nt.links.new(reroute.outputs[0], bsdf.inputs["Base Color"])
    nt.links.new(attr.outputs["Alpha"], bsdf.inputs["Alpha"])
    data = np.zeros((1, 3, 4))
    data[0, :, :] = (0.2, 0.4, 0.6, 0.3)
    m, warnings = _read(mat, {("COLOR", "Col"): data})
    assert not warnings
    assert isinstance(m.inputs["base_color"], sn.HueSaturation) and isinstance(m.inputs["alpha"], sn.Corner)
    fr = _Corners(face=np.zeros(2, np.int32), bary=np.tile([0.2, 0.3, 0.5], (2, 1)))
    np.testing.assert_allclose(m.inputs["base_color"].evaluate(sn.Env(fr)), [[0.2, 0.4, 0.6]] * 2, atol=1e-12)
    np.testing.assert_allclose(m.inputs["alpha"].evaluate(sn.Env(fr)), [0.3, 0.3], atol=1e-15)


def test_missing_corner_data_is_named(empty_scene):
    mat = new_material("NoMap")
    nt = mat.node_tree
    uv = nt.nodes.new("ShaderNodeUVMap")
    uv.name = "Second UV"
    uv.uv_map = "Nope"
    mix = nt.nodes.new("ShaderNodeMix")
    mix.data_type = "RGBA"
    nt.links.new(uv.outputs["UV"], mix.inputs["Factor"])
    nt.links.new({s.identifier: s for s in mix.outputs}["Result_Color"], nt.nodes["Principled BSDF"].inputs["Base Color"])
    m, warnings = _read(mat, {})
    assert any("node 'Second UV'" in w and "UV map 'Nope'" in w for w in warnings), warnings


def test_image_sequence_frame_is_blenders(tmp_path):
    user = types.SimpleNamespace(frame_duration=10, frame_start=5, frame_offset=0, use_cyclic=False)
    assert [images.sequence_frame(user, f) for f in (1, 5, 6, 14, 20)] == [0, 1, 2, 10, 10]
    user.use_cyclic = True
    assert [images.sequence_frame(user, f) for f in (5, 14, 15, 16, 4)] == [1, 10, 1, 2, 10]
    user.frame_offset = 100
    assert images.sequence_frame(user, 6) == 102
    assert images.sequence_file(str(tmp_path / "shot_0001.exr"), 37) == str(tmp_path / "shot_0037.exr")
    assert images.sequence_file(str(tmp_path / "v2" / "frame-9.png"), 120) == str(tmp_path / "v2" / "frame-120.png")


def test_image_sequence_texture_reads_the_current_frames_file(empty_scene, tmp_path):
    for k in (1, 2, 3):
        img = bpy.data.images.new(f"f{k}", 2, 2)
        img.pixels.foreach_set(np.full(16, 0.25 * k, np.float32))
        img.filepath_raw = str(tmp_path / f"seq_{k:04d}.png")
        img.file_format = "PNG"
        img.save()
    seq = bpy.data.images.load(str(tmp_path / "seq_0001.png"))
    seq.source = "SEQUENCE"
    mat = new_material("Seq")
    nt = mat.node_tree
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = seq
    tex.image_user.frame_duration = 3
    tex.image_user.frame_start = 10
    nt.links.new(tex.outputs["Color"], nt.nodes["Principled BSDF"].inputs["Base Color"])
    for frame, want in ((10, "seq_0001.png"), (11, "seq_0002.png"), (30, "seq_0003.png")):
        m, warnings = _read(mat, frame=frame)
        assert not warnings and m.base_color_texture.endswith(want), (frame, m.base_color_texture)


def test_movie_without_a_file_is_one_warning(empty_scene, tmp_path):
    img = bpy.data.images.new("clip", 2, 2)
    mat = new_material("Movie")
    nt = mat.node_tree
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = img
    nt.links.new(tex.outputs["Color"], nt.nodes["Principled BSDF"].inputs["Base Color"])
    img.source = "MOVIE"
    m, warnings = _read(mat)
    assert m.base_color_texture is None
    assert len(warnings) == 1 and "image 'clip' is a movie whose frames cannot be read" in warnings[0]


def test_movie_texture_reads_the_current_frame(empty_scene, tmp_path):
    """A movie written by Blender (4 frames of one colour each) on an Image Texture whose Image User
    starts at frame 10 (offset 1; cyclic with offset 0): the frame Blender shows at each scene frame,
    its bytes decoded as sRGB; the image is left unchanged and no data-block is added."""
    from motion_effects.effects.textures import TextureCache, srgb_to_linear
    colors = [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (0.4, 0.2, 1.0)]
    clip = bpy.data.images.load(write_movie(tmp_path / "clip_", colors))
    assert clip.source == "MOVIE"
    mat = new_material("Movie")
    nt = mat.node_tree
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = clip
    user = tex.image_user
    user.frame_duration, user.frame_start, user.frame_offset = 4, 10, 1
    nt.links.new(tex.outputs["Color"], nt.nodes["Principled BSDF"].inputs["Base Color"])
    n_images = len(bpy.data.images)
    uv = np.array([[0.5, 0.5], [0.1, 0.9]])
    # Blender's numbers: (frame - start + 1), wrapped when cyclic (0 -> 4), then + offset; the
    # movie holds its first and last frames beyond its ends
    for cyclic, offset, frames in ((False, 1, {9: 0, 10: 1, 11: 2, 12: 3, 13: 3, 30: 3}),
                                   (True, 0, {9: 3, 10: 0, 13: 3, 14: 0, 16: 2, 17: 3})):
        user.use_cyclic, user.frame_offset = cyclic, offset
        for frame, k in frames.items():
            m, warnings = _read(mat, frame=frame)
            assert not warnings
            want = srgb_to_linear(np.round(np.array(colors[k]) * 255.0) / 255.0)
            got = TextureCache().rgb(m.base_color_texture, uv)
            np.testing.assert_allclose(got, [want, want], atol=1e-6, err_msg=f"cyclic {cyclic} frame {frame}")
    assert not clip.is_dirty and len(bpy.data.images) == n_images


def test_attribute_node_data_is_cycles_outputs(empty_scene):
    """engine.meshes.read_corners ('ATTR', name): Color/Vector, Fac and Alpha as Cycles' Attribute
    node gives them, for each attribute type and domain, on a quad's two triangles."""
    from motion_effects.engine import meshes
    bpy.ops.mesh.primitive_plane_add(size=2.0)
    me = bpy.context.object.data
    me.calc_loop_triangles()
    tri = np.empty(6, np.int32)
    me.loop_triangles.foreach_get("vertices", tri)
    loops = np.empty(6, np.int32)
    me.loop_triangles.foreach_get("loops", loops)
    vals = {"f": ("FLOAT", "POINT", "value", np.array([0.1, 0.2, 0.3, 0.4])),
            "uv2": ("FLOAT2", "CORNER", "vector", np.arange(8, dtype=float).reshape(4, 2) / 10.0),
            "vec": ("FLOAT_VECTOR", "FACE", "vector", np.array([[0.3, 0.6, 1.2]])),
            "col": ("FLOAT_COLOR", "POINT", "color", np.array([[0.1, 0.2, 0.3, 0.5]] * 2 + [[0.9, 0.6, 0.3, 0.25]] * 2)),
            "i": ("INT", "FACE", "value", np.array([7])), "b": ("BOOLEAN", "POINT", "value", np.array([1, 0, 1, 0]))}
    for name, (t, dom, prop, v) in vals.items():
        a = me.attributes.new(name=name, type=t, domain=dom)
        a.data.foreach_set(prop, v.astype(bool if t == "BOOLEAN" else (np.int32 if t == "INT" else np.float32)).ravel())
    got = meshes.read_corners(me, 2, {("ATTR", k) for k in vals} | {("ATTR", "nope")})
    assert ("ATTR", "nope") not in got
    f = vals["f"][3][tri].reshape(2, 3)
    np.testing.assert_allclose(got[("ATTR", "f")], np.stack([f, f, f, f, np.ones_like(f)], -1), atol=1e-7)
    uv = vals["uv2"][3][loops].reshape(2, 3, 2)
    np.testing.assert_allclose(got[("ATTR", "uv2")], np.concatenate([uv, np.zeros((2, 3, 1)), uv[..., :1],
                                                                     np.ones((2, 3, 1))], -1), atol=1e-7)
    np.testing.assert_allclose(got[("ATTR", "vec")], np.tile([0.3, 0.6, 1.2, 0.7, 1.0], (2, 3, 1)), atol=1e-7)
    c = vals["col"][3][tri].reshape(2, 3, 4)
    np.testing.assert_allclose(got[("ATTR", "col")], np.concatenate([c[..., :3], c[..., :3].mean(-1, keepdims=True),
                                                                     c[..., 3:]], -1), atol=1e-7)
    np.testing.assert_allclose(got[("ATTR", "i")], np.tile([7.0, 7.0, 7.0, 7.0, 1.0], (2, 3, 1)), atol=0)
    b = vals["b"][3][tri].reshape(2, 3).astype(float)
    np.testing.assert_allclose(got[("ATTR", "b")][..., 3], b, atol=0)


def test_separate_combine_attribute_and_bump_are_read(empty_scene):
    mat, nt, bsdf = _tree("Nodes")
    attr = nt.nodes.new("ShaderNodeAttribute")
    attr.attribute_name = "h"
    sep = nt.nodes.new("ShaderNodeSeparateColor")
    sep.mode = "HSL"
    comb = nt.nodes.new("ShaderNodeCombineXYZ")
    nt.links.new(attr.outputs["Color"], sep.inputs["Color"])
    nt.links.new(sep.outputs[2], comb.inputs["Z"])
    nt.links.new(comb.outputs["Vector"], bsdf.inputs["Base Color"])
    bump = nt.nodes.new("ShaderNodeBump")
    bump.invert = True
    nt.links.new(attr.outputs["Fac"], bump.inputs["Height"])
    nm = nt.nodes.new("ShaderNodeNormalMap")
    nt.links.new(nm.outputs["Normal"], bump.inputs["Normal"])
    nt.links.new(bump.outputs["Normal"], bsdf.inputs["Normal"])
    assert ("ATTR", "h") in shading.corner_keys(types.SimpleNamespace(material_slots=[types.SimpleNamespace(material=mat)]))
    data = np.zeros((1, 3, 5))
    data[0, :, :] = (0.2, 0.4, 0.6, 0.4, 1.0)
    tangents = np.tile([1.0, 0.0, 0.0, 1.0], (1, 3, 1))
    m, warnings = _read(mat, {("ATTR", "h"): data, ("TANGENT", ""): tangents})
    assert not warnings, warnings
    base, normal = m.inputs["base_color"], m.inputs["normal"]
    assert isinstance(base, sn.Convert) and base.node.kind == "VECTOR"       # Combine XYZ into a colour
    assert isinstance(base.node, sn.Combine) and isinstance(base.node.c, sn.Separate) and base.node.c.mode == "HSL"
    assert isinstance(normal, sn.Bump) and normal.invert and isinstance(normal.normal, sn.NormalMap)
    fr = _Corners(face=np.zeros(1, np.int32), bary=np.array([[1.0, 0.0, 0.0]]))
    np.testing.assert_allclose(base.evaluate(sn.Env(fr)), [[0.0, 0.0, 0.4]], atol=1e-12)   # lightness 0.4
    # an object attribute is one warning naming the node, and the input's own value
    attr.attribute_type = "OBJECT"
    m, warnings = _read(mat, {("ATTR", "h"): data, ("TANGENT", ""): tangents})
    assert any("(Attribute) reads a object attribute" in w for w in warnings), warnings
