"""SHADE against Cycles direct light (DESIGN.md §8): the same bpy scene rendered by Cycles (max
bounces 0, fixed samples, no denoising; linear float EXR) and by our engine (read through the
depsgraph, rendered by effects.render), compared on the pixels both cover fully (the silhouette,
where the two pixel filters differ, left out).

Error = RMSE / mean over those pixels (all three channels).  Cycles' own noise is estimated from
two seeds: the RMSE between them / sqrt(2) is one render's noise, relative to the same mean.  The
bound is 2 % plus twice that noise (ours against one noisy Cycles render carries its noise once;
the factor 2 covers the spread of a 64 x 64 estimate).  Single convex objects only: we have no
shadows yet, and Cycles' self-shadowing of a convex surface is nil.
"""
import math

import numpy as np
import pytest

import bpy  # noqa: F401
from blender_util import add_camera, new_material, scene_frame_set  # noqa: F401
from blender_util import addon, empty_scene  # noqa: F401  (fixtures)

from motion_effects.bench import scenes as S
from motion_effects.effects import builtin  # noqa: F401
from motion_effects.effects.render import render
from motion_effects.engine import depsgraph as dg

pytestmark = pytest.mark.slow    # every case renders Cycles references (5-14 s each)

W = H = 64
CYCLES_SPP = 128


def _setup(scene, world=(0.0, 0.0, 0.0)):
    scene.render.resolution_x = W
    scene.render.resolution_y = H
    scene.render.film_transparent = True
    scene.view_settings.view_transform = "Standard"
    scene.motion_effects.pixel_samples = 256     # our own pixel-sampling error well below 1 %
    scene.motion_effects.filter_type = "BOX"     # both integrate exactly the pixel's square
    scene.motion_effects.filter_width = 1.0
    scene.cycles.pixel_filter_type = "BOX"
    scene.cycles.filter_width = 1.0
    c = scene.cycles
    c.max_bounces = 0
    c.use_denoising = False
    c.use_adaptive_sampling = False
    c.sample_clamp_direct = 0.0
    c.sample_clamp_indirect = 0.0
    c.device = "CPU"
    if scene.world is None:
        scene.world = bpy.data.worlds.new("World")
    if scene.world.node_tree is None:       # Blender 4.2 makes node trees only with use_nodes
        scene.world.use_nodes = True
    bg = scene.world.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = (*world, 1.0)
    bg.inputs["Strength"].default_value = 1.0
    add_camera(scene, location=(0.0, 0.0, 4.5), lens=50.0)


def _sphere(scene, mat):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=96, ring_count=48, radius=1.0)
    ob = bpy.context.object
    bpy.ops.object.shade_smooth()
    ob.data.materials.append(mat)
    return ob


def _principled(name, **inputs):
    mat = new_material(name)
    p = mat.node_tree.nodes["Principled BSDF"]
    for k, v in inputs.items():
        if k == "distribution":
            p.distribution = v
            continue
        p.inputs[k].default_value = (*v, 1.0) if isinstance(v, tuple) and len(v) == 3 else v
    return mat


def _light(scene, kind, energy, location=(0.0, 0.0, 0.0), rotation=(0.0, 0.0, 0.0)):
    la = bpy.data.lights.new(kind, kind)
    la.energy = energy
    if kind == "SUN":
        la.angle = 0.0
    else:
        la.shadow_soft_size = 0.0
    ob = bpy.data.objects.new(kind, la)
    scene.collection.objects.link(ob)
    ob.location = location
    ob.rotation_euler = rotation
    return ob


def _ours(scene):
    snap, warnings, _ = dg.read_scene(bpy.context.evaluated_depsgraph_get(), scene_frame_set(scene))
    return render(snap, dtype=np.float64)["Combined"], warnings


def _cycles(scene, tmp_path, seed, spp=CYCLES_SPP):
    scene.render.engine = "CYCLES"
    try:
        img, _ = S.render_cycles(scene, spp, str(tmp_path / f"c{seed}.exr"), seed=seed)
    finally:
        scene.render.engine = "MOTION_EFFECTS"
    return img


def _compare(scene, tmp_path, spp=CYCLES_SPP):
    ours, warnings = _ours(scene)
    c1, c2 = _cycles(scene, tmp_path, 1, spp), _cycles(scene, tmp_path, 2, spp)
    # fully covered by ours, and every neighbour too (the filters differ at the silhouette)
    full = ours[:, :, 3] > 1.0 - 1e-9
    inner = full.copy()
    for dy in (-2, -1, 0, 1, 2):
        for dx in (-2, -1, 0, 1, 2):
            inner &= np.roll(np.roll(full, dy, 0), dx, 1)
    assert inner.sum() > 300
    a, b1, b2 = ours[:, :, :3][inner], c1[inner], c2[inner]
    mean = float(0.5 * (b1 + b2).mean())
    err = math.sqrt(float(((a - 0.5 * (b1 + b2)) ** 2).mean())) / mean
    noise = math.sqrt(float(((b1 - b2) ** 2).mean()) / 2.0) / mean
    print(f"\nours vs Cycles: relative RMSE {err:.4f}, Cycles noise {noise:.4f}, mean {mean:.4f}, "
          f"ours/Cycles {float(a.mean()) / mean:.4f}, pixels {int(inner.sum())}")
    return err, noise, warnings


