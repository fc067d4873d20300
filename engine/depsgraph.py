"""Read the Blender scene into a SceneSnapshot (DESIGN.md §1, §7).

One frame_set(frame, subframe) per sample time for ALL objects together, on the union of the times
their effects need; evaluated meshes (after modifiers, armatures, shape keys) are read with
foreach_get into preallocated arrays.  Rigid objects (no modifiers, no shape keys: the evaluated
local mesh cannot change) are read once and sampled by matrix only; objects without effects and
static objects are read once, at the current frame.  The frame and subframe are restored afterwards,
also on error and on cancel.  The camera is read in the same evaluations, at every sample time of an
object with a Camera-relative effect (SceneSnapshot.camera_motion; engine/README.md).

Per-object problems (vertex or face count changing over the window, no faces, NaN positions) are
collected as warnings naming the object; that object falls back to an instant render at the current
frame and the render goes on.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import bpy
import math
import os

import numpy as np

from ..effects import limits
from ..effects.api import EffectParamError, get_effect, relative_to
from ..effects.seeds import REST_ATTRIBUTE
from ..effects.windows import required_windows
from ..effects.scene import (CameraMotion, Light, Material, MaterialSlots, MixMaterial, ObjectSnapshot,
                             RenderSettings,
                             SceneSnapshot)
from ..tao.camera import Camera, ortho_frame, perspective_frame
from ..tao.motion import (MotionData, MotionDataError, camera_relative_matrices, camera_relative_positions,
                          normals_to_world)
from ..ui import properties as props
from . import nodes, sampling
from .effect_list import read_effects
from .errors import SceneReadError
from .sampling import ReadCancelled, SampleCache, restored_frame

GEOMETRY_TYPES = {"MESH", "CURVE", "SURFACE", "FONT", "META", "CURVES", "POINTCLOUD"}
# Object types Blender evaluates to a mesh that the depsgraph also lists as an instance of the object
# itself (a MESH 'instance' whose parent is the object): read once, from the object's to_mesh.
CONVERTED_TYPES = {"CURVE", "SURFACE", "FONT", "META"}
# A vertex group of this name gives the object's own speed-line seeds (ObjectSnapshot.seed_vertices):
# used by Speed Lines with Seeds = Vertices and an empty Seed Vertices list.
SEED_GROUP = "Speed Line Seeds"


@dataclass
class Sample:
    """One object evaluated at one time: world matrix, and (for deforming objects) local vertex
    positions and normals; counts for the topology check."""
    matrix: np.ndarray
    local: Optional[np.ndarray]
    normals: Optional[np.ndarray]
    n_vertices: int
    n_faces: int


@dataclass
class Topology:
    """Read once at the current frame: triangles, per-corner UVs, and whether normals are smooth."""
    faces: np.ndarray
    uvs: Optional[np.ndarray]
    smooth: bool
    n_vertices: int
    rest: Optional[np.ndarray] = None   # (V, 3) undeformed local positions (seed reference)
    material_index: Optional[np.ndarray] = None   # (F,) material slot of each triangle


# -- mesh reading ---------------------------------------------------------------------------------

def _matrix(ob) -> np.ndarray:
    return np.array(ob.matrix_world, dtype=np.float64).reshape(4, 4)


def _read_geometry(ob_eval, topology: bool, normals: bool):
    """Evaluated local mesh of ob_eval: (Sample fields, Topology or None).  foreach_get fills float32
    buffers of Blender's own type (a mismatched dtype falls back to a per-item copy); positions are
    widened to float64 before any transform.  (None, None) when the object has no mesh (hair curves,
    point clouds: to_mesh raises 'Object does not have geometry data')."""
    try:
        mesh = ob_eval.to_mesh()
    except RuntimeError:
        return None, None
    try:
        if mesh is None:
            return None, None
        nv = len(mesh.vertices)
        co = np.empty(nv * 3, dtype=np.float32)
        mesh.vertices.foreach_get("co", co)
        local = co.reshape(nv, 3).astype(np.float64)
        mesh.calc_loop_triangles()
        nf = len(mesh.loop_triangles)
        nrm = None
        topo = None
        smooth = False
        if normals or topology:
            sm = np.zeros(len(mesh.polygons), dtype=bool)
            mesh.polygons.foreach_get("use_smooth", sm)
            smooth = bool(sm.any())
        if normals and smooth:
            vn = np.empty(nv * 3, dtype=np.float32)
            mesh.vertex_normals.foreach_get("vector", vn)
            nrm = vn.reshape(nv, 3).astype(np.float64)
        if topology:
            tri = np.empty(nf * 3, dtype=np.int32)
            mesh.loop_triangles.foreach_get("vertices", tri)
            uvs = None
            layer = next((u for u in mesh.uv_layers if u.active_render), None) or mesh.uv_layers.active
            if layer is not None and nf:
                loops = np.empty(nf * 3, dtype=np.int32)
                mesh.loop_triangles.foreach_get("loops", loops)
                uv = np.empty(len(mesh.loops) * 2, dtype=np.float32)
                layer.uv.foreach_get("vector", uv)
                uvs = uv.reshape(-1, 2)[loops].reshape(nf, 3, 2).astype(np.float64)
            mat_index = np.zeros(nf, dtype=np.int32)
            if nf and len(mesh.materials) > 1:     # triangles keep their polygon's material index
                mesh.loop_triangles.foreach_get("material_index", mat_index)
            topo = Topology(tri.reshape(nf, 3), uvs, smooth, nv, _read_rest(ob_eval, mesh, nv),
                            material_index=mat_index)
        return Sample(_matrix(ob_eval), local, nrm, nv, nf), topo
    finally:
        ob_eval.to_mesh_clear()


def _read_rest(ob_eval, mesh, nv):
    """The undeformed positions speed-line seeds are placed on (effects.seeds.REST_ATTRIBUTE), so the
    seeds stay on the same surface points from frame to frame: Blender's own 'rest_position'
    attribute (Object > Add Rest Position) when the evaluated mesh has it, else the original mesh's
    vertices when the modifiers kept the vertex count; None otherwise (seeds use the first sample)."""
    attr = mesh.attributes.get("rest_position")
    if attr is not None and attr.domain == "POINT" and attr.data_type == "FLOAT_VECTOR":
        buf = np.empty(nv * 3, dtype=np.float32)
        attr.data.foreach_get("vector", buf)
        return buf.reshape(nv, 3).astype(np.float64)
    orig = ob_eval.original.data if ob_eval.original.type == "MESH" else None
    if orig is not None and len(orig.vertices) == nv:
        buf = np.empty(nv * 3, dtype=np.float32)
        orig.vertices.foreach_get("co", buf)
        return buf.reshape(nv, 3).astype(np.float64)
    return None


def read_seed_group(ob, n_vertices: int):
    """(k,) int64 indices of the vertices in the SEED_GROUP vertex group (weight > 0), or None.
    Indices are the original mesh's, valid only while the modifiers keep the vertex count."""
    vg = ob.vertex_groups.get(SEED_GROUP) if ob.type == "MESH" else None
    if vg is None or len(ob.data.vertices) != n_vertices:
        return None
    gi = vg.index
    idx = [v.index for v in ob.data.vertices if any(g.group == gi and g.weight > 0.0 for g in v.groups)]
    return np.array(idx, dtype=np.int64) if idx else None


