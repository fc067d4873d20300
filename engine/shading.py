"""Materials and the world as the renderer's shading inputs (DESIGN.md §5): a material's node tree
read into effects.scene.Material / MixMaterial / MaterialSlots (one warning per material for what is
not rendered), the world's colour or Environment Texture."""
from __future__ import annotations

import bpy
import numpy as np

from ..effects import shadernodes as sn
from ..effects.scene import Material, MaterialSlots, MixMaterial
from . import nodes
from .errors import SceneReadError
from .images import image_path


def _socket_value(node, name, default):
    """The unlinked value of node's input `name` (engine.nodes.socket_value), default without one."""
    s = node.inputs.get(name)
    return default if s is None else nodes.socket_value(s)


def _fmt(v) -> str:
    return f"{v:g}" if isinstance(v, float) else "(" + ", ".join(f"{x:g}" for x in v) + ")"


class _Reader:
    """Reads the shader nodes linked into a material's inputs (effects.shadernodes): warn(message)
    reports what is not evaluated, corners holds the object's per-corner mesh data (engine.meshes.
    read_corners, keys from corner_keys), frame the scene frame (image sequences)."""

    def __init__(self, warn, corners=None, frame=None, strict=False):
        self.warn, self.corners, self.frame, self.strict = warn, corners or {}, frame, strict

    def image_file(self, node):
        """The file of an Image Texture node's image at the current frame, or None (reported)."""
        img = node.image
        if img is None:
            self.warn(f"image texture '{node.name}' has no image; rendering without it")
            return None
        try:
            return image_path(img, node.image_user, self.frame)
        except SceneReadError as e:
            if self.strict:
                raise
            self.warn(f"{e}; rendering without this texture")
            return None

    def corner(self, key, node, what):
        data = self.corners.get(key)
        if data is None:
            self.warn(f"node '{node.name}' reads {what}, which the mesh does not have; using 0")
        return data

    def expr(self, socket, kind, depth=0):
        """What is linked into `socket` as an effects.shadernodes node of `kind` (its own value when
        unlinked; a node Motion Effects does not evaluate gives one warning and that value)."""
        own = sn.Value(nodes.socket_value(socket, 3) if socket.type in ("RGBA", "VECTOR") else
                       nodes.socket_value(socket), "FLOAT" if socket.type in ("VALUE", "INT") else
                       ("VECTOR" if socket.type == "VECTOR" else "COLOR"))
        if not socket.is_linked:
            return sn.as_kind(own, kind)
        link = socket.links[0]
        node, out = link.from_node, link.from_socket
        while node.bl_idname == "NodeReroute" or node.mute:
            src = node.inputs[0] if node.bl_idname == "NodeReroute" else \
                next((lk.from_socket for lk in node.internal_links if lk.to_socket == out), None)
            if src is None or not src.is_linked:
                return sn.as_kind(own if src is None else self.expr(src, kind, depth + 1), kind)
            node, out = src.links[0].from_node, src.links[0].from_socket
        reader = _NODE_READERS.get(node.bl_idname)
        problem = None
        if depth > 32:
            problem = "is more than 32 nodes deep"
        elif reader is None:
            problem = f"({node.bl_idname}) is not evaluated by Motion Effects"
        if problem is None:
            try:
                return sn.as_kind(reader(self, node, out, depth + 1), kind)
            except _Unsupported as e:
                problem = str(e)
        self.warn(f"node '{node.name}' {problem}; input '{socket.name}' of '{socket.node.name}' uses its own "
                  f"value {_fmt(own.value)}")
        return sn.as_kind(own, kind)

    def inp(self, node, name, kind, depth):
        return self.expr(node.inputs[name], kind, depth)


class _Unsupported(Exception):
    """A node setting Motion Effects does not evaluate (the message says which)."""


def _read_value(rd, node, out, depth):
    return sn.Value(nodes.socket_value(out), "FLOAT")


def _read_rgb(rd, node, out, depth):
    return sn.Value(nodes.socket_value(out, 3), "COLOR")


