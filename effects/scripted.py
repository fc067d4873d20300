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
lets the file run scripts (auto-run / trusted paths, as for drivers).  Every failure raises ScriptError
naming the text block and the line.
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
# When stored scripts may run: Blender's rule for drivers and registered Texts, as plain logic.

def _cmdline_autoexec(argv) -> Optional[bool]:
    """True for -y / --enable-autoexec, False for -Y / --disable-autoexec (the last one wins, as Blender
    processes its arguments in order); None when neither is given.  Arguments after '--' are the
    script's, not Blender's."""
    state = None
    for a in argv or ():
        if a == "--":
            break
        if a in ("-y", "--enable-autoexec"):
            state = True
        elif a in ("-Y", "--disable-autoexec"):
            state = False
    return state


def _excluded(blend_path: str, excluded, windows: bool) -> str:
    """The excluded path (Preferences > Save & Load > Auto Run Python Scripts > Excluded Paths) that
    matches blend_path, or ''.  Blender's BKE_autoexec_match: glob entries use fnmatch, others compare
    as a path prefix; both case-insensitive on Windows."""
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


def scripts_allowed(*, use_auto_execute: bool, excluded=(), blend_path: str = "", argv=(),
                    autoexec_fail: bool = False, autoexec_fail_message: str = "",
                    windows: bool = False) -> tuple:
    """(allowed, reason): may this file run its stored scripts, by the rule Blender applies to Python
    drivers?  Blender runs them when --enable-autoexec was given, or when Auto Run Python Scripts is on
    and the file is not under an excluded path (--disable-autoexec forbids); once it has blocked one
    in this file (bpy.app.autoexec_fail) they stay blocked.  reason says what to change."""
    if autoexec_fail:
        what = f" ({autoexec_fail_message})" if autoexec_fail_message else ""
        return False, (f"Blender blocked the scripts of this file{what}; reload it as trusted (File > Revert "
                       "with 'Trusted Source') or enable Auto Run Python Scripts")
    cmd = _cmdline_autoexec(argv)
    if cmd is False:
        return False, "Blender was started with --disable-autoexec (-Y); start it with -y to run scripts"
    if cmd is True:
        return True, "scripts enabled on the command line (--enable-autoexec)"
    if not use_auto_execute:
        return False, ("Auto Run Python Scripts is off (Preferences > Save & Load); enable it, or render "
                       "with blender -y, to run scripted effects")
    hit = _excluded(blend_path, excluded, windows)
    if hit:
        return False, f"this file is under the excluded path '{hit}' (Preferences > Save & Load > Auto Run)"
    return True, "Auto Run Python Scripts is on"
