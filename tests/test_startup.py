"""Blender imports and registers the add-on at every launch: registering must not load the compiled
kernel's toolchain (numba/llvmlite), Embree or OpenImageIO; they load at the first render."""
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_register_loads_no_heavy_modules():
    code = f"""
import sys, importlib.util
import bpy
root = {str(ROOT)!r}
spec = importlib.util.spec_from_file_location('motion_effects', root + '/__init__.py',
                                              submodule_search_locations=[root])
m = importlib.util.module_from_spec(spec); sys.modules['motion_effects'] = m; spec.loader.exec_module(m)
m.register()
heavy = [k for k in ('numba', 'llvmlite', 'embreex', 'OpenImageIO') if k in sys.modules]
m.unregister()
print('heavy:', heavy)
if bpy.app.version < (4, 3, 0):   # bpy 4.2's module crashes in the interpreter's teardown (conftest.py)
    import os; sys.stdout.flush(); os._exit(0)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "heavy: []" in out.stdout, out.stdout
