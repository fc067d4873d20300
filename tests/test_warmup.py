"""The warm-up (engine/warmup.py) makes ready every kernel a render uses: after it, rendering the demo
scene (tools/demo_scene.py: textures, a deforming armature mesh, every built-in effect) with F12's
preview compiles or loads no further numba specialisation.  Counted, not timed: the signatures of every numba dispatcher
in the package, in a fresh process."""
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]

CODE = f"""
import sys, pathlib, tempfile
sys.path.insert(0, {str(ROOT / 'tools')!r})
import demo_scene
mod = demo_scene.load_addon()
import bpy
from motion_effects.engine import warmup

def signatures():
    import numba
    from numba.core.registry import CPUDispatcher
    out = {{}}
    for name, m in list(sys.modules.items()):
        if not name.startswith('motion_effects.'):
            continue
        for attr, f in list(vars(m).items()):
            if isinstance(f, CPUDispatcher):
                out[name + '.' + attr] = len(f.signatures)
    return out

tmp = pathlib.Path(tempfile.mkdtemp())
scene = demo_scene.build_scene(tmp / 'demo', (96, 54))
scene.frame_set(demo_scene.FRAME)
from motion_effects.engine import final
final.PREVIEW_MIN_PIXEL_SAMPLES = 0     # F12's preview too (one shadow ray per light), as at 960x540
seconds = warmup.run()
before = signatures()
bpy.ops.render.render()
from motion_effects.engine.final import LAST_STATS
assert not LAST_STATS.get('error'), LAST_STATS.get('error')
after = signatures()
new = {{k: (before.get(k, 0), v) for k, v in after.items() if v != before.get(k, 0)}}
print('kernels', sum(1 for v in before.values() if v), 'new', new, 'warm-up seconds', round(seconds, 2))
import bpy
if bpy.app.version < (4, 3, 0):   # bpy 4.2's module crashes in the interpreter's teardown (conftest.py)
    import os; sys.stdout.flush(); os._exit(0)
"""


def test_after_the_warm_up_a_render_compiles_nothing_new():
    out = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True, timeout=1800)
    assert out.returncode == 0, out.stderr[-3000:]
    line = next(ln for ln in out.stdout.splitlines() if ln.startswith("kernels "))
    assert " new {} " in line, line
    assert int(line.split()[1]) >= 10, line        # the warm-up did reach the kernels