def _is_rigid_candidate(ob) -> bool:
    """True when the evaluated local mesh cannot change over time: a mesh without modifiers or
    shape keys (armature deformation is a modifier).  Everything else is read per sample."""
    if ob.type != "MESH":
        return False
    if any(m.show_render for m in ob.modifiers):
        return False
    if ob.data.shape_keys is not None:
        return False
    return True


def _to_world(local, matrix):
    return local @ matrix[:3, :3].T + matrix[:3, 3]


# -- materials, lights, camera, world -------------------------------------------------------------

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


def image_path(img):
    """A file OpenImageIO can read for a Blender image, decoded as Blender decodes it.

    Its own file or packed bytes (ui.properties.image_file) when those are what Blender shows; a
    generated image, or one painted and not saved, is read through Image.pixels and written once to
    Blender's temp directory as a scene-linear float EXR (byte images are decoded by their colour
    space first).  A 'Non-Color' image is data: its file is re-written as float with its values
    unchanged, since an 8- or 16-bit file is otherwise read as sRGB."""
    cs = img.colorspace_settings.name
    if img.source == "GENERATED" or img.is_dirty or (img.source == "FILE" and not img.filepath
                                                     and img.packed_file is None):
        return _baked_pixels(img, decode=(not img.is_float) and cs != "Non-Color")
    try:
        path = props.image_file(img) or None
    except ValueError as e:
        raise SceneReadError(str(e)) from None
    if path and cs == "Non-Color" and not path.lower().endswith((".exr", ".hdr")):
        return _raw_copy(path)
    return path


def _write_exr(path, pixels):
    import OpenImageIO as oiio
    h, w, c = pixels.shape
    out = oiio.ImageOutput.create(path)
    if out is None or not out.open(path, oiio.ImageSpec(w, h, c, oiio.FLOAT)):
        raise SceneReadError(f"cannot write the image copy '{path}': {oiio.geterror()}")
    try:
        out.write_image(np.ascontiguousarray(pixels, dtype=np.float32))
    finally:
        out.close()