CASES = {
    # name: (material inputs, light)
    "sun_r005": (dict(roughness=0.05), "SUN"),
    "sun_r03": (dict(roughness=0.3), "SUN"),
    "sun_r1": (dict(roughness=1.0), "SUN"),
    "sun_metal_r03": (dict(roughness=0.3, metallic=1.0), "SUN"),
    "point_r03": (dict(roughness=0.3), "POINT"),
    "spot_r03": (dict(roughness=0.3), "SPOT"),
    "point_metal_r005": (dict(roughness=0.05, metallic=1.0), "POINT"),
    "sun_gltf_r09_m01": (dict(roughness=0.9, metallic=0.1, **{"Base Color": (0.8, 0.3, 0.05)}), "SUN"),
}


def _unit_float32(v):
    """shade._unit as Cycles computes it: float32 (normalize via 1 / len)."""
    v32 = np.asarray(v, dtype=np.float32)
    n = np.sqrt((v32 * v32).sum(axis=-1, keepdims=True))
    return (v32 * (np.float32(1.0) / n)).astype(np.float64), n[..., 0].astype(np.float64)


@pytest.mark.parametrize("case", sorted(CASES))
def test_principled_sphere_matches_cycles_direct_light(empty_scene, tmp_path, case, monkeypatch):
    inputs, kind = CASES[case]
    inputs = dict(inputs)
    inputs.setdefault("Base Color", (0.6, 0.45, 0.3))
    rough = inputs.pop("roughness")
    metallic = inputs.pop("metallic", 0.0)
    mat = _principled("M", Roughness=rough, Metallic=metallic, **inputs)
    if rough < 0.1:
        _sharp_highlight_scene(empty_scene, mat, kind)
        # At alpha^2 = 6e-6 Cycles' float32 rounding of the normal, view and half vector (an ulp,
        # 6e-8, in 1 - (n.h)^2) gives the highlight 2-4 % more energy than the exact lobe; ours is
        # float64.  Measured: RMSE 16-24 %, energy -2.5..-4 % in float64; 0.2-1.5 % with only the
        # unit vectors computed in float32 as Cycles does, which is what is asserted here.
        ours64, _ = _ours(empty_scene)
        from motion_effects.effects import shade as shade_module
        monkeypatch.setattr(shade_module, "_unit", _unit_float32)
        monkeypatch.setattr(shade_module, "_COMPILED", False)     # every unit vector through _unit
    else:
        _setup(empty_scene)
        _sphere(empty_scene, mat)
        if kind == "SUN":   # from upper right: the highlight halfway out on the sphere
            _light(empty_scene, "SUN", 3.0, rotation=(math.radians(-25.0), math.radians(30.0), 0.0))
        elif kind == "POINT":
            _light(empty_scene, "POINT", 400.0, location=(2.0, 1.5, 4.0))
        else:               # the cone's blended edge runs across the sphere
            from mathutils import Vector
            rot = Vector((-2.5, -1.5, -4.0)).to_track_quat("-Z", "Y").to_euler()
            ob = _light(empty_scene, "SPOT", 400.0, location=(2.0, 1.5, 4.0), rotation=tuple(rot))
            ob.data.spot_size = math.radians(25.0)
            ob.data.spot_blend = 0.5
    err, noise, warnings = _compare(empty_scene, tmp_path)
    assert not warnings
    assert err < 0.02 + 2.0 * noise, (err, noise)
    if rough < 0.1:      # float64 loses only the rounding gain, nothing the lobe model changes
        ours32, _ = _ours(empty_scene)
        ratio = float(ours64[:, :, :3].sum() / ours32[:, :, :3].sum())
        assert 0.94 < ratio < 1.0, ratio


def _sharp_highlight_scene(scene, mat, kind):
    """A lobe 0.0025 rad wide makes a sub-pixel highlight on a sphere in view, which neither
    renderer resolves with a few hundred samples.  Here the normals turn slowly instead: a patch
    of a sphere of radius 100 under an orthographic camera, lit along the view axis (the point
    light 400 units away), so the highlight is about 0.25 units (5 pixels) across."""
    _setup(scene)
    cam = scene.camera
    cam.data.type = "ORTHO"
    cam.data.ortho_scale = 3.0
    cam.location = (0.0, 0.0, 5.0)
    bpy.ops.mesh.primitive_uv_sphere_add(segments=256, ring_count=128, radius=100.0, location=(0.0, 0.0, -100.0),
                                         rotation=(math.radians(90.0), 0.0, 0.0))
    ob = bpy.context.object
    bpy.ops.object.shade_smooth()
    ob.data.materials.append(mat)
    if kind == "SUN":
        _light(scene, "SUN", 3.0, rotation=(0.01, 0.0, 0.0))   # highlight 0.5 off centre
    else:
        _light(scene, "POINT", 3.0 * 4.0 * math.pi * 400.0 ** 2, location=(0.0, 400.0 * math.sin(0.01),
                                                                           400.0 * math.cos(0.01)))


