"""Shader nodes linked into a material's colour inputs (effects/shadernodes.py, engine/shading.py)
against Cycles direct light, as tests/test_cycles_materials.py compares them: relative RMSE over the
fully covered pixels within 2 % plus twice Cycles' own noise."""
import math

import numpy as np
import pytest

import bpy  # noqa: F401
from blender_util import addon, empty_scene, write_movie  # noqa: F401  (fixtures)
from test_cycles_materials import _compare, _light, _ours, _principled, _setup, _sphere

pytestmark = pytest.mark.slow    # every case renders Cycles references


def _corner_colors(ob, name, fn, domain="CORNER"):
    """A FLOAT_COLOR attribute on ob's mesh: fn(vertex positions (k, 3)) -> (k, 3) colours."""
    me = ob.data
    attr = me.color_attributes.new(name=name, type="FLOAT_COLOR", domain=domain)
    co = np.empty(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3).astype(np.float64)
    if domain == "CORNER":
        vi = np.empty(len(me.loops), np.int32)
        me.loops.foreach_get("vertex_index", vi)
        co = co[vi]
    rgb = fn(co)
    attr.data.foreach_set("color", np.concatenate([rgb, np.ones((rgb.shape[0], 1))], axis=1).astype(np.float32).ravel())
    return attr


def _lit_sphere(scene, mat):
    _setup(scene)
    ob = _sphere(scene, mat)
    _light(scene, "SUN", 3.0, rotation=(math.radians(-25.0), math.radians(30.0), 0.0))
    return ob


def _link(mat, out, inp):
    mat.node_tree.links.new(out, inp)


def _data_texture(mat, name, rgba):
    """An Image Texture node in `mat` reading a generated Non-Color float image of the (h, w, 4)
    pixels `rgba` (row 0 at the bottom, as Blender stores them)."""
    rgba = np.asarray(rgba, dtype=np.float32)
    img = bpy.data.images.new(name, rgba.shape[1], rgba.shape[0], float_buffer=True)
    img.colorspace_settings.name = "Non-Color"
    img.pixels.foreach_set(rgba.ravel())
    tex = mat.node_tree.nodes.new("ShaderNodeTexImage")
    tex.image = img
    return tex


def test_color_attribute_matches_cycles(empty_scene, tmp_path):
    mat = _principled("Attr", Roughness=0.5)
    nt = mat.node_tree
    node = nt.nodes.new("ShaderNodeVertexColor")
    node.layer_name = "Paint"
    _link(mat, node.outputs["Color"], nt.nodes["Principled BSDF"].inputs["Base Color"])
    ob = _lit_sphere(empty_scene, mat)
    _corner_colors(ob, "Paint", lambda p: np.stack([0.5 + 0.4 * p[:, 0], 0.5 + 0.4 * p[:, 1],
                                                    0.3 + 0.2 * p[:, 2]], axis=1))
    err, noise, warnings = _compare(empty_scene, tmp_path)
    assert not warnings
    assert err < 0.02 + 2.0 * noise, (err, noise)