def _read_uv_map(rd, node, out, depth):
    data = rd.corner(("UV", node.uv_map), node, f"UV map '{node.uv_map}'" if node.uv_map else "a UV map")
    return sn.Corner(data if data is not None else np.zeros((1, 3, 2)), "VECTOR", slice(0, 2), node.uv_map)


def _read_color_attribute(rd, node, out, depth):
    name = node.layer_name
    data = rd.corner(("COLOR", name), node, f"color attribute '{name}'" if name else "a color attribute")
    data = data if data is not None else np.zeros((1, 3, 4))
    if out.identifier == "Alpha":
        return sn.Corner(data, "FLOAT", slice(3, 4), name)
    return sn.Corner(data, "COLOR", slice(0, 3), name)


def _read_image(rd, node, out, depth):
    if node.projection != "FLAT":
        raise _Unsupported(f"(Image Texture) has projection {node.projection}; Motion Effects reads Flat only")
    path = rd.image_file(node)
    if path is None:
        raise _Unsupported("(Image Texture) has no readable image")
    vec = node.inputs["Vector"]
    uvs = None
    if not vec.is_linked:
        uvs = rd.corner(("UV", ""), node, "the active render UV map")
        vector = sn.Corner(uvs if uvs is not None else np.zeros((1, 3, 2)), "VECTOR", slice(0, 2), "")
    else:
        vector = rd.expr(vec, "VECTOR", depth)
        if isinstance(vector, sn.Corner):
            uvs = vector.data     # a UV map itself: filtered with its footprint
    return sn.ImageTexture(path, vector, "ALPHA" if out.identifier == "Alpha" else "COLOR",
                           uvs=uvs if uvs is not None and uvs.shape[0] > 1 else None)


def _read_mix(rd, node, out, depth):
    if node.bl_idname == "ShaderNodeMixRGB":
        fac, a, b = node.inputs["Fac"], node.inputs["Color1"], node.inputs["Color2"]
        blend, clamp_factor, clamp_result = node.blend_type, True, node.use_clamp
    else:
        if node.data_type not in ("RGBA", "FLOAT"):
            raise _Unsupported(f"(Mix) mixes {node.data_type.lower()}s; Motion Effects mixes colours and floats")
        ins = {s.identifier: s for s in node.inputs}
        suffix = "Color" if node.data_type == "RGBA" else "Float"
        fac, a, b = ins["Factor_Float"], ins["A_" + suffix], ins["B_" + suffix]
        blend = node.blend_type if node.data_type == "RGBA" else "MIX"
        clamp_factor, clamp_result = node.clamp_factor, node.clamp_result and node.data_type == "RGBA"
        if node.data_type == "FLOAT":
            return sn.FloatMix(rd.expr(fac, "FLOAT", depth), rd.expr(a, "FLOAT", depth), rd.expr(b, "FLOAT", depth),
                               clamp_factor)
    if blend not in sn.BLEND_TYPES:
        raise _Unsupported(f"(Mix) has blend type {blend}, which Motion Effects does not evaluate")
    return sn.Mix(blend, rd.expr(fac, "FLOAT", depth), rd.expr(a, "COLOR", depth), rd.expr(b, "COLOR", depth),
                  clamp_factor, clamp_result)


def _read_ramp(rd, node, out, depth):
    ramp = node.color_ramp
    if ramp.color_mode != "RGB" or ramp.interpolation not in ("LINEAR", "CONSTANT", "EASE"):
        raise _Unsupported(f"(Color Ramp) interpolates {ramp.color_mode} {ramp.interpolation}; Motion Effects "
                           "evaluates RGB ramps with Linear, Constant or Ease")
    elements = tuple((float(e.position), tuple(float(c) for c in e.color)) for e in ramp.elements)
    return sn.ColorRamp(elements, ramp.interpolation, rd.inp(node, "Fac", "FLOAT", depth),
                        "ALPHA" if out.identifier == "Alpha" else "COLOR")


