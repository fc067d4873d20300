"""Effect programs, shading and compositing (DESIGN.md §5-6).  Pure: imports tao, never bpy."""
