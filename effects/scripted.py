"""Scripted effect programs: a Python source (a Blender Text datablock's body) turned into an EffectDecl
with the same API as the built-ins (DESIGN.md §5).  Pure: no bpy.

A program text defines

    def program(frags, ctx):          # frags: tao.soa.Fragments, ctx: effects.api.EffectContext
        ...
        return Emitted(index, color, coverage, depth)

and optionally PARAMS (a sequence of effects.api.Param; their defaults fill ctx.params), LABEL, DOC,
LAYER (the render layer it draws into; '' = Combined only) and MODIFIES_TIME (True: program returns
new Fragments for the effects after it, like Time Shift).  The module namespace starts with np, Emitted,
Param, Fragments, EffectContext and curves/noise helpers, so a program needs no imports.

Running stored Python is the user's decision, not ours: engine/nodes.py calls this only where Blender
would run the file's Python drivers (engine/trust.py asks Blender; see scripts_allowed below).  Every
failure raises ScriptError naming the text block and the line.
"""
from __future__ import annotations

import inspect
from typing import Optional
import traceback

import numpy as np

from . import builtin  # noqa: F401  (built-ins register first, so they keep their order)
from . import curves, noise
from ..tao.soa import Fragments
from .api import EffectContext, EffectDecl, Emitted, Param, register_effect


class ScriptError(ValueError):
    """A scripted effect that does not compile, lacks program(), or fails/returns bad data; the message
    names the Text datablock and the line."""

    def __init__(self, message: str, text: str, line: int = 0):
        super().__init__(message)
        self.text = text
        self.line = line


def _filename(text: str) -> str:
    # The pseudo file name lets tracebacks be matched to this text (and is what Blender shows for Texts).
    return f"<Text '{text}'>"


def _script_line(exc: BaseException, text: str) -> int:
    line = 0
    for fs in traceback.extract_tb(exc.__traceback__):
        if fs.filename == _filename(text):
            line = fs.lineno or 0
    return line


def script_type_id(text: str) -> str:
    return "SCRIPT:" + text


def compile_effect_program(source: str, text: str) -> EffectDecl:
    """The EffectDecl of a program source held by Text `text` (type_id 'SCRIPT:<text>')."""
    try:
        code = compile(source, _filename(text), "exec")
    except SyntaxError as e:
        raise ScriptError(f"Text '{text}', line {e.lineno}: syntax error: {e.msg}", text, e.lineno or 0) from None
    ns = {"__name__": "motion_effects_script", "np": np, "numpy": np, "Emitted": Emitted, "Param": Param,
          "Fragments": Fragments, "EffectContext": EffectContext, "curves": curves, "noise": noise}
    try:
        exec(code, ns)   # the user's own effect program, run only in trusted files (module doc)
    except Exception as e:  # noqa: BLE001 - any error in user code is reported with its line
        line = _script_line(e, text)
        raise ScriptError(f"Text '{text}', line {line}: {type(e).__name__}: {e}", text, line) from e
    prog = ns.get("program")
    if not callable(prog):
        raise ScriptError(f"Text '{text}': define a function 'def program(frags, ctx):' returning Emitted", text)
    try:
        nargs = len(inspect.signature(prog).parameters)
    except (TypeError, ValueError):
        nargs = 2
    if nargs != 2:
        line = getattr(getattr(prog, "__code__", None), "co_firstlineno", 0)
        raise ScriptError(f"Text '{text}', line {line}: program must take two arguments (frags, ctx), "
                          f"it takes {nargs}", text, line)
    params = ns.get("PARAMS", ())
    try:
        params = tuple(params)
    except TypeError:
        raise ScriptError(f"Text '{text}': PARAMS must be a list of Param", text) from None
    for p in params:
        if not isinstance(p, Param):
            raise ScriptError(f"Text '{text}': PARAMS must hold Param(...) entries, got {p!r}", text)
        try:
            p.validate(script_type_id(text), p.default)
        except ValueError as e:
            raise ScriptError(f"Text '{text}': PARAMS: {e}", text) from None
    modifies = bool(ns.get("MODIFIES_TIME", False))

    def program(frags, ctx):
        try:
            out = prog(frags, ctx)
        except Exception as e:  # noqa: BLE001 - user code: report text and line, keep the cause
            line = _script_line(e, text)
            raise ScriptError(f"Text '{text}', line {line}: {type(e).__name__}: {e}", text, line) from e
        return _check_output(out, frags, text, modifies)

    return EffectDecl(script_type_id(text), str(ns.get("LABEL", text)), str(ns.get("DOC", f"Scripted effect '{text}'")),
                      params, program, str(ns.get("LAYER", "")), modifies_time=modifies)


