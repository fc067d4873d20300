"""Node graph declarations (DESIGN.md §5): socket kinds, Socket and NodeType (each node type declared
once; ui/nodes.py generates Blender's node classes from them), FieldEnv (what a field node reads),
the errors, and Blender's implicit socket conversions."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Optional

import numpy as np

from ..api import Param


FIELD_KINDS = ("FLOAT", "VECTOR", "COLOR")
EFFECT = "EFFECT"

# Rec. 709 luminance: the weights Blender uses to turn a colour into a value.
_LUMA = np.array([0.2126, 0.7152, 0.0722])


class EffectSkipped(Exception):
    """Raised by a script loader when a Scripted Effect may not run (e.g. auto-run is off): that effect
    is left out with this reason and the rest of the tree renders."""


class NodeGraphError(ValueError):
    """An invalid node tree.  The message names the node and the socket and says what to change."""

    def __init__(self, message: str, node: str = "", socket: str = ""):
        super().__init__(message)
        self.node = node
        self.socket = socket


@dataclass(frozen=True)
class Socket:
    """One node socket.

    identifier  stable name used in links and saved files; label is shown in the UI
    kind        'FLOAT', 'VECTOR', 'COLOR' (fields, converted implicitly) or 'EFFECT'
    default     value when unlinked (fields); implicit names a per-fragment default instead
                ('POSITION', 'UV', 'AGE_NORMALIZED'), as Blender's texture nodes default to coordinates
    required    must be linked; multi: a multi-input socket (Effect Output)
    """

    identifier: str
    kind: str
    default: Any = 0.0
    doc: str = ""
    label: str = ""
    min: Optional[float] = None
    max: Optional[float] = None
    required: bool = False
    multi: bool = False
    implicit: str = ""
    unit: str = ""

    @property
    def name(self) -> str:
        return self.label or self.identifier.replace("_", " ").title()


@dataclass(frozen=True)
class NodeType:
    """One node type, declared once.

    category  'INPUT', 'MATH', 'CURVES', 'TEXTURE', 'SHADER', 'EFFECT', 'OUTPUT' (the Add menu)
    props     settings that are not sockets, as effects.api.Param (validated the same way)
    evaluate  field nodes: evaluate(ins, props, env) -> {output identifier: array}; ins holds every
              input as an array broadcastable to (n,) for FLOAT or (n, 3) for VECTOR/COLOR
    effect    effect nodes: the EffectDecl type_id they stand for ('SCRIPTED': a program in a Text)
    """

    type_id: str
    label: str
    category: str
    doc: str
    inputs: tuple = ()
    outputs: tuple = ()
    props: tuple = ()
    evaluate: Optional[Callable] = None
    effect: str = ""

    def input(self, ident: str) -> Socket:
        for s in self.inputs:
            if s.identifier == ident:
                return s
        raise KeyError(ident)

    def output(self, ident: str) -> Socket:
        for s in self.outputs:
            if s.identifier == ident:
                return s
        raise KeyError(ident)

    def prop(self, name: str) -> Param:
        for p in self.props:
            if p.name == name:
                return p
        raise KeyError(name)


@dataclass
class FieldEnv:
    """What a field node may read: the fragments, the effect's context, and a per-run cache."""

    frags: Any
    ctx: Any
    n: int
    cache: dict = field(default_factory=dict)


def _f(x):
    return np.asarray(x, dtype=np.float64)


def _broadcast(kind: str, x, n: int) -> np.ndarray:
    x = _f(x)
    return np.broadcast_to(x, (n,) if kind == "FLOAT" else (n, 3)).copy()


def convert(x, src: str, dst: str):
    """Implicit socket conversion, as Blender's: value -> vector/colour repeats it, vector -> value is
    the component mean, colour -> value the Rec. 709 luminance, vector <-> colour unchanged."""
    x = _f(x)
    if src == dst or {src, dst} == {"VECTOR", "COLOR"}:
        return x
    if src == "FLOAT":
        return np.repeat(x[..., None], 3, axis=-1)
    if src == "VECTOR":
        return x.mean(axis=-1)
    return x @ _LUMA
