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