def _check_output(out, frags, text: str, modifies: bool):
    line = 0
    if modifies:
        if not isinstance(out, Fragments):
            raise ScriptError(f"Text '{text}': MODIFIES_TIME programs must return Fragments, got "
                              f"{type(out).__name__}", text, line)
        return out
    if not isinstance(out, Emitted):
        raise ScriptError(f"Text '{text}': program must return Emitted(index, color, coverage, depth), got "
                          f"{type(out).__name__}", text, line)
    idx = np.asarray(out.index)
    m = idx.shape[0] if idx.ndim == 1 else -1
    if m < 0 or not (np.issubdtype(idx.dtype, np.integer) or m == 0):
        raise ScriptError(f"Text '{text}': Emitted.index must be a 1-D integer array", text)
    if m and (idx.min() < 0 or idx.max() >= len(frags)):
        raise ScriptError(f"Text '{text}': Emitted.index out of range 0..{len(frags) - 1}", text)
    color = np.asarray(out.color, dtype=np.float64)
    cov = np.asarray(out.coverage, dtype=np.float64)
    depth = np.asarray(out.depth, dtype=np.float64)
    # Broadcasting a single colour or coverage is allowed; anything else must match index.
    try:
        color = np.broadcast_to(color, (m, 3)).copy()
        cov = np.broadcast_to(cov, (m,)).copy()
        depth = np.broadcast_to(depth, (m,)).copy()
    except ValueError:
        raise ScriptError(f"Text '{text}': Emitted color must be (m, 3) and coverage, depth (m,) for {m} "
                          f"indices; got {np.shape(out.color)}, {np.shape(out.coverage)}, {np.shape(out.depth)}",
                          text) from None
    if not (np.all(np.isfinite(color)) and np.all(np.isfinite(cov)) and np.all(np.isfinite(depth))):
        raise ScriptError(f"Text '{text}': Emitted color, coverage and depth must be finite", text)
    return Emitted(idx.astype(np.int64), color, np.clip(cov, 0.0, 1.0), depth)


# ---------------------------------------------------------------------------------------------
# The 'SCRIPTED' effect type: an effect entry (or a Scripted Effect node) naming a Text.
#
# Its declared program runs the program loaded for that Text.  load_script() fills the table after
# the host's trust check (engine/nodes.py); unload_script() empties it when the file may not run
# scripts, so a blocked script can never run from an earlier load.

_LOADED: dict = {}      # text name -> (source sha256, EffectDecl)


def load_script(text: str, source: str) -> EffectDecl:
    """Compile (cached by source) and load the program of Text `text`; returns its EffectDecl."""
    import hashlib
    sha = hashlib.sha256(source.encode("utf-8")).hexdigest()
    hit = _LOADED.get(text)
    if hit is not None and hit[0] == sha:
        return hit[1]
    decl = compile_effect_program(source, text)
    if decl.modifies_time:
        raise ScriptError(f"Text '{text}': MODIFIES_TIME programs cannot run as a Scripted effect; register "
                          "them with effects.api.register_effect instead", text)
    _LOADED[text] = (sha, decl)
    return decl


def unload_script(text: str) -> None:
    _LOADED.pop(text, None)


def loaded_script(text: str):
    hit = _LOADED.get(text)
    return None if hit is None else hit[1]


def _scripted_program(frags, ctx):
    from dataclasses import replace
    text = ctx.params.get("text", "")
    decl = loaded_script(text)
    if decl is None:
        raise ScriptError(f"Text '{text}' is not loaded: scripted effects run only after the file's trust check "
                          "(engine.nodes.effects_from_object)", text)
    extra = {k: v for k, v in ctx.params.items() if k != "text" and k in {p.name for p in decl.params}}
    return decl.program(frags, replace(ctx, params=decl.resolve(extra)))


SCRIPTED = register_effect(EffectDecl(
    "SCRIPTED", "Scripted", "An effect program stored in a Text datablock (runs only in trusted files)",
    (Param("text", "STRING", "", "Name of the Text datablock holding def program(frags, ctx)", label="Program"),),
    # No layer of its own (Combined only), like Time Shift: a pass per Text name cannot be declared up
    # front, and one shared "Scripted" pass would be a new pass in every file.
    _scripted_program, ""))