def _baked_pixels(img, decode: bool) -> str:
    """Image.pixels written once to Blender's temp directory: an sRGB byte image as an 8-bit PNG of
    its very bytes (decoded after filtering, like an sRGB file), anything else as float EXR of the
    scene-linear (or, for data, raw) values."""
    import hashlib
    import tempfile
    w, h = int(img.size[0]), int(img.size[1])
    c = int(img.channels)
    if w * h == 0 or c == 0:
        raise SceneReadError(f"image '{img.name}' has no pixels (size {w} x {h})")
    px = np.empty(w * h * c, dtype=np.float32)
    img.pixels.foreach_get(px)
    px = px.reshape(h, w, c)[::-1]            # Blender's rows run bottom up, a file's top down
    if c < 3:
        px = np.repeat(px[:, :, :1], 3, axis=2)
    px = np.ascontiguousarray(px[:, :, :3])
    srgb = decode and img.colorspace_settings.name != "Linear Rec.709"
    digest = hashlib.sha1(px.tobytes() + img.name.encode() + bytes([srgb])).hexdigest()[:16]
    path = os.path.join(bpy.app.tempdir or tempfile.gettempdir(),
                        f"motion_effects_px_{digest}" + (".png" if srgb else ".exr"))
    if not os.path.exists(path):
        if srgb:
            import OpenImageIO as oiio
            out = oiio.ImageOutput.create(path)
            if out is None or not out.open(path, oiio.ImageSpec(w, h, 3, oiio.UINT8)):
                raise SceneReadError(f"cannot write the image copy '{path}': {oiio.geterror()}")
            try:
                out.write_image(np.round(np.clip(px, 0.0, 1.0) * 255.0).astype(np.uint8))
            finally:
                out.close()
        else:
            _write_exr(path, px)
    return path


def _raw_copy(path: str) -> str:
    """The file's values as float, unchanged (a Non-Color image), once per file and modification."""
    import hashlib
    import tempfile
    import OpenImageIO as oiio
    st = os.stat(path)
    key = hashlib.sha1(f"{os.path.abspath(path)}:{st.st_mtime_ns}:{st.st_size}".encode()).hexdigest()[:16]
    out = os.path.join(bpy.app.tempdir or tempfile.gettempdir(), f"motion_effects_raw_{key}.exr")
    if not os.path.exists(out):
        buf = oiio.ImageBuf(path)
        px = buf.get_pixels(oiio.FLOAT)
        if px is None:
            raise SceneReadError(f"image '{path}' cannot be read: {oiio.geterror()}")
        px = np.asarray(px).reshape(buf.spec().height, buf.spec().width, -1)
        _write_exr(out, px)
    return out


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


def read_light(ob) -> Optional[Light]:
    la = ob.data
    m = _matrix(ob)
    direction = -m[:3, 2]
    n = np.linalg.norm(direction)
    direction = direction / n if n > 0 else np.array([0.0, 0.0, -1.0])
    common = dict(position=tuple(m[:3, 3]), direction=tuple(direction), color=tuple(la.color),
                  energy=float(la.energy))
    if la.type == "POINT":
        return Light("POINT", radius=float(la.shadow_soft_size), **common)
    if la.type == "SUN":
        return Light("SUN", angle=float(la.angle), **common)
    if la.type == "SPOT":
        return Light("SPOT", radius=float(la.shadow_soft_size), spot_size=float(la.spot_size),
                     spot_blend=float(la.spot_blend), **common)
    if la.type == "AREA":
        return Light("AREA", size=float(la.size), size_y=float(la.size_y), shape=str(la.shape),
                     axis_x=tuple(m[:3, 0]), axis_y=tuple(m[:3, 1]), **common)
    return None


def render_resolution(scene):
    r = scene.render
    # Blender's own rule (integer percent scaling, rounded down)
    return (r.resolution_x * r.resolution_percentage) // 100, (r.resolution_y * r.resolution_percentage) // 100


def read_camera(cam_ob, scene, samples: int, seed: int) -> Camera:
    if cam_ob is None:
        raise SceneReadError(f"scene '{scene.name}' has no active camera; set Scene > Camera")
    cam = cam_ob.data
    w, h = render_resolution(scene)
    # pixel aspect enters Blender's view plane through the aspect-scaled size, not the pixel count
    aw, ah = w * scene.render.pixel_aspect_x, h * scene.render.pixel_aspect_y
    if cam.type == "PERSP":
        sensor = cam.sensor_height if cam.sensor_fit == "VERTICAL" else cam.sensor_width
        frame = perspective_frame(aw, ah, lens_mm=float(cam.lens), sensor_mm=float(sensor), fit=cam.sensor_fit,
                                   shift=(float(cam.shift_x), float(cam.shift_y)))
        projection = "PERSP"
    elif cam.type == "ORTHO":
        frame = ortho_frame(aw, ah, float(cam.ortho_scale), fit=cam.sensor_fit,
                            shift=(float(cam.shift_x), float(cam.shift_y)))
        projection = "ORTHO"
    else:
        raise SceneReadError(f"camera '{cam_ob.name}' is {cam.type}; Motion Effects renders perspective "
                             "and orthographic cameras: set Camera > Lens > Type to one of them")
    return Camera(matrix_world=_matrix(cam_ob), width=w, height=h, frame=frame, projection=projection,
                  clip_start=float(cam.clip_start), clip_end=float(cam.clip_end), samples=samples, seed=seed)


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


# -- effects ----------------------------------------------------------------------------------------

def _effects_of(ob, warnings) -> list:
    """The object's effects: from its node tree or scripted entries (engine/nodes.py, the node
    editor's reader) when it has them, else from its effect list."""
    effects = nodes.effects_from_object(ob, lambda _types, msg: warnings.append(msg))
    return read_effects(ob) if effects is None else effects


