"""Properties, panels, operators and the node tree (Blender UI)."""
