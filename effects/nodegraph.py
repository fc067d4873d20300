"""Node-configurable effect programs (DESIGN.md §5): node types, the intermediate form, the compiler
and the vectorised evaluator.  Pure: no bpy.

Malt's split: every node type is declared once here (NodeType with its Sockets and settings); ui/nodes.py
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

import hashlib
import json
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Optional

import numpy as np

from . import builtin  # noqa: F401  (registers the built-in effect types)
from . import curves, noise
from .scripted import ScriptError
from .api import EffectDecl, EffectParamError, Emitted, Param, effect_types, get_effect
from .scene import EffectInstance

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


# ---------------------------------------------------------------------------------------------
# Declarations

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


# -- input nodes -------------------------------------------------------------------------------

def _window_len(ctx):
    return float(ctx.window[1]) - float(ctx.window[0])


def _age_normalized(frags, ctx):
    past = float(ctx.current_time) - float(ctx.window[0])
    age = float(ctx.current_time) - frags.time
    return age / past if past > 0.0 else np.zeros_like(age)


def seed_distance(frags, ctx) -> np.ndarray:
    """World distance from each fragment to the nearest seed point at the fragment's time (inf without
    seeds).  Seeds are evaluated once per distinct time: fragments share the time grid."""
    if ctx.seeds is None or len(frags) == 0:
        return np.full(len(frags), np.inf)
    times, inverse = np.unique(frags.time, return_inverse=True)
    pts = _f(ctx.seeds(times))                       # (m, k, 3)
    if pts.ndim != 3 or pts.shape[1] == 0:
        return np.full(len(frags), np.inf)
    d = np.linalg.norm(frags.position[:, None, :] - pts[inverse], axis=-1)
    return d.min(axis=1)


def _eval_fragment(ins, props, env):
    fr, ctx = env.frags, env.ctx
    wl = _window_len(ctx)
    return {
        "time": fr.time, "duration": fr.duration,
        "age": float(ctx.current_time) - fr.time,
        "age_normalized": _age_normalized(fr, ctx),
        "window_position": (fr.time - float(ctx.window[0])) / wl if wl > 0 else np.zeros(env.n),
        "uv": np.concatenate([fr.uv, np.zeros((env.n, 1))], axis=1),
        "position": fr.position, "normal": fr.normal, "velocity": fr.velocity,
        "speed": np.linalg.norm(fr.velocity, axis=1),
        "depth": fr.depth, "facing": fr.facing.astype(np.float64),
        "visible": fr.visible.astype(np.float64),
        # The nearest-seed search is the one costly field: computed only when something reads it.
        "seed_distance": seed_distance(fr, ctx) if "seed_distance" in props["_wanted"] else None,
    }


def _eval_time(ins, props, env):
    ctx = env.ctx
    return {"current": float(ctx.current_time), "window_start": float(ctx.window[0]),
            "window_end": float(ctx.window[1]), "dt": float(ctx.dt)}


def _eval_value(ins, props, env):
    return {"value": float(props["value"])}


def _eval_rgb(ins, props, env):
    return {"color": _f(props["color"])}


def _eval_object_info(ins, props, env):
    ctx = env.ctx
    # A deterministic per-object random in [0, 1) from the effect's seed (same every render).
    rnd = np.random.default_rng(int(ctx.rng_seed)).random()
    return {"index": float(ctx.obj_index), "random": float(rnd)}


# -- math nodes --------------------------------------------------------------------------------

def _safe_div(a, b):
    # Blender's math node: division by zero gives 0, not inf/NaN.
    b = np.broadcast_to(b, np.broadcast(a, b).shape)
    out = np.zeros(np.broadcast(a, b).shape)
    np.divide(a, b, out=out, where=b != 0)
    return out


def _safe_pow(a, b):
    a, b = np.broadcast_arrays(_f(a), _f(b))
    ok = (a >= 0) | (b == np.round(b))
    out = np.zeros(a.shape)
    np.power(a, b, out=out, where=ok)
    return out


def _safe_log(a, b):
    a, b = np.broadcast_arrays(_f(a), _f(b))
    ok = (a > 0) & (b > 0) & (b != 1)
    out = np.zeros(a.shape)
    np.divide(np.log(np.where(ok, a, 1.0)), np.log(np.where(ok, b, 2.0)), out=out, where=ok)
    return out


def _safe_mod(a, b):
    # Blender's 'Truncated Modulo' (C fmod); 0 for b == 0.
    a, b = np.broadcast_arrays(_f(a), _f(b))
    out = np.zeros(a.shape)
    np.fmod(a, b, out=out, where=b != 0)
    return out


MATH_OPS = {
    # identifier: (label, arity, function)
    "ADD": ("Add", 2, lambda a, b, c: a + b),
    "SUBTRACT": ("Subtract", 2, lambda a, b, c: a - b),
    "MULTIPLY": ("Multiply", 2, lambda a, b, c: a * b),
    "DIVIDE": ("Divide", 2, lambda a, b, c: _safe_div(a, b)),
    "MULTIPLY_ADD": ("Multiply Add", 3, lambda a, b, c: a * b + c),
    "POWER": ("Power", 2, lambda a, b, c: _safe_pow(a, b)),
    "LOGARITHM": ("Logarithm", 2, lambda a, b, c: _safe_log(a, b)),
    "SQRT": ("Square Root", 1, lambda a, b, c: np.sqrt(np.maximum(a, 0.0))),
    "ABSOLUTE": ("Absolute", 1, lambda a, b, c: np.abs(a)),
    "EXPONENT": ("Exponent", 1, lambda a, b, c: np.exp(a)),
    "MINIMUM": ("Minimum", 2, lambda a, b, c: np.minimum(a, b)),
    "MAXIMUM": ("Maximum", 2, lambda a, b, c: np.maximum(a, b)),
    "LESS_THAN": ("Less Than", 2, lambda a, b, c: (a < b).astype(np.float64)),
    "GREATER_THAN": ("Greater Than", 2, lambda a, b, c: (a > b).astype(np.float64)),
    "SIGN": ("Sign", 1, lambda a, b, c: np.sign(a)),
    "ROUND": ("Round", 1, lambda a, b, c: np.floor(a + 0.5)),
    "FLOOR": ("Floor", 1, lambda a, b, c: np.floor(a)),
    "CEIL": ("Ceil", 1, lambda a, b, c: np.ceil(a)),
    "FRACT": ("Fraction", 1, lambda a, b, c: a - np.floor(a)),
    "MODULO": ("Truncated Modulo", 2, lambda a, b, c: _safe_mod(a, b)),
    "SINE": ("Sine", 1, lambda a, b, c: np.sin(a)),
    "COSINE": ("Cosine", 1, lambda a, b, c: np.cos(a)),
    "TANGENT": ("Tangent", 1, lambda a, b, c: np.tan(a)),
    "ARCTAN2": ("Arctan2", 2, lambda a, b, c: np.arctan2(a, b)),
    "SMOOTHSTEP": ("Smooth Step (Edge0 = B, Edge1 = C)", 3,
                   lambda a, b, c: _smoothstep(b, c, a)),
}


def _smoothstep(e0, e1, x):
    t = np.clip(_safe_div(_f(x) - e0, _f(e1) - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _enum(name, items, default, doc, label=""):
    return Param(name, "ENUM", default, doc, items=tuple((k, v, "") for k, v in items), label=label)


def _eval_math(ins, props, env):
    fn = MATH_OPS[props["operation"]][2]
    r = fn(_f(ins["a"]), _f(ins["b"]), _f(ins["c"]))
    if props["use_clamp"]:
        r = np.clip(r, 0.0, 1.0)
    return {"value": r}


VECTOR_OPS = {
    # identifier: (label, function returning (vector or None, value or None))
    "ADD": ("Add", lambda a, b, s: (a + b, None)),
    "SUBTRACT": ("Subtract", lambda a, b, s: (a - b, None)),
    "MULTIPLY": ("Multiply", lambda a, b, s: (a * b, None)),
    "DIVIDE": ("Divide", lambda a, b, s: (_safe_div(a, b), None)),
    "CROSS_PRODUCT": ("Cross Product", lambda a, b, s: (np.cross(*np.broadcast_arrays(a, b)), None)),
    "DOT_PRODUCT": ("Dot Product", lambda a, b, s: (None, np.sum(a * b, axis=-1))),
    "DISTANCE": ("Distance", lambda a, b, s: (None, np.linalg.norm(a - b, axis=-1))),
    "LENGTH": ("Length", lambda a, b, s: (None, np.linalg.norm(a, axis=-1))),
    "SCALE": ("Scale", lambda a, b, s: (a * s[..., None], None)),
    "NORMALIZE": ("Normalize", lambda a, b, s: (_safe_div(a, np.linalg.norm(a, axis=-1)[..., None]), None)),
    "ABSOLUTE": ("Absolute", lambda a, b, s: (np.abs(a), None)),
    "MINIMUM": ("Minimum", lambda a, b, s: (np.minimum(a, b), None)),
    "MAXIMUM": ("Maximum", lambda a, b, s: (np.maximum(a, b), None)),
}


def _eval_vector_math(ins, props, env):
    vec, val = VECTOR_OPS[props["operation"]][1](_f(ins["a"]), _f(ins["b"]), _f(ins["scale"]))
    # The unused output is zero, as in Blender's node.
    if vec is None:
        vec = np.zeros(np.shape(val) + (3,))
    if val is None:
        val = np.zeros(np.shape(vec)[:-1])
    return {"vector": vec, "value": val}


def _eval_map_range(ins, props, env):
    x, a0, a1, b0, b1 = (_f(ins[k]) for k in ("value", "from_min", "from_max", "to_min", "to_max"))
    t = _safe_div(x - a0, a1 - a0)
    mode = props["interpolation"]
    if mode == "STEPPED":
        steps = _f(ins["steps"])
        t = _safe_div(np.floor(t * (steps + 1.0)), steps)
    elif mode == "SMOOTHSTEP":
        t = np.clip(t, 0.0, 1.0)
        t = t * t * (3.0 - 2.0 * t)
    r = b0 + t * (b1 - b0)
    if props["clamp"] and mode != "SMOOTHSTEP":
        r = np.clip(r, np.minimum(b0, b1), np.maximum(b0, b1))
    return {"result": r}


def _eval_mix(ins, props, env):
    t = _f(ins["factor"])
    if props["clamp_factor"]:
        t = np.clip(t, 0.0, 1.0)
    a, b = _f(ins["a"]), _f(ins["b"])
    return {"result": a + t * (b - a)}


MIX_BLEND = {
    "MIX": ("Mix", lambda a, b: b),
    "ADD": ("Add", lambda a, b: a + b),
    "MULTIPLY": ("Multiply", lambda a, b: a * b),
    "SUBTRACT": ("Subtract", lambda a, b: a - b),
    "SCREEN": ("Screen", lambda a, b: 1.0 - (1.0 - a) * (1.0 - b)),
    "DIFFERENCE": ("Difference", lambda a, b: np.abs(a - b)),
    "DARKEN": ("Darken", lambda a, b: np.minimum(a, b)),
    "LIGHTEN": ("Lighten", lambda a, b: np.maximum(a, b)),
}


def _eval_mix_color(ins, props, env):
    t = np.clip(_f(ins["factor"]), 0.0, 1.0)[..., None]
    a, b = _f(ins["a"]), _f(ins["b"])
    r = a + t * (MIX_BLEND[props["blend_type"]][1](a, b) - a)
    if props["clamp_result"]:
        r = np.clip(r, 0.0, 1.0)
    return {"result": r}


COMPARE_OPS = {
    "LESS_THAN": ("Less Than", lambda a, b, e: a < b),
    "LESS_EQUAL": ("Less Than or Equal", lambda a, b, e: a <= b),
    "GREATER_THAN": ("Greater Than", lambda a, b, e: a > b),
    "GREATER_EQUAL": ("Greater Than or Equal", lambda a, b, e: a >= b),
    "EQUAL": ("Equal", lambda a, b, e: np.abs(a - b) <= e),
    "NOT_EQUAL": ("Not Equal", lambda a, b, e: np.abs(a - b) > e),
}


def _eval_compare(ins, props, env):
    r = COMPARE_OPS[props["operation"]][1](_f(ins["a"]), _f(ins["b"]), _f(ins["epsilon"]))
    return {"result": np.asarray(r, dtype=np.float64)}


# -- curves, ramps, textures, shading -------------------------------------------------------------

def eval_curve(points, x) -> np.ndarray:
    """The CURVE convention shared with the built-ins (effects/curves.py): the polyline through the
    control points, holding the end values outside them."""
    return curves.evaluate(points, _f(x))


def _eval_float_curve(ins, props, env):
    v = _f(ins["value"])
    t = _f(ins["factor"])
    return {"value": v + t * (eval_curve(props["curve"], v) - v)}


def eval_color_ramp(elements, interpolation: str, x):
    """Blender's Color Ramp: elements ((position, (r, g, b, a)), ...) sorted by position; 'LINEAR'
    interpolates, 'CONSTANT' takes the element at or left of x, 'EASE' smoothsteps between elements.
    Constant beyond the ends.  Returns (color (..., 3), alpha (...))."""
    el = sorted(elements, key=lambda e: e[0])
    pos = np.array([e[0] for e in el], dtype=np.float64)
    col = np.array([e[1] for e in el], dtype=np.float64).reshape(len(el), 4)
    x = _f(x)
    if len(el) == 1:
        out = np.broadcast_to(col[0], x.shape + (4,))
    else:
        i = np.clip(np.searchsorted(pos, x, side="right") - 1, 0, len(el) - 2)
        span = pos[i + 1] - pos[i]
        t = np.clip(_safe_div(x - pos[i], span), 0.0, 1.0)
        if interpolation == "CONSTANT":
            t = (x >= pos[i + 1]).astype(np.float64)
        elif interpolation == "EASE":
            t = t * t * (3.0 - 2.0 * t)
        out = col[i] + t[..., None] * (col[i + 1] - col[i])
        out = np.where((x <= pos[0])[..., None], col[0], out)
        out = np.where((x >= pos[-1])[..., None], col[-1], out)
    return out[..., :3], out[..., 3]


def _eval_color_ramp(ins, props, env):
    c, a = eval_color_ramp(props["elements"], props["interpolation"], ins["factor"])
    return {"color": c, "alpha": a}


def _eval_noise(ins, props, env):
    # Blender-like fractal noise built on effects/noise.py (values in [0, 1]): Detail extra octaves
    # at doubling frequency, amplitude Roughness^o; colour channels are decorrelated by the seed.
    p = np.broadcast_to(_f(ins["vector"]), (env.n, 3))
    scale = np.broadcast_to(_f(ins["scale"]), (env.n,))
    rough = float(np.clip(np.max(_f(ins["roughness"])), 1.0e-6, 1.0)) if np.ndim(ins["roughness"]) == 0 \
        else None
    if rough is None:
        raise NodeGraphError("Noise Texture: Roughness must be a constant (unlink it)", props["_node"], "roughness")
    q = p * scale[:, None]
    octaves = int(props["detail"]) + 1
    if props["dimensions"] == "4D":
        w = np.broadcast_to(_f(ins["w"]), (env.n,)) * scale
        chans = [noise.fbm4(q, w, seed=s, octaves=octaves, gain=rough) for s in (0, 1, 2)]
    else:
        chans = [noise.fbm3(q, seed=s, octaves=octaves, gain=rough) for s in (0, 1, 2)]
    return {"fac": chans[0], "color": np.stack(chans, axis=1)}


def _eval_image(ins, props, env):
    path = props["image"]
    if not path:
        raise NodeGraphError("Image Texture has no image: pick one in the node", props.get("_node", ""), "image")
    if env.ctx.textures is None:
        raise NodeGraphError("Image Texture: this render has no texture source", props.get("_node", ""), "image")
    uv = np.broadcast_to(_f(ins["vector"]), (env.n, 3))[:, :2]
    rgba = _f(env.ctx.textures(path, np.ascontiguousarray(uv)))
    alpha = rgba[:, 3] if rgba.shape[1] > 3 else np.ones(env.n)
    return {"color": rgba[:, :3], "alpha": alpha}


def _eval_shader(ins, props, env):
    if "shade" not in env.cache:
        env.cache["shade"] = _f(env.ctx.shade(env.frags))
    return {"color": env.cache["shade"]}


# -- the declarations -----------------------------------------------------------------------------

def _S(ident, kind, default=0.0, doc="", **kw):
    return Socket(ident, kind, default, doc, **kw)


_FRAGMENT_OUTPUTS = (
    _S("time", "FLOAT", doc="Fragment time (frames)"),
    _S("duration", "FLOAT", doc="Length of time the fragment stands for (frames)"),
    _S("age", "FLOAT", doc="Current frame minus fragment time (frames; positive in the past)"),
    _S("age_normalized", "FLOAT", label="Age Normalized",
       doc="Age divided by the window's past length: 0 at the current frame, 1 at the window start"),
    _S("window_position", "FLOAT", doc="0 at the window start, 1 at its end (the CURVE param domain)"),
    _S("uv", "VECTOR", label="UV", doc="UV coordinate (z = 0)"),
    _S("position", "VECTOR", doc="World position"),
    _S("normal", "VECTOR", doc="World shading normal"),
    _S("velocity", "VECTOR", doc="World velocity (units per frame)"),
    _S("speed", "FLOAT", doc="Length of the velocity"),
    _S("depth", "FLOAT", doc="Planar camera depth"),
    _S("facing", "FLOAT", doc="+1 front-facing, -1 back-facing"),
    _S("visible", "FLOAT", label="Visibility",
       doc="1 where the fragment is the nearest surface of its pixel sample over its whole time span "
           "(exact: fragments are cut where the nearest surface changes)"),
    _S("seed_distance", "FLOAT", doc="World distance to the nearest seed point at the fragment's time"),
)

_MATH_IN = (_S("a", "FLOAT", 0.5, label="A"), _S("b", "FLOAT", 0.5, label="B"), _S("c", "FLOAT", 0.0, label="C"))
_VEC0 = (0.0, 0.0, 0.0)

STATIC_NODE_TYPES = (
    NodeType("FRAGMENT", "Fragment", "INPUT", "Per-fragment trace fields", outputs=_FRAGMENT_OUTPUTS,
             evaluate=_eval_fragment),
    NodeType("TIME", "Time", "INPUT", "The current frame and the effect's window",
             outputs=(_S("current", "FLOAT", label="Current Frame"), _S("window_start", "FLOAT"),
                      _S("window_end", "FLOAT"), _S("dt", "FLOAT", label="Sampling Distance")),
             evaluate=_eval_time),
    NodeType("VALUE", "Value", "INPUT", "A constant number", outputs=(_S("value", "FLOAT"),),
             props=(Param("value", "FLOAT", 0.5, "The value"),), evaluate=_eval_value),
    NodeType("RGB", "RGB", "INPUT", "A constant colour", outputs=(_S("color", "COLOR"),),
             props=(Param("color", "COLOR", (0.5, 0.5, 0.5), "The colour (scene-linear)", min=0.0),),
             evaluate=_eval_rgb),
    NodeType("OBJECT_INFO", "Object Info", "INPUT", "The object the effect runs on",
             outputs=(_S("index", "FLOAT", doc="Object index in the scene"),
                      _S("random", "FLOAT", doc="Deterministic random in [0, 1) per object and effect")),
             evaluate=_eval_object_info),
    NodeType("MATH", "Math", "MATH", "Scalar math", inputs=_MATH_IN, outputs=(_S("value", "FLOAT"),),
             props=(_enum("operation", [(k, v[0]) for k, v in MATH_OPS.items()], "ADD", "Operation"),
                    Param("use_clamp", "BOOL", False, "Clamp the result to [0, 1]", label="Clamp")),
             evaluate=_eval_math),
    NodeType("VECTOR_MATH", "Vector Math", "MATH", "Vector math",
             inputs=(_S("a", "VECTOR", _VEC0, label="A"), _S("b", "VECTOR", _VEC0, label="B"),
                     _S("scale", "FLOAT", 1.0)),
             outputs=(_S("vector", "VECTOR"), _S("value", "FLOAT")),
             props=(_enum("operation", [(k, v[0]) for k, v in VECTOR_OPS.items()], "ADD", "Operation"),),
             evaluate=_eval_vector_math),
    NodeType("MAP_RANGE", "Map Range", "MATH", "Remap a value from one range to another",
             inputs=(_S("value", "FLOAT", 1.0), _S("from_min", "FLOAT", 0.0), _S("from_max", "FLOAT", 1.0),
                     _S("to_min", "FLOAT", 0.0), _S("to_max", "FLOAT", 1.0), _S("steps", "FLOAT", 4.0)),
             outputs=(_S("result", "FLOAT"),),
             props=(_enum("interpolation", [("LINEAR", "Linear"), ("STEPPED", "Stepped Linear"),
                                            ("SMOOTHSTEP", "Smooth Step")], "LINEAR", "Interpolation"),
                    Param("clamp", "BOOL", True, "Clamp the result to the target range")),
             evaluate=_eval_map_range),
    NodeType("MIX", "Mix", "MATH", "Linear interpolation of two values",
             inputs=(_S("factor", "FLOAT", 0.5, min=0.0, max=1.0, unit="FACTOR"), _S("a", "FLOAT", 0.0, label="A"),
                     _S("b", "FLOAT", 1.0, label="B")),
             outputs=(_S("result", "FLOAT"),),
             props=(Param("clamp_factor", "BOOL", True, "Clamp the factor to [0, 1]"),), evaluate=_eval_mix),
    NodeType("MIX_COLOR", "Mix Color", "MATH", "Blend two colours",
             inputs=(_S("factor", "FLOAT", 0.5, min=0.0, max=1.0, unit="FACTOR"),
                     _S("a", "COLOR", (0.5, 0.5, 0.5), label="A"), _S("b", "COLOR", (0.5, 0.5, 0.5), label="B")),
             outputs=(_S("result", "COLOR"),),
             props=(_enum("blend_type", [(k, v[0]) for k, v in MIX_BLEND.items()], "MIX", "Blending mode"),
                    Param("clamp_result", "BOOL", False, "Clamp the result to [0, 1]")),
             evaluate=_eval_mix_color),
    NodeType("COMPARE", "Compare", "MATH", "1 where the comparison holds, else 0",
             inputs=(_S("a", "FLOAT", 0.0, label="A"), _S("b", "FLOAT", 0.0, label="B"),
                     _S("epsilon", "FLOAT", 0.001, min=0.0)),
             outputs=(_S("result", "FLOAT"),),
             props=(_enum("operation", [(k, v[0]) for k, v in COMPARE_OPS.items()], "GREATER_THAN", "Operation"),),
             evaluate=_eval_compare),
    NodeType("FLOAT_CURVE", "Float Curve", "CURVES", "Map a value through a curve (the polyline through "
             "its control points; x in [0, 1])",
             inputs=(_S("factor", "FLOAT", 1.0, min=0.0, max=1.0, unit="FACTOR"),
                     _S("value", "FLOAT", 0.0, implicit="AGE_NORMALIZED",
                        doc="Unlinked: the fragment's normalised age")),
             outputs=(_S("value", "FLOAT"),),
             props=(Param("curve", "CURVE", ((0.0, 0.0), (1.0, 1.0)), "Control points (x, y)",
                          min=-1.0e6, max=1.0e6),),
             evaluate=_eval_float_curve),
    NodeType("COLOR_RAMP", "Color Ramp", "CURVES", "Map a value to a colour through a gradient",
             inputs=(_S("factor", "FLOAT", 0.5, min=0.0, max=1.0, unit="FACTOR"),),
             outputs=(_S("color", "COLOR"), _S("alpha", "FLOAT")),
             props=(_enum("interpolation", [("LINEAR", "Linear"), ("CONSTANT", "Constant"), ("EASE", "Ease")],
                          "LINEAR", "Interpolation between elements"),
                    Param("elements", "STRING", "", "Gradient elements (position, RGBA)")),
             evaluate=_eval_color_ramp),
    NodeType("NOISE", "Noise Texture", "TEXTURE", "Fractal gradient noise (effects/noise.py)",
             inputs=(_S("vector", "VECTOR", _VEC0, implicit="POSITION", doc="Unlinked: world position"),
                     _S("w", "FLOAT", 0.0, label="W", doc="4th coordinate (4D only), e.g. time"),
                     _S("scale", "FLOAT", 5.0), _S("roughness", "FLOAT", 0.5, min=0.0, max=1.0, unit="FACTOR")),
             outputs=(_S("fac", "FLOAT"), _S("color", "COLOR")),
             props=(_enum("dimensions", [("3D", "3D"), ("4D", "4D")], "3D", "Noise dimensions"),
                    Param("detail", "INT", 2, "Octaves beyond the first", min=0, max=15)),
             evaluate=_eval_noise),
    NodeType("IMAGE", "Image Texture", "TEXTURE", "An image looked up by UV (filtered, mip-mapped)",
             inputs=(_S("vector", "VECTOR", _VEC0, implicit="UV", doc="Unlinked: the fragment's UV"),),
             outputs=(_S("color", "COLOR"), _S("alpha", "FLOAT")),
             props=(Param("image", "IMAGE", "", "Image file"),), evaluate=_eval_image),
    NodeType("SURFACE_SHADER", "Surface Shader", "SHADER",
             "SHADE: the object's material lit by the scene's lights, at each fragment",
             outputs=(_S("color", "COLOR"),), evaluate=_eval_shader),
    NodeType("OUTPUT", "Effect Output", "OUTPUT",
             "Collects the effects of the object; each is its own effect entry and layer, in link order",
             inputs=(_S("effects", EFFECT, None, required=True, multi=True),)),
)

WINDOW_PROPS = (
    Param("window_past", "FLOAT", 0.0, "Frames before the current frame the effect reaches", min=0.0,
          max=1.0e5, unit="FRAMES", label="Past"),
    Param("window_future", "FLOAT", 0.0, "Frames after the current frame the effect reaches", min=0.0,
          max=1.0e5, unit="FRAMES", label="Future"),
)

EMIT_SOCKETS = (
    _S("emit_color", "COLOR", (1.0, 1.0, 1.0), label="Emit Color",
       doc="Unlinked: the program's own colour; linked: the colour of every emitted fragment"),
    _S("coverage_factor", "FLOAT", 1.0, label="Coverage", min=0.0, max=1.0, unit="FACTOR",
       doc="Multiplies each emitted fragment's coverage"),
)

def _socket_from_param(p: Param) -> Socket:
    return Socket(p.name, p.kind, p.default, p.doc, label=p.label or p.name.replace("_", " ").title(),
                  min=p.min, max=p.max, unit=p.unit)


def is_socket_param(p: Param) -> bool:
    """Is this effect parameter a (linkable) socket on its node, rather than a node setting?"""
    return p.kind in FIELD_KINDS and p.per_fragment


def effect_node_type(decl: EffectDecl) -> NodeType:
    """The node of one effect type, generated from its declaration (each effect is declared once: docs/DESIGN.md §5)."""
    socks = tuple(_socket_from_param(p) for p in decl.params if is_socket_param(p))
    props = tuple(p for p in decl.params if not is_socket_param(p)) + WINDOW_PROPS
    emit = () if decl.modifies_time else EMIT_SOCKETS
    return NodeType("EFFECT_" + decl.type_id, decl.label, "EFFECT", decl.doc, inputs=socks + emit,
                    outputs=(_S("effect", EFFECT, None),), props=props, effect=decl.type_id)


def node_types() -> dict:
    """Every node type by id: the static ones and one per registered effect type (SCRIPTED included:
    the Scripted Effect node)."""
    out = {t.type_id: t for t in STATIC_NODE_TYPES}
    for decl in effect_types():
        t = effect_node_type(decl)
        out[t.type_id] = t
    return out


def get_node_type(type_id: str) -> NodeType:
    try:
        return node_types()[type_id]
    except KeyError:
        raise KeyError(f"unknown node type '{type_id}'") from None


# ---------------------------------------------------------------------------------------------
# The graph description (what engine/nodes.py reads from Blender, or a test writes by hand)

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


# ---------------------------------------------------------------------------------------------
# The compiler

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
