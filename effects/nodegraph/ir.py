"""The graph description and the intermediate form (DESIGN.md §5): GraphDesc (a node tree as plain
data: what engine/nodes.py reads from Blender or a test writes by hand), Op and FieldProgram (field
sockets as topologically ordered evaluator calls over named registers), and what compiling gives:
CompiledEffect, ProgramInstance, CompiledTree."""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field, replace
from typing import Callable, Optional

import numpy as np

from ..api import EffectDecl, EffectParamError, Emitted
from ..scene import EffectInstance
from .library import _age_normalized, node_types
from .types import FieldEnv, NodeGraphError, NodeType, _broadcast, convert


@dataclass(frozen=True)
class NodeDesc:
    """name: unique node name; type: NodeType id; values: unlinked input values and settings by
    identifier; muted: a muted node is left out (links from it count as unlinked)."""

    name: str
    type: str
    values: dict = field(default_factory=dict)
    muted: bool = False

    def __hash__(self):
        return hash((self.name, self.type))


@dataclass(frozen=True)
class LinkDesc:
    from_node: str
    from_socket: str
    to_node: str
    to_socket: str


@dataclass
class GraphDesc:
    """A node tree as plain data.  name names the tree in errors; output picks the active Effect Output
    when there are several; scripts maps a Text name to its source (for Scripted Effect nodes); trusted
    says whether stored scripts may run (part of the key: turning auto-run on recompiles)."""

    nodes: list
    links: list
    name: str = "Motion Effect Nodes"
    output: str = ""
    scripts: dict = field(default_factory=dict)
    trusted: bool = False

    def key(self) -> str:
        """sha256 of the canonical description: nodes, their values, links, script sources."""
        def canon(v):
            if isinstance(v, dict):
                return {str(k): canon(x) for k, x in sorted(v.items())}
            if isinstance(v, (list, tuple)):
                return [canon(x) for x in v]
            if isinstance(v, (np.floating, float)):
                return repr(float(v))
            if isinstance(v, (np.integer,)):
                return int(v)
            if isinstance(v, np.ndarray):
                return canon(v.tolist())
            return v
        blob = {"nodes": sorted([n.name, n.type, canon(n.values), n.muted] for n in self.nodes),
                "links": sorted([l.from_node, l.from_socket, l.to_node, l.to_socket, i]
                                for i, l in enumerate(self.links)),
                "output": self.output, "scripts": canon(self.scripts), "name": self.name,
                "trusted": bool(self.trusted)}
        return hashlib.sha256(json.dumps(blob, sort_keys=True).encode()).hexdigest()


# ---------------------------------------------------------------------------------------------
# The intermediate form

@dataclass(frozen=True)
class Op:
    """One node evaluation: args maps each input identifier to ('reg', register, from kind, to kind),
    ('const', value) or ('implicit', name); outs maps each output identifier to its register."""

    node: str
    type_id: str
    args: tuple
    outs: tuple
    props: tuple

    def run(self, regs: dict, env: FieldEnv, ntype: NodeType, needed: frozenset) -> None:
        ins = {}
        for ident, src in self.args:
            if src[0] == "reg":
                ins[ident] = convert(regs[src[1]], src[2], src[3])
            elif src[0] == "const":
                ins[ident] = src[1]
            else:
                ins[ident] = _implicit(src[1], env)
        props = dict(self.props)
        props["_node"] = self.node
        props["_wanted"] = {ident for ident, reg in self.outs if reg in needed}
        try:
            res = ntype.evaluate(ins, props, env)
        except NodeGraphError:
            raise
        except (ValueError, TypeError, ArithmeticError, KeyError, ImportError) as e:
            raise NodeGraphError(f"node '{self.node}' ({ntype.label}) failed: {e}", self.node) from e
        for ident, reg in self.outs:
            if reg in needed:
                regs[reg] = res[ident]


def _implicit(name: str, env: FieldEnv):
    fr = env.frags
    if name == "POSITION":
        return fr.position
    if name == "UV":
        return np.concatenate([fr.uv, np.zeros((env.n, 1))], axis=1)
    if name == "AGE_NORMALIZED":
        return _age_normalized(fr, env.ctx)
    raise KeyError(f"unknown implicit input '{name}'")


