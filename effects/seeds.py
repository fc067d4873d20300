"""Seed points of speed lines (paper §5.1): surface points followed through time.

A seed is a point fixed on the surface: a face and barycentric coordinates.  Its position at any
time follows the TAO's own motion model, linear between samples (DESIGN.md §2-3), so a seed moves
exactly like the surface the trace kernel intersects, and the distance between a fragment and the
seed at the fragment's time is measured between two points of the same piecewise-linear motion.

Automatic seeds are a pure function of the MotionData and the seed number: area-weighted stratified
candidates on the reference surface (the 'rest_position' attribute, else the first sample), thinned
by farthest-point sampling so that the chosen points are well spread (no two lines bunch up on a
small face).
"""
from __future__ import annotations

import hashlib
import threading

import numpy as np

from ..tao.motion import MotionData


class SeedError(ValueError):
    """Seed points that cannot be made; the message names the object and what to change."""


REST_ATTRIBUTE = "rest_position"
_CACHE: dict = {}
_CACHE_SIZE = 32
_CACHE_LOCK = threading.Lock()     # two bands of rows may ask at once (effects/bandpool.py)


def reference_positions(motion: MotionData) -> np.ndarray:
    """(V, 3) positions the automatic seeds are distributed on: the static attribute
    'rest_position' when the engine provides one (Blender's undeformed mesh), else the first sample.

    Seeds must stay on the same surface points from frame to frame, or the lines jump in an
    animation: a rest pose makes that hold for deforming meshes; the first sample holds it for rigid
    motion (areas and distances do not change, so the same candidates win).
    """
    rest = motion.attributes.get(REST_ATTRIBUTE) if motion.attributes else None
    if rest is not None:
        rest = np.asarray(rest, dtype=np.float64)
        if rest.shape == (motion.n_vertices, 3):
            return rest
        raise SeedError(f"object '{motion.name}': attribute '{REST_ATTRIBUTE}' must be ({motion.n_vertices}, 3), "
                        f"got {rest.shape}")
    return motion.positions[0]


def _face_areas(p: np.ndarray, f: np.ndarray) -> np.ndarray:
    a, b, c = p[f[:, 0]], p[f[:, 1]], p[f[:, 2]]
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def distribute_seeds(motion: MotionData, n: int, rng_seed: int = 0, reference=None):
    """n well-spread surface points: (faces (k,) int64, barys (k, 3) float64), k = n.

    Candidates: 8n (at least 64) area-stratified points (one per equal-area stratum of the face CDF,
    uniform inside the triangle by the square-root map), then greedy farthest-point selection in
    world space on the reference positions (reference_positions(motion) unless given).
    Deterministic for a given (faces, reference, n, rng_seed), and cached on exactly those inputs,
    so an animation pays for it once.
    """
    n = int(n)
    if n < 1:
        raise SeedError(f"object '{motion.name}': seed count must be >= 1, got {n}")
    ref = reference_positions(motion) if reference is None else np.asarray(reference, dtype=np.float64)
    if ref.shape != (motion.n_vertices, 3):
        raise SeedError(f"object '{motion.name}': reference positions must be ({motion.n_vertices}, 3), "
                        f"got {ref.shape}")
    h = hashlib.sha1()
    for arr in (motion.faces, ref):
        h.update(np.ascontiguousarray(arr).tobytes())
    key = (h.hexdigest(), n, int(rng_seed))
    with _CACHE_LOCK:
        hit = _CACHE.get(key)
    if hit is not None:
        return hit[0].copy(), hit[1].copy()

    # Candidates are drawn in a canonical order of the faces (each face's corners sorted by vertex
    # index, the faces sorted by those triples), not the mesh's: Blender may store one mesh's
    # polygons in another order from one process to the next (bpy 5.0's primitive_uv_sphere_add
    # does), and the seeds, hence the speed lines, must not change with it.
    src = np.asarray(motion.faces, dtype=np.int64)
    corner = np.argsort(src, axis=1, kind="stable")          # canonical corner i = original corner[i]
    canon = np.take_along_axis(src, corner, axis=1)
    order = np.lexsort((canon[:, 2], canon[:, 1], canon[:, 0]))
    canon, corner = canon[order], corner[order]
    areas = _face_areas(ref, canon)
    total = float(areas.sum())
    if not total > 0:
        raise SeedError(f"object '{motion.name}': its surface has zero area, so no seeds can be placed; "
                        f"give it non-degenerate faces or list seed vertices")
    rng = np.random.default_rng([int(rng_seed) & 0xFFFFFFFF, 0x5EED])
    m = max(8 * n, 64)
    u = (np.arange(m) + rng.random(m)) / m
    cdf = np.cumsum(areas) / total
    # 'right' never lands on a zero-area face (a flat CDF step) except at an exact tie.
    faces = np.minimum(np.searchsorted(cdf, u, side="right"), len(areas) - 1)
    r1 = np.sqrt(rng.random(m))
    r2 = rng.random(m)
    barys = np.stack([1.0 - r1, r1 * (1.0 - r2), r1 * r2], axis=1)
    pts = np.einsum("mk,mkd->md", barys, ref[canon[faces]])

    chosen = np.empty(min(n, m), dtype=np.int64)
    # Start at the candidate nearest the centroid: independent of candidate order and of rigid motion.
    centroid = pts.mean(axis=0)
    chosen[0] = int(np.argmin(np.einsum("md,md->m", pts - centroid, pts - centroid)))
    d2 = np.einsum("md,md->m", pts - pts[chosen[0]], pts - pts[chosen[0]])
    for i in range(1, len(chosen)):
        j = int(np.argmax(d2))
        chosen[i] = j
        diff = pts - pts[j]
        d2 = np.minimum(d2, np.einsum("md,md->m", diff, diff))
    # back to the mesh's own face indices and corner order
    pick = faces[chosen]
    b_orig = np.empty((len(chosen), 3))
    np.put_along_axis(b_orig, corner[pick], barys[chosen], axis=1)
    out = (order[pick].astype(np.int64), b_orig)
    with _CACHE_LOCK:
        if len(_CACHE) >= _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = out
    return out[0].copy(), out[1].copy()


