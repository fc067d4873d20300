"""Shadows: occlusion rays from shaded points toward every light (DESIGN.md §5 "Shadows").

A fragment is shadowed by the scene as it was at the fragment's time, within the TAO's sampling:
its time is snapped to the nearest of the scene's sample times (the union of every object's TAO
times and the current frame), and every object is posed there by the same piecewise-linear motion
the kernel traces (held beyond an object's sampled range, so an object without effects stays as it
is at the current frame).  The shaded point itself is posed there too, from its face and
barycentrics, so the ray starts exactly on the surface the occluders are built from and a moving
object shadows itself as it was, without acne from the gap between the fragment's own time and the
snapped one.  One Embree scene per snapped time actually asked for is built once per render and
kept (least recently used first out, within a bound on triangles held).

Embree works in float32 on camera-relative geometry (effects/instant.py does the same for primary
rays).  Ray origins are offset along the triangle's geometric normal, to the side of the ray, by a
bound on how far the float32 triangle and the float32 origin can lie from the float64 point (pbrt-v4
"Offset ray origin": the error bound dotted with |n|), here SELF_ERROR x 2^-24 x sum_i b_i |v_i|
(camera-relative vertices v_i, barycentrics b_i), and by at least MIN_OFFSET x the scene's extent.

Soft shadows: a light with a size is sampled at `samples` points per pixel sample on a stratified
grid (m x m strata, m = ceil(sqrt(samples))), each point shifted within its stratum per fragment by
a hash of its pixel sample, the light and its time (deterministic, the same in every band).  The
fragments of one pixel sample that one SHADE call gets (a blur's or trail's fragments over time,
which the effect blends) share the strata (share_strata): with F of them each casts ceil(k / F) of
the k strata, consecutive fragments in time taking runs of a spread order (strata_order), so the
pixel sample casts about k rays in all, as a Cycles pixel sample casts one per time sample; a
fragment alone (an instant image) casts all k.  The sun is sampled over the cone of its angle, point
and spot lights over the cone their sphere of `radius` subtends, or with soft_falloff (Blender's Soft
Falloff) the disk of that radius facing the point (uniform in solid angle, as Cycles samples them),
area lights over their square, rectangle, disk or ellipse (uniform in area, each ray weighted by cos
at the light x cos at the surface / distance^2).  The fragment's visibility is the fraction of its
rays that reach the light (for point and spot lights weighted by cos at the surface; a spot with a
radius also takes its cone per ray, from the ray's point of the light: cone_per_ray); SHADE
multiplies the light's small-source contribution by it (exact for hard shadows; for a soft one it
takes the shadowed fraction as the same for every lobe).
For an area light the factor is the sampled irradiance through the unblocked rays over the
small-source irradiance from its centre, so a large or near area light gets its true (near-field)
irradiance, not only its shadow.  A light of size 0 casts one ray to its centre (a hard shadow).

Pilot rays (pilot_strata): with 16 or more samples, a checkerboard of 8 strata spread over the
light is cast first; a fragment whose pilots agree (the light wholly seen or wholly hidden, most
fragments) takes that for every stratum, and only the others (in a penumbra) cast the rest.  This is
exact wherever an occluder's outline that crosses the light also covers a pilot; it can miss an
outline that clips only the gap between neighbouring pilots, so at the outer edge of a penumbra a
fragment may read fully lit where the full grid would read slightly shadowed (measured against
Cycles in tests/test_cycles_shadows.py).  It halves the rays of a soft light on a typical frame.
"""
from __future__ import annotations

import math
import threading
import time as _time
from collections import OrderedDict

import numpy as np

from ..tao.fragments import interpolate_positions
from .shadowrays import group_rows, hard_rays, snap_indices, sun_rays, surface_hard_rays, surface_points
from .sorting import share_counts

SELF_ERROR = 64.0         # float32 ulps of the point's magnitude bound the origin's error (pbrt-v4 uses gamma(7))
MIN_OFFSET = 1e-7         # the smallest offset, relative to the scene's extent
MAX_TRIANGLES = 4_000_000  # triangles the cached Embree scenes may hold together
RAYS_PER_CALL = 32768     # rays made and cast at once (bounds the per-ray arrays to a few MB)
BOXED_TRIANGLES = 1 << 20  # triangles whose indices are kept as Python tuples (about 72 bytes each)
FREE_FACE_WORK = 1 << 23   # faces x occluder vertices tested for free faces per object and snap time
FREE_FACES = True          # skip the rays that free faces (_free_faces) let through whatever the scene
FREE_FACE_RAYS = 1.0 / 64  # rays a group must cast per face x occluder vertex for its free faces to be tested
_EPS32 = 2.0 ** -24


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.sqrt(np.einsum("...i,...i->...", v, v))
    with np.errstate(divide="ignore", invalid="ignore"):
        return v * np.where(n > 0, 1.0 / np.where(n > 0, n, 1.0), 0.0)[..., None]


def _frame(axis: np.ndarray):
    """Two unit vectors perpendicular to each unit `axis` (n, 3) and to each other (Duff et al.)."""
    x, y, z = axis[:, 0], axis[:, 1], axis[:, 2]
    s = np.where(z >= 0.0, 1.0, -1.0)
    a = -1.0 / (s + z)
    b = x * y * a
    e1 = np.stack([1.0 + s * x * x * a, s * b, -s * x], axis=1)
    e2 = np.stack([b, s + y * y * a, -y], axis=1)
    return e1, e2


def _float32_rays(p, ng, off, dirs, dist):
    """The rays _cast gives Embree: float32 origins (N, 3) offset by off along ng to the side each
    direction leaves by, float32 directions (N, 3) and lengths (N,) (infinite ones 3e38), and
    which rays are finite and of positive length (N,) bool; N = n k for dirs (n, k, 3)."""
    side = np.where(np.einsum("ikj,ij->ik", dirs, ng) >= 0.0, 1.0, -1.0)
    org = p[:, None, :] + (side * off[:, None])[..., None] * ng[:, None, :]
    flat_o = org.reshape(-1, 3).astype(np.float32)
    flat_d = dirs.reshape(-1, 3).astype(np.float32)
    far = dist.reshape(-1)
    far = np.where(np.isfinite(far), far, 3.0e38).astype(np.float32)
    ok = np.all(np.isfinite(flat_o), axis=1) & np.all(np.isfinite(flat_d), axis=1) & (far > 0)
    return flat_o, flat_d, far, ok


