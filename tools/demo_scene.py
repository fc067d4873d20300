"""The demo scene, built in code and rendered with the Motion Effects engine.

    python tools/demo_scene.py --output out/demo        # (with .venv active; see tools/render_demo.sh)

writes out/demo.png (frame 10), out/demo.exr (multi-layer EXR: Combined, Depth and one layer per
effect, written by Blender from the render result), out/demo.blend (the scene, re-renderable with
`blender -b out/demo.blend -E MOTION_EFFECTS -f 10` once the extension is installed) and
out/demo_checker.png and out/demo_fox_*.png (the textures, referenced relative to the .blend).

The scene: a checkered ball translating and rolling with speed lines, stroboscopic copies and a
weighted motion blur; a spinning rod with time shift; the glTF Fox (CC-BY 4.0, see README) running
with speed lines.  Render settings are the engine's defaults; only the effects' parameters are set.

It runs through the bpy module (headless Blender): the add-on is loaded from this checkout as the
package `motion_effects` and registered, exactly as Blender would after installing the extension.
"""
from __future__ import annotations

import argparse
import importlib.util
import math
import os
import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
FOX = ROOT / "assets" / "Fox.glb"      # in the repository; credits and licence in assets/README.md
FRAME = 10


def load_addon():
    """Register the add-on from this checkout (once per process) and return its module."""
    import bpy
    if "motion_effects" in sys.modules and hasattr(bpy.types.Object, "motion_effects"):
        return sys.modules["motion_effects"]
    spec = importlib.util.spec_from_file_location("motion_effects", ROOT / "__init__.py",
                                                  submodule_search_locations=[str(ROOT)])
    module = importlib.util.module_from_spec(spec)
    sys.modules["motion_effects"] = module
    spec.loader.exec_module(module)
    module.register()
    return module


def _linear_keys(ob, path, frames_values):
    """Keys of ob.path at the frames, linear (constant velocity between them).  keyframe_insert
    makes Bezier keys in the bpy module whatever keyframe_new_interpolation_type says, so the keys
    are made linear here."""
    from bpy_extras import anim_utils

    for frame, value in frames_values:
        setattr(ob, path, value)
        ob.keyframe_insert(path, frame=frame)
    ad = ob.animation_data
    if hasattr(anim_utils, "action_get_channelbag_for_slot"):     # layered actions (Blender 4.4+)
        fcurves = anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot).fcurves
    else:                                                         # Blender 4.2: the action's own
        fcurves = ad.action.fcurves
    for fc in fcurves:
        if fc.data_path == path:
            for kp in fc.keyframe_points:
                kp.interpolation = "LINEAR"
            fc.update()


