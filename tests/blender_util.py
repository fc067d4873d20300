"""Fixtures for headless Blender tests (mitsuba-blender style): the add-on registered once per session,
every test starting from an empty factory file, and small scene builders."""
from __future__ import annotations

import pathlib

import numpy as np
import pytest

import bpy  # noqa: E402  (conftest makes `motion_effects` importable first)
import motion_effects  # noqa: E402

_state = {"registered": False}


@pytest.fixture(scope="session")
def addon():
    if not _state["registered"]:
        motion_effects.register()
        _state["registered"] = True
    yield motion_effects


@pytest.fixture
def empty_scene(addon):
    """An empty factory file with this engine selected and a tiny resolution."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "MOTION_EFFECTS"
    scene.render.resolution_x = 32
    scene.render.resolution_y = 24
    scene.render.resolution_percentage = 100
    scene.render.use_compositing = False
    scene.render.use_sequencer = False
    scene.frame_start = 1
    scene.frame_end = 24
    # the exact oracles of these tests are at pixel centres: one sample, the box filter (not the
    # engine's defaults, which anti-alias)
    scene.motion_effects.pixel_samples = 1
    scene.motion_effects.filter_type = "BOX"
    yield scene


def add_camera(scene, location=(0.0, 0.0, 10.0), rotation=(0.0, 0.0, 0.0), ortho_scale=None,
               lens=50.0, name="Camera"):
    cam = bpy.data.cameras.new(name)
    if ortho_scale is not None:
        cam.type = "ORTHO"
        cam.ortho_scale = ortho_scale
    cam.lens = lens
    cam.clip_start = 0.1
    cam.clip_end = 100.0
    ob = bpy.data.objects.new(name, cam)
    scene.collection.objects.link(ob)
    ob.location = location
    ob.rotation_euler = rotation
    scene.camera = ob
    return ob


def add_square(scene, name="Square", size=1.0, z=0.0):
    """A unit square (two triangles) in the z plane, centred at the origin, facing +z."""
    h = 0.5 * size
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([(-h, -h, z), (h, -h, z), (h, h, z), (-h, h, z)], [], [(0, 1, 2, 3)])
    mesh.update()
    ob = bpy.data.objects.new(name, mesh)
    scene.collection.objects.link(ob)
    return ob


def new_material(name):
    """A material with its default node tree (Principled BSDF into Material Output): Blender 5.0
    creates one with every material, 4.2 only once use_nodes is set."""
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:
        mat.use_nodes = True
    return mat


def emission_material(name, color=(1.0, 1.0, 1.0), strength=1.0):
    mat = new_material(name)
    nt = mat.node_tree
    for n in list(nt.nodes):
        nt.nodes.remove(n)
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    em = nt.nodes.new("ShaderNodeEmission")
    em.inputs["Color"].default_value = (*color, 1.0)
    em.inputs["Strength"].default_value = strength
    nt.links.new(em.outputs["Emission"], out.inputs["Surface"])
    return mat


def linearize(id_data):
    """Every keyframe of id_data's action LINEAR (keyframe_insert makes Bezier keys)."""
    from bpy_extras import anim_utils

    ad = id_data.animation_data
    if hasattr(anim_utils, "action_get_channelbag_for_slot"):     # layered actions (bpy 5.0)
        fcurves = anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot).fcurves
    else:                                                         # Blender 4.2: the action's own
        fcurves = ad.action.fcurves
    for fc in fcurves:
        for kp in fc.keyframe_points:
            kp.interpolation = "LINEAR"
        fc.update()


def key_location(ob, frames_locations):
    for f, loc in frames_locations:
        ob.location = loc
        ob.keyframe_insert("location", frame=f)
    linearize(ob)


def add_effect(ob, type_id, past=0.0, future=0.0, **params):
    from motion_effects.ui.properties import group_attr, set_curve
    from motion_effects.effects.api import get_effect

    e = ob.motion_effects.effects.add()
    e.type = type_id
    e.window_past = past
    e.window_future = future
    group = getattr(e, group_attr(type_id))
    for k, v in params.items():
        p = get_effect(type_id).param(k)
        if p.kind == "CURVE":
            set_curve(e, type_id, k, v)
        elif p.kind == "INT_LIST":
            setattr(group, k, ", ".join(str(int(x)) for x in v))
        else:
            setattr(group, k, v)
    return e


def scene_frame_set(scene):
    return lambda f, sub: scene.frame_set(f, subframe=sub)


def set_media_type(settings, media):
    """Blender 5.0's ImageFormatSettings.media_type ('IMAGE', 'MULTI_LAYER_IMAGE'); before 5.0 the
    file format alone says it."""
    if hasattr(settings, "media_type"):
        settings.media_type = media


def compositor_tree(scene):
    """(node tree, node whose 'Image' input is the composite output) of a fresh compositor: Blender
    5.0's scene.compositing_node_group with a Group Output, or 4.2's scene.node_tree with a Composite
    node."""
    if hasattr(scene, "compositing_node_group"):
        ng = bpy.data.node_groups.new("Comp", "CompositorNodeTree")
        scene.compositing_node_group = ng
        out = ng.nodes.new("NodeGroupOutput")
        ng.interface.new_socket("Image", in_out="OUTPUT", socket_type="NodeSocketColor")
        return ng, out
    scene.use_nodes = True
    ng = scene.node_tree
    for n in list(ng.nodes):
        ng.nodes.remove(n)
    return ng, ng.nodes.new("CompositorNodeComposite")


