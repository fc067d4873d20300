"""Materials and the world as the renderer's shading inputs (DESIGN.md §5): a material's node tree
read into effects.scene.Material / MixMaterial / MaterialSlots (one warning per material for what is
not rendered), the world's colour or Environment Texture."""
from __future__ import annotations

import bpy
import numpy as np

from ..effects.scene import Material, MaterialSlots, MixMaterial
from . import nodes
from .errors import SceneReadError
from .images import image_path

def _socket_value(node, name, default):
    """The unlinked value of node's input `name` (engine.nodes.socket_value), default without one."""
    s = node.inputs.get(name)
    return default if s is None else nodes.socket_value(s)


def _linked_image_path(socket, warn=None):
    """The file of the Image Texture linked to socket, or None.  With warn(message), an image that
    cannot be read (a movie, a missing source) is reported through it and left out instead of
    raising, and so are coordinates other than the active render UV map."""
    if socket is None or not socket.is_linked:
        return None
    node = socket.links[0].from_node
    if node.bl_idname == "ShaderNodeTexImage" and node.image is not None:
        vec = node.inputs.get("Vector")
        if warn is not None and vec is not None and vec.is_linked:
            src = vec.links[0].from_node
            what = f"UV map '{src.uv_map}'" if src.bl_idname == "ShaderNodeUVMap" else f"'{src.name}'"
            warn(f"image texture '{node.name}' takes its coordinates from {what}; Motion Effects uses the "
                 "mesh's active render UV map")
        if warn is None:
            return image_path(node.image)
        try:
            return image_path(node.image)
        except SceneReadError as e:
            warn(f"{e}; rendering without this texture")
    return None


def object_material(ob, emission_only: bool, warnings: list, face_slot=None):
    """The object's surface: read_material of each material slot, as a MaterialSlots by the per-face
    material index (face_slot, one per triangle) when the object has several.  A problem (an image
    it cannot read, a node setup it does not expect) is one warning naming the material, never a
    failed frame; an unreadable texture is left out, any other error gives the default material."""
    slots = [s.material for s in ob.material_slots] or [None]

    def one(mat):
        label = f"material '{mat.name}'" if mat is not None else f"object '{ob.name}'"

        def warn(msg):
            text = f"{label}: {msg}"
            if text not in warnings:       # once per material, however many objects use it
                warnings.append(text)
        try:
            return read_material(mat, emission_only, warn=warn)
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


def _input(node, name, default, warn):
    s = node.inputs.get(name)
    if s is None:
        return default
    if s.is_linked and warn is not None and not (name in ("Base Color", "Color")
                                                 and s.links[0].from_node.bl_idname == "ShaderNodeTexImage"):
        warn(f"node '{node.name}' input '{name}' is linked to '{s.links[0].from_node.name}', which "
             "Motion Effects does not evaluate; using the input's own value")
    return _socket_value(node, name, default)