def checker_image(path: pathlib.Path, squares=(16, 8), size=(512, 256)):
    """An sRGB PNG checker (orange and off-white) for the ball's equirectangular UVs."""
    w, h = size
    u = (np.arange(w) * squares[0] // w)[None, :]
    v = (np.arange(h) * squares[1] // h)[:, None]
    odd = ((u + v) % 2).astype(bool)
    rgb = np.where(odd[..., None], np.array([0.95, 0.42, 0.08]), np.array([0.93, 0.92, 0.88]))
    import bpy
    img = bpy.data.images.new("Checker", w, h, alpha=False)
    px = np.concatenate([rgb, np.ones((h, w, 1))], axis=2).astype(np.float32)
    img.pixels.foreach_set(px.ravel())
    img.filepath_raw = str(path)
    img.file_format = "PNG"
    img.save()
    return img


def _material(name, color=None, image=None, roughness=0.5):
    import bpy
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:      # Blender < 5.0 creates node-less materials
        mat.use_nodes = True
    bsdf = next(n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    if color is not None:
        bsdf.inputs["Base Color"].default_value = (*color, 1.0)
    if image is not None:
        tex = mat.node_tree.nodes.new("ShaderNodeTexImage")
        tex.image = image
        mat.node_tree.links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    bsdf.inputs["Roughness"].default_value = roughness
    return mat


def add_effect(ob, type_id, window_past=0.0, window_future=0.0, **params):
    """Append one effect to ob; params go to the type's generated sub-group (entry.<type>.<name>)."""
    entry = ob.motion_effects.effects.add()
    entry.type = type_id
    entry.enabled = True
    entry.window_past = window_past
    entry.window_future = window_future
    group = getattr(entry, type_id.lower())
    for name, value in params.items():
        if not hasattr(group, name):
            raise AttributeError(f"demo: effect {type_id} has no parameter '{name}'")
        setattr(group, name, value)
    return entry


def build_scene(out_base: pathlib.Path, resolution=(960, 540), fox: pathlib.Path | None = FOX,
                keep_preferences: bool = False):
    """Build the demo scene in a fresh file; return it.  out_base: where the checker texture goes.
    keep_preferences: start from the factory startup file but keep the preferences (an installed
    extension stays enabled; bench/bench_first_render.py) instead of resetting both."""
    import bpy
    load_addon()
    if keep_preferences:
        bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    else:
        bpy.ops.wm.read_factory_settings(use_empty=True)
    # read_factory_settings resets preferences; keyframes must stay linear so velocities are constant
    # (_linear_keys makes them so: the bpy module ignores this preference).
    bpy.context.preferences.edit.keyframe_new_interpolation_type = "LINEAR"
    scene = bpy.context.scene
    scene.render.engine = "MOTION_EFFECTS"
    scene.render.resolution_x, scene.render.resolution_y = resolution
    scene.render.resolution_percentage = 100
    scene.render.fps = 24
    scene.frame_start, scene.frame_end = 1, 24
    scene.view_settings.view_transform = "Standard"

    world = bpy.data.worlds.new("Backdrop")
    if world.node_tree is None:
        world.use_nodes = True
    bg = world.node_tree.nodes.get("Background")
    bg.inputs["Color"].default_value = (0.045, 0.05, 0.065, 1.0)
    scene.world = world

    cam_data = bpy.data.cameras.new("Camera")
    cam_data.lens = 40.0
    cam = bpy.data.objects.new("Camera", cam_data)
    scene.collection.objects.link(cam)
    cam.location = (0.8, -17.0, 2.5)
    cam.rotation_euler = (math.radians(90.0), 0.0, 0.0)
    scene.camera = cam

    sun_data = bpy.data.lights.new("Sun", "SUN")
    sun_data.energy = 3.0
    sun = bpy.data.objects.new("Sun", sun_data)
    sun.rotation_euler = (math.radians(50.0), math.radians(10.0), math.radians(-30.0))
    scene.collection.objects.link(sun)
    fill_data = bpy.data.lights.new("Fill", "POINT")
    fill_data.energy = 1500.0
    fill_data.shadow_soft_size = 1.0
    fill = bpy.data.objects.new("Fill", fill_data)
    fill.location = (-6.0, -10.0, 8.0)
    scene.collection.objects.link(fill)

    # Checkered ball: translates 0.7 units/frame and rolls without slipping (omega = v / r).
    checker_path = out_base.parent / (out_base.name + "_checker.png")
    checker = checker_image(checker_path)
    bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0, segments=48, ring_count=24, location=(0.0, 0.0, 4.0))
    ball = bpy.context.active_object
    ball.name = "Ball"
    bpy.ops.object.shade_smooth()
    ball.data.materials.append(_material("Checker", image=checker, roughness=0.4))
    _linear_keys(ball, "location", [(0, (-7.0, 0.0, 4.0)), (24, (-7.0 + 0.7 * 24, 0.0, 4.0))])
    _linear_keys(ball, "rotation_euler", [(0, (0.0, 0.0, 0.0)), (24, (0.0, 0.7 * 24, 0.0))])
    add_effect(ball, "SPEED_LINES", window_past=9.0, seed_count=14, width=0.05, length=9.0)
    add_effect(ball, "STROBOSCOPIC", window_past=8.0, spacing=2.0)
    # Weighted blur: the RAMP weight fades the blur out toward the past end of its window.
    add_effect(ball, "MOTION_BLUR", window_past=3.0, weight="RAMP")

    # Spinning rod: 0.3 rad/frame about the view axis; time shift bends it (fast tips lag behind).
    bpy.ops.mesh.primitive_cylinder_add(radius=0.18, depth=5.0, vertices=24, location=(4.8, 0.0, 3.0))
    rod = bpy.context.active_object
    rod.name = "Rod"
    rod.data.materials.append(_material("Rod", color=(0.15, 0.45, 0.9), roughness=0.3))
    _linear_keys(rod, "rotation_euler", [(0, (0.0, 0.0, 0.0)), (24, (0.0, 0.3 * 24, 0.0))])
    add_effect(rod, "TIME_SHIFT", window_past=6.0, magnitude=-3.0, max_shift=6.0)
    add_effect(rod, "INSTANT")

    if fox is not None:
        _add_fox(scene, fox, out_base)

    scene.frame_set(FRAME)
    return scene


def _add_fox(scene, path: pathlib.Path, out_base: pathlib.Path):
    """The glTF Fox running ("Run" action) left to right along the ground line, with speed lines."""
    import bpy
    if not path.exists():
        raise FileNotFoundError(f"demo: the Fox asset {path} is missing; pass --no-fox to build the scene without it")
    before = set(bpy.data.objects)
    bpy.ops.import_scene.gltf(filepath=str(path))
    new = [o for o in bpy.data.objects if o not in before]
    arm = next(o for o in new if o.type == "ARMATURE")
    mesh = next(o for o in new if o.type == "MESH" and o.parent is arm)
    for o in new:
        if o not in (arm, mesh):          # the importer's bone-shape helper
            bpy.data.objects.remove(o)
    # bpy 5.0's glTF importer names the action "Run", 4.2's "Run_root"
    arm.animation_data.action = bpy.data.actions.get("Run") or next(
        a for a in bpy.data.actions if a.name.startswith("Run_"))
    # The importer packs the texture into the file; the engine reads image textures from disk.
    for img in {n.image for m in mesh.data.materials if m and m.node_tree for n in m.node_tree.nodes
                if n.bl_idname == "ShaderNodeTexImage" and n.image is not None}:
        if img.packed_file is not None:
            tex = out_base.parent / f"{out_base.name}_fox_{bpy.path.clean_name(img.name)}.png"
            img.file_format = "PNG"
            img.save(filepath=str(tex))
            # filepath_raw: assigning filepath would reload the packed image and complain.
            img.filepath_raw = str(tex)
            img.unpack(method="REMOVE")
    arm.scale = (0.028, 0.028, 0.028)     # the asset is ~140 units long: ~4 units here
    # The model faces -Y; +90 degrees about Z turns it to +X, the direction it runs.
    arm.rotation_mode = "XYZ"             # the importer leaves it in quaternion mode
    arm.rotation_euler = (0.0, 0.0, math.radians(90.0))
    _linear_keys(arm, "location", [(0, (-3.0, 1.0, 0.0)), (24, (-3.0 + 0.3 * 24, 1.0, 0.0))])
    mesh.name = "Fox"
    # An object with effects shows only what its effects emit: INSTANT draws the fox itself.
    add_effect(mesh, "INSTANT")
    add_effect(mesh, "SPEED_LINES", window_past=8.0, seed_count=10, width=0.04, length=8.0)


def render(scene, out_base: pathlib.Path) -> dict:
    """Render the current frame once; write <out>.png and the multi-layer <out>.exr from that result."""
    import bpy
    t0 = time.perf_counter()
    bpy.ops.render.render()
    t_render = time.perf_counter() - t0
    from motion_effects.engine.final import LAST_STATS
    if LAST_STATS.get("error"):
        raise RuntimeError(f"demo: the render failed: {LAST_STATS['error']}")
    result = bpy.data.images["Render Result"]
    settings = scene.render.image_settings
    paths = {}
    if hasattr(settings, "media_type"):
        settings.media_type = "IMAGE"
    settings.file_format = "PNG"
    settings.color_mode = "RGBA"
    paths["png"] = out_base.with_suffix(".png")
    result.save_render(str(paths["png"]), scene=scene)
    if hasattr(settings, "media_type"):      # Blender 5.0: multi-layer is a media type of its own
        settings.media_type = "MULTI_LAYER_IMAGE"
    settings.file_format = "OPEN_EXR_MULTILAYER"
    settings.color_depth = "32"
    settings.exr_codec = "ZIP"
    paths["exr"] = out_base.with_suffix(".exr")
    result.save_render(str(paths["exr"]), scene=scene)
    if hasattr(settings, "media_type"):
        settings.media_type = "IMAGE"
    settings.file_format = "PNG"
    timings = {k: float(v) for k, v in LAST_STATS.items() if k.endswith("seconds")}
    return {"render_seconds": t_render, **{"engine_" + k: v for k, v in timings.items()},
            **{k: str(v) for k, v in paths.items()}}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--output", type=pathlib.Path, default=ROOT / "out" / "demo",
                    help="output path without extension (default out/demo)")
    ap.add_argument("--resolution", type=int, nargs=2, default=(960, 540), metavar=("W", "H"))
    ap.add_argument("--no-fox", action="store_true", help="leave the Fox out")
    ap.add_argument("--fox", type=pathlib.Path, default=FOX, help=f"path of Fox.glb (default {FOX})")
    ap.add_argument("--no-render", action="store_true", help="build and save the .blend only")
    args = ap.parse_args(argv)

    import bpy
    out_base = args.output.resolve()
    out_base.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    build_scene(out_base, tuple(args.resolution), None if args.no_fox else args.fox)
    # Saved before rendering, with texture paths relative to the .blend ('//'), so the saved file can
    # be moved together with its textures and the render resolves them the same way.
    blend = out_base.with_suffix(".blend")
    for img in bpy.data.images:
        if img.source == "FILE" and img.filepath_raw and not img.filepath_raw.startswith("//"):
            img.filepath_raw = "//" + pathlib.Path(os.path.relpath(img.filepath_raw, blend.parent)).as_posix()
    bpy.context.preferences.filepaths.save_version = 0     # no demo.blend1 backups
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    t_build = time.perf_counter() - t0
    info = {"blend": str(blend), "build_seconds": t_build}
    if not args.no_render:
        info.update(render(bpy.context.scene, out_base))
    for k, v in info.items():
        print(f"demo: {k}: {v:.2f}" if isinstance(v, float) else f"demo: {k}: {v}")


def _exit_past_bpy42_teardown():
    """bpy 4.2's Python module crashes (SIGSEGV) while Python shuts down once an add-on has
    registered its properties (bpy 4.2.23; bpy 5.0.1 exits cleanly): there, when the
    work is done and written, leave without the interpreter's teardown."""
    bpy = sys.modules.get("bpy")
    if bpy is not None and tuple(bpy.app.version[:2]) < (4, 3):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else None)
    _exit_past_bpy42_teardown()
