"""The demo (tools/demo_scene.py) end to end at a tiny resolution: the same scene, effects and outputs
as `bash tools/render_demo.sh`, rendered at 64x36 in a subprocess through the bpy module.

Checks: PNG, multi-layer EXR and .blend are written; the image is not just background; the EXR has
Combined and every effect layer the scene uses (Depth is off by default), and each of those layers
has emitted something; the saved .blend reopens with the engine selected, the effects on their
objects and every texture found relative to it, and renders again.
"""
from __future__ import annotations

import json
import os
import pathlib
import re
import subprocess
import sys

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
W, H = 64, 36
FOX = ROOT / "assets" / "Fox.glb"
# Effects per object in the demo, in order; the EXR must carry one non-empty layer per emitting type.
EXPECTED_EFFECTS = {
    "Ball": ["SPEED_LINES", "STROBOSCOPIC", "MOTION_BLUR"],
    "Rod": ["TIME_SHIFT", "INSTANT"],
    "Fox": ["INSTANT", "SPEED_LINES"],
}


def _env():
    env = dict(os.environ)
    env.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".venv" / "numba-cache"))
    return env


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    assert FOX.exists(), f"the demo needs {FOX}"
    out = tmp_path_factory.mktemp("demo") / "demo"
    proc = subprocess.run([sys.executable, str(ROOT / "tools" / "demo_scene.py"), "--output", str(out),
                           "--resolution", str(W), str(H)], capture_output=True, text=True, env=_env(),
                          timeout=900)
    assert proc.returncode == 0, f"demo failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"
    # The engine reports through report({'ERROR'}), which Blender prints as "Error: ...".
    assert not re.search(r"^Error", proc.stdout + proc.stderr, re.M), proc.stdout[-3000:] + proc.stderr[-5000:]
    return out, proc.stdout


def _read(path):
    """All channels of all parts (Blender 5.0 writes one EXR part per pass) as (H, W, C), names."""
    import OpenImageIO as oiio
    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    arrays, names, sub = [], [], 0
    while inp.seek_subimage(sub, 0):
        spec = inp.spec()
        px = inp.read_image(sub, 0, 0, spec.nchannels, oiio.FLOAT)
        arrays.append(np.asarray(px, dtype=np.float64).reshape(spec.height, spec.width, spec.nchannels))
        names += list(spec.channelnames)
        sub += 1
    inp.close()
    return np.concatenate(arrays, axis=2), names


def test_demo_writes_png_exr_blend(demo):
    out, stdout = demo
    for ext in (".png", ".exr", ".blend"):
        assert out.with_suffix(ext).is_file(), ext
    assert (out.parent / (out.name + "_checker.png")).is_file()
    assert list(out.parent.glob(out.name + "_fox_*.png")), "the Fox texture is written beside the .blend"
    assert re.search(r"^demo: render_seconds: [0-9.]+$", stdout, re.M), stdout


def test_demo_png_is_not_just_background(demo):
    out, _ = demo
    px, _ = _read(out.with_suffix(".png"))
    assert px.shape == (H, W, 4)
    rgb = px[..., :3]
    # The backdrop is the most frequent colour; the objects and their effects must cover >= 5 %.
    flat = np.round(rgb.reshape(-1, 3), 3)
    values, counts = np.unique(flat, axis=0, return_counts=True)
    background = values[np.argmax(counts)]
    differs = np.abs(rgb - background).max(axis=2) > 0.05
    assert differs.mean() >= 0.05, differs.mean()


def test_demo_exr_has_a_nonempty_layer_per_effect(demo):
    from motion_effects.effects import builtin  # noqa: F401  (registers the built-in effect types)
    from motion_effects.effects.api import get_effect
    out, _ = demo
    px, names = _read(out.with_suffix(".exr"))
    assert px.shape[:2] == (H, W)
    layers = {}
    for i, n in enumerate(names):
        parts = n.split(".")
        layers.setdefault(".".join(parts[:-1]), {})[parts[-1]] = i
    view_layer = next(k.split(".")[0] for k in layers if k.endswith(".Combined"))
    expected = {"Combined"} | {get_effect(t).layer for ts in EXPECTED_EFFECTS.values() for t in ts
                                        if get_effect(t).layer}
    for layer in sorted(expected):
        key = f"{view_layer}.{layer}"
        assert key in layers, f"{key} missing from {sorted(layers)}"
        alpha = px[..., layers[key]["A"]]
        assert (alpha > 1e-3).sum() > 0, f"layer {layer} is empty"
    combined = px[..., [layers[f"{view_layer}.Combined"][c] for c in "RGB"]]
    assert np.isfinite(combined).all()


_REOPEN = r'''
import json, os, sys
sys.path.insert(0, sys.argv[-2])
import demo_scene
demo_scene.load_addon()
import bpy
bpy.ops.wm.open_mainfile(filepath=sys.argv[-1])
scene = bpy.context.scene
# What `blender -b demo.blend -E MOTION_EFFECTS -f 10` does, minus the file write.
bpy.ops.render.render()
from motion_effects.engine.final import LAST_STATS
print("REPORT " + json.dumps({
    "render_error": LAST_STATS.get("error"),
    "rendered": "seconds" in LAST_STATS,
    "engine": scene.render.engine,
    "frame": scene.frame_current,
    "effects": {o.name: [e.type for e in o.motion_effects.effects] for o in scene.objects
                if len(o.motion_effects.effects)},
    "images": {i.name: [i.filepath, os.path.isfile(bpy.path.abspath(i.filepath)), i.packed_file is not None]
               for i in bpy.data.images if i.source == "FILE"},
}))
demo_scene._exit_past_bpy42_teardown()
'''


def test_demo_blend_reopens_with_engine_and_effects(demo, tmp_path):
    out, _ = demo
    script = tmp_path / "reopen.py"
    script.write_text(_REOPEN)
    proc = subprocess.run([sys.executable, str(script), str(ROOT / "tools"), str(out.with_suffix(".blend"))],
                          capture_output=True, text=True, env=_env(), timeout=300)
    m = re.search(r"^REPORT (.*)$", proc.stdout, re.M)
    assert proc.returncode == 0 and m, proc.stdout[-3000:] + proc.stderr[-3000:]
    report = json.loads(m.group(1))
    assert report["engine"] == "MOTION_EFFECTS"
    assert report["render_error"] is None and report["rendered"], report
    assert report["frame"] == 10
    assert report["effects"] == EXPECTED_EFFECTS
    assert "Checker" in report["images"] and len(report["images"]) == 2, report["images"]
    for name, (path, exists, packed) in report["images"].items():
        assert path.startswith("//"), f"{name}: {path} must be relative to the .blend"
        assert exists and not packed, (name, path, exists, packed)