def _read_math(rd, node, out, depth):
    if node.operation not in sn.MATH_OPS:
        raise _Unsupported(f"(Math) has operation {node.operation}, which Motion Effects does not evaluate")
    a, b, c = (rd.expr(node.inputs[i], "FLOAT", depth) for i in range(3))
    return sn.Math(node.operation, a, b, c, node.use_clamp)


def _read_hsv(rd, node, out, depth):
    return sn.HueSaturation(*(rd.inp(node, k, "FLOAT", depth) for k in ("Hue", "Saturation", "Value", "Fac")),
                            rd.inp(node, "Color", "COLOR", depth))


def _read_normal_map(rd, node, out, depth):
    if node.space != "TANGENT":
        raise _Unsupported(f"(Normal Map) is in {node.space.lower()} space; Motion Effects evaluates tangent space")
    data = rd.corner(("TANGENT", node.uv_map), node,
                     f"the tangents of UV map '{node.uv_map}'" if node.uv_map else "the tangents of its UV map")
    if data is None:
        raise _Unsupported("(Normal Map) has no tangents (a UV map is needed, and faces of at most four corners)")
    return sn.NormalMap(rd.inp(node, "Strength", "FLOAT", depth), rd.inp(node, "Color", "COLOR", depth), data)


def _read_attribute(rd, node, out, depth):
    if node.attribute_type != "GEOMETRY":
        raise _Unsupported(f"(Attribute) reads a {node.attribute_type.lower().replace('_', ' ')} attribute; "
                           "Motion Effects reads geometry attributes")
    name = node.attribute_name
    data = rd.corner(("ATTR", name), node, f"attribute '{name}'" if name else "an attribute without a name")
    data = data if data is not None else np.zeros((1, 3, 5))
    if out.identifier == "Fac":
        return sn.Corner(data, "FLOAT", slice(3, 4), name)
    if out.identifier == "Alpha":
        return sn.Corner(data, "FLOAT", slice(4, 5), name)
    return sn.Corner(data, "VECTOR" if out.identifier == "Vector" else "COLOR", slice(0, 3), name)


# Separate / Combine nodes: bl_idname -> (mode or None for the node's own, kind of the colour side)
_SEPCOMB = {"ShaderNodeSeparateColor": (None, "COLOR"), "ShaderNodeCombineColor": (None, "COLOR"),
            "ShaderNodeSeparateXYZ": ("RGB", "VECTOR"), "ShaderNodeCombineXYZ": ("RGB", "VECTOR"),
            "ShaderNodeSeparateRGB": ("RGB", "COLOR"), "ShaderNodeCombineRGB": ("RGB", "COLOR"),
            "ShaderNodeSeparateHSV": ("HSV", "COLOR"), "ShaderNodeCombineHSV": ("HSV", "COLOR")}


def _sepcomb_mode(node):
    mode, kind = _SEPCOMB[node.bl_idname]
    mode = mode or node.mode
    if mode not in ("RGB", "HSV", "HSL"):
        raise _Unsupported(f"has mode {mode}, which Motion Effects does not evaluate")
    return mode, kind


def _read_separate(rd, node, out, depth):
    mode, kind = _sepcomb_mode(node)
    index = [o.identifier for o in node.outputs].index(out.identifier)
    return sn.Separate(mode, rd.expr(node.inputs[0], kind, depth), index)


def _read_combine(rd, node, out, depth):
    mode, kind = _sepcomb_mode(node)
    return sn.Combine(mode, *(rd.expr(node.inputs[i], "FLOAT", depth) for i in range(3)), kind=kind)


def _read_bump(rd, node, out, depth):
    normal = _normal(node, rd)
    fw = node.inputs.get("Filter Width")          # Blender 4.5 and later; before, a whole pixel
    return sn.Bump(rd.inp(node, "Strength", "FLOAT", depth), rd.inp(node, "Distance", "FLOAT", depth),
                   rd.inp(node, "Height", "FLOAT", depth), normal, invert=node.invert,
                   filter_width=float(nodes.socket_value(fw)) if fw is not None else 1.0)


