"""The node graph compiler (DESIGN.md §5): walks back from the Effect Output, checks the graph
(cycles, missing links, type mismatches: each error names the node and the socket) and produces a
CompiledTree; compiled trees are cached by a hash of the description."""
from __future__ import annotations

from typing import Callable, Optional

import numpy as np

from ..api import Param, get_effect
from ..scripted import ScriptError
from .ir import CompiledEffect, CompiledTree, FieldProgram, GraphDesc, LinkDesc, Op
from .library import WINDOW_PROPS, is_socket_param, node_types
from .types import EFFECT, EffectSkipped, FIELD_KINDS, NodeGraphError, NodeType, Socket, _f


def _kind_ok(src: str, dst: str) -> bool:
    return (src == EFFECT) == (dst == EFFECT)


class _Compiler:
    def __init__(self, desc: GraphDesc, script_loader):
        self.desc = desc
        self.types = node_types()
        self.script_loader = script_loader
        self.nodes = {}
        for n in desc.nodes:
            if n.name in self.nodes:
                raise NodeGraphError(f"tree '{desc.name}': two nodes are named '{n.name}'", n.name)
            if n.type not in self.types:
                raise NodeGraphError(f"node '{n.name}': unknown node type '{n.type}' (an effect type that "
                                     "is no longer registered?); delete the node", n.name)
            self.nodes[n.name] = n
        self.incoming: dict = {}
        for l in desc.links:
            for end, sock, out in ((l.from_node, l.from_socket, True), (l.to_node, l.to_socket, False)):
                if end not in self.nodes:
                    raise NodeGraphError(f"a link refers to a missing node '{end}'", end, sock)
                t = self.types[self.nodes[end].type]
                try:
                    (t.output if out else t.input)(sock)
                except KeyError:
                    fixed = self._fixed_param(t, sock) if not out else None
                    if fixed is not None:
                        label = fixed.label or fixed.name
                        raise NodeGraphError(
                            f"node '{end}' ({t.label}) socket '{label}' is linked to '{l.from_node}', but "
                            f"'{label}' cannot vary per fragment (it sets times shared by all fragments), so "
                            "it is a node setting, not a socket; remove the link and set the value on the node",
                            end, sock) from None
                    raise NodeGraphError(f"node '{end}' ({t.label}) has no {'output' if out else 'input'} "
                                         f"socket '{sock}'", end, sock) from None
            if self.nodes[l.from_node].muted:
                continue
            self.incoming.setdefault((l.to_node, l.to_socket), []).append(l)
        for (node, sock), links in self.incoming.items():
            s = self.types[self.nodes[node].type].input(sock)
            if len(links) > 1 and not s.multi:
                raise NodeGraphError(f"node '{node}' socket '{s.name}' has {len(links)} links; it takes one",
                                     node, sock)
        self.state: dict = {}       # node -> 'visiting' | 'done' (cycle detection)
        self.ops: dict = {}         # node -> Op (field nodes)
        self.order: list = []       # field nodes in topological order
        self.skipped: list = []

    @staticmethod
    def _fixed_param(t: NodeType, sock: str):
        """The effect parameter `sock` of effect node type t when it is a setting (per_fragment False)."""
        if not t.effect:
            return None
        try:
            p = get_effect(t.effect).param(sock)
        except KeyError:
            return None
        return p if p.kind in FIELD_KINDS and not p.per_fragment else None

    def link_into(self, node: str, sock: str):
        return self.incoming.get((node, sock), [])

    def check_link(self, l: LinkDesc):
        src = self.types[self.nodes[l.from_node].type].output(l.from_socket)
        dst = self.types[self.nodes[l.to_node].type].input(l.to_socket)
        if not _kind_ok(src.kind, dst.kind):
            raise NodeGraphError(
                f"node '{l.to_node}' socket '{dst.name}' expects {dst.kind.lower()} but is linked to "
                f"'{l.from_node}' output '{src.name}' ({src.kind.lower()}); link a matching output",
                l.to_node, l.to_socket)
        return src, dst

    def visit_field(self, name: str, via: tuple):
        """Schedule field node `name` and everything it reads; via = (node, socket) that asked."""
        st = self.state.get(name)
        if st == "done":
            return
        if st == "visiting":
            raise NodeGraphError(f"node '{via[0]}' socket '{via[1]}': the tree has a cycle through "
                                 f"'{name}'; remove one of its links", via[0], via[1])
        self.state[name] = "visiting"
        nd = self.nodes[name]
        t = self.types[nd.type]
        if t.evaluate is None:
            raise NodeGraphError(f"node '{via[0]}' socket '{via[1]}' is linked to '{name}' ({t.label}), "
                                 "which is not a field node", via[0], via[1])
        args = []
        for s in t.inputs:
            args.append((s.identifier, self.source(name, s)))
        props = []
        for p in t.props:
            raw = nd.values.get(p.name, p.default)
            if p.name == "elements" and nd.type == "COLOR_RAMP":
                props.append((p.name, _ramp_value(name, raw)))
                continue
            props.append((p.name, self.validate(name, t, p, raw)))
        outs = tuple((s.identifier, f"{name}:{s.identifier}") for s in t.outputs)
        self.ops[name] = Op(name, nd.type, tuple(args), outs, tuple(props))
        self.state[name] = "done"
        self.order.append(name)

    def validate(self, node, t, p: Param, raw):
        try:
            return p.validate(f"{t.label}' node '{node}", raw)
        except ValueError as e:
            raise NodeGraphError(f"node '{node}' ({t.label}) setting '{p.label or p.name}': {e}", node,
                                 p.name) from None

    def source(self, node: str, s: Socket):
        links = self.link_into(node, s.identifier)
        if links:
            l = links[0]
            src, dst = self.check_link(l)
            self.visit_field(l.from_node, (node, s.identifier))
            return ("reg", f"{l.from_node}:{l.from_socket}", src.kind, dst.kind)
        if s.required:
            raise NodeGraphError(f"node '{node}' socket '{s.name}' must be linked", node, s.identifier)
        if s.implicit:
            return ("implicit", s.implicit)
        raw = self.nodes[node].values.get(s.identifier, s.default)
        try:
            v = _f(raw)
        except (TypeError, ValueError):
            raise NodeGraphError(f"node '{node}' socket '{s.name}': {raw!r} is not a number", node,
                                 s.identifier) from None
        if v.shape != (() if s.kind == "FLOAT" else (3,)) or not np.all(np.isfinite(v)):
            raise NodeGraphError(f"node '{node}' socket '{s.name}': expected a finite "
                                 f"{'number' if s.kind == 'FLOAT' else '3-vector'}, got {raw!r}", node, s.identifier)
        return ("const", v)

    def program(self, wanted: list) -> Optional[FieldProgram]:
        """A FieldProgram computing wanted [(name, node, socket)] (sockets that are linked)."""
        if not wanted:
            return None
        self.state = {k: v for k, v in self.state.items() if v == "done"}
        results = []
        need = set()
        for name, node, s in wanted:
            src = self.source(node, s)
            results.append((name, (src[1], src[2], src[3])))
            need.add(src[1].rsplit(":", 1)[0])
        # Only the ops this program reads, in topological order (shared nodes are scheduled once).
        closure = set()
        stack = list(need)
        while stack:
            nm = stack.pop()
            if nm in closure:
                continue
            closure.add(nm)
            for _, src in self.ops[nm].args:
                if src[0] == "reg":
                    stack.append(src[1].rsplit(":", 1)[0])
        ops = tuple(self.ops[nm] for nm in self.order if nm in closure)
        needed = {reg for reg, _, _ in (r for _, r in results)}
        needed |= {src[1] for op in ops for _, src in op.args if src[0] == "reg"}
        return FieldProgram(ops, tuple(results), frozenset(needed))

    def effect(self, name: str, via: tuple) -> CompiledEffect:
        nd = self.nodes[name]
        t = self.types[nd.type]
        if not t.effect:
            raise NodeGraphError(f"node '{via[0]}' socket '{via[1]}' is linked to '{name}' ({t.label}), "
                                 "which is not an effect node", via[0], via[1])
        decl = get_effect(t.effect)
        if t.effect == "SCRIPTED":
            text = str(nd.values.get("text", "") or "")
            if not text:
                raise NodeGraphError(f"node '{name}' (Scripted): pick the Text holding the program", name, "text")
            try:
                self.script_loader(text)
            except ScriptError as e:
                raise NodeGraphError(f"node '{name}' (Scripted): {e}", name, "text") from None
        consts = {}
        for p in decl.params:
            if not is_socket_param(p):
                consts[p.name] = nd.values.get(p.name, p.default)
        window = {p.name: self.validate(name, t, p, nd.values.get(p.name, p.default)) for p in WINDOW_PROPS}
        param_wanted = []
        for s in t.inputs:
            if s.identifier in ("emit_color", "coverage_factor"):
                continue
            if self.link_into(name, s.identifier):
                param_wanted.append((s.identifier, name, s))
                consts[s.identifier] = s.default
            else:
                src = self.source(name, s)
                consts[s.identifier] = src[1].tolist() if src[1].ndim else float(src[1])
        try:
            params = decl.resolve(consts)
        except ValueError as e:
            raise NodeGraphError(f"node '{name}' ({t.label}): {e}", name) from None
        emit_wanted = [(s.identifier, name, s) for s in t.inputs
                       if s.identifier in ("emit_color", "coverage_factor") and self.link_into(name, s.identifier)]
        coverage = 1.0
        if not decl.modifies_time and not self.link_into(name, "coverage_factor"):
            src = self.source(name, t.input("coverage_factor"))
            coverage = float(np.clip(src[1], 0.0, 1.0))
        return CompiledEffect(decl, name, window["window_past"], window["window_future"], params,
                              self.program(param_wanted), self.program(emit_wanted), coverage)

    def compile(self) -> list:
        outs = [n for n in self.desc.nodes if n.type == "OUTPUT" and not n.muted]
        if not outs:
            raise NodeGraphError(f"tree '{self.desc.name}' has no Effect Output node; add one and link effects "
                                 "into it")
        out = next((n for n in outs if n.name == self.desc.output), outs[0])
        links = self.link_into(out.name, "effects")
        if not links:
            raise NodeGraphError(f"node '{out.name}' socket 'Effects' must be linked to at least one effect",
                                 out.name, "effects")
        effects = []
        seen = set()
        for l in links:
            self.check_link(l)
            if l.from_node in seen:
                raise NodeGraphError(f"node '{out.name}' socket 'Effects': '{l.from_node}' is linked twice",
                                     out.name, "effects")
            seen.add(l.from_node)
            try:
                effects.append(self.effect(l.from_node, (out.name, "effects")))
            except EffectSkipped as e:
                self.skipped.append((l.from_node, str(e)))
        return effects