def _stream(stream: int) -> int:
    """The constant _hash_uniform adds to its keys for `stream`."""
    return (0x9E3779B97F4A7C15 * (stream + 1)) & 0xFFFFFFFFFFFFFFFF


def _hash_uniform(key: np.ndarray, stream: int) -> np.ndarray:
    """A float in [0, 1) per uint64 key (splitmix64 finaliser), independent across `stream`s."""
    z = key + np.uint64(_stream(stream))
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    return (z >> np.uint64(11)).astype(np.float64) * (1.0 / (1 << 53))


def stratified_points(n_frag: int, samples: int, keys: np.ndarray) -> np.ndarray:
    """(n_frag, m*m, 2) points in [0, 1)^2: the m x m grid of cell centres (m = ceil(sqrt(samples)))
    shifted on the torus by a per-fragment offset from `keys` (one point per stratum, always)."""
    m = max(1, int(math.ceil(math.sqrt(samples))))
    g = (np.arange(m, dtype=np.float64) + 0.5) / m
    grid = np.stack(np.meshgrid(g, g, indexing="ij"), axis=-1).reshape(-1, 2)
    shift = np.stack([_hash_uniform(keys, 0), _hash_uniform(keys, 1)], axis=1) / m
    return (grid[None, :, :] + shift[:, None, :]) % 1.0