_NORMAL_READERS = {"ShaderNodeNormalMap": _read_normal_map, "ShaderNodeBump": _read_bump}


def _normal(node, rd):
    """The shader node for a BSDF's (or a Bump's) Normal input, or None (the surface's own normal): a
    Normal Map or a Bump is evaluated, anything else linked there gives one warning and the own
    normal."""
    s = node.inputs.get("Normal")
    if s is None or not s.is_linked:
        return None
    src = s.links[0].from_node
    reader = _NORMAL_READERS.get(src.bl_idname)
    if reader is None or src.mute:
        rd.warn(f"node '{src.name}' ({src.bl_idname}) linked into '{node.name}' input 'Normal' is not "
                "evaluated by Motion Effects; using the surface's own normal")
        return None
    try:
        return reader(rd, src, s.links[0].from_socket, 1)
    except _Unsupported as e:
        rd.warn(f"node '{src.name}' {e}; using the surface's own normal")
        return None


_NODE_READERS = {
    "ShaderNodeValue": _read_value, "ShaderNodeRGB": _read_rgb, "ShaderNodeUVMap": _read_uv_map,
    "ShaderNodeVertexColor": _read_color_attribute, "ShaderNodeTexImage": _read_image,
    "ShaderNodeMix": _read_mix, "ShaderNodeMixRGB": _read_mix, "ShaderNodeValToRGB": _read_ramp,
    "ShaderNodeMath": _read_math, "ShaderNodeHueSaturation": _read_hsv, "ShaderNodeAttribute": _read_attribute,
    **{k: (_read_separate if "Separate" in k else _read_combine) for k in _SEPCOMB},
}


def corner_keys(ob) -> frozenset:
    """The per-corner data the shader nodes of ob's materials read (engine.meshes.read_corners keys):
    UV maps of UV Map nodes and of Image Textures without a linked Vector (the active render map,
    ''), colour attributes of Color Attribute nodes, tangents of tangent-space Normal Maps, the
    named attributes of Attribute nodes (geometry type)."""
    keys = set()
    for slot in ob.material_slots:
        mat = slot.material
        if mat is None or mat.node_tree is None:
            continue
        for n in mat.node_tree.nodes:
            if n.bl_idname == "ShaderNodeUVMap":
                keys.add(("UV", n.uv_map))
            elif n.bl_idname == "ShaderNodeTexImage" and not n.inputs["Vector"].is_linked:
                keys.add(("UV", ""))
            elif n.bl_idname == "ShaderNodeVertexColor":
                keys.add(("COLOR", n.layer_name))
            elif n.bl_idname == "ShaderNodeNormalMap" and n.space == "TANGENT":
                keys.add(("TANGENT", n.uv_map))
            elif n.bl_idname == "ShaderNodeAttribute" and n.attribute_type == "GEOMETRY" and n.attribute_name:
                keys.add(("ATTR", n.attribute_name))
    return frozenset(keys)


def _float(node, name, default, rd):
    """(value, shader node) for a float input evaluated per fragment: its value, or the linked nodes
    (a constant tree folded to its value, the node None)."""
    s = node.inputs.get(name)
    value = float(_socket_value(node, name, default)) if s is not None else float(default)
    if s is None or not s.is_linked:
        return value, None
    e = rd.expr(s, "FLOAT")
    c = e.constant()
    return (c, None) if c is not None else (value, e)


def _color(node, name, default, rd, direct_texture=True):
    """(rgb, image file, shader node) for a colour input: its value; the file of an Image Texture
    linked straight to it by the active render UV map (the filtered lookup of effects.shade); or the
    linked nodes (a constant tree folded to its value)."""
    s = node.inputs.get(name)
    if s is None:
        return tuple(default[:3]), None, None
    value = tuple(_socket_value(node, name, default)[:3])
    if not s.is_linked:
        return value, None, None
    src = s.links[0].from_node
    if (direct_texture and src.bl_idname == "ShaderNodeTexImage" and s.links[0].from_socket.identifier == "Color"
            and not src.inputs["Vector"].is_linked and src.projection == "FLAT" and not src.mute):
        return value, rd.image_file(src), None
    e = rd.expr(s, "COLOR")
    c = e.constant()
    return (c, None, None) if c is not None else (value, None, e)


