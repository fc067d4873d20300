"""Effect programs, shading and compositing (DESIGN.md §5-6).  Pure: imports tao, never bpy.

Importing the package registers the built-in effect types (effects/builtin/) in effects.api's
registry, so every module here (effects/windows.py, the node graph, scripted effects) finds them
without importing builtin itself."""
from . import builtin  # noqa: F401  (registers the built-in effect types)
