"""The layer rule: tao/ and effects/ import and run with bpy and mathutils unavailable."""
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_pure_packages_import_without_bpy():
    code = f"""
import sys, importlib, importlib.util, pkgutil
sys.modules['bpy'] = None
sys.modules['mathutils'] = None
root = {str(ROOT)!r}
spec = importlib.util.spec_from_file_location('motion_effects', root + '/__init__.py',
                                              submodule_search_locations=[root])
m = importlib.util.module_from_spec(spec); sys.modules['motion_effects'] = m; spec.loader.exec_module(m)
count = 0
for pkg in ('tao', 'effects'):
    p = importlib.import_module('motion_effects.' + pkg)
    for info in pkgutil.walk_packages(p.__path__, p.__name__ + '.'):
        importlib.import_module(info.name)
        count += 1
print('imported', count)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "imported" in out.stdout


def test_no_bpy_import_statements_in_pure_packages():
    offenders = []
    for pkg in ("tao", "effects"):
        for path in (ROOT / pkg).rglob("*.py"):
            for line in path.read_text().splitlines():
                s = line.strip()
                if s.startswith(("import bpy", "from bpy", "import mathutils", "from mathutils")):
                    offenders.append(f"{path.relative_to(ROOT)}: {s}")
    assert not offenders, offenders