def test_world_colour_lights_a_principled_sphere_like_cycles(empty_scene, tmp_path):
    _setup(empty_scene, world=(0.3, 0.5, 0.8))
    _sphere(empty_scene, _principled("M", Roughness=0.4, **{"Base Color": (0.7, 0.6, 0.2)}))
    err, noise, _ = _compare(empty_scene, tmp_path)
    assert err < 0.02 + 2.0 * noise, (err, noise)


def test_two_material_cube_matches_cycles(empty_scene, tmp_path):
    _setup(empty_scene)
    bpy.ops.mesh.primitive_cube_add(size=1.6)
    ob = bpy.context.object
    ob.rotation_euler = (math.radians(35.0), math.radians(-25.0), math.radians(20.0))
    ob.data.materials.append(_principled("Red", Roughness=0.5, **{"Base Color": (0.8, 0.1, 0.1)}))
    ob.data.materials.append(_principled("Metal", Roughness=0.35, Metallic=1.0,
                                         **{"Base Color": (0.3, 0.5, 0.9)}))
    for k, poly in enumerate(ob.data.polygons):
        poly.material_index = k % 2
    _light(empty_scene, "SUN", 4.0, rotation=(math.radians(-30.0), math.radians(40.0), 0.0))
    err, noise, warnings = _compare(empty_scene, tmp_path)
    assert not warnings
    assert err < 0.02 + 2.0 * noise, (err, noise)


def _sky(w=128, h=64):
    """A generated float equirectangular image, radiance 0.6 + 0.4 z + 0.25 x (bands <= 1: its SH
    projection is exact), in Blender's mapping (effects.world)."""
    from motion_effects.effects.world import equirect_directions
    d, _ = equirect_directions(w, h)
    rad = 0.6 + 0.4 * d[:, :, 2:3] + 0.25 * d[:, :, 0:1]
    rgb = rad * np.array([0.9, 1.0, 1.2])
    img = bpy.data.images.new("Sky", w, h, float_buffer=True)
    img.pixels.foreach_set(np.concatenate([rgb, np.ones((h, w, 1))], axis=2).astype(np.float32).ravel())
    return img


def test_environment_world_lights_a_diffuse_sphere_like_cycles(empty_scene, tmp_path):
    _setup(empty_scene)
    nt = empty_scene.world.node_tree
    env = nt.nodes.new("ShaderNodeTexEnvironment")
    env.image = _sky()
    nt.links.new(env.outputs["Color"], nt.nodes["Background"].inputs["Color"])
    _sphere(empty_scene, _principled("M", Roughness=1.0, **{"Base Color": (0.7, 0.6, 0.5),
                                                            "Specular IOR Level": 0.0}))
    err, noise, warnings = _compare(empty_scene, tmp_path)
    assert not warnings
    assert err < 0.02 + 2.0 * noise, (err, noise)


@pytest.mark.parametrize("rough", [0.2, 0.5, 1.0])
def test_environment_world_on_a_glossy_metal_is_close_to_cycles(empty_scene, tmp_path, rough):
    """The glossy part of an environment is an approximation (effects/world.py: the SH projection
    in the lobe's dominant direction, blurred by roughness): within 8 % RMSE, measured 0.6-5.3 %."""
    _setup(empty_scene)
    nt = empty_scene.world.node_tree
    env = nt.nodes.new("ShaderNodeTexEnvironment")
    env.image = _sky()
    nt.links.new(env.outputs["Color"], nt.nodes["Background"].inputs["Color"])
    _sphere(empty_scene, _principled("M", Roughness=rough, Metallic=1.0, **{"Base Color": (0.7, 0.6, 0.5)}))
    err, noise, _ = _compare(empty_scene, tmp_path)
    assert err < (0.02 if rough < 0.3 else 0.08) + 2.0 * noise, (err, noise)


def test_generated_image_texture_matches_cycles(empty_scene, tmp_path):
    """A generated (never saved) 8 x 4 byte image as Base Color: read through Image.pixels."""
    _setup(empty_scene)
    img = bpy.data.images.new("Checks", 8, 4)
    i, j = np.meshgrid(np.arange(8), np.arange(4))
    on = ((i + j) % 2 == 0)[:, :, None]
    px = np.where(on, [0.9, 0.5, 0.1, 1.0], [0.2, 0.6, 0.9, 1.0]).astype(np.float32)
    img.pixels.foreach_set(px.ravel())
    mat = _principled("Tex", Roughness=0.6)
    tex = mat.node_tree.nodes.new("ShaderNodeTexImage")
    tex.image = img
    mat.node_tree.links.new(tex.outputs["Color"], mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"])
    _sphere(empty_scene, mat)
    _light(empty_scene, "SUN", 3.0, rotation=(math.radians(-25.0), math.radians(30.0), 0.0))
    err, noise, warnings = _compare(empty_scene, tmp_path)
    assert not warnings
    assert err < 0.02 + 2.0 * noise, (err, noise)
