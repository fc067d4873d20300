"""Motion Effects: a Blender render engine for Programmable Motion Effects (Schmid et al. 2010).

bpy is imported only inside register()/unregister(), so the pure packages tao/ and effects/ import
and run without Blender.
"""


def register():
    from . import engine, ui  # noqa: F401  (imported here: they need bpy)
    ui.register()
    engine.register()


def unregister():
    from . import engine, ui
    engine.unregister()
    ui.unregister()