def vertex_seeds(motion: MotionData, indices):
    """Seeds at the given vertices: (faces (k,), barys (k, 3)), each a corner of a face using it."""
    idx = np.asarray(list(indices), dtype=np.int64).ravel()
    if idx.size == 0:
        raise SeedError(f"object '{motion.name}': no seed vertices given; list vertex indices or use "
                        f"automatic seeds")
    nv = motion.n_vertices
    bad = idx[(idx < 0) | (idx >= nv)]
    if bad.size:
        raise SeedError(f"object '{motion.name}': seed vertex {int(bad[0])} does not exist (the mesh has "
                        f"{nv} vertices, indices 0..{nv - 1})")
    f = motion.faces.astype(np.int64)
    # First (face, corner) using each vertex.
    flat = f.ravel()
    order = np.argsort(flat, kind="stable")
    pos = np.searchsorted(flat[order], idx)
    found = (pos < flat.size) & (flat[order][np.minimum(pos, flat.size - 1)] == idx)
    if not np.all(found):
        v = int(idx[~found][0])
        raise SeedError(f"object '{motion.name}': seed vertex {v} is not used by any face; pick a vertex "
                        f"on the surface")
    hit = order[pos]
    faces = hit // 3
    corner = hit % 3
    barys = np.zeros((idx.size, 3))
    barys[np.arange(idx.size), corner] = 1.0
    return faces, barys


def seed_positions(motion: MotionData, faces, barys, times) -> np.ndarray:
    """World positions (m, k, 3) of k seeds at m times, linear between samples like the TAO.

    Times outside [t_0, t_n] hold the end samples (the TAO has no motion data beyond them).
    """
    faces = np.asarray(faces, dtype=np.int64)
    barys = np.asarray(barys, dtype=np.float64)
    times = np.atleast_1d(np.asarray(times, dtype=np.float64))
    # Seed world positions at every sample: (N_t, k, 3).
    corners = motion.positions[:, motion.faces[faces]]          # (N_t, k, 3, 3)
    at_samples = np.einsum("kc,tkcd->tkd", barys, corners)
    ts = motion.times
    if ts.shape[0] == 1:
        return np.broadcast_to(at_samples[0], (times.shape[0],) + at_samples.shape[1:]).copy()
    i = np.clip(np.searchsorted(ts, times, side="right") - 1, 0, ts.shape[0] - 2)
    tau = np.clip((times - ts[i]) / (ts[i + 1] - ts[i]), 0.0, 1.0)[:, None, None]
    # P_i + tau (P_{i+1} - P_i): the kernel's linear motion inside an interval.
    return at_samples[i] + tau * (at_samples[i + 1] - at_samples[i])


