"""Shadows against Cycles direct light (DESIGN.md §8): the measure of tests/test_cycles_materials.py
(relative RMSE over fully covered pixels within 2 % plus twice Cycles' two-seed noise) on scenes
where one surface shadows another: a sphere over a plane under a sun, a point, a spot and an area
light, the sun, the point and the spot light also with a size (6 degrees; radius 0.4 with Blender's
Soft Falloff, and the spot also without it: soft shadows, and the spot's cone softened as Cycles
takes it from each light sample), and the glTF Fox (its own mesh and skin, one Principled
material) lit from above, so its body shadows its legs."""
import math
import pathlib

import pytest

import bpy  # noqa: F401
from blender_util import addon, empty_scene  # noqa: F401  (fixtures)
from test_cycles_materials import _compare, _light, _principled, _setup

pytestmark = pytest.mark.slow    # every case renders two Cycles references

FOX = pathlib.Path(__file__).resolve().parents[1] / "assets" / "Fox.glb"


def _plane_and_sphere(scene):
    bpy.ops.mesh.primitive_plane_add(size=8.0, location=(0.0, 0.0, -1.0))
    bpy.context.object.data.materials.append(_principled("Ground", Roughness=0.8,
                                                          **{"Base Color": (0.6, 0.6, 0.55)}))
    bpy.ops.mesh.primitive_uv_sphere_add(segments=96, ring_count=48, radius=0.7, location=(-0.3, 0.2, 0.0))
    bpy.ops.object.shade_smooth()
    bpy.context.object.data.materials.append(_principled("Ball", Roughness=0.4,
                                                          **{"Base Color": (0.7, 0.3, 0.2)}))


def _aim(ob, target=(0.0, 0.0, -1.0)):
    from mathutils import Vector
    ob.rotation_euler = (Vector(target) - ob.location).to_track_quat("-Z", "Y").to_euler()


LIGHTS = {
    # name: light set-up on the plane-and-sphere scene
    "sun": lambda s: _light(s, "SUN", 3.0, rotation=(math.radians(-30.0), math.radians(25.0), 0.0)),
    "point": lambda s: _light(s, "POINT", 300.0, location=(1.2, -1.0, 2.5)),
}


def _spot(scene):
    ob = _light(scene, "SPOT", 500.0, location=(1.2, -1.0, 2.5))
    ob.data.spot_size = math.radians(60.0)
    ob.data.spot_blend = 0.3
    _aim(ob)


def _area(scene):
    ob = _light(scene, "AREA", 200.0, location=(1.2, -1.0, 2.5))
    ob.data.shape = "RECTANGLE"
    ob.data.size = 0.8
    ob.data.size_y = 0.5
    _aim(ob)


def _soft_sun(scene):
    LIGHTS["sun"](scene)
    scene.objects["SUN"].data.angle = math.radians(6.0)


LIGHTS["spot"] = _spot
LIGHTS["area_soft"] = _area
LIGHTS["sun_soft"] = _soft_sun
LIGHTS["point_soft"] = lambda s: setattr(LIGHTS["point"](s).data, "shadow_soft_size", 0.4)


def _soft_spot(scene):
    _spot(scene)
    scene.objects["SPOT"].data.shadow_soft_size = 0.4


def _sphere_spot(scene):
    _soft_spot(scene)
    scene.objects["SPOT"].data.use_soft_falloff = False      # a sphere light for Cycles


LIGHTS["spot_soft"] = _soft_spot
LIGHTS["spot_sphere"] = _sphere_spot


@pytest.mark.parametrize("kind", sorted(LIGHTS))
def test_sphere_shadowing_a_plane_matches_cycles(empty_scene, tmp_path, kind):
    _setup(empty_scene)
    _plane_and_sphere(empty_scene)
    LIGHTS[kind](empty_scene)
    err, noise, warnings = _compare(empty_scene, tmp_path)
    assert not warnings
    assert err < 0.02 + 2.0 * noise, (err, noise)


def test_shadows_off_differs_from_cycles_where_the_shadow_falls(empty_scene, tmp_path):
    """The same sun scene with shadows off: the shadow's pixels are lit, far from Cycles (the
    comparison above is not met whatever the shading)."""
    _setup(empty_scene)
    _plane_and_sphere(empty_scene)
    LIGHTS["sun"](empty_scene)
    empty_scene.motion_effects.shadows = False
    err, noise, _ = _compare(empty_scene, tmp_path, spp=32)
    assert err > 0.1 + 2.0 * noise, (err, noise)


def test_fox_body_shadows_its_legs_like_cycles(empty_scene, tmp_path):
    """The glTF Fox (skinned, posed at frame 10 of "Run") seen from the side on a ground plane,
    under a sun from high above: the body shadows its legs and the ground.  Its image texture is
    replaced by one Principled material (roughness 0.9, metallic 0.1, as issue 20's character),
    so what is compared is lighting and shadow, not two texture filters."""
    _setup(empty_scene)
    scene = empty_scene
    cam = scene.camera
    cam.data.type = "ORTHO"
    cam.data.ortho_scale = 5.0
    cam.location = (0.0, -7.0, 3.5)
    _aim(cam, (0.0, 0.0, 1.0))
    before = set(bpy.data.objects)
    bpy.ops.import_scene.gltf(filepath=str(FOX))
    new = [o for o in bpy.data.objects if o not in before]
    arm = next(o for o in new if o.type == "ARMATURE")
    mesh = next(o for o in new if o.type == "MESH" and o.parent is arm)
    for o in new:
        if o not in (arm, mesh):
            bpy.data.objects.remove(o)
    arm.animation_data.action = bpy.data.actions.get("Run") or next(
        a for a in bpy.data.actions if a.name.startswith("Run_"))
    arm.scale = (0.028, 0.028, 0.028)
    arm.rotation_mode = "XYZ"
    arm.rotation_euler = (0.0, 0.0, math.radians(90.0))
    arm.location = (-0.4, 0.0, 0.0)
    mesh.data.materials.clear()
    mesh.data.materials.append(_principled("Fur", Roughness=0.9, Metallic=0.1,
                                           **{"Base Color": (0.8, 0.3, 0.05)}))
    bpy.ops.mesh.primitive_plane_add(size=20.0)
    bpy.context.object.data.materials.append(_principled("Ground", Roughness=0.8,
                                                          **{"Base Color": (0.5, 0.5, 0.5)}))
    _light(scene, "SUN", 4.0, rotation=(math.radians(30.0), math.radians(15.0), 0.0))
    scene.frame_set(10)
    err, noise, warnings = _compare(scene, tmp_path)
    assert not warnings, warnings
    assert err < 0.02 + 2.0 * noise, (err, noise)