def render_to_exr(scene, path):
    """F12 through bpy.ops.render.render(write_still=True) into a 32-bit multilayer EXR; returns its
    layers (read_exr_layers)."""
    set_media_type(scene.render.image_settings, "MULTI_LAYER_IMAGE")
    scene.render.image_settings.file_format = "OPEN_EXR_MULTILAYER"
    scene.render.image_settings.color_depth = "32"
    scene.render.image_settings.exr_codec = "ZIP"
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    return read_exr_layers(path)


def read_exr_layers(path):
    """{pass name: (H, W, C) float32} from a multilayer EXR written by Blender (one part per pass,
    channels 'ViewLayer.<pass>.<chan>'), row 0 at the bottom (Blender's order), via OpenImageIO."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    out = {}
    part = 0
    while inp.seek_subimage(part, 0):
        spec = inp.spec()
        data = np.asarray(inp.read_image(part, 0, 0, spec.nchannels, oiio.FLOAT))[::-1]  # EXR rows run top down
        groups = {}
        for i, ch in enumerate(spec.channelnames):
            parts = ch.split(".")
            groups.setdefault(parts[-2] if len(parts) >= 2 else ch, []).append(i)
        for key, idx in groups.items():
            out[key] = np.ascontiguousarray(data[:, :, idx])
        part += 1
    inp.close()
    return out


FOX = str(pathlib.Path(__file__).resolve().parents[1] / "assets" / "Fox.glb")   # credits: assets/README.md


def gltf_action(name):
    """The action of glTF animation `name`: bpy 5.0's importer names it as the animation, 4.2's
    as the animation and the object ('Run_root')."""
    act = bpy.data.actions.get(name)
    return act if act is not None else next(a for a in bpy.data.actions if a.name.startswith(name + "_"))


def fox_scene(scene, action="Run", run_speed=6.0):
    """The Fox (glTF import) playing `action`, carried forward along +y at run_speed units per frame
    by a keyed parent empty (so the run cycle's own keys stay as imported), under a side-on
    orthographic camera."""
    bpy.ops.import_scene.gltf(filepath=FOX)
    arm = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    arm.animation_data.action = gltf_action(action)
    fox = next(o for o in bpy.data.objects if o.type == "MESH" and o.parent is arm)
    for o in [o for o in bpy.data.objects if o.type == "MESH" and o is not fox]:
        bpy.data.objects.remove(o)
    mover = bpy.data.objects.new("Mover", None)
    scene.collection.objects.link(mover)
    arm.parent = mover
    key_location(mover, [(0, (0.0, 0.0, 0.0)), (30, (0.0, run_speed * 30.0, 0.0))])
    add_camera(scene, location=(600.0, 60.0, 40.0), rotation=(np.pi / 2, 0.0, np.pi / 2), ortho_scale=400.0)
    scene.camera.data.clip_end = 2000.0
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy = 3.0
    sun.rotation_euler = (0.6, 0.3, 0.8)
    scene.collection.objects.link(sun)
    return fox, arm


def write_movie(path, colors, size=(32, 16)):
    """A movie of len(colors) frames, frame k all colors[k] (display RGB in [0, 1], stored as those
    sRGB bytes: view transform Standard), written by Blender's own FFmpeg output (PNG frames in a
    QuickTime file: lossless, no YUV) from a scratch scene of colour strips, which is then removed.
    Returns the file's path (Blender appends the frame range to `path`)."""
    import os
    sc = bpy.data.scenes.new("MovieMaker")
    try:
        sc.render.resolution_x, sc.render.resolution_y = size
        sc.render.resolution_percentage = 100
        sc.view_settings.view_transform = "Standard"
        sc.frame_start, sc.frame_end = 1, len(colors)
        se = sc.sequence_editor_create()
        strips = se.strips if hasattr(se, "strips") else se.sequences     # 'sequences' before 4.4
        for k, c in enumerate(colors):
            try:
                s = strips.new_effect(name=f"c{k}", type="COLOR", channel=1, frame_start=1 + k, length=1)
            except TypeError:                                                  # before 4.4: an end frame
                s = strips.new_effect(name=f"c{k}", type="COLOR", channel=1, frame_start=1 + k, frame_end=2 + k)
            s.color = c
        sc.render.use_sequencer = True
        set_media_type(sc.render.image_settings, "VIDEO")
        sc.render.image_settings.file_format = "FFMPEG"
        sc.render.ffmpeg.format = "QUICKTIME"
        sc.render.ffmpeg.codec = "PNG"
        sc.render.image_settings.color_mode = "RGB"
        sc.render.filepath = str(path)
        before = set(os.listdir(os.path.dirname(str(path)) or "."))
        bpy.ops.render.render(animation=True, scene=sc.name)
        made = sorted(set(os.listdir(os.path.dirname(str(path)) or ".")) - before)
        assert len(made) == 1, made
        return os.path.join(os.path.dirname(str(path)), made[0])
    finally:
        bpy.data.scenes.remove(sc)