def effect_windows(effects, frame: float, dt: float, obj_name: str = ""):
    """Absolute (lo, hi) time ranges the enabled effects need (Time Shift widens the ranges of the
    effects after it by its max_shift; INSTANT needs its instant padded by dt)."""
    try:
        return [tuple(map(float, w)) for w in required_windows(effects, frame, dt=dt)]
    except (KeyError, ValueError, EffectParamError) as e:
        raise SceneReadError(f"object '{obj_name}': {e}") from None


# -- the reader -------------------------------------------------------------------------------------

def _references(effects, obj_name):
    """The frames of reference ('CAMERA', 'WORLD') of the enabled effects that are not time modifiers
    (a Time Shift follows the effects after it: effects.render._by_reference)."""
    refs = set()
    for e in effects:
        if not getattr(e, "enabled", True):
            continue
        try:
            if not get_effect(e.type_id).modifies_time:
                refs.add(relative_to(e))
        except (KeyError, EffectParamError) as err:
            raise SceneReadError(f"object '{obj_name}': {err}") from None
    return refs


class _Obj:
    """Per-object bookkeeping while reading."""

    def __init__(self, ob, effects):
        self.ob = ob                 # original object (stable across frame_set)
        self.name = ob.name
        self.effects = effects
        self.references = _references(effects, ob.name)
        self.camera = "CAMERA" in self.references   # needs the camera at its sample times
        self.windows = []            # absolute (lo, hi) ranges the enabled effects need
        self.times = None            # sample times (None: instant at the current frame)
        self.rigid = _is_rigid_candidate(ob)
        self.topology = None
        self.warning = None


def _instances(depsgraph, frame, emission_only, warnings):
    """Original objects to render (geometry objects of the depsgraph, and lights), and the instances
    (collection instances, particles, geometry-node instances) as instant ObjectSnapshots.  Instance
    data is only valid while the iterator is on it, so instances are read inside the loop.

    A curve, surface, text or metaball object is listed twice: as itself and as an 'instance' of its
    own evaluated mesh (parent = the object); it is read once, as the object (its to_mesh is that
    mesh), so it can have effects.  Returns (geo, lights, instance snapshots, names of the objects
    with such a mesh of their own)."""
    geo, lights, instance_snaps = [], [], []
    seen, own_mesh = set(), set()
    meshes, warned = {}, set()
    for k, inst in enumerate(depsgraph.object_instances):
        if inst.is_instance:
            parent = inst.parent.original if inst.parent is not None else None
            if parent is not None and parent == inst.object.original:
                own_mesh.add(parent.name)
                if parent.type in CONVERTED_TYPES:
                    continue
            if inst.object.type in GEOMETRY_TYPES:
                snap = _read_instance(inst, k, meshes, warned, frame, emission_only, warnings)
                if snap is not None:
                    instance_snaps.append(snap)
            continue
        ob = inst.object.original
        if ob.name in seen:
            continue
        seen.add(ob.name)
        if ob.type == "LIGHT":
            lights.append(ob)
        elif ob.type in GEOMETRY_TYPES and getattr(ob, "visible_camera", True):
            geo.append(ob)
            _warn_particle_paths(ob, warnings)
    return geo, lights, instance_snaps, own_mesh


def _warn_particle_paths(ob, warnings):
    """Particle systems Blender renders as strands (Render As: Path) have no surface to read."""
    for mod in ob.modifiers:
        if mod.type != "PARTICLE_SYSTEM" or not mod.show_render:
            continue
        ps = mod.particle_system.settings
        if ps.render_type == "PATH":
            warnings.append(f"object '{ob.name}', particle system '{mod.particle_system.name}': renders as "
                            "paths (strands), which Motion Effects does not render; set its Render As to "
                            "Object or Collection to render instances")


def _metaball_basis(ob) -> Optional[str]:
    """For a metaball that is not its family's basis (a name ending in a digit, Blender's rule), the
    basis object's name (the name without its '.NNN' suffix): Blender evaluates one mesh for the
    whole family, on the basis object, and none on the others."""
    if ob.type != "META" or not ob.name[-1:].isdigit():
        return None
    base, dot, num = ob.name.rpartition(".")
    return base if dot and num.isdigit() else ob.name.rstrip("0123456789")


def _no_surface_warning(ob, ob_eval, frame, own_mesh) -> Optional[str]:
    """The warning for an object with no faces to render (None: nothing to say, e.g. a metaball of a
    family whose mesh is on its basis object, without effects)."""
    n = ob.name
    basis = _metaball_basis(ob)
    if basis is not None:
        if not any(e.enabled for e in ob.motion_effects.effects):
            return None
        return (f"metaball '{n}' is part of the surface of metaball '{basis}' (Blender makes one mesh per "
                f"family, on the object whose name has no number): its effects are not used; give them to "
                f"'{basis}'")
    if ob.type in ("CURVES", "POINTCLOUD"):
        if n in own_mesh:
            return None     # its geometry nodes made a mesh: rendered as an instance, without effects
        hair = ob.type == "CURVES"
        count = len(ob_eval.data.curves) if hair else len(ob_eval.data.points)
        unit = "curves" if hair else "points"
        if count == 0:
            return f"object '{n}': its {'hair curves' if hair else 'point cloud'} has 0 {unit} at frame {frame:g}; " \
                   "nothing is rendered"
        fix = ("give it a Curve to Mesh geometry node (or convert it to a mesh)" if hair else
               "give it an Instance on Points or Points to Volume geometry node")
        return (f"object '{n}': {'hair curves' if hair else 'a point cloud'} ({count} {unit}) "
                f"{'are' if hair else 'is'} not rendered: "
                f"Motion Effects renders surfaces only; {fix} to render it")
    return f"object '{n}': has no faces at frame {frame:g}; it is not rendered"


