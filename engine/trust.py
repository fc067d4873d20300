"""May the open file run stored Python (scripted effects)?  Exactly when Blender would run one of its
Python drivers: this module asks Blender, and remembers the answer for the callers that cannot ask.

Blender runs a file's Python drivers while its global G_FLAG_SCRIPT_AUTOEXEC flag is set (Auto Run
Python Scripts at start-up, -y / -Y on Blender's own command line, 'Trusted Source' when the file was
opened, Excluded Paths, later changes of the preference).  bpy has no reader for that flag, and
re-implementing how Blender sets it goes wrong (Blender as a Python module never reads sys.argv;
open_mainfile(use_scripts=False) clears it whatever the preference says).  So probe() asks Blender's own
driver machinery: a Python-expression driver that Blender's restricted evaluator refuses (it reads an
attribute) is evaluated on a scene of a throw-away BlendData (bpy.data.temp_data: the open file is not
touched), and its value says whether Blender ran it.  A refused probe is reported by Blender like any
blocked driver (bpy.app.autoexec_fail, the console, the 'Auto-run disabled' warning naming
PROBE_EXPRESSION), so it is only asked for files that have scripted effects.

Asking needs the main thread outside drawing.  script_trust() asks there (once per render job) and
otherwise uses the last answer (effects.scripted.known_trust), which is refreshed when a file is opened
(load_post), when an object or effect tree changes while there is no answer (depsgraph_update_post),
and when Auto Run Python Scripts changes (a message-bus subscription; the interactive Blender delivers
it, so the render thread of an F12 render finds a current answer).
"""
from __future__ import annotations

import threading
from typing import Optional

import bpy
from bpy.app.handlers import persistent

from ..effects import scripted
from ..ui import nodes as ui_nodes

PROBE_EXPRESSION = "bpy.app is not None  # Motion Effects: may this file's scripted effects run?"
_PROP = "motion_effects_trust_probe"


def probe() -> bool:
    """Does Blender run a Python driver now?  Evaluates one in a temporary BlendData."""
    with bpy.data.temp_data() as data:
        scene = data.scenes.new("Motion Effects trust probe")
        scene[_PROP] = 0.0
        fcurve = scene.driver_add(f'["{_PROP}"]')
        fcurve.driver.type = "SCRIPTED"
        fcurve.driver.expression = PROBE_EXPRESSION
        layer = scene.view_layers[0]
        layer.update()
        return float(scene.evaluated_get(layer.depsgraph)[_PROP]) == 1.0


def _pref() -> bool:
    return bool(bpy.context.preferences.filepaths.use_scripts_auto_execute)


def refresh() -> Optional[bool]:
    """Ask Blender and record the answer; None where it cannot be asked (another thread than the main
    one, or a context that forbids creating data, such as drawing)."""
    if threading.current_thread() is not threading.main_thread():
        return None
    try:
        ran = probe()
    except (AttributeError, RuntimeError, TypeError):
        # bpy refuses to create data while drawing (and while add-ons register): keep the last answer.
        return None
    scripted.record_check(ran, _pref())
    return ran


# One question per render job (a still or an animation), for the same file and preference.
_JOB = {"active": False, "answer": None, "key": None}


def script_trust() -> tuple:
    """(allowed, reason) for the open file: Blender's answer now where it can be asked, else the last one."""
    key = (scripted.file_count(), _pref())
    ran = _JOB["answer"] if _JOB["active"] and _JOB["key"] == key else None
    if ran is None:
        ran = refresh()
        if _JOB["active"]:
            _JOB["answer"], _JOB["key"] = ran, key
    return ui_nodes.script_trust(ran)


# -- which files need an answer ---------------------------------------------------------------------

def _object_has_scripted(ob) -> bool:
    """The test effects_from_object applies: the object's node tree, else its effect list."""
    s = getattr(ob, "motion_effects", None)
    if s is None:
        return False
    tree = getattr(s, "node_tree", None)
    if tree is not None:
        return tree.bl_idname == ui_nodes.TREE_ID and bool(ui_nodes.scripted_nodes(tree))
    return any(e.type == "SCRIPTED" and e.enabled for e in s.effects)


def has_scripted_effects() -> bool:
    return any(_object_has_scripted(ob) for ob in bpy.data.objects)


def _refresh_if_needed():
    try:
        if has_scripted_effects():
            refresh()
    except AttributeError:
        pass    # bpy.data is not readable yet (add-ons registering at start-up); load_post follows


# -- keeping the answer current ---------------------------------------------------------------------

_OWNER = object()     # message-bus owner


def _pref_changed(*_):
    scripted.forget_check()
    _refresh_if_needed()


def _subscribe():
    bpy.msgbus.clear_by_owner(_OWNER)
    try:
        bpy.msgbus.subscribe_rna(key=(bpy.types.PreferencesFilePaths, "use_scripts_auto_execute"),
                                 owner=_OWNER, args=(), notify=_pref_changed)
    except (RuntimeError, ValueError, TypeError):
        pass    # no message bus yet (Blender starting): load_post subscribes when the first file is read


@persistent
def _file_loaded(*_):
    scripted.file_loaded()
    _subscribe()              # Blender clears the message bus when it opens a file
    _refresh_if_needed()


@persistent
def _scene_changed(_scene, depsgraph=None):
    if depsgraph is None or threading.current_thread() is not threading.main_thread():
        return
    if scripted.known_trust(_pref()) is not None:
        return
    for update in depsgraph.updates:
        id_ = getattr(update.id, "original", update.id)
        if isinstance(id_, bpy.types.Object) and _object_has_scripted(id_):
            refresh()
            return
        if isinstance(id_, bpy.types.NodeTree) and id_.bl_idname == ui_nodes.TREE_ID \
                and ui_nodes.scripted_nodes(id_):
            refresh()
            return


@persistent
def _job_start(*_):
    _JOB.update(active=True, answer=None, key=None)


@persistent
def _job_end(*_):
    _JOB.update(active=False, answer=None, key=None)


_HANDLERS = (("load_post", _file_loaded), ("depsgraph_update_post", _scene_changed),
             ("render_init", _job_start), ("render_complete", _job_end), ("render_cancel", _job_end))


def register_handlers():
    for name, fn in _HANDLERS:
        lst = getattr(bpy.app.handlers, name)
        if fn not in lst:
            lst.append(fn)
    _subscribe()
    _refresh_if_needed()


def unregister_handlers():
    for name, fn in _HANDLERS:
        lst = getattr(bpy.app.handlers, name)
        while fn in lst:
            lst.remove(fn)
    bpy.msgbus.clear_by_owner(_OWNER)
    _job_end()
    scripted.forget_check()
