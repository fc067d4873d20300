"""The effect program API (DESIGN.md §5).

An effect program receives the fragments of one object (tao.soa.Fragments, a struct of numpy
arrays) plus an EffectContext and returns Emitted: which fragments it emits, with what color,
coverage and depth.  Programs are vectorised over fragments.

Each effect type is declared once (EffectDecl with its Params).  That declaration is the single
source for the Blender properties, the panel layout and the node sockets (ui/ generates them), and
for parameter validation here.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Optional

import numpy as np


class EffectParamError(ValueError):
    """A parameter value outside its declared type or range; the message names effect and parameter
    (also kept as .effect and .param, so a node compiler can point at the socket)."""

    def __init__(self, message: str, effect: str = "", param: str = ""):
        super().__init__(message)
        self.effect = effect
        self.param = param


# Parameter kinds a node field can drive: a linked socket arrives as one value per fragment.
PER_FRAGMENT_KINDS = ("FLOAT", "COLOR", "VECTOR")


@dataclass(frozen=True)
class Param:
    """One declared effect parameter.

    kind: 'FLOAT', 'INT', 'BOOL', 'ENUM', 'COLOR' (RGB), 'VECTOR' (3 floats), 'CURVE' (list of
    (x, y) control points), 'INT_LIST' (e.g. seed vertex indices), 'STRING', 'IMAGE' (texture path
    or None).  min/max bound FLOAT and INT (and every component of COLOR/VECTOR); items lists the
    stable ENUM identifiers as (identifier, label, description).

    per_fragment: the program accepts one value per input fragment for this parameter (a (n,) array
    for FLOAT, (n, 3) for COLOR/VECTOR; that is what a linked node socket delivers).  True by default
    for FLOAT/COLOR/VECTOR; declare False where the value cannot vary per fragment because it sets
    times shared by all fragments (the instant, the strobe times, the sampled range).  Always False
    for the other kinds.
    """

    name: str
    kind: str
    default: Any
    doc: str
    min: Optional[float] = None
    max: Optional[float] = None
    unit: str = ""          # '', 'FRAMES', 'PIXELS', 'LENGTH', 'ANGLE', 'FACTOR'
    items: tuple = ()
    label: str = ""
    per_fragment: bool = True

    def __post_init__(self):
        if self.kind not in PER_FRAGMENT_KINDS and self.per_fragment:
            object.__setattr__(self, "per_fragment", False)

    def is_array(self, value) -> bool:
        """Is value a per-fragment array for this parameter (rather than one value)?"""
        if self.kind not in PER_FRAGMENT_KINDS or isinstance(value, (str, bytes)):
            return False
        try:
            nd = np.ndim(value)
        except (TypeError, ValueError):
            return False
        return nd >= (1 if self.kind == "FLOAT" else 2)

    def validate(self, effect: str, value, n: Optional[int] = None):
        """Return value converted to its canonical Python type, or raise EffectParamError.

        A per-fragment array (see per_fragment) comes back as a float64 array, checked for shape
        ((n,) or (n, 3) when n, the number of input fragments, is given), finiteness and range per
        element; the first offending fragment is named."""
        k = self.kind

        def bad(msg):
            raise EffectParamError(f"effect '{effect}', parameter '{self.name}': {msg}", effect, self.name)

        if self.is_array(value):
            return self._validate_array(value, n, bad)

        lo, hi = self._bounds()

        def check_range(x):
            # a Python int of any size (INT, INT_LIST) is finite; np.isfinite does not take big ones
            if not isinstance(x, (int, np.integer)) and not np.isfinite(x):
                bad(f"must be finite, got {x}")
            if lo is not None and x < lo:
                bad(f"must be >= {self.min}, got {x}")
            if hi is not None and x > hi:
                bad(f"must be <= {self.max}, got {x}")

        if k == "FLOAT":
            try:
                x = float(value)
            except (TypeError, ValueError):
                bad(f"must be a number, got {value!r}")
            check_range(x)
            return x
        if k == "INT":
            try:
                ok = not isinstance(value, bool) and int(value) == value
            except (TypeError, ValueError, OverflowError):
                ok = False
            if not ok:
                bad(f"must be an integer, got {value!r}")
            x = int(value)
            check_range(x)
            return x
        if k == "BOOL":
            if isinstance(value, (bool, np.bool_)) or (isinstance(value, (int, np.integer)) and value in (0, 1)):
                return bool(value)
            bad(f"must be True or False, got {value!r}")
        if k == "ENUM":
            ids = [it[0] for it in self.items]
            if value not in ids:
                bad(f"must be one of {ids}, got {value!r}")
            return value
        if k in ("COLOR", "VECTOR"):
            v = np.asarray(value, dtype=np.float64).ravel()
            if v.shape != (3,):
                bad(f"must have 3 components, got {value!r}")
            for x in v:
                check_range(float(x))
            return tuple(float(x) for x in v)
        if k == "CURVE":
            pts = np.asarray(value, dtype=np.float64)
            if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 1:
                bad("must be a list of (x, y) control points")
            if not np.all(np.isfinite(pts)):
                bad("control points must be finite")
            if pts.shape[0] > 1 and not np.all(np.diff(pts[:, 0]) >= 0):
                bad("control points must be sorted by x")
            # Curves live on the normalised domain x in [0, 1]; min/max bound the y values.
            if pts[:, 0].min() < 0.0 or pts[:, 0].max() > 1.0:
                bad(f"control point x must lie in [0, 1], got {pts[:, 0].min()}..{pts[:, 0].max()}")
            for y in pts[:, 1]:
                check_range(float(y))
            return tuple((float(a), float(b)) for a, b in pts)
        if k == "INT_LIST":
            try:
                items = tuple(value)
            except TypeError:
                bad(f"must be a list of integers, got {value!r}")
            out = []
            for x in items:
                if isinstance(x, bool) or not isinstance(x, (int, np.integer, float, np.floating)) or int(x) != x:
                    bad(f"must be a list of integers, got element {x!r}")
                check_range(int(x))
                out.append(int(x))
            return tuple(out)
        if k in ("STRING", "IMAGE"):
            return "" if value is None else str(value)
        bad(f"unknown parameter kind {k!r}")

    def _bounds(self):
        """(min, max) as compared: for the float kinds, widened to the float32 value Blender stores
        for the bound (a FloatProperty with min=1e-6 holds 9.99999997e-07 at its slider's minimum), so
        whatever the UI can set is accepted."""
        lo, hi = self.min, self.max
        if self.kind in ("FLOAT", "COLOR", "VECTOR", "CURVE"):
            if lo is not None:
                lo = min(float(lo), float(np.float32(lo)))
            if hi is not None:
                hi = max(float(hi), float(np.float32(hi)))
        return lo, hi

    def _validate_array(self, value, n, bad):
        if not self.per_fragment:
            bad("cannot vary per fragment (it sets times shared by all fragments); give one value, "
                "not an array")
        try:
            v = np.array(value, dtype=np.float64)
        except (TypeError, ValueError):
            bad("per-fragment values must be numbers")
        want = "(n,)" if self.kind == "FLOAT" else "(n, 3)"
        ok = v.ndim == 1 if self.kind == "FLOAT" else (v.ndim == 2 and v.shape[1] == 3)
        if not ok or (n is not None and v.shape[0] != n):
            bad(f"per-fragment values must have shape {want.replace('n', str(n)) if n is not None else want}"
                f" (one per input fragment), got {v.shape}")
        flat = v.reshape(v.shape[0], -1)

        def first(mask, what):
            i, c = np.argwhere(mask)[0]
            comp = f", component {c}" if flat.shape[1] > 1 else ""
            bad(f"{what}, got {flat[i, c]} at fragment {i}{comp}")

        fin = np.isfinite(flat)
        if not fin.all():
            first(~fin, "must be finite")
        lo, hi = self._bounds()
        if lo is not None and (flat < lo).any():
            first(flat < lo, f"must be >= {self.min}")
        if hi is not None and (flat > hi).any():
            first(flat > hi, f"must be <= {self.max}")
        v.setflags(write=False)
        return v


@dataclass
class EffectContext:
    """What an effect program may read besides the fragments.

    current_time  the frame being rendered (float frames)
    window        (start, end) absolute time range of this effect: current - past .. current + future
    params        validated parameter values by name
    shade         callable(fragments) -> (n, 3) scene-linear RGB: the object's SHADE
    camera        tao.camera.Camera
    seeds         callable(times (m,)) -> (m, k, 3) world positions of the object's k seed points at
                  those times (for speed lines), or None
    textures      callable(name, uv (n, 2)) -> (n, 3 or 4) for image inputs, or None
    dt            trace sampling distance (frames)
    obj_index     object index
    rng_seed      deterministic seed for this object and effect
    extra         free-form read-only data (e.g. object info) for scripted programs
    """

    current_time: float
    window: tuple
    params: dict
    shade: Callable
    camera: Any = None
    seeds: Optional[Callable] = None
    textures: Optional[Callable] = None
    dt: float = 0.1
    obj_index: int = 0
    rng_seed: int = 0
    extra: dict = field(default_factory=dict)


@dataclass
class EmitInputs:
    """What an EffectDecl.emits declaration may read: the same values its program's EffectContext
    gets, without the fragments.

    current_time  the frame being rendered (float frames)
    window        (start, end) absolute window of the effect (effects.windows.effect_window)
    camera        tao.camera.Camera (pixel rectangles are in its pixels)
    dt            trace sampling distance (frames)
    motion        the object's tao.motion.MotionData
    seeds         the object's seeds for this effect (effects.seeds.SeedFn) when its parameters have
                  a seed_mode, else None
    """

    current_time: float
    window: tuple
    camera: Any
    dt: float
    motion: Any = None
    seeds: Optional[Callable] = None


@dataclass
class Emitted:
    """What an effect program returns: one row per emitted fragment.

    index     (m,) int64 index into the input fragments (the pixel sample is taken from there)
    color     (m, 3) float64 scene-linear RGB (not premultiplied)
    coverage  (m,) float64 in [0, 1]
    depth     (m,) float64 depth used for front-to-back compositing
    """

    index: np.ndarray
    color: np.ndarray
    coverage: np.ndarray
    depth: np.ndarray

    @classmethod
    def empty(cls) -> "Emitted":
        return cls(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0), np.zeros(0))


@dataclass(frozen=True)
class EffectDecl:
    """The single declaration of one effect type.

    type_id   stable identifier ('INSTANT', 'MOTION_BLUR', 'SPEED_LINES', 'STROBOSCOPIC', 'TIME_SHIFT',
              or a registered custom id)
    label     UI label; doc one-line description
    params    tuple of Param
    program   callable(fragments, ctx) -> Emitted; a *modifier* (Time Shift) instead returns new
              Fragments and has modifies_time = True
    layer     name of its render pass / layer
    reads     the optional fragment attributes its program reads (of tao.fragments.ATTRIBUTES:
              position, normal, uv, velocity), so the renderer computes only those
              (make_fragments(attributes=...)): None (the default, and the safe choice for a
              program one cannot read through, such as a user's) for all of them; a collection of
              names; or callable(params, shade_reads) -> collection of names, for a program whose
              needs depend on its resolved parameters and on what ctx.shade reads for the object's
              material (shade_reads, e.g. nothing for an emission-only material; see
              effects.builtin.shade_reads).  Time, duration, bary, depth, facing, visible and the
              segment fields are always there.  A program that reads an attribute left out gets a
              tao.fragments.SkippedAttributeError naming it, never garbage; a time modifier's output
              carries the same attributes, and the effects after it read those.
    motion_relative_to  the frame of reference an entry of this type uses when its own setting is
              'AUTO' (effects.scene.EffectInstance.relative_to; RELATIVE_TO lists the choices):
              'WORLD' (the paper: trails where the object was in the world, seen from the current
              camera) or 'CAMERA' (motion relative to the moving camera, what a camera's shutter
              records: Motion Blur's default).
    emits     where on the screen and when the program can emit (effects.need): None (the default,
              and what a program one cannot read through should keep) means it may read any of the
              object's fragments, so the object is traced everywhere over all its windows, as
              before; else callable(params, inputs: EmitInputs) -> a list of (t_lo, t_hi, rects):
              every fragment it emits has its time in some [t_lo, t_hi] and its pixel sample inside
              one of that entry's rects, an (m, 4) array of half-open pixel rectangles (x0, y0, x1,
              y1) (row 0 at the bottom), or None for anywhere the object is; and it reads no other
              fragments than the ones it emits and those of the same pixel sample in the same time
              bins (visibility).  Conservative: a region too large only costs tracing time, one
              too small loses what the program would have emitted there.  An empty list: it emits
              nothing.  The renderer then traces the object only where some effect (of any
              object) needs it (effects.need.trace_plan).
    spans     True when the program's result does not depend on how a surface's time is cut into
              fragments, as long as the attributes it and SHADE read do not change along a
              fragment: it integrates its weights in closed form over [time - duration/2,
              time + duration/2] and finds instants by containment (effects.builtin.fragments_at).
              False (the default, and what a program one cannot read through should keep): it is
              given fragments no longer than one time bin of dt.  An object whose effects all span,
              share one window and read no attribute (an emission-only material without texture)
              gets lean fragments: one per visible or hidden part of a trace segment (DESIGN.md §4).
    faces     which of the object's fragments in its window the program can emit from: None (the
              default) any; else callable(params, inputs: EmitInputs) -> (faces, visible_only) or
              (faces, visible_only, instants): faces a bool (n_faces,) array (None: every face)
              such that no fragment of another face is emitted, visible_only True when only
              visible fragments are (the program reads the others for nothing), instants the
              times (None: any) one of which every fragment it reads holds (Instant, the strobe
              copies).  Conservative like emits.  When every effect of an
              object declares what it reads (Time Shift and programs of one's own: never), the
              renderer makes no fragments of the parts of traces none of them reads (they still
              count for visibility; effects.render._piece_readers).
    """

    type_id: str
    label: str
    doc: str
    params: tuple
    program: Callable
    layer: str
    modifies_time: bool = False
    reads: Any = None
    motion_relative_to: str = "WORLD"
    emits: Any = None
    spans: bool = False
    faces: Any = None

    def param(self, name: str) -> Param:
        for p in self.params:
            if p.name == name:
                return p
        raise KeyError(f"effect '{self.type_id}' has no parameter '{name}'")

    def fragment_reads(self, params: dict, shade_reads=None) -> frozenset:
        """The optional fragment attributes this effect's program reads with the resolved `params`,
        given what the object's SHADE reads (shade_reads; None: all attributes).  Names are checked."""
        from ..tao.fragments import ATTRIBUTES   # here, not at import: numba stays out of add-on start-up
        everything = frozenset(ATTRIBUTES)
        if self.reads is None:
            return everything
        r = self.reads
        if callable(r):
            r = r(params, everything if shade_reads is None else frozenset(shade_reads))
        names = frozenset((r,) if isinstance(r, str) else r)
        unknown = sorted(str(x) for x in names - everything)
        if unknown:
            raise ValueError(f"effect '{self.type_id}': reads names unknown fragment attribute(s) "
                             f"{', '.join(map(repr, unknown))}; the optional ones are {', '.join(ATTRIBUTES)}")
        return names

    def resolve(self, values: dict | None, n: Optional[int] = None) -> dict:
        """Defaults filled in, every value validated; unknown names are an error.  Per-fragment arrays
        (Param.per_fragment) are allowed; given n, the number of input fragments, their length must be n."""
        values = dict(values or {})
        unknown = set(values) - {p.name for p in self.params}
        if unknown:
            raise EffectParamError(f"effect '{self.type_id}': unknown parameter(s) {sorted(unknown)}", self.type_id)
        return {p.name: p.validate(self.type_id, values.get(p.name, p.default), n) for p in self.params}


# Choices of EffectInstance.relative_to (identifier, label, description): the frame of reference an
# effect sees the object's motion in.  ui/properties.py makes the entry's enum from these.
RELATIVE_TO = (
    ("AUTO", "Effect Default", "Camera for Motion Blur (what a camera's shutter records), World for "
                               "the other effects (trails stay where the object was in the world)"),
    ("CAMERA", "Camera", "Motion relative to the camera: each sample is placed where it was seen from "
                         "the camera at that time (a moving camera blurs a world-static object and "
                         "keeps an object it carries sharp), as Cycles' motion blur"),
    ("WORLD", "World", "Motion in the world, seen from the current camera (the paper's trails): camera "
                       "motion during the window is ignored"),
)


def relative_to(inst) -> str:
    """'CAMERA' or 'WORLD': the frame of reference of one effect instance (its relative_to, 'AUTO'
    resolved by its declaration's motion_relative_to)."""
    value = getattr(inst, "relative_to", "AUTO") or "AUTO"
    if value == "AUTO":
        value = get_effect(inst.type_id).motion_relative_to
    if value not in ("CAMERA", "WORLD"):
        raise EffectParamError(f"effect '{getattr(inst, 'name', '') or inst.type_id}': Motion Relative to must be "
                               f"one of {[r[0] for r in RELATIVE_TO]}, got {value!r}", inst.type_id, "relative_to")
    return value


_REGISTRY: dict = {}


def register_effect(decl: EffectDecl) -> EffectDecl:
    """Register an effect type (built-ins and other add-ons use this).  Re-registering an id replaces it."""
    if not isinstance(decl, EffectDecl):
        raise TypeError("register_effect expects an EffectDecl")
    _REGISTRY[decl.type_id] = decl
    return decl


def unregister_effect(type_id: str) -> None:
    _REGISTRY.pop(type_id, None)


def get_effect(type_id: str) -> EffectDecl:
    try:
        return _REGISTRY[type_id]
    except KeyError:
        raise KeyError(f"unknown effect type '{type_id}'; known: {sorted(_REGISTRY)}") from None


def effect_types() -> list:
    """All registered declarations, built-ins first in their declared order."""
    return list(_REGISTRY.values())