def _read_instance(inst, k, meshes, warned, frame, emission_only, warnings):
    """An instance renders instantly at the current frame: its effects are not sampled over time."""
    ob = inst.object.original
    parent = inst.parent.name if inst.parent else ""
    key = (ob.name, inst.object.data.name if inst.object.data else "")
    if key not in meshes:
        s, topo = _read_geometry(inst.object, topology=True, normals=True)
        meshes[key] = (s, topo) if (s is not None and topo is not None and topo.faces.shape[0]) else None
        if s is None and inst.object.type in ("CURVES", "POINTCLOUD") and key not in warned:
            warned.add(key)
            what = "hair curves" if inst.object.type == "CURVES" else "a point cloud"
            warnings.append(f"object '{ob.name}' (instanced by '{parent}'): {what}, which Motion Effects does not "
                            "render (surfaces only); turn it into a mesh (Curve to Mesh, Instance on Points)")
    if meshes[key] is None:
        return None
    if any(e.enabled for e in ob.motion_effects.effects) and ob.name not in warned:
        warned.add(ob.name)
        warnings.append(f"object '{ob.name}' is instanced by '{parent}': instances render without effects; "
                        "make it a real object to give it effects")
    s, topo = meshes[key]
    matrix = np.array(inst.matrix_world, dtype=np.float64).reshape(4, 4)
    pos = _to_world(s.local, matrix)
    if not np.all(np.isfinite(pos)):
        if ("nan", ob.name) not in warned:
            warned.add(("nan", ob.name))
            warnings.append(f"object '{ob.name}' (instanced by '{parent}'): an instance has NaN or inf vertex "
                            f"positions at frame {frame:g}; it is not rendered (check the instancer's transforms)")
        return None
    normals = normals_to_world(s.normals, matrix)[None] if (topo.smooth and s.normals is not None) else None
    md = MotionData(f"{parent}/{ob.name}.{k}", topo.faces, np.array([frame]), pos[None], uvs=topo.uvs,
                    normals=normals)
    if ("material", ob.name) not in meshes:    # read (and warned about) once per instanced object
        meshes[("material", ob.name)] = object_material(ob, emission_only, warnings, topo.material_index)
    return ObjectSnapshot(md.name, md, meshes[("material", ob.name)], [], None)


