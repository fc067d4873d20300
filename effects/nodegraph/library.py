"""The node library (DESIGN.md §5): every node type and its vectorised evaluator (inputs, math, vector
math, map range, mix, compare, curves, ramps, noise, images, shading), and one node per registered
effect type, generated from its EffectDecl."""
from __future__ import annotations

import numpy as np

from .. import builtin  # noqa: F401  (registers the built-in effect types node_types() lists)
from .. import curves, noise
from ..api import EffectDecl, Param, effect_types
from .types import EFFECT, FIELD_KINDS, NodeGraphError, NodeType, Socket, _f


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