def object_material(ob, emission_only: bool, warnings: list, face_slot=None, corners=None, frame=None):
    """The object's surface: read_material of each material slot, as a MaterialSlots by the per-face
    material index (face_slot, one per triangle) when the object has several.  corners: the object's
    per-corner data (engine.meshes.Topology.corners) its shader nodes read; frame: the scene frame
    (image sequences).  A problem (an image it cannot read, a node setup it does not expect) is one
    warning naming the material, never a failed frame; an unreadable texture is left out, any other
    error gives the default material."""
    slots = [s.material for s in ob.material_slots] or [None]

    def one(mat):
        label = f"material '{mat.name}'" if mat is not None else f"object '{ob.name}'"

        def warn(msg):
            text = f"{label}: {msg}"
            if text not in warnings:       # once per material, however many objects use it
                warnings.append(text)
        try:
            return read_material(mat, emission_only, warn=warn, corners=corners, frame=frame)
        except Exception as e:   # noqa: BLE001  (a bad material must not fail the frame)
            warn(f"cannot be read ({type(e).__name__}: {e}); rendering it with the default grey material")
            return Material(emission_only=emission_only)

    mats = [one(m) for m in slots]
    used = None if face_slot is None or len(mats) == 1 else np.unique(np.clip(face_slot, 0, len(mats) - 1))
    if used is None or used.size <= 1:
        return mats[0] if used is None else mats[int(used[0])]
    return MaterialSlots(mats, face_slot)


_IGNORED_INPUTS = (("Coat Weight", 0.0, "coat"), ("Sheen Weight", 0.0, "sheen"),
                   ("Subsurface Weight", 0.0, "subsurface (rendered as diffuse)"),
                   ("Thin Film Thickness", 0.0, "thin film"), ("Anisotropic", 0.0, "anisotropy"),
                   ("Diffuse Roughness", 0.0, "diffuse roughness (rendered as Lambert)"))


def _input(node, name, default, rd):
    """A single-valued input: its value, or what is linked to it folded to one value; linked nodes
    that vary per fragment give one warning and the input's own value."""
    s = node.inputs.get(name)
    if s is None:
        return default
    value = _socket_value(node, name, default)
    if s.is_linked:
        kind = "FLOAT" if s.type in ("VALUE", "INT") else "COLOR"
        c = rd.expr(s, kind).constant()
        if c is not None:
            return c
        rd.warn(f"node '{node.name}' input '{name}' is linked to '{s.links[0].from_node.name}', which varies "
                f"over the surface; Motion Effects takes one value for it: the input's own value {_fmt(value)}")
    return value