def read_scene(depsgraph, frame_set: Callable, *, camera_override=None, cache: Optional[SampleCache] = None,
               should_cancel: Optional[Callable] = None, progress: Optional[Callable] = None,
               view_camera: Optional[Camera] = None):
    """Read the scene of depsgraph (evaluated at its current frame) into a SceneSnapshot.

    frame_set(frame:int, subframe:float) moves the depsgraph to another time (RenderEngine.frame_set
    in a render, Scene.frame_set otherwise).  Returns (snapshot, warnings, stats); stats has
    'frame_sets', 'times' (sorted union of evaluated times), 'cache_hits'.

    view_camera (the viewport, engine/view_render.py): the image is traced with this camera instead
    of the scene camera's; the scene camera, when there is one, still gives Motion Relative to Camera
    its motion (CameraMotion.reference); without one such effects see the motion as it is (World).
    """
    scene = depsgraph.scene
    st = scene.motion_effects
    cache = cache if cache is not None else SampleCache()
    frame = float(scene.frame_current) + float(scene.frame_subframe)
    warnings = []
    stats = {"frame_sets": 0, "times": [], "cache_hits": 0, "objects": {}}

    # Everything at the current frame first, while the depsgraph is still there.
    cam_ob = camera_override or scene.camera
    if view_camera is not None:
        camera = view_camera
        if cam_ob is not None and cam_ob.type != "CAMERA":
            cam_ob = None
    else:
        camera = read_camera(cam_ob.evaluated_get(depsgraph) if cam_ob else None, scene,
                             st.pixel_samples, st.seed)
    if cam_ob is not None:
        cache.put(scene.name, _camera_key(cam_ob), frame, _read_camera_sample(cam_ob.evaluated_get(depsgraph)))
    geo, light_obs, instance_snaps, own_mesh = _instances(depsgraph, frame, st.emission_only, warnings)
    lights = [lt for lt in (read_light(o.evaluated_get(depsgraph)) for o in light_obs) if lt is not None]
    objs = []
    budget = int(st.memory_budget) << 20
    for ob in geo:
        if should_cancel is not None and should_cancel():   # one object's mesh between polls
            raise ReadCancelled()
        o = _Obj(ob, _effects_of(ob, warnings))
        o.camera = o.camera and cam_ob is not None
        ob_eval = ob.evaluated_get(depsgraph)
        s, topo = _read_geometry(ob_eval, topology=True, normals=True)
        if s is None or topo is None or topo.faces.shape[0] == 0:
            warn = _no_surface_warning(ob, ob_eval, frame, own_mesh)
            if warn:
                warnings.append(warn)
            continue
        try:
            # windows and TAO cost bounded before any time is made or evaluated (effects/limits.py)
            limits.check_windows(ob.name, o.effects)
            o.windows = effect_windows(o.effects, frame, float(st.trace_spacing), ob.name)
            adaptive = st.tao_sampling == "ADAPTIVE"
            limits.check_tao_samples(ob.name, o.effects, o.windows, topo.n_vertices, budget,
                                     per_frame=st.tao_samples_per_frame,
                                     max_samples=int(st.tao_max_samples) if adaptive else None)
        except limits.LimitError as e:
            warnings.append(f"{e}; rendering it without effects at frame {frame:g}")
            o.effects, o.windows = [], []
        if o.windows and st.tao_sampling == "UNIFORM":
            o.times = sampling.grid_times(o.windows, st.tao_samples_per_frame)
        o.topology = topo
        cache.put(scene.name, o.name, frame, s)
        objs.append(o)

    ev = _Evaluator(depsgraph, scene, frame_set, cache, should_cancel, cam_ob)
    with restored_frame(scene, frame_set) as guard:
        ev.guard = guard
        # Uniform objects: the union of their sample times, one frame_set per time for all of them.
        # (an object whose effects need one time, e.g. an offset Instant, is read at that time too)
        uniform = [o for o in objs if o.times is not None]
        ev.ensure_times({t for o in uniform for t in o.times}, uniform, progress)
        if st.tao_sampling == "ADAPTIVE":
            _adaptive(ev, [o for o in objs if o.windows], st)
    stats["frame_sets"] = ev.frame_sets + guard.get("calls", 0)
    stats["cache_hits"] = ev.hits
    cache.frame_sets += stats["frame_sets"]
    stats["times"] = sorted(ev.evaluated)

    snap_objects = []
    t_min = frame
    for o in objs:
        if o.times is not None:
            t_min = min(t_min, float(o.times[0]))
        snap, warn, kind = _assemble(o, scene.name, cache, frame, st.emission_only, warnings)
        stats["objects"][o.name] = kind
        if warn:
            warnings.append(warn)
        if snap is not None:
            snap_objects.append(snap)
    camera_motion = _camera_motion(objs, scene.name, cam_ob, cache, frame, warnings)
    cache.evict_before(scene.name, t_min)
    snap_objects.extend(instance_snaps)

    r = scene.render
    env = read_world(scene, warnings)     # an environment image: its mean is the background colour
    settings = RenderSettings(frame=frame, dt=float(st.trace_spacing), filter=st.filter_type,
                              filter_width=float(st.filter_width),
                              world_color=env.color if env is not None else read_world_color(scene), world=env,
                              transparent=bool(r.film_transparent), layer_holdout=bool(st.layer_holdout),
                              memory_budget=budget, shadows=bool(st.shadows),
                              shadow_samples=int(st.shadow_samples))
    return (SceneSnapshot(camera=camera, objects=snap_objects, lights=lights, settings=settings,
                          camera_motion=camera_motion), warnings, stats)


# -- the camera over the sample times (effects with Motion Relative to Camera) ----------------------

@dataclass
class CameraSample:
    """The camera at one time: world matrix, and what sets its projection (compared with the
    current frame's, which is the one the image is traced with)."""
    matrix: np.ndarray
    projection: tuple


def _camera_key(cam_ob) -> str:
    # not an object name Blender can give (they never hold a NUL), so it never meets an object's key
    return "\0camera\0" + cam_ob.name


def _read_camera_sample(cam_eval) -> CameraSample:
    c = cam_eval.data
    projection = (c.type, float(c.lens), float(c.ortho_scale), float(c.shift_x), float(c.shift_y),
                  float(c.sensor_width), float(c.sensor_height), c.sensor_fit)
    return CameraSample(_matrix(cam_eval), projection)


def _camera_motion(objs, scene_name, cam_ob, cache, frame, warnings):
    """CameraMotion at every sample time of the objects with a Camera-relative effect (None when
    there is none).  The image is traced with the current frame's projection: a lens, sensor, shift
    or orthographic scale that changes over those times gives a warning."""
    times = sorted({float(t) for o in objs if o.camera and o.times is not None for t in o.times} | {frame})
    if len(times) < 2:
        return None
    key = _camera_key(cam_ob)
    # (every time was read with its objects; one missing is reported by the renderer, which then
    # uses the World frame for the object that needs it)
    got = [(t, cache.get(scene_name, key, t)) for t in times]
    times, samples = [t for t, s in got if s is not None], [s for _, s in got if s is not None]
    current = cache.get(scene_name, key, frame)
    changed = [t for t, s in zip(times, samples) if s.projection != current.projection]
    if changed:
        warnings.append(f"camera '{cam_ob.name}': its lens (focal length, sensor, shift or orthographic scale) "
                        f"changes over the effect windows (frames {min(changed):g} to {max(changed):g}); effects "
                        f"with Motion Relative to Camera follow its movement only, with the projection of frame "
                        f"{frame:g}")
    return CameraMotion(np.array(times), np.stack([s.matrix for s in samples]), reference=current.matrix)