def test_math_ramp_mix_hsv_chain_matches_cycles(empty_scene, tmp_path):
    """Color Attribute -> Math (colour to float, Multiply, Power) -> Color Ramp -> Mix (Multiply by
    an RGB) -> Hue/Saturation/Value -> Base Color; a constant Math chain on Roughness is folded."""
    mat = _principled("Chain")
    nt = mat.node_tree
    bsdf = nt.nodes["Principled BSDF"]
    attr = nt.nodes.new("ShaderNodeVertexColor")
    attr.layer_name = "Grey"
    mul = nt.nodes.new("ShaderNodeMath")
    mul.operation = "MULTIPLY"
    mul.inputs[1].default_value = 1.4
    pw = nt.nodes.new("ShaderNodeMath")
    pw.operation = "POWER"
    pw.inputs[1].default_value = 1.5
    pw.use_clamp = True
    ramp = nt.nodes.new("ShaderNodeValToRGB")
    els = ramp.color_ramp.elements
    els[0].position, els[0].color = 0.1, (0.9, 0.2, 0.1, 1.0)
    els[1].position, els[1].color = 0.9, (0.1, 0.4, 0.9, 1.0)
    mid = els.new(0.5)
    mid.color = (0.2, 0.9, 0.3, 1.0)
    mix = nt.nodes.new("ShaderNodeMix")
    mix.data_type = "RGBA"
    mix.blend_type = "MULTIPLY"
    mix.inputs["Factor"].default_value = 0.7
    ins = {s.identifier: s for s in mix.inputs}
    ins["B_Color"].default_value = (1.0, 0.8, 0.6, 1.0)
    hsv = nt.nodes.new("ShaderNodeHueSaturation")
    hsv.inputs["Hue"].default_value = 0.6
    hsv.inputs["Saturation"].default_value = 0.8
    hsv.inputs["Value"].default_value = 0.9
    _link(mat, attr.outputs["Color"], mul.inputs[0])
    _link(mat, mul.outputs[0], pw.inputs[0])
    _link(mat, pw.outputs[0], ramp.inputs["Fac"])
    _link(mat, ramp.outputs["Color"], ins["A_Color"])
    _link(mat, {s.identifier: s for s in mix.outputs}["Result_Color"], hsv.inputs["Color"])
    _link(mat, hsv.outputs["Color"], bsdf.inputs["Base Color"])
    rough = nt.nodes.new("ShaderNodeMath")
    rough.operation = "MULTIPLY_ADD"
    rough.inputs[0].default_value, rough.inputs[1].default_value, rough.inputs[2].default_value = 0.2, 0.5, 0.3
    _link(mat, rough.outputs[0], bsdf.inputs["Roughness"])
    ob = _lit_sphere(empty_scene, mat)
    _corner_colors(ob, "Grey", lambda p: np.repeat(0.5 + 0.45 * p[:, :1] * p[:, 1:2] + 0.3 * p[:, 2:3] ** 2, 3,
                                                   axis=1), domain="POINT")
    err, noise, warnings = _compare(empty_scene, tmp_path)
    assert not warnings
    assert err < 0.02 + 2.0 * noise, (err, noise)


def test_image_on_a_second_uv_map_matches_cycles(empty_scene, tmp_path):
    img = bpy.data.images.new("Checks", 8, 4)
    i, j = np.meshgrid(np.arange(8), np.arange(4))
    on = ((i + j) % 2 == 0)[:, :, None]
    img.pixels.foreach_set(np.where(on, [0.9, 0.5, 0.1, 1.0], [0.2, 0.6, 0.9, 1.0]).astype(np.float32).ravel())
    mat = _principled("Second", Roughness=0.6)
    nt = mat.node_tree
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = img
    uvn = nt.nodes.new("ShaderNodeUVMap")
    uvn.uv_map = "Second"
    _link(mat, uvn.outputs["UV"], tex.inputs["Vector"])
    _link(mat, tex.outputs["Color"], nt.nodes["Principled BSDF"].inputs["Base Color"])
    ob = _lit_sphere(empty_scene, mat)
    me = ob.data
    first = np.empty(len(me.loops) * 2, np.float32)
    me.uv_layers[0].uv.foreach_get("vector", first)
    second = me.uv_layers.new(name="Second")
    uv = first.reshape(-1, 2)
    second.uv.foreach_set("vector", np.stack([2.0 * uv[:, 1] + 0.1, 1.5 * uv[:, 0]], axis=1).astype(np.float32).ravel())
    me.uv_layers.active_index = 0          # the image is not on the active (render) map
    err, noise, warnings = _compare(empty_scene, tmp_path)
    assert not warnings
    assert err < 0.02 + 2.0 * noise, (err, noise)


