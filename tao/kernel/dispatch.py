"""Calling compiled functions without numba's per-call typing of tuple arguments (DESIGN.md §3).

numba's dispatcher types each argument of a call in C, with a cache keyed by the argument's type
fingerprint; in numba 0.60 a fingerprint longer than 40 bytes (its string writer's static buffer)
comes out with stray bytes at its start, different at every call, so the cache never hits: a tuple
of five or more arrays, such as the kernel's output arrays O and its geometry G, is then typed by
numba's Python typeof at every call, about 0.1 to 0.5 ms each (bench/profile_viewport.py counted
3,098 such calls, 2 s of a 44 s profiled full-resolution viewport step), holding the GIL while the
other band tasks wait for it.

FastCall(dispatcher)(*args) looks the argument list's key up in its own dict (the fingerprints of the
arguments, a tuple's item by item: each at most 40 bytes, so exact) and calls
the machine code numba compiled for exactly those types (CompileResult.entry_point, what the
dispatcher itself calls after typing); an argument list seen for the first time goes through the
dispatcher (which loads or compiles as usual) and its exact overload is remembered.  Arguments
that cannot be fingerprinted exactly, or types with no exact overload (numba converted them), always
go through the dispatcher.  Same machine code, same results; only the lookup differs.
"""
from __future__ import annotations

import threading

# numba's fingerprints are exact up to this many bytes (the static buffer of its string writer)
_EXACT_BYTES = 40


def _key(args, fingerprint):
    """A hashable key of the numba types of args (a tuple): per item its fingerprint, a tuple's
    items one by one; None when some item has none or only a longer (inexact) one."""
    out = []
    for a in args:
        if type(a) is tuple:
            k = _key(a, fingerprint)
            if k is None:
                return None
            out.append(k)
            continue
        try:
            f = fingerprint(a)
        except Exception:   # noqa: BLE001  (a value numba cannot fingerprint: its own path)
            return None
        if len(f) > _EXACT_BYTES:
            return None
        out.append(f)
    return tuple(out)


class FastCall:
    """A compiled function called through a fingerprint -> machine code dict (module docstring)."""

    def __init__(self, dispatcher):
        self.dispatcher = dispatcher
        self.__name__ = getattr(dispatcher, "__name__", "fastcall")
        self.__doc__ = getattr(dispatcher, "__doc__", None)
        self._entries: dict = {}
        self._lock = threading.Lock()
        self.hits = 0          # calls that skipped the dispatcher (not locked: a statistic)
        self.misses = 0

    @property
    def signatures(self):
        return self.dispatcher.signatures

    def __call__(self, *args):
        from numba._dispatcher import compute_fingerprint
        key = _key(args, compute_fingerprint)
        if key is None:
            return self.dispatcher(*args)
        entry = self._entries.get(key)
        if entry is not None:
            self.hits += 1
            return entry(*args)
        self.misses += 1
        out = self.dispatcher(*args)     # loads from the cache or compiles, as without FastCall
        entry = self._exact_entry(args)
        if entry is not None:
            with self._lock:
                self._entries[key] = entry
        return out

    def _exact_entry(self, args):
        """The machine code compiled for exactly the types of args, or None."""
        from numba.core.typing.typeof import Purpose, typeof
        try:
            sig = tuple(typeof(a, Purpose.argument) for a in args)
        except Exception:   # noqa: BLE001
            return None
        cres = self.dispatcher.overloads.get(sig)
        return None if cres is None else cres.entry_point