class _Evaluator:
    """Moves the depsgraph with frame_set and reads every object that needs the time, once per time."""

    def __init__(self, depsgraph, scene, frame_set, cache, should_cancel, cam_ob):
        self.depsgraph, self.scene, self.frame_set = depsgraph, scene, frame_set
        self.cam_ob, self.cam_key = cam_ob, (_camera_key(cam_ob) if cam_ob is not None else None)
        self.cache, self.should_cancel = cache, should_cancel
        self.frame = float(scene.frame_current) + float(scene.frame_subframe)   # before any frame_set
        self.frame_sets = 0
        self.hits = 0
        self.evaluated = set()
        self.guard = None

    def ensure_times(self, times, objs, progress=None):
        """Make (o, t) cached for every t in times and every o in objs whose windows contain t, and
        the camera at t when one of those objects has a Camera-relative effect (the camera is one
        more object read at the same frame_set)."""
        name = self.scene.name
        todo = {}
        for t in sorted({sampling.time_key(t) for t in times}):
            missing = [o for o in objs if _covers(o, t) and not self.cache.has(name, o.name, t)]
            self.hits += sum(1 for o in objs if _covers(o, t)) - len(missing)
            camera = (any(o.camera and _covers(o, t) for o in objs)
                      and not self.cache.has(name, self.cam_key, t))
            if missing or camera:
                todo[t] = (missing, camera)
        for i, (t, (missing, camera)) in enumerate(todo.items()):
            if self.should_cancel is not None and self.should_cancel():
                raise ReadCancelled()
            f, sub = sampling.split_frame(t)
            self.frame_set(f, sub)
            self.guard["moved"] = True
            self.frame_sets += 1
            self.evaluated.add(t)
            for o in missing:
                self.cache.put(name, o.name, t, self._read(o))
            if camera:
                self.cache.put(name, self.cam_key, t, _read_camera_sample(self.cam_ob.evaluated_get(self.depsgraph)))
            if progress is not None:
                progress((i + 1) / len(todo))

    def _read(self, o):
        ob_eval = o.ob.evaluated_get(self.depsgraph)
        if o.rigid:
            return Sample(_matrix(ob_eval), None, None, o.topology.n_vertices, o.topology.faces.shape[0])
        s, _ = _read_geometry(ob_eval, topology=False, normals=o.topology.smooth)
        return s if s is not None else Sample(_matrix(ob_eval), None, None, 0, 0)

    def world_positions(self, o, times):
        """(m, V, 3) world positions of o at times (cached samples; counts must match the topology)."""
        name = self.scene.name
        out = []
        cur = self.cache.get(name, o.name, self.frame)
        for t in times:
            s = self.cache.get(name, o.name, t)
            if s.n_vertices != o.topology.n_vertices:
                raise _TopologyChanged(o, t, s)
            out.append(_to_world(s.local if s.local is not None else cur.local, s.matrix))
        return np.stack(out)

    def camera_positions(self, positions, times):
        """(m, V, 3) world positions at times as the current camera sees them relative to the
        moving camera (tao.motion.camera_relative_positions); camera samples are cached."""
        name = self.scene.name
        c_t = np.stack([self.cache.get(name, self.cam_key, t).matrix for t in times])
        try:
            rel = camera_relative_matrices(self.cache.get(name, self.cam_key, self.frame).matrix, c_t)
        except np.linalg.LinAlgError:
            return positions    # effects.render reports the singular camera
        return camera_relative_positions(rel, positions)


class _TopologyChanged(Exception):
    def __init__(self, o, t, s):
        super().__init__(o.name)
        self.o, self.t, self.s = o, t, s


def _covers(o, t):
    return any(lo - 1e-9 <= t <= hi + 1e-9 for lo, hi in o.windows)