def _emission_backdrop(scene, color=(0.2, 0.3, 0.6)):
    """A plane of pure emission behind the sphere (no light of its own to shadow), filling the view."""
    bpy.ops.mesh.primitive_plane_add(size=12.0, location=(0.0, 0.0, -3.0))
    mat = bpy.data.materials.new("Backdrop")
    if mat.node_tree is None:                 # Blender 4.2 makes node trees only with use_nodes
        mat.use_nodes = True
    nt = mat.node_tree
    nt.nodes.clear()
    em = nt.nodes.new("ShaderNodeEmission")
    em.inputs["Color"].default_value = (*color, 1.0)
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    nt.links.new(em.outputs["Emission"], out.inputs["Surface"])
    bpy.context.object.data.materials.append(mat)


@pytest.mark.parametrize("varying", [False, True])
def test_alpha_is_coverage_like_cycles(empty_scene, tmp_path, varying):
    """Principled Alpha 0.45 (or a Color Attribute's luminance, 0.2-0.8 over the card) on a lit card
    in front of an emitting backdrop: Cycles mixes in the backdrop by 1 - alpha, ours composites the
    card with coverage alpha.  (A card, not a sphere: a sphere's inner back face is lit through its
    front in Cycles by a transparent shadow, and we have no shadows.)"""
    mat = _principled("Glass", Roughness=0.5, Alpha=0.45)
    _setup(empty_scene)
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=16, y_subdivisions=16, size=2.4,
                                    rotation=(math.radians(25.0), math.radians(-15.0), 0.0))
    ob = bpy.context.object
    ob.data.materials.append(mat)
    _light(empty_scene, "SUN", 3.0, rotation=(math.radians(-25.0), math.radians(30.0), 0.0))
    if varying:
        nt = mat.node_tree
        node = nt.nodes.new("ShaderNodeVertexColor")
        node.layer_name = "A"
        _link(mat, node.outputs["Color"], nt.nodes["Principled BSDF"].inputs["Alpha"])
        _corner_colors(ob, "A", lambda p: np.repeat(0.5 + 0.25 * p[:, :1], 3, axis=1))
    _emission_backdrop(empty_scene)
    err, noise, warnings = _compare(empty_scene, tmp_path)
    assert not warnings
    assert err < 0.02 + 2.0 * noise, (err, noise)
    # the comparison covered the card: its centre is neither the card alone nor the backdrop
    ours, _ = _ours(empty_scene)
    centre = ours[ours.shape[0] // 2, ours.shape[1] // 2]
    assert centre[3] == pytest.approx(1.0, abs=1e-12)
    assert abs(centre[2] - 0.6) > 0.05 and abs(centre[2] - centre[0]) > 0.05


def test_tangent_space_normal_map_matches_cycles(empty_scene, tmp_path):
    """A Non-Color generated image of smooth tangent-space normals (waves in u and v) through a
    Normal Map of strength 0.8 into the Principled Normal."""
    w, h = 128, 64
    u, v = np.meshgrid((np.arange(w) + 0.5) / w, (np.arange(h) + 0.5) / h)
    nx, ny = 0.35 * np.sin(2.0 * np.pi * 3.0 * u), 0.3 * np.cos(2.0 * np.pi * 2.0 * v)
    nz = np.sqrt(1.0 - nx ** 2 - ny ** 2)
    px = np.stack([0.5 + 0.5 * nx, 0.5 + 0.5 * ny, 0.5 + 0.5 * nz, np.ones_like(nx)], axis=2)
    mat = _principled("Bumpy", Roughness=0.45, **{"Base Color": (0.7, 0.5, 0.3)})
    nt = mat.node_tree
    tex = _data_texture(mat, "Bumps", px)
    nm = nt.nodes.new("ShaderNodeNormalMap")
    nm.inputs["Strength"].default_value = 0.8
    _link(mat, tex.outputs["Color"], nm.inputs["Color"])
    _link(mat, nm.outputs["Normal"], nt.nodes["Principled BSDF"].inputs["Normal"])
    _lit_sphere(empty_scene, mat)
    err, noise, warnings = _compare(empty_scene, tmp_path)
    assert not warnings
    assert err < 0.02 + 2.0 * noise, (err, noise)


def test_checker_into_roughness_matches_cycles(empty_scene, tmp_path):
    """A Non-Color generated checker (0.15 and 0.7) through an Image Texture into Roughness, so
    the highlight is sharp on some squares and broad on others."""
    i, j = np.meshgrid(np.arange(8), np.arange(4))
    on = ((i + j) % 2 == 0)[:, :, None]
    mat = _principled("RoughTex", **{"Base Color": (0.8, 0.35, 0.1)})
    nt = mat.node_tree
    tex = _data_texture(mat, "RoughChecks", np.where(on, [0.15, 0.15, 0.15, 1.0], [0.7, 0.7, 0.7, 1.0]))
    _link(mat, tex.outputs["Color"], nt.nodes["Principled BSDF"].inputs["Roughness"])
    _lit_sphere(empty_scene, mat)
    err, noise, warnings = _compare(empty_scene, tmp_path)
    assert not warnings
    assert err < 0.02 + 2.0 * noise, (err, noise)


def test_gradient_into_metallic_and_specular_matches_cycles(empty_scene, tmp_path):
    """A Color Attribute gradient (0 to 1 across the sphere) into Metallic, and 1 - it through a
    Math node into Specular IOR Level, at roughness 0.35."""
    mat = _principled("MetalGrad", Roughness=0.35, **{"Base Color": (0.9, 0.6, 0.2)})
    nt = mat.node_tree
    bsdf = nt.nodes["Principled BSDF"]
    attr = nt.nodes.new("ShaderNodeVertexColor")
    attr.layer_name = "Grad"
    inv = nt.nodes.new("ShaderNodeMath")
    inv.operation = "SUBTRACT"
    inv.inputs[0].default_value = 1.0
    _link(mat, attr.outputs["Color"], bsdf.inputs["Metallic"])
    _link(mat, attr.outputs["Color"], inv.inputs[1])
    _link(mat, inv.outputs[0], bsdf.inputs["Specular IOR Level"])
    ob = _lit_sphere(empty_scene, mat)
    _corner_colors(ob, "Grad", lambda p: np.repeat(np.clip(0.5 + 0.5 * p[:, :1], 0.0, 1.0), 3, axis=1),
                   domain="POINT")
    err, noise, warnings = _compare(empty_scene, tmp_path)
    assert not warnings
    assert err < 0.02 + 2.0 * noise, (err, noise)


def test_movie_frame_matches_cycles(empty_scene, tmp_path):
    """A movie written by Blender (one colour per frame) on Base Color, its Image User starting at
    scene frame 3 with offset 1: at scene frames 3 and 9 both renderers show Blender's frame (2 and
    the last, held), which a wrong frame would miss by far more than the bound."""
    colors = [(0.9, 0.2, 0.1), (0.2, 0.8, 0.3), (0.1, 0.3, 0.9), (0.8, 0.7, 0.2)]
    clip = bpy.data.images.load(write_movie(tmp_path / "clip_", colors))
    mat = _principled("Movie", Roughness=0.5)
    nt = mat.node_tree
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = clip
    tex.image_user.frame_duration, tex.image_user.frame_start, tex.image_user.frame_offset = 4, 3, 1
    _link(mat, tex.outputs["Color"], nt.nodes["Principled BSDF"].inputs["Base Color"])
    _lit_sphere(empty_scene, mat)
    for frame in (3, 9):
        empty_scene.frame_set(frame)
        err, noise, warnings = _compare(empty_scene, tmp_path)
        assert not warnings
        assert err < 0.02 + 2.0 * noise, (frame, err, noise)


def _attribute(ob, name, data_type, domain, fn):
    """A generic attribute on ob's mesh: fn(positions (k, 3) of its domain's elements: vertices,
    face centres or corner vertices) -> (k,) or (k, c) values."""
    me = ob.data
    attr = me.attributes.new(name=name, type=data_type, domain=domain)
    co = np.empty(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3).astype(np.float64)
    if domain == "FACE":
        co = np.array([p.center[:] for p in me.polygons])
    elif domain == "CORNER":
        vi = np.empty(len(me.loops), np.int32)
        me.loops.foreach_get("vertex_index", vi)
        co = co[vi]
    prop = "value" if data_type == "FLOAT" else ("color" if "COLOR" in data_type else "vector")
    attr.data.foreach_set(prop, np.asarray(fn(co), np.float32).ravel())
    return attr


def _attr_node(nt, name):
    node = nt.nodes.new("ShaderNodeAttribute")
    node.attribute_type = "GEOMETRY"
    node.attribute_name = name
    return node


def test_separate_combine_color_and_xyz_match_cycles(empty_scene, tmp_path):
    """Color Attribute -> Separate Color (HSV) -> hue halved by a Math node -> Combine Color (HSV) ->
    Base Color; the same colour through Separate XYZ -> Combine XYZ (channels swapped) -> Separate
    Color (RGB) green -> Roughness."""
    mat = _principled("SepComb")
    nt = mat.node_tree
    bsdf = nt.nodes["Principled BSDF"]
    attr = nt.nodes.new("ShaderNodeVertexColor")
    attr.layer_name = "Paint"
    sep = nt.nodes.new("ShaderNodeSeparateColor")
    sep.mode = "HSV"
    half = nt.nodes.new("ShaderNodeMath")
    half.operation = "MULTIPLY"
    half.inputs[1].default_value = 0.5
    comb = nt.nodes.new("ShaderNodeCombineColor")
    comb.mode = "HSV"
    _link(mat, attr.outputs["Color"], sep.inputs["Color"])
    _link(mat, sep.outputs[0], half.inputs[0])
    _link(mat, half.outputs[0], comb.inputs[0])
    _link(mat, sep.outputs[1], comb.inputs[1])
    _link(mat, sep.outputs[2], comb.inputs[2])
    _link(mat, comb.outputs["Color"], bsdf.inputs["Base Color"])
    sxyz = nt.nodes.new("ShaderNodeSeparateXYZ")
    cxyz = nt.nodes.new("ShaderNodeCombineXYZ")
    srgb = nt.nodes.new("ShaderNodeSeparateColor")
    _link(mat, attr.outputs["Color"], sxyz.inputs["Vector"])
    _link(mat, sxyz.outputs["X"], cxyz.inputs["Y"])
    _link(mat, sxyz.outputs["Y"], cxyz.inputs["Z"])
    _link(mat, sxyz.outputs["Z"], cxyz.inputs["X"])
    _link(mat, cxyz.outputs["Vector"], srgb.inputs["Color"])
    _link(mat, srgb.outputs[1], bsdf.inputs["Roughness"])      # the colour's red channel
    ob = _lit_sphere(empty_scene, mat)
    _corner_colors(ob, "Paint", lambda p: np.stack([0.5 + 0.4 * p[:, 0], 0.4 + 0.3 * p[:, 1],
                                                    0.3 + 0.25 * p[:, 2]], axis=1))
    err, noise, warnings = _compare(empty_scene, tmp_path)
    assert not warnings
    assert err < 0.02 + 2.0 * noise, (err, noise)


def test_attribute_node_matches_cycles(empty_scene, tmp_path):
    """Attribute nodes: a face-domain vector attribute's Color into Base Color, a point-domain float
    attribute's Fac through a Math node into Roughness."""
    mat = _principled("Attrs")
    nt = mat.node_tree
    bsdf = nt.nodes["Principled BSDF"]
    tint, rough = _attr_node(nt, "tint"), _attr_node(nt, "rough")
    ma = nt.nodes.new("ShaderNodeMath")
    ma.operation = "MULTIPLY_ADD"
    ma.inputs[1].default_value, ma.inputs[2].default_value = 0.6, 0.2
    _link(mat, tint.outputs["Color"], bsdf.inputs["Base Color"])
    _link(mat, rough.outputs["Fac"], ma.inputs[0])
    _link(mat, ma.outputs[0], bsdf.inputs["Roughness"])
    ob = _lit_sphere(empty_scene, mat)
    _attribute(ob, "tint", "FLOAT_VECTOR", "FACE", lambda p: np.stack([0.5 + 0.4 * np.sign(p[:, 0]) * p[:, 0] ** 2,
                                                                      0.3 + 0.2 * p[:, 1], 0.4 + 0.3 * p[:, 2]], 1))
    _attribute(ob, "rough", "FLOAT", "POINT", lambda p: 0.5 + 0.5 * p[:, 0] * p[:, 1])
    err, noise, warnings = _compare(empty_scene, tmp_path)
    assert not warnings
    assert err < 0.02 + 2.0 * noise, (err, noise)


@pytest.mark.parametrize("invert", [False, True])
def test_bump_matches_cycles(empty_scene, tmp_path, invert):
    """A Bump node (strength 0.8, distance 0.25, optionally inverted) on a point attribute's waves
    into the Principled Normal, under a low sun so that the bumps show."""
    mat = _principled("Bumped", Roughness=0.4, **{"Base Color": (0.7, 0.55, 0.4)})
    nt = mat.node_tree
    h = _attr_node(nt, "height")
    bump = nt.nodes.new("ShaderNodeBump")
    bump.inputs["Strength"].default_value = 0.8
    bump.inputs["Distance"].default_value = 0.25
    bump.invert = invert
    _link(mat, h.outputs["Fac"], bump.inputs["Height"])
    _link(mat, bump.outputs["Normal"], nt.nodes["Principled BSDF"].inputs["Normal"])
    ob = _lit_sphere(empty_scene, mat)
    _attribute(ob, "height", "FLOAT", "POINT", lambda p: 0.5 + 0.5 * np.sin(7.0 * p[:, 0]) * np.cos(5.0 * p[:, 1]))
    err, noise, warnings = _compare(empty_scene, tmp_path)
    assert not warnings
    assert err < 0.02 + 2.0 * noise, (err, noise)


def test_bump_from_an_image_matches_cycles(empty_scene, tmp_path):
    """A Bump node (strength 0.8, distance 0.05) on a Non-Color image of smooth waves: a height that
    is not linear over a triangle, so ours and Cycles differ a little.  Both take finite differences
    over a tenth of a pixel from Blender 4.5 (0.3 % RMSE); before 4.5 Cycles steps a whole pixel
    along two directions of its own in the surface's plane where ours steps along the pixel's x
    and y, which costs 2 % here on 4.2 and more on finer detail (left as it is)."""
    w, h = 128, 64
    u, v = np.meshgrid((np.arange(w) + 0.5) / w, (np.arange(h) + 0.5) / h)
    hh = 0.5 + 0.5 * np.sin(2.0 * np.pi * 2.0 * u) * np.cos(2.0 * np.pi * 1.5 * v)
    mat = _principled("BumpImage", Roughness=0.4, **{"Base Color": (0.7, 0.55, 0.4)})
    nt = mat.node_tree
    tex = _data_texture(mat, "Heights", np.stack([hh, hh, hh, np.ones_like(hh)], 2))
    bump = nt.nodes.new("ShaderNodeBump")
    bump.inputs["Strength"].default_value = 0.8
    bump.inputs["Distance"].default_value = 0.05
    _link(mat, tex.outputs["Color"], bump.inputs["Height"])
    _link(mat, bump.outputs["Normal"], nt.nodes["Principled BSDF"].inputs["Normal"])
    _lit_sphere(empty_scene, mat)
    err, noise, warnings = _compare(empty_scene, tmp_path)
    assert not warnings
    assert err < 0.02 + 2.0 * noise, (err, noise)
