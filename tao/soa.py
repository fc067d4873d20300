"""Struct-of-arrays containers for trace segments and fragments (DESIGN.md §3-4).

Every field is a numpy array with the same leading length n.  They are plain data: the kernel fills
Segments, resampling turns them into Fragments, and effect programs read Fragments.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np


class SkippedAttributeError(RuntimeError):
    """A field was read that its producer was asked not to compute (make_fragments(attributes=...),
    trace_object(end_attributes=False))."""


class SkippedAttribute:
    """Stands in for a field its producer was asked to leave out: a Fragments attribute that
    make_fragments(attributes=...) did not compute, or the end barycentrics and depths of Segments
    traced with end_attributes=False.  `message` says what was left out and how to get it.

    Reading its values in any way (numpy conversion, a ufunc or numpy function, arithmetic,
    comparison, len, shape, dtype, iteration, truth, writing into it) raises SkippedAttributeError
    naming the attribute, so a program that needs it fails at once instead of reading garbage.
    Indexing gives the same stand-in, so take() keeps the field skipped, and
    np.concatenate of stand-ins of one name (concat()) gives one; nbytes is 0.  Assigning a
    real array to the field (frags.normal = ...) replaces it as usual."""

    __slots__ = ("name", "message")
    nbytes = 0

    def __init__(self, name: str, message: str | None = None):
        self.name = name
        self.message = message or f"'{name}' was not computed (its producer was asked to leave it out)"

    def _fail(self, *_args, **_kwargs):
        raise SkippedAttributeError(self.message)

    def __getitem__(self, index):
        return self

    def __array_function__(self, func, types, args, kwargs):
        if func is np.concatenate and args and all(
                isinstance(x, SkippedAttribute) and x.name == self.name for x in args[0]):
            return self
        self._fail()

    def __getattr__(self, attr):
        # every other array attribute or method (.shape, .sum, .astype, ...); special names are
        # looked up on the type, and probes for optional protocols must see them missing
        if attr.startswith("__"):
            raise AttributeError(attr)
        self._fail()

    def __repr__(self):
        return f"SkippedAttribute({self.name!r})"

    __hash__ = None


for _op in ("array", "array_ufunc", "len", "iter", "bool", "setitem", "contains", "float", "int", "index",
            "eq", "ne", "lt", "le", "gt", "ge", "neg", "pos", "abs", "invert",
            "add", "sub", "mul", "truediv", "floordiv", "mod", "pow", "matmul", "and", "or", "xor",
            "lshift", "rshift", "divmod",
            "radd", "rsub", "rmul", "rtruediv", "rfloordiv", "rmod", "rpow", "rmatmul", "rand", "ror",
            "rxor", "rlshift", "rrshift", "rdivmod",
            "iadd", "isub", "imul", "itruediv", "ifloordiv", "imod", "ipow", "imatmul", "iand", "ior",
            "ixor"):
    setattr(SkippedAttribute, f"__{_op}__", SkippedAttribute._fail)
del _op


def take_rows(container, index):
    """container.take_lazy(index) where it has one (the fields copied as they are read), else
    container.take(index): for a reader that reads a few fields of the rows and keeps nothing."""
    lazy = getattr(container, "take_lazy", None)
    return lazy(index) if lazy is not None else container.take(index)


def _field_names(cls) -> frozenset:
    names = cls.__dict__.get("_FIELD_NAMES")
    if names is None:
        names = frozenset(f.name for f in fields(cls))
        cls._FIELD_NAMES = names
    return names


class _SoA:
    def __len__(self) -> int:
        return int(getattr(self, fields(self)[0].name).shape[0])

    def take(self, index):
        """A new container holding the rows selected by index (a boolean mask or integer array)."""
        return type(self)(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    def take_lazy(self, index):
        """take(index) whose fields are copied when first read: a reader of a few fields (SHADE reads
        the fragments' geometry, not their trace bookkeeping) copies only those.  The same values as
        take(index), provided the source's fields are not changed while the result is in use; taking
        from such a result again keeps one index into the first source."""
        lazy = self.__dict__.get("_lazy")
        if isinstance(index, slice):
            if lazy is None:
                return self.take(index)         # views: nothing to save
        else:
            index = np.asarray(index)
            if index.dtype == bool:
                index = np.flatnonzero(index)
        new = object.__new__(type(self))
        if lazy is None:
            new.__dict__["_lazy"] = (self, index)
            return new
        base, first = lazy
        new.__dict__["_lazy"] = (base, first[index])
        # the fields read (or assigned) here already: taken from here
        for name, val in self.__dict__.items():
            if name != "_lazy":
                new.__dict__[name] = val[index]
        return new

    def __getattr__(self, name):
        # reached only for an attribute normal lookup did not find: a field take_lazy has not copied yet
        lazy = self.__dict__.get("_lazy")
        if lazy is None or name not in _field_names(type(self)):
            raise AttributeError(name)
        base, index = lazy
        val = getattr(base, name)[index]
        self.__dict__[name] = val
        return val

    @classmethod
    def concat(cls, parts):
        parts = list(parts)
        if not parts:
            return cls.empty(0)
        return cls(**{f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(cls)})

    def nbytes(self) -> int:
        return int(sum(getattr(self, f.name).nbytes for f in fields(self)))


# Crossing kinds: how a segment starts or ends.
CROSS_SAMPLE = 0   # at a TAO sample time (tau = 0 or 1): continues on the same face in the next interval;
                   # with edge >= 0 the ray lies exactly on that edge at the sample time
CROSS_EDGE = 1     # at a root of an edge quadratic: continues on the face across that edge; with
                   # edge = -1 the ray passes exactly through a vertex (continues on a face of its fan)
CROSS_WINDOW = 2   # clipped by the requested time window or by the near plane: the trace is cut there


@dataclass
class Segments(_SoA):
    """Trace segments: maximal time intervals during which a pixel sample's ray is inside one TVE.

    sample      (n,) int64   pixel sample index (see Camera.sample_positions)
    obj         (n,) int32   object index in the scene
    face        (n,) int32   face index within the object
    interval    (n,) int32   TAO interval i of the start: [t_i, t_{i+1}]
    interval1   (n,) int32   TAO interval of the end (>= interval).  A segment spans several intervals
                             when the ray stays inside the same face across sample times (the kernel
                             merges those CROSS_SAMPLE continuations: one segment instead of one per
                             interval); interval1 == interval otherwise
    tau0, tau1  (n,) float64 local parameter in [0, 1] at the ends, tau0 in `interval`, tau1 in
                             `interval1` (exact roots, abutting exactly)
    t0, t1      (n,) float64 absolute times in frames: t_i + tau * (t_{i+1} - t_i)
    bary0, bary1 (n, 3) float64 barycentrics at the ends
    depth0, depth1 (n,) float64 planar camera depth at the ends
                             (these four are SkippedAttribute stand-ins when the trace ran with
                             end_attributes=False: fragments compute theirs from the edge functions)
    facing      (n,) int8    +1 front-facing, -1 back-facing (sign of the edge-function sum)
    kind0, kind1 (n,) int8   CROSS_* of the start and of the end
    edge0, edge1 (n,) int32  object edge index crossed at the start / end, -1 if not an edge crossing
    trace       (n,) int64   connected-trace id (segments meeting at the same crossing share it); -1 unset
    """

    sample: np.ndarray
    obj: np.ndarray
    face: np.ndarray
    interval: np.ndarray
    interval1: np.ndarray
    tau0: np.ndarray
    tau1: np.ndarray
    t0: np.ndarray
    t1: np.ndarray
    bary0: np.ndarray
    bary1: np.ndarray
    depth0: np.ndarray
    depth1: np.ndarray
    facing: np.ndarray
    kind0: np.ndarray
    kind1: np.ndarray
    edge0: np.ndarray
    edge1: np.ndarray
    trace: np.ndarray

    @classmethod
    def empty(cls, n: int = 0) -> "Segments":
        f8, i4 = np.float64, np.int32
        return cls(sample=np.zeros(n, np.int64), obj=np.zeros(n, i4), face=np.zeros(n, i4),
                   interval=np.zeros(n, i4), interval1=np.zeros(n, i4), tau0=np.zeros(n, f8), tau1=np.zeros(n, f8),
                   t0=np.zeros(n, f8), t1=np.zeros(n, f8), bary0=np.zeros((n, 3), f8),
                   bary1=np.zeros((n, 3), f8), depth0=np.zeros(n, f8), depth1=np.zeros(n, f8),
                   facing=np.zeros(n, np.int8), kind0=np.zeros(n, np.int8), kind1=np.zeros(n, np.int8),
                   edge0=np.full(n, -1, i4), edge1=np.full(n, -1, i4), trace=np.full(n, -1, np.int64))


@dataclass
class Fragments(_SoA):
    """Trace fragments: segments resampled on the scene-wide time grid of spacing dt (DESIGN.md §4).

    A fragment is the part of one segment inside one time bin [k*dt, (k+1)*dt), further cut where
    the segment's visibility changes (or, for lean objects, one whole visible or hidden part of the
    segment); its time is the midpoint of that part and its duration the part's length.  Nothing is
    deleted: effects decide.

    position, normal, uv and velocity are optional (tao.fragments.make_fragments(attributes=...),
    default all): one left out is a tao.fragments.SkippedAttribute, not an array.  Reading its values
    in any way raises SkippedAttributeError naming it; take() and concat() keep it skipped (indexing
    gives the stand-in back) and it counts 0 in nbytes().  The other fields are always arrays.

    sample      (n,) int64   pixel sample index
    obj         (n,) int32   object index
    face        (n,) int32   face index
    segment     (n,) int64   index of the source segment
    trace       (n,) int64   connected-trace id
    bin         (n,) int64   time bin k
    time        (n,) float64 fragment time (frames)
    duration    (n,) float64 length of time it stands for (frames)
    bary        (n, 3) float64 barycentrics at `time`, exact from the edge functions
    depth       (n,) float64 planar camera depth
    position    (n, 3) float64 world position
    normal      (n, 3) float64 world unit shading normal (interpolated, or geometric when flat)
    uv          (n, 2) float64 UV (0 when the object has none)
    velocity    (n, 3) float64 world velocity in units per frame (from the TAO samples)
    facing      (n,) int8    +1 front, -1 back
    visible     (n,) bool    the nearest surface of its pixel sample over its whole time span, across
                             objects (tao.visibility: segments are cut where the nearest surface
                             changes, so the visible fragments of a sample tile exactly the time some
                             surface covers it); after a time modifier, per time bin (mark_visible)
    """

    sample: np.ndarray
    obj: np.ndarray
    face: np.ndarray
    segment: np.ndarray
    trace: np.ndarray
    bin: np.ndarray
    time: np.ndarray
    duration: np.ndarray
    bary: np.ndarray
    depth: np.ndarray
    position: np.ndarray
    normal: np.ndarray
    uv: np.ndarray
    velocity: np.ndarray
    facing: np.ndarray
    visible: np.ndarray

    @classmethod
    def empty(cls, n: int = 0) -> "Fragments":
        f8 = np.float64
        return cls(sample=np.zeros(n, np.int64), obj=np.zeros(n, np.int32), face=np.zeros(n, np.int32),
                   segment=np.zeros(n, np.int64), trace=np.zeros(n, np.int64), bin=np.zeros(n, np.int64),
                   time=np.zeros(n, f8), duration=np.zeros(n, f8), bary=np.zeros((n, 3), f8),
                   depth=np.zeros(n, f8), position=np.zeros((n, 3), f8), normal=np.zeros((n, 3), f8),
                   uv=np.zeros((n, 2), f8), velocity=np.zeros((n, 3), f8), facing=np.zeros(n, np.int8),
                   visible=np.zeros(n, bool))