def _shader(node, emission_only, rd, depth=0) -> Material:
    """The Material (or MixMaterial) a shader node stands for."""
    black = Material(shader="EMISSION", emission=(0.0, 0.0, 0.0), emission_only=emission_only)
    if node is None:
        return black     # an unlinked shader socket contributes nothing, as in Cycles
    bl = node.bl_idname
    warn = rd.warn
    if bl == "ShaderNodeBsdfPrincipled":
        for name, neutral, what in _IGNORED_INPUTS:
            v = _socket_value(node, name, neutral)
            if v != neutral or (node.inputs.get(name) is not None and node.inputs[name].is_linked):
                warn(f"the Principled BSDF's {what} is not rendered ({name} {v:g})")
        transmission = float(_input(node, "Transmission Weight", 0.0, rd))
        if transmission > 0:
            warn(f"the Principled BSDF's transmission ({transmission:g}) is approximated: light through "
                 "the surface is not rendered")
        alpha, alpha_expr = _float(node, "Alpha", 1.0, rd)
        dist = getattr(node, "distribution", "MULTI_GGX")
        base, texture, base_expr = _color(node, "Base Color", (0.8, 0.8, 0.8, 1.0), rd)
        emission, _, emission_expr = _color(node, "Emission Color", (0.0, 0.0, 0.0, 1.0), rd, direct_texture=False)
        strength, strength_expr = _float(node, "Emission Strength", 0.0, rd)
        roughness, roughness_expr = _float(node, "Roughness", 0.5, rd)
        specular, specular_expr = _float(node, "Specular IOR Level", 0.5, rd)
        metallic, metallic_expr = _float(node, "Metallic", 0.0, rd)
        ior, ior_expr = _float(node, "IOR", 1.5, rd)
        tint, _, tint_expr = _color(node, "Specular Tint", (1.0, 1.0, 1.0, 1.0), rd, direct_texture=False)
        inputs = {k: e for k, e in (("base_color", base_expr), ("emission", emission_expr), ("alpha", alpha_expr),
                                    ("emission_strength", strength_expr), ("roughness", roughness_expr),
                                    ("specular", specular_expr), ("metallic", metallic_expr), ("ior", ior_expr),
                                    ("specular_tint", tint_expr), ("normal", _normal(node, rd))) if e is not None}
        return Material(
            base_color=base, base_color_texture=texture, emission=emission, emission_strength=strength,
            roughness=roughness, specular=specular, metallic=metallic, ior=ior, specular_tint=tint,
            transmission=transmission, multiscatter=(dist == "MULTI_GGX"),
            emission_only=emission_only, alpha=alpha, inputs=inputs)
    if bl == "ShaderNodeEmission":
        emission, _, expr = _color(node, "Color", (1.0, 1.0, 1.0, 1.0), rd, direct_texture=False)
        strength, strength_expr = _float(node, "Strength", 1.0, rd)
        inputs = {k: e for k, e in (("emission", expr), ("emission_strength", strength_expr)) if e is not None}
        return Material(shader="EMISSION", base_color=(0.0, 0.0, 0.0), emission=emission,
                        emission_strength=strength, emission_only=emission_only, inputs=inputs)
    if bl == "ShaderNodeBsdfDiffuse":
        if float(_socket_value(node, "Roughness", 0.0)) > 0:
            warn("the Diffuse BSDF's roughness is not rendered (Lambert)")
        base, texture, expr = _color(node, "Color", (0.8, 0.8, 0.8, 1.0), rd)
        inputs = {k: e for k, e in (("base_color", expr), ("normal", _normal(node, rd))) if e is not None}
        return Material(shader="DIFFUSE", base_color=base, base_color_texture=texture, emission_only=emission_only,
                        inputs=inputs)
    if bl == "ShaderNodeMixShader" and depth < 8:
        fac = float(_input(node, "Fac", 0.5, rd))
        a, b = node.inputs[1], node.inputs[2]
        ma = _shader(a.links[0].from_node if a.is_linked else None, emission_only, rd, depth + 1)
        mb = _shader(b.links[0].from_node if b.is_linked else None, emission_only, rd, depth + 1)
        return MixMaterial(fac, ma, mb)
    warn(f"shader node '{node.name}' ({bl}) is not rendered by Motion Effects; using the material's "
         "viewport colour as a diffuse surface")
    return None


