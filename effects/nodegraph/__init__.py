"""Node-configurable effect programs (DESIGN.md §5): node types, the intermediate form, the compiler
and the vectorised evaluator.  Pure: no bpy.

Modules: types.py (sockets, node types, errors, conversions), library.py (every node type and its
evaluator), ir.py (the graph description and the intermediate form), compiler.py (checks and compiles
a graph, with the cache).

Malt's split: every node type is declared once here (library.py) (NodeType with its Sockets and settings); ui/nodes.py
generates the Blender node classes from these declarations and engine/nodes.py reads a Blender tree
into a GraphDesc (plain nodes, values and links).  compile_graph() walks back from the Effect Output,
checks the graph (cycles, missing links, type mismatches: each error names the node and the socket)
and produces a CompiledTree: one CompiledEffect per effect the output collects.  Field sockets (any
FLOAT / VECTOR / COLOR input) compile into a FieldProgram, a topologically ordered list of Ops over
named registers, run as numpy over all fragments at once.  Nothing is eval'd: each Op calls the
evaluator function its node type declares.  Compiled trees are cached by a hash of the description
(node types, values, links), so editing anything recompiles and an unchanged tree never does (except
one that left a scripted effect out: it is compiled again, so the skip reason is the current one).

Semantics of an effect node (one per registered effect type, generated from its EffectDecl):
- FLOAT / COLOR / VECTOR parameters declared per_fragment (effects.api.Param; the default) are
  sockets.  Unlinked, they take the socket value (validated by the declaration); linked, the field is
  evaluated on the fragments the effect program receives and the per-fragment array (clamped to the
  declared range) is passed in ctx.params[name] (shape (n,) or (n, 3)); every built-in indexes it by
  the fragments it selects.
- Every other parameter (ENUM, INT, BOOL, CURVE, IMAGE, INT_LIST, STRING, and FLOAT ones declared
  per_fragment=False such as Strobe Spacing) and the window (past, future in frames) are node
  settings: they decide which fragments exist or when, so they stay constants.  A link into one of
  them (a hand-written GraphDesc, an old file) is an error naming the node and the setting.
- 'Emit Color' (unlinked: the program's own color, i.e. SHADE or its flat color) and 'Coverage'
  (a factor, default 1) are evaluated on the *emitted* fragments and replace the color / multiply
  the coverage (clamped to [0, 1]).
- Effect Output collects effects in link order; each becomes its own effect entry and layer, and a
  modifier (Time Shift) acts on the entries after it, exactly as in an object's effect list.
"""
from __future__ import annotations

from .. import builtin  # noqa: F401  (registers the built-in effect types)
from .compiler import clear_cache, compile_graph, stats
from .ir import (CompiledEffect, CompiledTree, FieldProgram, GraphDesc, LinkDesc, NodeDesc, Op,
                 ProgramInstance)
from .library import (MATH_OPS, STATIC_NODE_TYPES, WINDOW_PROPS, effect_node_type, eval_color_ramp,
                      eval_curve, get_node_type, is_socket_param, node_types, seed_distance)
from .types import EFFECT, FIELD_KINDS, EffectSkipped, FieldEnv, NodeGraphError, NodeType, Socket, convert

__all__ = ["CompiledEffect", "CompiledTree", "EFFECT", "EffectSkipped", "FIELD_KINDS", "FieldEnv",
           "FieldProgram", "GraphDesc", "LinkDesc", "MATH_OPS", "NodeDesc", "NodeGraphError", "NodeType",
           "Op", "ProgramInstance", "STATIC_NODE_TYPES", "Socket", "WINDOW_PROPS", "clear_cache",
           "compile_graph", "convert", "effect_node_type", "eval_color_ramp", "eval_curve",
           "get_node_type", "is_socket_param", "node_types", "seed_distance", "stats"]