def _adaptive(ev, objs, st):
    """Adaptive TAO times (paper §4.1) per object, from tao.sampling.adaptive_times.  Every time it asks
    for is evaluated once for all adaptive objects whose windows contain it (one frame_set per time)."""
    from ..tao.sampling import adaptive_times

    if not st.tao_coarsen_angle < st.tao_refine_angle:
        raise SceneReadError("Render Properties > Motion Effects > Time Sampling: Coarsen Angle "
                             f"({math.degrees(st.tao_coarsen_angle):.3g} deg) must be smaller than Refine Angle "
                             f"({math.degrees(st.tao_refine_angle):.3g} deg)")
    for o in objs:
        lengths = sum(hi - lo for lo, hi in sampling.merge_windows(o.windows))
        n_cand = int(min(st.tao_max_samples, max(2, round(lengths * st.tao_samples_per_frame) + 1)))

        def positions_at(ts, o=o):
            ev.ensure_times(ts, objs)
            pos = ev.world_positions(o, ts)
            if not o.camera:
                return pos
            # the motion a Camera-relative effect sees (with the world one beside it when the object
            # also has World effects: the times must suit both)
            rel = ev.camera_positions(pos, ts)
            return rel if o.references == {"CAMERA"} else np.concatenate([pos, rel], axis=1)

        try:
            o.times = adaptive_times(o.windows, positions_at, n_candidates=n_cand,
                                     coarsen_deg=math.degrees(st.tao_coarsen_angle),
                                     refine_deg=math.degrees(st.tao_refine_angle),
                                     max_samples=int(st.tao_max_samples))
        except _TopologyChanged:
            # _assemble finds the same mismatch and reports it; keep the candidate times it read
            o.times = np.array(sorted(t for t in ev.evaluated if _covers(o, t)))
        o.times = np.unique(np.array([sampling.time_key(t) for t in o.times]))


def _assemble(o: _Obj, scene_name, cache, frame, emission_only, warnings):
    """ObjectSnapshot from cached samples; a per-object problem gives a warning and the instant
    fallback (current frame, no effects), or leaves the object out when even the current frame has
    no finite positions.  An object whose effects need one time only (an Instant effect with a time
    offset, a zero-length window) is that one sample, at that time."""
    topo = o.topology
    material = object_material(o.ob, emission_only, warnings, topo.material_index)
    current = cache.get(scene_name, o.name, frame)
    current_world = _to_world(current.local, current.matrix)

    def instant(reason=None):
        normals = None
        if topo.smooth and current.normals is not None:
            normals = normals_to_world(current.normals, current.matrix)[None]
        try:
            md = MotionData(o.name, topo.faces, np.array([frame]), current_world[None],
                            uvs=topo.uvs, normals=normals, attributes=_attributes(topo))
        except MotionDataError as e:     # e.g. NaN normals or UVs: nothing safe to render
            return None, (f"object '{o.name}': {str(e).split(': ', 1)[-1]}; it is not rendered"
                          + (f" (and {reason})" if reason else "")), "SKIPPED"
        warn = None
        if reason:
            warn = f"object '{o.name}': {reason}; rendering it without effects at frame {frame:g}"
        return ObjectSnapshot(o.name, md, material, [], None), warn, "INSTANT_FALLBACK" if reason else "STATIC"

    if not np.all(np.isfinite(current_world)):
        return _nan_object(o, frame)
    if o.times is None:
        return instant()

    samples = [cache.get(scene_name, o.name, t) for t in o.times]
    for t, s in zip(o.times, samples):
        if s.n_vertices != topo.n_vertices or s.n_faces != topo.faces.shape[0]:
            return instant(f"vertex/face count changes over the effect window ({topo.n_vertices} vertices, "
                           f"{topo.faces.shape[0]} triangles at frame {frame:g}; {s.n_vertices} vertices, "
                           f"{s.n_faces} triangles at {t:g}); effects need constant topology")
    mats = np.stack([s.matrix for s in samples])
    try:
        if o.rigid:
            # stored by matrices only (DESIGN.md §2); positions and normals are computed on access with
            # the bits this branch used to store (tao.motion.rigid_positions, rigid_normals)
            local_normals = current.normals if topo.smooth else None
            md = MotionData.rigid(o.name, topo.faces, o.times.copy(), current.local, mats, uvs=topo.uvs,
                                  local_normals=local_normals, attributes=_attributes(topo))
            kind = "RIGID"
        else:
            locals_ = [s.local if s.local is not None else current.local for s in samples]
            positions = np.stack([_to_world(loc, s.matrix) for loc, s in zip(locals_, samples)])
            normals = None
            if topo.smooth and all(s.normals is not None for s in samples):
                normals = np.stack([normals_to_world(s.normals, s.matrix) for s in samples])
            locals_equal = all(np.array_equal(loc, locals_[0]) for loc in locals_[1:])
            kind = "RIGID" if locals_equal else "DEFORMING"
            md = MotionData(o.name, topo.faces, o.times.copy(), positions, uvs=topo.uvs, normals=normals,
                            matrices=mats if locals_equal else None, attributes=_attributes(topo))
    except MotionDataError as e:
        return instant(str(e).split(": ", 1)[-1])
    if o.times.size == 1:
        kind = "STATIC"
    return ObjectSnapshot(o.name, md, material, o.effects, read_seed_group(o.ob, topo.n_vertices)), None, kind


def _attributes(topo) -> dict:
    return {REST_ATTRIBUTE: topo.rest} if topo.rest is not None and np.all(np.isfinite(topo.rest)) else {}


def _nan_object(o, frame):
    # No instant fallback exists without finite positions at the current frame: skip the object.
    return None, (f"object '{o.name}': vertex positions are NaN or inf at frame {frame:g}; it is not "
                  "rendered (check its location, rotation, scale, parents, modifiers and drivers)"), "SKIPPED"