@dataclass(frozen=True)
class FieldProgram:
    """A topologically ordered list of Ops and the registers to return (name -> (register, from kind,
    to kind)).  run() evaluates it over all fragments at once."""

    ops: tuple
    results: tuple
    needed: frozenset = frozenset()

    def run(self, frags, ctx) -> dict:
        n = len(frags)
        env = FieldEnv(frags, ctx, n)
        types = node_types()
        regs: dict = {}
        for op in self.ops:
            op.run(regs, env, types[op.type_id], self.needed)
        return {name: _broadcast(dst, convert(regs[reg], src, dst), n) for name, (reg, src, dst) in self.results}


@dataclass
class CompiledEffect:
    """One effect the Effect Output collects.

    decl          the EffectDecl run (a built-in, a registered one, or a scripted program)
    node          name of the effect node; window_past/window_future in frames
    params        constant parameter values (validated by decl); field params come from param_fields
    param_fields  FieldProgram over the fragments the program receives, or None
    emit_fields   FieldProgram over the emitted fragments ('emit_color', 'coverage_factor'), or None
    coverage      constant coverage factor used when 'coverage_factor' is unlinked
    """

    decl: EffectDecl
    node: str
    window_past: float
    window_future: float
    params: dict
    param_fields: Optional[FieldProgram] = None
    emit_fields: Optional[FieldProgram] = None
    coverage: float = 1.0

    @property
    def trivial(self) -> bool:
        """True when this entry is exactly the declared effect with constant parameters."""
        return self.param_fields is None and self.emit_fields is None and self.coverage == 1.0

    def program(self, frags, ctx):
        """The effect program of this node: fields evaluated per fragment, then the declared program."""
        if self.param_fields is not None:
            params = dict(ctx.params)
            for name, arr in self.param_fields.run(frags, ctx).items():
                # A linked parameter keeps its declared range, like a typed-in value.
                p = self.decl.param(name)
                params[name] = np.clip(arr, -np.inf if p.min is None else p.min, np.inf if p.max is None else p.max)
            ctx = replace(ctx, params=params)
        try:
            out = self.decl.program(frags, ctx)
        except EffectParamError as e:
            linked = {nm for nm, _ in self.param_fields.results} if self.param_fields is not None else set()
            if e.param not in linked:
                raise
            # A field gave values the parameter does not take (e.g. NaN): name the socket.
            raise NodeGraphError(f"node '{self.node}' ({self.decl.label}) socket '{e.param}': the linked "
                                 f"field {e}", self.node, e.param) from e
        except (ValueError, TypeError) as e:
            if self.param_fields is None:
                raise
            linked = ", ".join(f"'{nm}'" for nm, _ in self.param_fields.results)
            raise NodeGraphError(
                f"node '{self.node}' ({self.decl.label}): the effect program does not accept per-fragment "
                f"values for the linked socket(s) {linked} ({e}); unlink them or drive Emit Color / Coverage "
                "instead", self.node, self.param_fields.results[0][0]) from e
        if self.decl.modifies_time:
            return out
        if self.emit_fields is None and self.coverage == 1.0:
            return out
        color, cov = out.color, out.coverage * self.coverage
        if self.emit_fields is not None:
            vals = self.emit_fields.run(frags.take(out.index), ctx)
            if "emit_color" in vals:
                color = vals["emit_color"]
            if "coverage_factor" in vals:
                cov = out.coverage * vals["coverage_factor"]
        return Emitted(out.index, np.asarray(color, dtype=np.float64), np.clip(cov, 0.0, 1.0), out.depth)

    def as_decl(self) -> EffectDecl:
        """An EffectDecl whose program is this node's (same id, params and layer as the declared one)."""
        if self.trivial:
            return self.decl
        # its fields may read any fragment attribute: not the declared program's reads
        return replace(self.decl, program=self.program, reads=None)


@dataclass
class ProgramInstance(EffectInstance):
    """An EffectInstance whose program replaces the declared one (a node effect with linked fields, a
    scripted effect); type_id still names the declaration for its window, params and layer."""

    program: Optional[Callable] = None


@dataclass
class CompiledTree:
    """key: the description hash; effects: CompiledEffect in output order; skipped: (node, reason)
    for Scripted Effects that may not run."""

    key: str
    effects: list
    skipped: list = field(default_factory=list)
    scripts: list = field(default_factory=list)

    def instances(self) -> list:
        """The effect entries for effects.render: a plain EffectInstance where a node is exactly its
        declared effect, else a ProgramInstance carrying the node's program."""
        out = []
        for e in self.effects:
            kw = dict(type_id=e.decl.type_id, window_past=e.window_past, window_future=e.window_future,
                      params=dict(e.params), enabled=True, name=e.node)
            out.append(EffectInstance(**kw) if e.trivial else ProgramInstance(program=e.program, **kw))
        return out