def _ramp_value(node: str, raw):
    """Color Ramp elements: ((position, (r, g, b, a)), ...), at least one, positions finite; '' is
    Blender's default ramp (opaque black at 0 to opaque white at 1)."""
    if raw in ("", None):
        raw = ((0.0, (0.0, 0.0, 0.0, 1.0)), (1.0, (1.0, 1.0, 1.0, 1.0)))
    try:
        els = tuple((float(p), tuple(float(c) for c in rgba)) for p, rgba in raw)
    except (TypeError, ValueError):
        raise NodeGraphError(f"node '{node}' (Color Ramp): elements must be (position, (r, g, b, a)) pairs",
                             node, "elements") from None
    if not els or any(len(c) != 4 for _, c in els) or not np.all(np.isfinite([p for p, _ in els])):
        raise NodeGraphError(f"node '{node}' (Color Ramp): needs at least one element with an RGBA colour",
                             node, "elements")
    return tuple(sorted(els, key=lambda e: e[0]))


_CACHE: dict = {}
_CACHE_SIZE = 64
stats = {"compiled": 0, "hits": 0}


def _no_scripts(text):
    raise EffectSkipped(f"Text '{text}': this tree was compiled without a script loader, so its scripted "
                        "effect is left out")


def compile_graph(desc: GraphDesc, script_loader: Callable = None) -> CompiledTree:
    """Compile a GraphDesc (cached by desc.key()).  script_loader(text_name) loads the program of a
    Scripted node (effects.scripted.load_script) or raises EffectSkipped; engine/nodes.py passes one
    that applies the trust check.  Errors are NodeGraphError naming the node and socket."""
    key = desc.key()
    loader = script_loader or _no_scripts
    hit = _CACHE.get(key)
    if hit is not None and hit.skipped:
        # What was skipped, and why, is the loader's decision now (a trust reason changes with the
        # preference while the description stays the same): compile again rather than repeat it.
        hit = None
    if hit is not None:
        try:
            # A hit still (re)loads its scripts: the loaded-program table is the runtime's, not ours.
            for text in hit.scripts:
                loader(text)
        except (EffectSkipped, ScriptError):
            hit = None
    if hit is not None:
        stats["hits"] += 1
        return hit
    comp = _Compiler(desc, loader)
    effects = comp.compile()
    tree = CompiledTree(key, effects, comp.skipped,
                        [e.params["text"] for e in effects if e.decl.type_id == "SCRIPTED"])
    stats["compiled"] += 1
    if len(_CACHE) >= _CACHE_SIZE:
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[key] = tree
    return tree


def clear_cache() -> None:
    _CACHE.clear()