def seed_uvs(motion: MotionData, faces, barys) -> np.ndarray:
    """UV (k, 2) of each seed from the per-corner UVs; zeros when the object has none."""
    faces = np.asarray(faces, dtype=np.int64)
    if motion.uvs is None:
        return np.zeros((faces.shape[0], 2))
    return np.einsum("kc,kcd->kd", np.asarray(barys, dtype=np.float64), motion.uvs[faces])


class SeedFn:
    """callable(times (m,)) -> (m, k, 3) seed positions; also carries faces, barys, uv (k, 2), the
    seed positions at the motion's sample times (at_samples (N_t, k, 3)) and pair lookups."""

    def __init__(self, motion: MotionData, faces, barys):
        self.motion = motion
        self.faces = np.asarray(faces, dtype=np.int64)
        self.barys = np.asarray(barys, dtype=np.float64)
        self.uv = seed_uvs(motion, self.faces, self.barys)
        corners = motion.positions[:, motion.faces[self.faces]]          # (N_t, k, 3, 3)
        self.at_samples = np.einsum("kc,tkcd->tkd", self.barys, corners)
        self.times = motion.times

    @property
    def count(self) -> int:
        return int(self.faces.shape[0])

    def interval_of(self, times) -> np.ndarray:
        """TAO interval index i (times[i] <= t < times[i+1], clamped; 0 for a static object)."""
        ts = self.times
        if ts.shape[0] == 1:
            return np.zeros(np.shape(times), np.int64)
        return np.clip(np.searchsorted(ts, times, side="right") - 1, 0, ts.shape[0] - 2)

    def positions_of(self, times, seed_index) -> np.ndarray:
        """(n, 3) position of seed seed_index[r] at times[r] (one pair per row)."""
        times = np.asarray(times, dtype=np.float64)
        seed_index = np.asarray(seed_index, dtype=np.int64)
        P = self.at_samples
        if self.times.shape[0] == 1:
            return P[0, seed_index].copy()
        i = self.interval_of(times)
        ts = self.times
        tau = np.clip((times - ts[i]) / (ts[i + 1] - ts[i]), 0.0, 1.0)[:, None]
        a = P[i, seed_index]
        return a + tau * (P[i + 1, seed_index] - a)

    def interval_boxes(self, margin: float):
        """(lo, hi) each (max(N_t - 1, 1), k, 3): per TAO interval, the box around every seed's path
        over it, grown by margin.  A point farther than margin from a seed's path in interval i lies
        outside that box, so the box test culls (fragment, seed) pairs without false negatives."""
        P = self.at_samples
        if P.shape[0] == 1:
            return P - margin, P + margin
        lo = np.minimum(P[:-1], P[1:]) - margin
        hi = np.maximum(P[:-1], P[1:]) + margin
        return lo, hi

    def __call__(self, times) -> np.ndarray:
        times = np.atleast_1d(np.asarray(times, dtype=np.float64))
        P = self.at_samples
        if self.times.shape[0] == 1:
            return np.broadcast_to(P[0], (times.shape[0],) + P.shape[1:]).copy()
        i = self.interval_of(times)
        ts = self.times
        tau = np.clip((times - ts[i]) / (ts[i + 1] - ts[i]), 0.0, 1.0)[:, None, None]
        a = P[i]
        return a + tau * (P[i + 1] - a)


def make_seed_fn(motion: MotionData, params: dict, seed_vertices=None) -> SeedFn:
    """The ctx.seeds of a SPEED_LINES effect from its (resolved) parameters.

    seed_mode 'VERTICES' uses params['seed_vertices'], or, when that is empty, the object's own
    seed_vertices (ObjectSnapshot.seed_vertices) passed here; 'AUTO' distributes seed_count points.
    """
    mode = params.get("seed_mode", "AUTO")
    if mode == "VERTICES":
        idx = tuple(params.get("seed_vertices", ()))
        if not idx and seed_vertices is not None:
            idx = tuple(int(v) for v in np.asarray(seed_vertices).ravel())
        faces, barys = vertex_seeds(motion, idx)
    elif mode == "AUTO":
        faces, barys = distribute_seeds(motion, int(params.get("seed_count", 12)),
                                        int(params.get("seed_random", 0)))
    else:
        raise SeedError(f"object '{motion.name}': unknown seed mode {mode!r}; use 'AUTO' or 'VERTICES'")
    return SeedFn(motion, faces, barys)