def strata_points(strata: np.ndarray, m: int, keys: np.ndarray) -> np.ndarray:
    """(n, k, 2) points in [0, 1)^2 for the chosen strata (n, k) of the m x m grid (index i * m + j),
    each the stratum's cell centre shifted on the torus by the per-fragment offset from `keys`: the
    same points stratified_points gives those strata."""
    g = (np.arange(m, dtype=np.float64) + 0.5) / m
    shift = np.stack([_hash_uniform(keys, 0), _hash_uniform(keys, 1)], axis=1) / m
    cell = np.stack([g[strata // m], g[strata % m]], axis=-1)
    return (cell + shift[:, None, :]) % 1.0


def strata_order(k: int) -> np.ndarray:
    """The k strata in the order the fragments of one pixel sample take them (share_strata): by the
    base-2 radical inverse of their position, so consecutive runs spread over the light."""
    def radical(i):
        r, f = 0.0, 0.5
        while i:
            r += f * (i & 1)
            i >>= 1
            f *= 0.5
        return r
    return np.argsort([radical(i) for i in range(k)], kind="stable").astype(np.int64)


def share_strata(sample: np.ndarray, time: np.ndarray, k: int):
    """How the fragments of one pixel sample share a soft light's k strata: per fragment (n,) the
    number of strata it casts, ceil(k / F) for the F fragments of its pixel sample in this call
    (at least 1), and its first position in strata_order (its rank in time x that number, mod k).
    A pixel sample whose fragments a blur or trail blends then casts about k rays in all, spread
    over the light, instead of k per fragment; one fragment alone (an instant image) casts all k."""
    n = sample.shape[0]
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    # ranks in time within each pixel sample by np.lexsort((time, sample))'s order, in one compiled
    # pass (effects/sorting.py; tests/test_sorting.py checks it against the numpy formula)
    return share_counts(sample, time, k)


def concentric_disk(u: np.ndarray) -> np.ndarray:
    """Shirley-Chiu: [0, 1)^2 -> unit disk, area preserving and keeping strata compact."""
    a = 2.0 * u[..., 0] - 1.0
    b = 2.0 * u[..., 1] - 1.0
    big = np.abs(a) > np.abs(b)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(big, a, b)
        phi = np.where(big, (np.pi / 4) * (b / np.where(a != 0, a, 1.0)),
                       np.pi / 2 - (np.pi / 4) * (a / np.where(b != 0, b, 1.0)))
    zero = (a == 0) & (b == 0)
    r = np.where(zero, 0.0, r)
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=-1)


def cone_directions(axis: np.ndarray, cos_max: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(n, k, 3) unit directions uniform in solid angle within the cone of half-angle acos(cos_max)
    about each unit axis (n, 3); u (n, k, 2) stratified points (through the concentric disk)."""
    d = concentric_disk(u)
    r2 = np.minimum(d[..., 0] ** 2 + d[..., 1] ** 2, 1.0)
    cos_t = 1.0 - r2 * (1.0 - cos_max[:, None])
    sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t * cos_t))
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.sqrt(r2)
        s = np.where(r > 0, sin_t / np.where(r > 0, r, 1.0), 0.0)
    e1, e2 = _frame(axis)
    return (cos_t[..., None] * axis[:, None, :] + (s * d[..., 0])[..., None] * e1[:, None, :]
            + (s * d[..., 1])[..., None] * e2[:, None, :])


def light_has_size(light) -> bool:
    if light.type == "SUN":
        return float(getattr(light, "angle", 0.0)) > 0.0
    if light.type == "AREA":
        return float(light.size) > 0.0 or float(getattr(light, "size_y", 0.0)) > 0.0
    return float(light.radius) > 0.0


def _ray_size(light, samples: int) -> float:
    """What spreads a light's shadow rays with `samples` per fragment: a sun's angle or a point or
    spot light's radius for a light with a size and several samples, else 0 (one ray to the centre)."""
    if samples <= 1 or not light_has_size(light):
        return 0.0
    return float(light.angle) if light.type == "SUN" else float(getattr(light, "radius", 0.0))


def pilot_strata(k: int):
    """The strata (indices into stratified_points' k = m x m) cast first, or None to cast all at once:
    for m >= 4 the checkerboard of the sub-grid of every (m // 4)-th row and column (8 of 16 or of
    64 samples), itself spread over the whole light.  When its rays agree (all reach the light, or
    none), the others are taken to agree too and are not cast; otherwise they are cast."""
    m = int(round(math.sqrt(k)))
    if m * m != k or m < 4:
        return None
    s = m // 4
    return np.array([i * m + j for i in range(0, m, s) for j in range(0, m, s) if (i // s + j // s) % 2 == 0],
                    dtype=np.int64)


def _lex3(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """np.lexsort((c, b, a)) for integer keys (a first): one stable argsort of the keys packed into
    one integer, which numpy sorts by radix when it fits 16 bits -- the same order (a stable sort
    of an order-preserving packing)."""
    lo = [int(x.min()) for x in (a, b, c)]
    span = [int(x.max()) - m + 1 for x, m in zip((a, b, c), lo)]
    total = span[0] * span[1] * span[2]
    if total >= 1 << 62:
        return np.lexsort((c, b, a))
    key = ((a.astype(np.int64) - lo[0]) * span[1] + (b.astype(np.int64) - lo[1])) * span[2] + (c - lo[2])
    return np.argsort(key.astype(np.uint16) if total <= 1 << 16 else key, kind="stable")


def _groups(k_time: np.ndarray, obj: np.ndarray, n_strata: np.ndarray):
    """(snap time, object, strata count, positions) for each distinct triple, in increasing order of
    the three, each group's positions increasing: what looping over np.unique of each key with
    masks gives, from one stable sort instead of a pass over all fragments per group."""
    n = k_time.shape[0]
    if n == 0:
        return
    order = _lex3(k_time, obj, n_strata)
    kt, ob, ns = k_time[order], obj[order], n_strata[order]
    cut = np.flatnonzero((kt[1:] != kt[:-1]) | (ob[1:] != ob[:-1]) | (ns[1:] != ns[:-1])) + 1
    bounds = np.concatenate([[0], cut, [n]])
    for a, b in zip(bounds[:-1], bounds[1:]):
        yield kt[a], ob[a], ns[a], order[a:b]


def _thinned(times: np.ndarray, m: int, frame: float) -> np.ndarray:
    """At most m of the sorted snap times: the frame's own (exact shadows at the current frame) and
    m - 1 others evenly spaced by index over the whole range, its ends included (m >= 3)."""
    n = int(times.size)
    if n <= m:
        return times
    at = int(np.argmin(np.abs(times - frame))) if np.isfinite(frame) else 0
    if m <= 1:
        return times[at:at + 1].copy()
    keep = np.union1d(np.round(np.linspace(0, n - 1, m - 1)).astype(np.int64), [at])
    return times[keep]


class ShadowScene:
    """The scene's objects as occluders, posed at snapped sample times on demand (see the module doc).

    objects: [(obj_index, MotionData)] in world coordinates (every object of the scene, whatever its
    effects' frame of reference); origin: the camera position (geometry is given to Embree relative
    to it); frame: the current frame (always one of the snap times); samples: the strata of a light
    with a size, shared by the fragments of a pixel sample (share_strata)."""

    def __init__(self, objects, origin, frame: float, samples: int = 16, max_triangles: int | None = None):
        self.objects = [(int(i), m) for i, m in objects]
        self.by_index = {i: k for k, (i, _) in enumerate(self.objects)}
        self.origin = np.asarray(origin, dtype=np.float64)
        self.samples = max(1, int(samples))
        times = [np.array([float(frame)])] + [np.asarray(m.times, dtype=np.float64) for _, m in self.objects]
        self.times = np.unique(np.concatenate(times))
        self.max_triangles = int(MAX_TRIANGLES if max_triangles is None else max_triangles)
        # a scene per snap time, all of them within the cache: else every SHADE call, walking the
        # times in order, would rebuild each (a 122k-triangle wave sampled 60 times a frame built
        # 960 scenes a frame); the times are thinned to what fits (_thinned)
        n_tri = sum(int(m.faces.shape[0]) for _, m in self.objects)
        if n_tri and self.times.size * n_tri > self.max_triangles:
            self.times = _thinned(self.times, max(1, self.max_triangles // n_tri), float(frame))
        self._finite_times = bool(np.all(np.isfinite(self.times)))
        self._cache: OrderedDict = OrderedDict()      # time index -> (EmbreeScene, posed rel positions, n_tri)
        # two bands of rows shade at once (effects/bandpool.py): the scenes and the counts are shared
        self._lock = threading.RLock()
        self._boxed = {}            # id(faces) -> (faces, boxed faces) (_boxed_faces)
        self._free = {}             # (snap time, object, light) -> free faces or None (_free_faces)
        self._free_lock = threading.Lock()
        self._n_vertices = sum(int(m.n_vertices) for _, m in self.objects)      # the occluders' vertices
        # the objects whose faces the plane tests can take (faces x occluder vertices within
        # FREE_FACE_WORK): for none, visibility does not group its fragments for them
        self._may_free = any(int(m.faces.shape[0]) * self._n_vertices <= FREE_FACE_WORK for _, m in self.objects)
        self.n_free = 0             # fragments whose rays were known to reach the light (free faces)
        self._boxed_held = 0
        self.n_rays = 0
        self.n_mixed = 0        # fragments whose pilot rays disagreed (pilot_strata)
        self.n_scenes = 0
        self.seconds = 0.0
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
        for _, m in self.objects:
            p = np.asarray(m.positions, dtype=np.float64).reshape(-1, 3)
            p = p[np.all(np.isfinite(p), axis=1)]
            if p.size:
                lo, hi = np.minimum(lo, p.min(axis=0)), np.maximum(hi, p.max(axis=0))
        extent = float(np.linalg.norm(hi - lo)) if np.all(np.isfinite(lo)) else 1.0
        self.min_offset = MIN_OFFSET * max(extent, 1e-30)

    # -- the scenes --------------------------------------------------------------------------
    def snap(self, times: np.ndarray) -> np.ndarray:
        """Index into self.times of the nearest snap time (ties to the earlier)."""
        t = np.asarray(times, dtype=np.float64)
        if self._finite_times and self.times.size > 1:
            return snap_indices(self.times, t)      # the same, in one compiled pass
        j = np.clip(np.searchsorted(self.times, t), 1, max(1, self.times.size - 1))
        if self.times.size == 1:
            return np.zeros(t.shape, np.int64)
        left = self.times[j - 1]
        right = self.times[j]
        return np.where(t - left <= right - t, j - 1, j).astype(np.int64)

    def _boxed_faces(self, faces):
        """faces (F, 3) as an object array of F tuples of Python ints, made once per mesh, or None
        past BOXED_TRIANGLES held.  embreex's TriangleMesh copies the vertices and indices it is
        given element by element through Python indexing: a tuple of an object array and the
        Python floats of v32.astype(object) (each float32 value exactly) are read several times
        faster than numpy scalars, for the same float32 triangles (tests/test_shadow_kernels.py).
        Called under the lock; the tuples share one int per vertex."""
        key = id(faces)
        hit = self._boxed.get(key)
        if hit is not None and hit[0] is faces:
            return hit[1]
        f = np.asarray(faces)
        if (f.ndim != 2 or f.shape[1] != 3 or f.dtype.kind not in "iu" or self._boxed_held + f.shape[0] > BOXED_TRIANGLES
                or (f.size and int(f.min()) < 0)):
            return None
        ints = list(range(int(f.max()) + 1)) if f.size else []
        boxed = np.empty(f.shape[0], object)
        boxed[:] = [(ints[a], ints[b], ints[c]) for a, b, c in f.tolist()]
        self._boxed[key] = (faces, boxed)
        self._boxed_held += f.shape[0]
        return boxed

    def _scene(self, k: int):
        with self._lock:
            return self._scene_locked(k)

    def _scene_locked(self, k: int):
        hit = self._cache.get(k)
        if hit is not None:
            self._cache.move_to_end(k)
            return hit
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        t = float(self.times[k])
        scene = rtcore_scene.EmbreeScene(robust=True)
        posed = []
        n_tri = 0
        for _, motion in self.objects:
            p = np.asarray(interpolate_positions(motion, np.array([t])), dtype=np.float64)[0] - self.origin
            posed.append(p)
            if motion.faces.shape[0] and np.all(np.isfinite(p)):
                # the vertices and their indices: the same float32 triangles as the soup below,
                # built in about 0.6x the time (embreex copies a soup triangle by triangle)
                v32 = p.astype(np.float32)
                boxed = self._boxed_faces(motion.faces)
                if boxed is None:
                    TriangleMesh(scene, v32, np.ascontiguousarray(motion.faces, dtype=np.int32))
                else:
                    TriangleMesh(scene, v32.astype(object), boxed)
                n_tri += int(motion.faces.shape[0])
                continue
            tri = p[motion.faces]
            ok = np.all(np.isfinite(tri), axis=(1, 2))
            if ok.any():
                TriangleMesh(scene, tri[ok].astype(np.float32))
                n_tri += int(ok.sum())
        # committed here, once (Embree builds the scene at its first query; two threads may query it)
        scene.run(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32), query="OCCLUDED")
        entry = (scene, posed, n_tri)
        self._cache[k] = entry
        self.n_scenes += 1
        held = sum(e[2] for e in self._cache.values())
        while held > self.max_triangles and len(self._cache) > 1:
            _, old = self._cache.popitem(last=False)
            held -= old[2]
        return entry

    # -- the rays ----------------------------------------------------------------------------
    def cone_per_ray(self, light) -> bool:
        """True when `light` is a spot with a radius and several rays per fragment: visibility then
        includes its cone, per ray (SHADE leaves it out of the small-source contribution)."""
        return light.type == "SPOT" and float(light.radius) > 0.0 and self.samples > 1

    def visibility(self, frags, light_index: int, light, mask=None, normals=None) -> np.ndarray:
        """(n,) factor on `light`'s small-source contribution for each fragment (1 where mask is
        False): the fraction of the light that reaches it; for an area light with a size and given
        the (n, 3) shading normals, the sampled irradiance through the unblocked part over the
        small-source one (the near field of a large light included, so it may exceed 1); for a
        spot light with cone_per_ray, the mean over its rays of unblocked x the cone seen from the
        ray's point of the light (the centre's cone for a fragment with no occluders here)."""
        t0 = _time.perf_counter()
        n = len(frags)
        vis = np.ones(n)
        idx = np.arange(n) if mask is None else np.flatnonzero(mask)
        if idx.size == 0:
            return vis
        if self.cone_per_ray(light):
            from .shade import spot_mask
            to_p = np.asarray(frags.position, dtype=np.float64)[idx] - np.asarray(light.position, dtype=np.float64)
            vis[idx] = spot_mask(light, _unit(to_p))
        obj = np.asarray(frags.obj)[idx]
        k_time = self.snap(np.asarray(frags.time)[idx])
        soft = light_has_size(light) and self.samples > 1
        # fragments on a free face (every ray it casts reaches the light whatever else the scene
        # holds) take 1, the value their rays would give, without rays: only for lights whose factor
        # of all-unblocked rays is exactly 1
        exact_one = light.type == "SUN" or not soft or (light.type in ("POINT", "SPOT") and not self.cone_per_ray(light))
        # (a soft light's fragment casts its pilots at least: 8 of 16 strata)
        rays_each = min(8, self._strata()) if soft else 1
        free = self._free_rows(frags, idx, k_time, obj, light, light_index, rays_each) \
            if FREE_FACES and exact_one else None
        if not soft:
            if free is not None:
                idx, k_time, obj = idx[~free], k_time[~free], obj[~free]
            self._hard(frags, idx, k_time, obj, light, vis)
            with self._lock:
                self.seconds += _time.perf_counter() - t0
            return vis
        kk = self._strata()
        # the strata are shared among all of a pixel sample's fragments, free ones included (the
        # same strata for the others as without free faces)
        n_strata, first = share_strata(np.asarray(frags.sample, dtype=np.int64)[idx],
                                       np.asarray(frags.time, dtype=np.float64)[idx], kk)
        if free is not None:
            keep = ~free
            idx, k_time, obj, n_strata, first = idx[keep], k_time[keep], obj[keep], n_strata[keep], first[keep]
        order = strata_order(kk) if soft else None
        last_k = None
        for k, i, c, pick in _groups(k_time, obj, n_strata):
            if k != last_k:     # each snap time's scene once, in time order, as before any object
                scene, posed, _ = self._scene(int(k))
                last_k = k
            g = self.by_index.get(int(i))
            if g is None:
                continue
            rows = idx[pick]
            # a bounded slice of fragments at a time: the per-ray arrays stay a few MB (and in
            # cache) whatever the band holds
            step = max(1, RAYS_PER_CALL // int(c))
            for c0 in range(0, rows.size, step):
                part = rows[c0:c0 + step]
                strata = None
                if soft and int(c) == kk:
                    # every stratum, in grid order (the pilots are grid positions)
                    strata = np.broadcast_to(np.arange(kk), (part.size, kk))
                elif soft:
                    strata = order[(first[pick[c0:c0 + step], None] + np.arange(int(c))[None, :]) % kk]
                vis[part] = self._rays(scene, posed[g], self.objects[g][1], frags, part, light_index,
                                       light, None if normals is None else normals[part], strata)
        with self._lock:
            self.seconds += _time.perf_counter() - t0
        return vis

    def _free_rows(self, frags, idx, k_time, obj, light, light_index: int, rays_each: int = 1):
        """(len(idx),) bool: the fragments idx whose face is free at their snap time for `light`
        (_free_faces), or None when none is.  A (snap time, object, light) whose free faces are not
        known yet is tested only when its fragments here would cast more rays (rays_each per
        fragment) than the test costs (FREE_FACE_RAYS per face x occluder vertex): the same answers
        either way, only the time differs."""
        if not self._may_free or idx.size == 0:
            return None             # no object small enough for the plane tests (FREE_FACE_WORK)
        free = np.zeros(idx.size, bool)
        face = None
        for k, i, _, pick in _groups(k_time, obj, np.zeros(idx.size, np.int64)):
            g = self.by_index.get(int(i))
            if g is None:
                continue
            worth = pick.size * rays_each >= FREE_FACE_RAYS * self.objects[g][1].faces.shape[0] * self._n_vertices
            faces_free = self._free_faces(int(k), g, light, light_index, test=worth)
            if faces_free is None:
                continue
            if face is None:
                face = np.asarray(frags.face, dtype=np.int64)[idx]
            free[pick] = faces_free[face[pick]]
        n = int(np.count_nonzero(free))
        if not n:
            return None
        with self._lock:
            self.n_free += n
        return free

    def _free_faces(self, k: int, g: int, light, light_index: int, test: bool = True):
        """(F,) bool per face of object g posed at snap time k, or None (no face is): True where
        every ray toward `light` that leaves the face, offset as _rays offsets it, provably reaches
        the light.  A face is free when every occluder (its own object included) is out of reach of
        its rays: either every vertex, in float32 as Embree holds it, lies on the side of the face's
        plane away from the rays, below the height every ray origin of the face starts at (the
        origin offset SELF_ERROR x 2^-24 x its vertices' magnitudes per coordinate along |ng|, at
        least min_offset, less float32 rounding), while the light lies wholly on the rays' side (a
        sun's cone of directions, half its angle for a soft sun, strictly away from the plane, or a
        light's centre beyond every origin), so each ray stays in an open half-space that holds none
        of the occluder's triangles; or, for a sun, the occluder lies wholly below the face's lowest
        origin along the sun's axis (the rays climb along it).  So a convex object's lit faces are
        free, alone or above a ground.  The plane tests stop at FREE_FACE_WORK faces x vertices."""
        # the light as it shapes the rays (a scene shared by renders of other shadow samples, the
        # viewport's steps, may see one light hard and soft)
        key = (k, g, int(light_index), light.type, tuple(np.asarray(light.direction, dtype=np.float64).tolist()),
               tuple(np.asarray(light.position, dtype=np.float64).tolist()),
               _ray_size(light, self.samples))
        with self._lock:
            if key in self._free:
                return self._free[key]
        if not test:
            return None
        with self._free_lock:       # one thread tests, another waiting for it takes its answer
            with self._lock:
                if key in self._free:
                    return self._free[key]
            out = self._free_faces_of(k, g, light)
            with self._lock:
                self._free[key] = out
        return out

    def _posed(self, k: int) -> list:
        """Every object's vertices posed at snap time k, camera-relative: those of the cached
        Embree scene if it is built, else posed afresh (not building a scene no ray may need)."""
        with self._lock:
            hit = self._cache.get(k)
        if hit is not None:
            return hit[1]
        t = np.array([float(self.times[k])])
        return [np.asarray(interpolate_positions(m, t), dtype=np.float64)[0] - self.origin for _, m in self.objects]

    def _free_faces_of(self, k: int, g: int, light):
        posed = self._posed(k)
        faces = np.asarray(self.objects[g][1].faces, dtype=np.int64)
        verts = [np.asarray(q, dtype=np.float64).reshape(-1, 3) for q in posed]
        if not faces.shape[0] or not all(np.all(np.isfinite(v)) for v in verts if v.size):
            return None
        p = verts[g]
        a, b, c = p[faces[:, 0]], p[faces[:, 1]], p[faces[:, 2]]
        n = np.cross(b - a, c - a)
        ln = np.linalg.norm(n, axis=1)
        good = ln > 0
        n = n / np.where(good, ln, 1.0)[:, None]
        plane = np.einsum("ij,ij->i", n, a)
        # each face's origin offsets, |ng| . SELF_ERROR 2^-24 sum_i b_i |v_i| (per coordinate) and at
        # least min_offset: their least and greatest.  float32 rounding moves an origin by at most
        # 2^-24 |o_k| per coordinate: along the face's normal that is far less than the offset
        # (SELF_ERROR = 64 times the vertices' share) unless min_offset alone holds it off
        tri = np.stack([a, b, c])
        mag = np.linalg.norm(tri, axis=2)
        an = np.abs(n)
        lowest = np.maximum(SELF_ERROR * _EPS32 * np.einsum("ij,ij->i", an, np.abs(tri).min(axis=0)),
                            self.min_offset)
        highest = np.maximum(SELF_ERROR * _EPS32 * np.einsum("ij,ij->i", an, np.abs(tri).max(axis=0)),
                             self.min_offset)
        good &= 2.0 * _EPS32 * (np.einsum("ij,ij->i", an, np.abs(tri).max(axis=0)) + highest) < 0.25 * lowest
        room = 0.5 * lowest
        # an origin's rounding in any direction, for the tests along the sun's axis and lids
        slack = 4.0 * _EPS32 * (mag.max(axis=0) + highest)
        # the side every ray of a face leaves by (+1: its front), where all of them leave by one
        toward = None
        if light.type == "SUN":
            toward = _unit(-np.asarray(light.direction, dtype=np.float64)[None, :])[0]
            half = 0.5 * _ray_size(light, self.samples)
            if not np.all(np.isfinite(toward)) or not 0.0 <= half < 0.25 * math.pi:
                return None
            cos_nl = n @ toward
            good &= np.abs(cos_nl) >= math.sin(half) + 1e-6     # the whole cone strictly on one side
            side = np.where(cos_nl > 0, 1.0, -1.0)
            # every direction d of the cone has toward . d >= cos(half) > 0: along a ray, toward . x
            # only grows from the lowest origin's
            start = (tri @ toward).min(axis=0) - highest - slack
        else:
            centre = np.asarray(light.position, dtype=np.float64) - self.origin
            # a point or spot light with a radius is sampled within that sphere
            radius = _ray_size(light, self.samples)
            if not (np.all(np.isfinite(centre)) and np.isfinite(radius) and radius >= 0.0):
                return None
            height = n @ centre - plane
            good &= np.abs(height) >= highest + slack + radius     # the whole light beyond every origin
            side = np.where(height > 0, 1.0, -1.0)
        free = good
        budget = FREE_FACE_WORK
        for j, v in enumerate(verts):
            if not free.any():
                return None
            if not v.size:
                continue
            v_round = 4.0 * _EPS32 * float(np.linalg.norm(v, axis=1).max())      # the occluder's, any direction
            cand = free & ((v @ toward).max() + v_round >= start) if toward is not None else free
            cand = np.flatnonzero(cand)          # faces this occluder is not wholly below along the light
            if cand.size and j != g:
                # the occluder wholly behind one of its own faces' planes that the rays climb away
                # from (a ground) or that has the light above: out of reach of a face whose every
                # origin lies above that plane
                planes = self._lids(k, j, toward, half) if toward is not None else \
                    self._lids(k, j, None, radius, centre)
                if planes is not None:
                    ht = np.einsum("fij,pj->fip", tri.transpose(1, 0, 2)[cand], planes[:, :3]) - planes[None, None, :, 3]
                    above = (ht.min(axis=1) > (highest + slack)[cand][:, None]).any(axis=1)
                    cand = cand[~above]
            if not cand.size:
                continue
            if cand.size * v.shape[0] > budget:
                free[cand] = False
                continue
            budget -= cand.size * v.shape[0]
            # the occluder wholly on the far side of each face's plane from its rays, in chunks
            step = max(1, (1 << 20) // v.shape[0])
            for f0 in range(0, cand.size, step):
                fc = cand[f0:f0 + step]
                # the height on the rays' side, plus the float32 rounding of the vertex along the
                # normal (2^-24 |v_k| per coordinate, doubled)
                h = (v @ n[fc].T - plane[fc][None, :]) * side[fc][None, :] + 2.0 * _EPS32 * (np.abs(v) @ an[fc].T)
                free[fc[h.max(axis=0) > room[fc]]] = False
        return free if free.any() else None

    def _lids(self, k: int, j: int, toward, half: float, centre=None):
        """(P, 4) planes (unit normal, height) that hold the whole of object j posed at snap time k
        on or below them (every vertex, float32 rounding included, at most the height): its faces'
        planes, either way round, that it lies wholly behind (a ground's plane, a convex object's
        faces).  For a sun (toward, half) only those rays within `half` of `toward` climb away
        from; for a light at `centre`, those that have it above.  At most 16, or None."""
        key = ("lids", k, j, None if toward is None else tuple(toward.tolist()), half,
               None if centre is None else tuple(np.asarray(centre).tolist()))
        with self._lock:
            if key in self._free:
                return self._free[key]
        p = np.asarray(self._posed(k)[j], dtype=np.float64).reshape(-1, 3)
        faces = np.asarray(self.objects[j][1].faces, dtype=np.int64)
        out = None
        if faces.shape[0] and p.shape[0] and np.all(np.isfinite(p)) and faces.shape[0] * p.shape[0] <= FREE_FACE_WORK:
            a, b, c = p[faces[:, 0]], p[faces[:, 1]], p[faces[:, 2]]
            n = np.cross(b - a, c - a)
            ln = np.linalg.norm(n, axis=1)
            keep = ln > 0
            n = n[keep] / ln[keep][:, None]
            n = np.concatenate([n, -n])                     # either way round
            plane = np.einsum("ij,ij->i", n, np.concatenate([a[keep], a[keep]]))
            heights = p @ n.T                               # (V, P)
            rounding = 4.0 * _EPS32 * float(np.linalg.norm(p, axis=1).max())
            top = heights.max(axis=0) + rounding
            use = heights.max(axis=0) <= plane + rounding   # the object on or below the plane
            if toward is not None:
                use &= n @ toward >= math.sin(half) + 1e-6
                score = n @ toward
            else:
                # the light's sphere (half: its radius) above, its rays' ends rounded
                reach = n @ centre - half - top - 4.0 * _EPS32 * (float(np.linalg.norm(centre)) + half)
                use &= reach > 0
                score = reach
            cand = np.flatnonzero(use)
            if cand.size:
                cand = cand[np.argsort(-score[cand], kind="stable")][:16]
                out = np.concatenate([n[cand], top[cand, None]], axis=1)
        with self._lock:
            self._free[key] = out
        return out

    def _hard(self, frags, idx, k_time, obj, light, vis):
        """visibility for a light without size (or one shadow sample): one ray per fragment idx to
        the light's centre or toward the sun, written into vis.  The fragments are ordered by snap
        time and object in one counting sort (the order _groups gives) that also gathers their face
        and bary, and each run of them is made into rays in one compiled pass (effects/shadowrays.py:
        the same bits as surface_points then hard_rays) into buffers kept for the call."""
        sun = light.type == "SUN"
        target = np.asarray(light.direction if sun else light.position, dtype=np.float64)
        lt = target if sun else target - self.origin
        # the rows in group order with their face and bary, gathered in one pass in the band's
        # order (the ray pass then reads them in sequence, not one cache line per fragment)
        rows, groups, face, bary = group_rows(k_time, obj, idx, frags.face, frags.bary)
        m = min(RAYS_PER_CALL, rows.size)
        buf = (np.empty((m, 3), np.float32), np.empty((m, 3), np.float32), np.empty(m, np.float32),
               np.empty(m, np.bool_))
        seq = np.arange(m)
        last_k = None
        for k, i, a, b in groups:
            if k != last_k:     # each snap time's scene once, in time order, as before any object
                scene, posed, _ = self._scene(k)
                last_k = k
            g = self.by_index.get(i)
            if g is None:
                continue
            faces = self.objects[g][1].faces
            for c0 in range(a, b, RAYS_PER_CALL):
                c1 = min(b, c0 + RAYS_PER_CALL)
                org, d, far, ok = surface_hard_rays(posed[g], faces, face[c0:c1], bary[c0:c1], seq[:c1 - c0],
                                                    SELF_ERROR * _EPS32, self.min_offset, lt, sun, buf)
                vis[rows[c0:c1]] = self._run(scene, org, d, far, ok)

    def _strata(self) -> int:
        m = max(1, int(math.ceil(math.sqrt(self.samples))))
        return m * m

    def _rays(self, scene, rel, motion, frags, rows, light_index, light, nrm=None, strata=None) -> np.ndarray:
        """The factor of `light` for fragments `rows`: strata (n, c) the strata each casts (all of them
        when c is every stratum: then the pilots first, pilot_strata), None for a light without size."""
        # the point on its triangle as posed (p = sum b_i v_i), the triangle's unit normal ng and the
        # origin's offset, in one compiled pass (effects/shadowrays.py: the same bits as the numpy
        # chain einsum, np.cross, _unit; tests/test_shadow_kernels.py)
        p, ng, off = surface_points(rel, motion.faces, np.asarray(frags.face)[rows],
                                    np.asarray(frags.bary, dtype=np.float64)[rows], SELF_ERROR * _EPS32,
                                    self.min_offset)
        n = rows.size
        soft = strata is not None
        weight = near = None
        if not soft:
            # one ray to the light's centre (or toward the sun), made in one compiled pass: the same
            # bits as _light_rays(light, p, None) and _float32_rays
            sun = light.type == "SUN"
            target = np.asarray(light.direction if sun else light.position, dtype=np.float64)
            org, d, far, ok = hard_rays(p, ng, off, target if sun else target - self.origin, sun)
            seen = self._run(scene, org, d, far, ok).reshape(n, 1)
        else:
            keys = (np.asarray(frags.sample, dtype=np.int64)[rows].astype(np.uint64) * np.uint64(0x100000001B3)
                    ^ np.asarray(frags.time, dtype=np.float64)[rows].view(np.uint64)
                    ^ np.uint64((light_index * 0x632BE59BD9B4E019) & 0xFFFFFFFFFFFFFFFF))
            m = int(round(math.sqrt(self._strata())))
            kk = strata.shape[1]
            cone_rays = self.cone_per_ray(light)
            sun = light.type == "SUN"
            # a sun's rays are made in one compiled pass (effects/shadowrays.py: the same bits as
            # strata_points, _light_rays and _cast's numpy chain), straight from the strata
            u = None if sun else strata_points(strata, m, keys)
            if sun:
                axis1 = _unit(-np.asarray(light.direction, dtype=np.float64)[None, :])
                e1, e2 = _frame(axis1)
                cos_max = math.cos(0.5 * float(light.angle))
                dirs = None

                def cast_of(sel, cols):
                    whole = sel is everyone
                    c = len(cols)
                    org, d, ok = sun_rays(p if whole else p[sel], ng if whole else ng[sel],
                                          off if whole else off[sel], strata[sel][:, cols], m,
                                          keys if whole else keys[sel], _stream(0), _stream(1),
                                          axis1[0], e1[0], e2[0], cos_max)
                    far = np.full(org.shape[0], np.float32(3.0e38))
                    return self._run(scene, org, d, far, ok).reshape(len(sel), c)
            elif light.type == "AREA" or cone_rays or (light.type in ("POINT", "SPOT") and nrm is not None):
                # a factor per ray besides the occlusion (area weights and near field, the spot's
                # cone, cos at the surface): every stratum's direction; rays only where
                # pilot_strata says
                dirs, dist, weight = self._light_rays(light, p, u)

                def rays_of(sel, cols):
                    return dirs[sel][:, cols], dist[sel][:, cols]
            else:
                dirs = None

                def rays_of(sel, cols):
                    d, r, _ = self._light_rays(light, p[sel], u[sel][:, cols])
                    return d, r
            if not sun:
                def cast_of(sel, cols):
                    return self._cast(scene, p[sel], ng[sel], off[sel], *rays_of(sel, cols))
            pilots = pilot_strata(kk) if kk == self._strata() else None
            everyone = np.arange(n)
            if pilots is None:
                seen = cast_of(everyone, np.arange(kk))
            else:
                rest = np.setdiff1d(np.arange(kk), pilots)
                first = cast_of(everyone, pilots)
                seen = np.empty((n, kk), bool)
                seen[:, pilots] = first
                seen[:, rest] = first[:, :1]            # the pilots agree: so do the others
                mixed = np.flatnonzero(first.any(axis=1) & ~first.all(axis=1))
                with self._lock:
                    self.n_mixed += int(mixed.size)
                if mixed.size:
                    seen[np.ix_(mixed, rest)] = cast_of(mixed, rest)
        if not soft:
            return seen[:, 0].astype(np.float64)      # the mean of its one ray
        seen = seen.astype(np.float64)
        if cone_rays:
            from .shade import spot_mask
            seen = seen * spot_mask(light, -dirs.reshape(-1, 3)).reshape(dirs.shape[:2])
        if weight is not None and nrm is not None:
            # the near field: irradiance cos_l cos_s / d^2 averaged over the light's area, against
            # the small-source value at its centre that SHADE computed
            weight = weight * np.maximum(np.einsum("ikj,ij->ik", dirs, nrm), 0.0)
            near = self._centre_weight(light, p, nrm)
        if weight is None and light.type in ("POINT", "SPOT") and nrm is not None:
            # the rays' share of the irradiance: each weighs cos at the surface (exactly 1 where
            # nothing blocks and no cone cuts, so shadows on then changes no bit)
            c = np.maximum(np.einsum("ikj,ij->ik", dirs, nrm), 0.0)
            total = c.sum(axis=1)
            with np.errstate(divide="ignore", invalid="ignore"):
                return np.where(total > 0, (c * seen).sum(axis=1) / np.where(total > 0, total, 1.0),
                                seen.mean(axis=1))
        if weight is None:
            return seen.mean(axis=1)
        if near is not None:
            with np.errstate(divide="ignore", invalid="ignore"):
                return np.where(near > 0, (weight * seen).mean(axis=1) / np.where(near > 0, near, 1.0), 1.0)
        total = weight.sum(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(total > 0, (weight * seen).sum(axis=1) / np.where(total > 0, total, 1.0), 1.0)

    def _cast(self, scene, p, ng, off, dirs, dist) -> np.ndarray:
        """(n, k) bool: whether ray j of point i (direction dirs[i, j], length dist[i, j]) reaches its
        end; each starts on the side of the triangle it leaves by, offset by off[i] along ng[i]."""
        n, kk = dirs.shape[:2]
        return self._run(scene, *_float32_rays(p, ng, off, dirs, dist)).reshape(n, kk)

    def _run(self, scene, flat_o, flat_d, far, ok) -> np.ndarray:
        """(N,) bool: whether each float32 ray reaches its end (False where not ok: not cast)."""
        n_ok = int(np.count_nonzero(ok))
        with self._lock:
            self.n_rays += n_ok
        if n_ok == ok.shape[0]:         # every ray: no copies
            return ~(np.asarray(scene.run(flat_o, flat_d, dists=far, query="OCCLUDED")) >= 0)
        occluded = np.zeros(flat_o.shape[0], bool)
        if n_ok:
            res = scene.run(flat_o[ok], flat_d[ok], dists=far[ok], query="OCCLUDED")
            occluded[ok] = np.asarray(res) >= 0
        return ~occluded

    def _centre_weight(self, light, p, nrm):
        """cos at the light x cos at the surface / d^2 toward an area light's centre (n,)."""
        to_c = (np.asarray(light.position, dtype=np.float64) - self.origin)[None, :] - p
        d2 = np.einsum("ij,ij->i", to_c, to_c)
        ax = _unit(to_c)
        lax = _unit(np.asarray(light.direction, dtype=np.float64)[None, :])[0]
        cos_l = np.maximum(-(ax @ lax), 0.0)
        cos_s = np.maximum(np.einsum("ij,ij->i", ax, nrm), 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(d2 > 0, cos_l * cos_s / np.where(d2 > 0, d2, 1.0), 0.0)

    def _light_rays(self, light, p, u):
        """Per point (n, 3) camera-relative: directions (n, k, 3), ray lengths (n, k) and weights
        (n, k) or None (equal)."""
        n = p.shape[0]
        typ = light.type
        if typ == "SUN":
            axis = _unit(-np.broadcast_to(np.asarray(light.direction, dtype=np.float64), (n, 3)))
            if u is None:
                return axis[:, None, :], np.full((n, 1), np.inf), None
            cos_max = np.full(n, math.cos(0.5 * float(light.angle)))
            return cone_directions(axis, cos_max, u), np.full(u.shape[:2], np.inf), None
        centre = np.asarray(light.position, dtype=np.float64) - self.origin
        to_c = centre[None, :] - p
        d_c = np.sqrt(np.einsum("ij,ij->i", to_c, to_c))
        axis = _unit(to_c)
        if typ == "AREA":
            if u is None:
                return axis[:, None, :], d_c[:, None], None
            ax = np.asarray(getattr(light, "axis_x", (1.0, 0.0, 0.0)), dtype=np.float64)
            ay = np.asarray(getattr(light, "axis_y", (0.0, 1.0, 0.0)), dtype=np.float64)
            sx = float(light.size)
            shape = getattr(light, "shape", "SQUARE")
            sy = sx if shape in ("SQUARE", "DISK") else float(getattr(light, "size_y", sx))
            if shape in ("DISK", "ELLIPSE"):
                q = 0.5 * concentric_disk(u)
            else:
                q = u - 0.5
            pts = centre + (q[..., 0] * sx)[..., None] * ax + (q[..., 1] * sy)[..., None] * ay
            to = pts - p[:, None, :]
            dist = np.sqrt(np.einsum("ikj,ikj->ik", to, to))
            with np.errstate(divide="ignore", invalid="ignore"):
                dirs = to / np.where(dist > 0, dist, 1.0)[..., None]
                lax = _unit(np.asarray(light.direction, dtype=np.float64)[None, :])[0]
                w = np.where(dist > 0, np.maximum(-(dirs @ lax), 0.0) / np.where(dist > 0, dist * dist, 1.0), 0.0)
            return dirs, dist, w
        # POINT, SPOT: a sphere of `radius`, seen as the cone it subtends
        r = float(light.radius)
        if u is None or r <= 0.0:
            return axis[:, None, :], d_c[:, None], None
        if getattr(light, "soft_falloff", False):
            # Cycles' soft falloff: a disk of `radius` facing the point, sampled uniformly in the
            # solid angle it subtends (its cone), rays ending on the disk
            cos_max = d_c / np.sqrt(d_c * d_c + r * r)
            dirs = cone_directions(axis, cos_max, u)
            with np.errstate(divide="ignore", invalid="ignore"):
                dist = np.where(cos_max[:, None] > 0, d_c[:, None] / np.einsum("ikj,ij->ik", dirs, axis), 0.0)
            return dirs, np.maximum(dist, 0.0), None
        inside = d_c <= r
        with np.errstate(divide="ignore", invalid="ignore"):
            sin_max = np.where(inside, 0.0, r / np.where(inside, 1.0, d_c))
        cos_max = np.sqrt(np.maximum(0.0, 1.0 - sin_max * sin_max))
        dirs = cone_directions(axis, cos_max, u)
        # distance along each direction to the sphere's near side
        b = np.einsum("ikj,ij->ik", dirs, to_c)
        c = (d_c * d_c - r * r)[:, None]
        disc = np.maximum(b * b - c, 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            near = c / (b + np.sqrt(disc))          # the smaller root, without cancellation
        dist = np.where(inside[:, None], d_c[:, None], near)
        return dirs, np.maximum(dist, 0.0), None
