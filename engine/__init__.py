"""The Blender side: the RenderEngine and the depsgraph reader.  The only package that reads Blender data."""