def read_material(mat, emission_only: bool, warn=None, corners=None, frame=None):
    """A Blender material as a Material (or MixMaterial): the shader linked to the active Material
    Output, values of its inputs, a linked Image Texture's file path (an image that cannot be read
    raises SceneReadError, or with warn(message) is reported and left out), the shader nodes linked
    into its colour inputs (_Reader; corners and frame as for object_material).  `mat` may also be
    an object (its first material slot, for callers of the one-material API)."""
    if mat is not None and not isinstance(mat, bpy.types.Material):
        ob = mat
        mat = ob.material_slots[0].material if len(ob.material_slots) else None
    if mat is None:
        return Material(emission_only=emission_only)
    name = mat.name
    if mat.node_tree is None:   # (Material.use_nodes is deprecated in 5.0: node trees are always used)
        return Material(base_color=tuple(mat.diffuse_color[:3]), roughness=float(mat.roughness),
                        specular=float(mat.specular_intensity), emission_only=emission_only, name=name)
    tree_nodes = mat.node_tree.nodes
    out = next((n for n in tree_nodes if n.bl_idname == "ShaderNodeOutputMaterial" and n.is_active_output), None)
    out = out or next((n for n in tree_nodes if n.bl_idname == "ShaderNodeOutputMaterial"), None)
    surf = out.inputs["Surface"] if out is not None else None
    shader = surf.links[0].from_node if (surf is not None and surf.is_linked) else None
    if shader is None:
        return Material(base_color=tuple(mat.diffuse_color[:3]), emission_only=emission_only, name=name)
    rd = _Reader(warn if warn is not None else (lambda msg: None), corners, frame, strict=warn is None)
    res = _shader(shader, emission_only, rd)
    if res is None:
        return Material(shader="DIFFUSE", base_color=tuple(mat.diffuse_color[:3]), emission_only=emission_only,
                        name=name)
    res.name = name
    _set_bump_model(res, mat)
    return res


def _set_bump_model(res, mat):
    """Cycles' bump shadowing of this Blender version and the material's Bump Map Correction
    (Material.bump_model, bump_correction) on every surface of res."""
    cyc = getattr(mat, "cycles", None)
    correction = bool(getattr(cyc, "use_bump_map_correction", True))
    model = "4.5" if tuple(bpy.app.version[:2]) >= (4, 5) else "4.2"
    stack = [res]
    while stack:
        m = stack.pop()
        if isinstance(m, MixMaterial):
            stack += [m.a, m.b]
        else:
            m.bump_model, m.bump_correction = model, correction


def read_world(scene, warnings: list):
    """The world's light when it is an Environment Texture on the Background's Color (an
    effects.world.World from the image's spherical harmonics x strength), else None (the uniform
    read_world_color).  An image that cannot be read is a warning; the world is then its colour."""
    world = scene.world
    if world is None or world.node_tree is None:
        return None
    bg = next((n for n in world.node_tree.nodes if n.bl_idname == "ShaderNodeBackground"), None)
    col = bg.inputs["Color"] if bg is not None else None
    if col is None or not col.is_linked:
        return None
    node = col.links[0].from_node
    label = f"world '{world.name}'"
    if node.bl_idname != "ShaderNodeTexEnvironment" or node.image is None:
        warnings.append(f"{label}: the Background colour comes from '{node.name}', which Motion Effects does not "
                        "evaluate; using the Background's own colour as a uniform world")
        return None
    from ..effects.textures import TextureCache, TextureError, srgb_to_linear
    from ..effects.world import World
    try:
        path = image_path(node.image, node.image_user, scene.frame_current)
        tex = TextureCache()
        _, srgb = tex.info(path)
        img = np.asarray(tex.levels(path)[0][:, :, :3], dtype=np.float64)
    except (SceneReadError, TextureError) as e:
        warnings.append(f"{label}: {e}; using the Background's own colour as a uniform world")
        return None
    if srgb and node.image.colorspace_settings.name != "Non-Color":
        img = srgb_to_linear(img)
    if node.projection != "EQUIRECTANGULAR":
        warnings.append(f"{label}: environment projection {node.projection} is read as equirectangular")
    return World.from_equirect(img, float(bg.inputs["Strength"].default_value), name=world.name)


def read_world_color(scene):
    world = scene.world
    if world is None:
        return (0.0, 0.0, 0.0)
    if world.node_tree is not None:
        bg = next((n for n in world.node_tree.nodes if n.bl_idname == "ShaderNodeBackground"), None)
        if bg is not None:
            c = bg.inputs["Color"].default_value
            s = float(bg.inputs["Strength"].default_value)
            return (c[0] * s, c[1] * s, c[2] * s)
    return tuple(float(x) for x in world.color)