# ---------------------------------------------------------------------------------------------
# When stored scripts may run: exactly when Blender would run a Python driver of the open file.
#
# Blender decides that from one global flag (G_FLAG_SCRIPT_AUTOEXEC): set from Auto Run Python Scripts
# at start-up, overridden by -y / -Y on *its* command line, set by 'Trusted Source' (open_mainfile's
# use_scripts) when a file is opened and cleared for a file under an Excluded Path, and set to the
# preference whenever the preference is changed.  bpy has no reader for that flag, so engine.trust asks
# Blender itself: it evaluates a probe driver and sees whether Blender ran it.  This module keeps the
# last answer, for callers that cannot ask (the render thread of an interactive render, panel drawing),
# and words the reason.

class TrustCheck:
    """Blender's answer for one opened file: `allowed` (the probe driver ran) with Auto Run Python
    Scripts at `pref`; `file` counts file loads (file_loaded), so an answer for another file is stale."""
    __slots__ = ("file", "pref", "allowed")

    def __init__(self, file: int, pref: bool, allowed: bool):
        self.file, self.pref, self.allowed = file, bool(pref), bool(allowed)


_TRUST = {"file": 0, "check": None}


def file_loaded() -> None:
    """A file was opened (or a new one started): the last answer no longer holds."""
    _TRUST["file"] += 1
    _TRUST["check"] = None


def file_count() -> int:
    return _TRUST["file"]


def record_check(allowed: bool, pref: bool) -> None:
    _TRUST["check"] = TrustCheck(_TRUST["file"], pref, allowed)


def forget_check() -> None:
    _TRUST["check"] = None


def known_trust(pref: bool) -> Optional[bool]:
    """Does Blender run this file's Python drivers, from the last answer without asking again: None when
    there is no answer for the open file.  A preference changed since the answer decides alone (Blender
    sets its flag to the preference whenever it changes; engine.trust forgets the answer on every change
    it hears of, so a change and its undo do not revive an answer that no longer holds)."""
    c = _TRUST["check"]
    if c is None or c.file != _TRUST["file"]:
        return None
    if c.pref != bool(pref):
        return bool(pref)
    return c.allowed


def _excluded(blend_path: str, excluded, windows: bool) -> str:
    """The excluded path (Preferences > Save & Load > Auto Run Python Scripts > Excluded Paths) that
    matches blend_path, or ''.  Blender's BKE_autoexec_match: glob entries use fnmatch, others compare
    as a path prefix; both case-insensitive on Windows.  Only words the reason: Blender applies the
    excluded paths when it opens a file, and the probe sees the result."""
    import fnmatch
    import os
    norm = (lambda s: s.lower()) if windows else (lambda s: s)
    path = norm(blend_path)
    dirpath = norm(os.path.dirname(blend_path) + os.sep) if blend_path else ""
    for pattern, use_glob in excluded or ():
        if not pattern:
            continue
        pat = norm(pattern)
        if use_glob:
            if fnmatch.fnmatchcase(path, pat) or (dirpath and fnmatch.fnmatchcase(dirpath, pat)):
                return pattern
        elif path.startswith(pat):
            return pattern
    return ""


def scripts_allowed(*, runs_drivers: Optional[bool], use_auto_execute: bool, excluded=(),
                    blend_path: str = "", windows: bool = False) -> tuple:
    """(allowed, reason): may this file run its stored scripts?  Exactly when Blender runs its Python
    drivers (runs_drivers, Blender's answer; None: not known yet, so no).  reason says what to change."""
    if runs_drivers is None:
        return False, ("Blender has not been asked yet whether this file may run Python (it is asked when the "
                       "file is opened or the scene changes); render again")
    if runs_drivers:
        if use_auto_execute:
            return True, "Blender runs this file's Python drivers (Auto Run Python Scripts is on)"
        return True, ("Blender runs this file's Python drivers (opened with 'Trusted Source', or Blender was "
                      "started with -y)")
    if not use_auto_execute:
        return False, ("Auto Run Python Scripts is off (Preferences > Save & Load) and Blender does not run this "
                       "file's Python drivers; enable it, reopen the file with 'Trusted Source' ticked (or Reload "
                       "Trusted), or render with blender -y, to run scripted effects")
    hit = _excluded(blend_path, excluded, windows)
    if hit:
        return False, (f"this file is under the excluded path '{hit}' (Preferences > Save & Load > Auto Run "
                       "Python Scripts), so Blender does not run its Python drivers; reopen it with 'Trusted "
                       "Source' ticked to run scripted effects")
    return False, ("Blender does not run this file's Python drivers: it was opened without 'Trusted Source' "
                   "(or Blender was started with -Y); reopen it with 'Trusted Source' ticked (File > Revert, "
                   "or Reload Trusted) to run scripted effects")