def _shader(node, emission_only, warn, depth=0) -> Material:
    """The Material (or MixMaterial) a shader node stands for."""
    black = Material(shader="EMISSION", emission=(0.0, 0.0, 0.0), emission_only=emission_only)
    if node is None:
        return black     # an unlinked shader socket contributes nothing, as in Cycles
    bl = node.bl_idname
    if bl == "ShaderNodeBsdfPrincipled":
        for name, neutral, what in _IGNORED_INPUTS:
            v = _socket_value(node, name, neutral)
            if v != neutral or (node.inputs.get(name) is not None and node.inputs[name].is_linked):
                warn(f"the Principled BSDF's {what} is not rendered ({name} {v:g})")
        transmission = float(_input(node, "Transmission Weight", 0.0, warn))
        if transmission > 0:
            warn(f"the Principled BSDF's transmission ({transmission:g}) is approximated: light through "
                 "the surface is not rendered")
        alpha = float(_input(node, "Alpha", 1.0, warn))
        if alpha < 1.0:
            warn(f"Alpha {alpha:g} is not rendered (the surface is opaque)")
        dist = getattr(node, "distribution", "MULTI_GGX")
        return Material(
            base_color=_input(node, "Base Color", (0.8, 0.8, 0.8, 1.0), warn)[:3],
            base_color_texture=_linked_image_path(node.inputs.get("Base Color"), warn),
            emission=_input(node, "Emission Color", (0.0, 0.0, 0.0, 1.0), warn)[:3],
            emission_strength=float(_input(node, "Emission Strength", 0.0, warn)),
            roughness=float(_input(node, "Roughness", 0.5, warn)),
            specular=float(_input(node, "Specular IOR Level", 0.5, warn)),
            metallic=float(_input(node, "Metallic", 0.0, warn)),
            ior=float(_input(node, "IOR", 1.5, warn)),
            specular_tint=_input(node, "Specular Tint", (1.0, 1.0, 1.0, 1.0), warn)[:3],
            transmission=transmission, multiscatter=(dist == "MULTI_GGX"),
            emission_only=emission_only)
    if bl == "ShaderNodeEmission":
        return Material(shader="EMISSION", base_color=(0.0, 0.0, 0.0),
                        emission=_input(node, "Color", (1.0, 1.0, 1.0, 1.0), warn)[:3],
                        emission_strength=float(_input(node, "Strength", 1.0, warn)), emission_only=emission_only)
    if bl == "ShaderNodeBsdfDiffuse":
        if float(_socket_value(node, "Roughness", 0.0)) > 0:
            warn("the Diffuse BSDF's roughness is not rendered (Lambert)")
        return Material(shader="DIFFUSE", base_color=_input(node, "Color", (0.8, 0.8, 0.8, 1.0), warn)[:3],
                        base_color_texture=_linked_image_path(node.inputs.get("Color"), warn),
                        emission_only=emission_only)
    if bl == "ShaderNodeMixShader" and depth < 8:
        fac = float(_input(node, "Fac", 0.5, warn))
        a, b = node.inputs[1], node.inputs[2]
        ma = _shader(a.links[0].from_node if a.is_linked else None, emission_only, warn, depth + 1)
        mb = _shader(b.links[0].from_node if b.is_linked else None, emission_only, warn, depth + 1)
        return MixMaterial(fac, ma, mb)
    warn(f"shader node '{node.name}' ({bl}) is not rendered by Motion Effects; using the material's "
         "viewport colour as a diffuse surface")
    return None


def read_material(mat, emission_only: bool, warn=None):
    """A Blender material as a Material (or MixMaterial): the shader linked to the active Material
    Output, values of its inputs, a linked Image Texture's file path (an image that cannot be read
    raises SceneReadError, or with warn(message) is reported and left out).  `mat` may also be an
    object (its first material slot, for callers of the one-material API)."""
    if mat is not None and not isinstance(mat, bpy.types.Material):
        ob = mat
        mat = ob.material_slots[0].material if len(ob.material_slots) else None
    if mat is None:
        return Material(emission_only=emission_only)
    name = mat.name
    if mat.node_tree is None:   # (Material.use_nodes is deprecated in 5.0: node trees are always used)
        return Material(base_color=tuple(mat.diffuse_color[:3]), roughness=float(mat.roughness),
                        specular=float(mat.specular_intensity), emission_only=emission_only, name=name)
    nodes = mat.node_tree.nodes
    out = next((n for n in nodes if n.bl_idname == "ShaderNodeOutputMaterial" and n.is_active_output), None)
    out = out or next((n for n in nodes if n.bl_idname == "ShaderNodeOutputMaterial"), None)
    surf = out.inputs["Surface"] if out is not None else None
    shader = surf.links[0].from_node if (surf is not None and surf.is_linked) else None
    if shader is None:
        return Material(base_color=tuple(mat.diffuse_color[:3]), emission_only=emission_only, name=name)
    res = _shader(shader, emission_only, warn if warn is not None else (lambda msg: None))
    if res is None:
        return Material(shader="DIFFUSE", base_color=tuple(mat.diffuse_color[:3]), emission_only=emission_only,
                        name=name)
    res.name = name
    return res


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
        path = image_path(node.image)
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
