"""Make the repository root importable as the package `motion_effects` (its extension id), whatever
the checkout directory is called, without importing bpy."""
import importlib.util
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
PKG = "motion_effects"

if PKG not in sys.modules:
    spec = importlib.util.spec_from_file_location(PKG, ROOT / "__init__.py", submodule_search_locations=[str(ROOT)])
    module = importlib.util.module_from_spec(spec)
    sys.modules[PKG] = module
    spec.loader.exec_module(module)


def pytest_sessionfinish(session, exitstatus):
    """bpy 4.2's Python module crashes (SIGSEGV) while Python shuts down once the add-on has
    registered its properties (seen with bpy 4.2.23; bpy 5.0.1 exits cleanly): leave
    without the interpreter's teardown there, with pytest's own exit status, after the report."""
    bpy = sys.modules.get("bpy")
    if bpy is not None and tuple(bpy.app.version[:2]) < (4, 3):
        import os
        session.config.add_cleanup(lambda: (sys.stdout.flush(), sys.stderr.flush(),
                                            os._exit(int(exitstatus))))


def _uses_bpy(path) -> bool:
    try:
        text = pathlib.Path(path).read_text()
    except OSError:
        return False
    return "import bpy" in text or "blender_util" in text


def pytest_collection_modifyitems(config, items):
    """Mark every test of a module that imports bpy (or the Blender helpers of blender_util) `bpy`:
    `pytest -m bpy` runs the tests that exercise Blender, `-m "not bpy"` the pure ones."""
    import pytest
    seen = {}
    for item in items:
        path = str(item.fspath)
        if path not in seen:
            seen[path] = _uses_bpy(path)
        if seen[path]:
            item.add_marker(pytest.mark.bpy)
