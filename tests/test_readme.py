"""The README's scripting example runs as written (the zip install line aside: the add-on is
registered from this checkout by the fixture, and the zip install itself is tested in
test_extension_package.py)."""
import math
import pathlib
import re

import numpy as np

import bpy
from blender_util import add_camera, addon, empty_scene  # noqa: F401  (fixtures)

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _readme_script():
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Scripting"):]
    block = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    install = re.search(r"bpy\.ops\.extensions\.package_install_files\(.*?\)\n", block, re.S)
    assert install, "the README's example no longer shows how to install the extension headless"
    return block.replace(install.group(0), "")


def test_readme_scripting_example_renders(empty_scene, tmp_path):
    add_camera(empty_scene, location=(0.0, -12.0, 0.0), rotation=(math.radians(90), 0.0, 0.0))
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.rotation_euler = (math.radians(60), 0.0, 0.0)
    empty_scene.collection.objects.link(sun)
    bpy.ops.mesh.primitive_uv_sphere_add(segments=16, ring_count=8, radius=1.0)
    ball = bpy.context.object
    ball.name = "Ball"
    for frame, x in ((1, -4.0), (10, 1.0)):
        ball.location = (x, 0.0, 0.0)
        ball.rotation_euler = (0.0, 0.0, frame * 0.3)
        ball.keyframe_insert("location", frame=frame)
        ball.keyframe_insert("rotation_euler", frame=frame)
    script = _readme_script().replace('"/tmp/ball_f10"', repr(str(tmp_path / "ball_f10")))
    exec(compile(script, "README.md (Scripting)", "exec"), {"__name__": "readme_example"})

    out = tmp_path / "ball_f10.png"
    assert out.exists()
    img = bpy.data.images.load(str(out))
    px = np.array(img.pixels[:]).reshape(img.size[1], img.size[0], img.channels)
    background = px[0, 0, :3]
    differs = np.abs(px[:, :, :3] - background).max(axis=2) > 0.02
    assert differs.mean() > 0.01          # the ball and its trail are in the picture
    entries = [e.type for e in bpy.data.objects["Ball"].motion_effects.effects]
    assert entries == ["SPEED_LINES", "MOTION_BLUR"]
    assert bpy.context.scene.frame_current == 10
