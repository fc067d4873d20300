"""Errors of reading a scene (engine/): shared by the depsgraph reader and the node-tree reader."""


class SceneReadError(ValueError):
    """The scene cannot be rendered (no camera, unsupported camera type, a bad effect parameter);
    the message says what to change."""
