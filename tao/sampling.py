"""Sample-time selection for TAOs (paper §4.1, DESIGN.md §2).

An object is sampled only over the union of the time ranges its effects need.  Placement is uniform
or adaptive (Eq. 1: the non-linearity alpha_i of each sample, the largest turning angle of a vertex
trajectory there).  Static objects reduce to one sample; rigid objects to one matrix per sample.
All times are absolute frames, float64.
"""
from __future__ import annotations

import bisect
import heapq
import math

import numpy as np

from .motion import MotionData


# -- time ranges -----------------------------------------------------------------------------------

def _check_windows(windows, what="windows", empty="raise") -> list:
    out = []
    if windows is None:
        raise ValueError(f"{what}: need a list of (lo, hi) time ranges, got None")
    for w in windows:
        try:
            lo, hi = (float(x) for x in w)
        except (TypeError, ValueError):
            raise ValueError(f"{what}: each entry must be a (lo, hi) pair of numbers, got {w!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f"{what}: range ({lo}, {hi}) is not finite")
        if hi < lo:
            if empty == "drop":
                continue
            raise ValueError(f"{what}: range ({lo}, {hi}) has hi < lo; swap its ends")
        out.append((lo, hi))
    return out


def merge_windows(windows: list, what: str = "windows", empty: str = "raise") -> list:
    """Union of (lo, hi) ranges: sorted, with overlapping or touching ranges merged into one; an
    instant (lo == hi) is a range too.  The one union of time ranges in the package (the kernel's,
    the effects' and the engine's windows).  A range with hi < lo raises ValueError naming `what`,
    or with empty="drop" is left out (an intersection that came out empty); so does a range that is
    not a pair of finite numbers."""
    if empty not in ("raise", "drop"):
        raise ValueError(f"merge_windows: empty must be 'raise' or 'drop', got {empty!r}")
    ws = sorted(_check_windows(windows, what, empty))
    merged = []
    for lo, hi in ws:
        if merged and lo <= merged[-1][1]:
            if hi > merged[-1][1]:
                merged[-1] = (merged[-1][0], hi)
        else:
            merged.append((lo, hi))
    return merged


def _allocate(lengths: np.ndarray, total: int) -> np.ndarray:
    """Split `total` intervals among ranges in proportion to length, at least one each (largest
    remainder, ties to the earlier range, so the split is deterministic)."""
    k = lengths.shape[0]
    counts = np.ones(k, dtype=np.int64)
    extra = total - k
    if extra > 0:
        share = lengths / lengths.sum() * extra
        base = np.floor(share).astype(np.int64)
        counts += base
        left = extra - int(base.sum())
        if left > 0:
            order = np.lexsort((np.arange(k), -(share - base)))
            counts[order[:left]] += 1
    return counts


def uniform_times(windows: list, n: int) -> np.ndarray:
    """n sample times covering the union of `windows`: every merged range gets samples at both of its
    (exact) ends, a zero-length range one sample, and the rest are spread in proportion to length."""
    merged = merge_windows(windows)
    if not merged:
        raise ValueError("uniform_times: windows is empty; give at least one (lo, hi) time range")
    n = int(n)
    lengths = np.array([hi - lo for lo, hi in merged])
    pos = lengths > 0
    need = int(2 * pos.sum() + (~pos).sum())
    if n < need:
        raise ValueError(f"uniform_times: n={n} samples cannot cover {len(merged)} time range(s); "
                         f"need at least {need} (both ends of every range)")
    counts = np.zeros(len(merged), dtype=np.int64)
    if pos.any():
        counts[pos] = _allocate(lengths[pos], n - int((~pos).sum()) - int(pos.sum()))
    parts = []
    for (lo, hi), c, p in zip(merged, counts, pos):
        # np.linspace returns start and stop exactly
        parts.append(np.linspace(lo, hi, int(c) + 1) if p else np.array([lo]))
    return np.concatenate(parts)


# -- adaptive placement (paper §4.1, Eq. 1) --------------------------------------------------------

# Blender evaluates meshes in float32 (relative precision 6e-8): a step shorter than this fraction of
# the object's size/coordinates is rounding noise whose direction means nothing, so it counts as a
# static vertex (alpha = 0) rather than as an arbitrary turning angle.
_STEP_TOL = 1e-6
# An interval is never split below the candidate spacing / 2^8: at a true kink (a linear keyframe
# corner) alpha does not fall with refinement, and this bounds the samples spent there (~16 per kink).
_MIN_SPLIT = 1.0 / 256.0


def _turn_angle(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray, tol: float) -> float:
    """Largest angle over vertices between p0->p1 and p1->p2 (radians); static steps give 0."""
    a = p1 - p0
    b = p2 - p1
    la = np.linalg.norm(a, axis=-1)
    lb = np.linalg.norm(b, axis=-1)
    ok = (la > tol) & (lb > tol)
    if not ok.any():
        return 0.0
    a, b = a[ok], b[ok]
    # atan2(|a x b|, a.b) is accurate at small angles, where arccos of the cosine is not
    ang = np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.einsum("ij,ij->i", a, b))
    return float(ang.max())


def _turn_angles(ps: np.ndarray, tol: float) -> np.ndarray:
    """alpha_i for every sample of one range (m, V, 3) at once; -1 at the two ends."""
    m = ps.shape[0]
    out = np.full(m, -1.0)
    if m < 3:
        return out
    a = ps[1:-1] - ps[:-2]
    b = ps[2:] - ps[1:-1]
    ok = (np.linalg.norm(a, axis=-1) > tol) & (np.linalg.norm(b, axis=-1) > tol)
    ang = np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.einsum("mvi,mvi->mv", a, b))
    out[1:-1] = np.where(ok, ang, 0.0).max(axis=1)
    return out


def _eval(positions_at, times: np.ndarray, subset) -> np.ndarray:
    p = np.asarray(positions_at(np.asarray(times, dtype=np.float64)), dtype=np.float64)
    if p.ndim != 3 or p.shape[0] != times.shape[0] or p.shape[2] != 3:
        raise ValueError(f"adaptive_times: positions_at({times.shape[0]} times) must return "
                         f"({times.shape[0]}, V, 3) positions, got shape {p.shape}")
    if subset is not None:
        p = p[:, subset]
    if not np.all(np.isfinite(p)):
        raise ValueError("adaptive_times: positions_at returned NaN or inf positions")
    return p


def adaptive_times(windows: list, positions_at, n_candidates: int = 64, coarsen_deg: float = 1.0,
                   refine_deg: float = 10.0, max_samples: int = 256, vertex_subset=None,
                   min_samples: int = 2) -> np.ndarray:
    """Adaptive sample times over the union of `windows` (paper §4.1).

    positions_at(times (m,)) -> (m, V, 3) world positions.  Starting from n_candidates uniform
    times, the interior sample with the smallest non-linearity alpha_i (the largest angle over the
    vertex subset between v(t_{i-1})->v(t_i) and v(t_i)->v(t_{i+1})) is dropped while alpha_i is below
    coarsen_deg (range ends are never dropped, never fewer than min_samples remain); then midpoints of
    the intervals around every sample with alpha_i above refine_deg are inserted, largest alpha first,
    until none exceeds it or max_samples is reached.  Deterministic.
    """
    if not (0.0 <= coarsen_deg < refine_deg):
        raise ValueError(f"adaptive_times: need 0 <= coarsen_deg < refine_deg, got {coarsen_deg}, {refine_deg}")
    if int(min_samples) < 1 or int(max_samples) < int(min_samples):
        raise ValueError(f"adaptive_times: need 1 <= min_samples <= max_samples, got {min_samples}, {max_samples}")
    if int(n_candidates) > int(max_samples):
        raise ValueError(f"adaptive_times: n_candidates={n_candidates} exceeds max_samples={max_samples}")
    subset = None if vertex_subset is None else np.asarray(vertex_subset, dtype=np.int64)
    merged = merge_windows(windows)
    if not merged:
        raise ValueError("adaptive_times: windows is empty; give at least one (lo, hi) time range")
    # at least both ends of every range, whatever the requested candidate density
    need = sum(2 if hi > lo else 1 for lo, hi in merged)
    if need > int(max_samples):
        raise ValueError(f"adaptive_times: {len(merged)} time range(s) need {need} samples (both ends of "
                         f"each) but max_samples={max_samples}; raise max_samples")
    times = uniform_times(merged, max(int(n_candidates), need))
    pos = _eval(positions_at, times, subset)
    if pos.shape[1] == 0:
        raise ValueError("adaptive_times: the vertex subset is empty; give at least one vertex")
    scale = max(float(np.ptp(pos.reshape(-1, 3), axis=0).max()), float(np.abs(pos).max()), 1e-300)
    tol = _STEP_TOL * scale
    coarsen = math.radians(coarsen_deg)
    refine = math.radians(refine_deg)

    # one list per merged range; samples of different ranges are never neighbours
    ranges = []
    for lo, hi in merged:
        sel = (times >= lo) & (times <= hi)
        ranges.append([list(times[sel]), list(pos[sel])])
    total = sum(len(r[0]) for r in ranges)

    def alpha(r, i):
        ts, ps = r
        if i <= 0 or i >= len(ts) - 1:
            return -1.0   # range ends: no neighbour on one side
        return _turn_angle(ps[i - 1], ps[i], ps[i + 1], tol)

    # coarsening: greedy, smallest alpha first (ties: earlier range, then earlier time), with a heap
    # of (alpha, range, time) and stale entries skipped; removing sample i only changes i-1 and i+1
    alphas = [list(_turn_angles(np.asarray(r[1]), tol)) for r in ranges]
    heap = [(a, ri, ranges[ri][0][i]) for ri, al in enumerate(alphas) for i, a in enumerate(al)
            if 0 < i < len(al) - 1 and a < coarsen]
    heapq.heapify(heap)
    while total > int(min_samples) and heap:
        a, ri, t = heapq.heappop(heap)
        r = ranges[ri]
        i = bisect.bisect_left(r[0], t)
        if i >= len(r[0]) or r[0][i] != t or alphas[ri][i] != a:
            continue   # removed already, or its alpha changed since it was pushed
        del r[0][i], r[1][i], alphas[ri][i]
        total -= 1
        for j in (i - 1, i):
            if 0 <= j < len(r[0]):
                alphas[ri][j] = alpha(r, j)
                if 0 < j < len(r[0]) - 1 and alphas[ri][j] < coarsen:
                    heapq.heappush(heap, (alphas[ri][j], ri, r[0][j]))

    # refinement: split the intervals around strongly non-linear samples, in batches
    spacing = [(hi - lo) / max(int(n_candidates) - 1, 1) for lo, hi in merged]
    while total < int(max_samples):
        want = {}
        for ri, r in enumerate(ranges):
            ts = r[0]
            for i in range(1, len(ts) - 1):
                a = alphas[ri][i]
                if a > refine:
                    for j in (i - 1, i):
                        if ts[j + 1] - ts[j] > spacing[ri] * _MIN_SPLIT:
                            key = (ri, j)
                            want[key] = max(want.get(key, -1.0), a)
        if not want:
            break
        # angles equal to 1e-9 rad are ties (rounding noise), won by the earlier interval
        picks = sorted(want.items(), key=lambda kv: (-round(kv[1], 9), kv[0][0], ranges[kv[0][0]][0][kv[0][1]]))
        picks = picks[:int(max_samples) - total]
        new_t = np.array([0.5 * (ranges[ri][0][j] + ranges[ri][0][j + 1]) for (ri, j), _ in picks])
        new_p = _eval(positions_at, new_t, subset)
        # insert from the back of each range so earlier indices stay valid
        for k in sorted(range(len(picks)), key=lambda k: (picks[k][0][0], -picks[k][0][1])):
            (ri, j), _ = picks[k]
            ranges[ri][0].insert(j + 1, float(new_t[k]))
            ranges[ri][1].insert(j + 1, new_p[k])
        total += len(picks)
        alphas = [list(_turn_angles(np.asarray(r[1]), tol)) for r in ranges]
    return np.array([t for r in ranges for t in r[0]], dtype=np.float64)


# -- static and rigid objects ----------------------------------------------------------------------

def _scale(*arrays) -> float:
    s = 0.0
    for a in arrays:
        if a is not None and a.size:
            flat = a.reshape(-1, 3)
            s = max(s, float(np.ptp(flat, axis=0).max()), float(np.abs(flat).max()))
    return s if s > 0 else 1.0


def _kabsch(local: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Best rotation + translation per sample (least squares, proper rotations only)."""
    cl = local.mean(axis=0)
    cp = positions.mean(axis=1)                               # (N_t, 3)
    h = np.einsum("vi,tvj->tij", local - cl, positions - cp[:, None, :])
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum("tij,tjk->tik", u, vt)))
    d[d == 0] = 1.0
    fix = np.ones((positions.shape[0], 3))
    fix[:, 2] = d
    r = np.einsum("tji,tj,tkj->tik", vt, fix, u)              # R = V diag(1,1,d) U^T
    m = np.zeros((positions.shape[0], 4, 4))
    m[:, :3, :3] = r
    m[:, :3, 3] = cp - np.einsum("tij,j->ti", r, cl)
    m[:, 3, 3] = 1.0
    return m


def _affine(local: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Best affine map per sample (least squares), for objects with animated scale or shear."""
    a = np.concatenate([local, np.ones((local.shape[0], 1))], axis=1)       # (V, 4)
    nt = positions.shape[0]
    rhs = positions.transpose(1, 0, 2).reshape(local.shape[0], nt * 3)
    x, *_ = np.linalg.lstsq(a, rhs, rcond=None)                            # (4, N_t*3)
    m = np.zeros((nt, 4, 4))
    m[:, :3, :] = x.reshape(4, nt, 3).transpose(1, 2, 0)
    m[:, 3, 3] = 1.0
    return m


def _apply(m: np.ndarray, local: np.ndarray) -> np.ndarray:
    return np.einsum("tij,vj->tvi", m[:, :3, :3], local) + m[:, None, :3, 3]


def rigid_matrices(local: np.ndarray, positions: np.ndarray, tol: float = 1e-9) -> np.ndarray | None:
    """(N_t, 4, 4) matrices M_t with positions[t] = M_t @ local, or None when no such matrices exist.

    Tries a rigid (Kabsch) fit first, then a general affine least-squares fit (animated scale), which
    needs a local mesh spanning 3D.  Accepted when the largest residual is <= tol * scale (scale =
    the larger of the object's extent and its coordinate magnitude).
    """
    local = np.asarray(local, dtype=np.float64)
    positions = np.asarray(positions, dtype=np.float64)
    if local.ndim != 2 or local.shape[1] != 3 or local.shape[0] == 0:
        raise ValueError(f"rigid_matrices: local must be (V, 3) with V >= 1, got {local.shape}")
    if positions.ndim != 3 or positions.shape[1:] != local.shape:
        raise ValueError(f"rigid_matrices: positions must be (N_t, {local.shape[0]}, 3), got {positions.shape}")
    limit = tol * _scale(local, positions)
    fits = [_kabsch]
    centred = local - local.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False) if local.shape[0] >= 3 else np.zeros(1)
    if sv.shape[0] == 3 and sv[2] > 1e-9 * max(sv[0], 1e-300):
        fits.append(_affine)
    for fit in fits:
        m = fit(local, positions)
        if float(np.abs(_apply(m, local) - positions).max()) <= limit:
            return m
    return None


def classify_motion(positions: np.ndarray, local: np.ndarray | None = None, tol: float = 1e-9) -> str:
    """'STATIC' when every sample equals the first within tol*scale, 'RIGID' when one matrix per
    sample explains the motion (of `local`, default the first sample), else 'DEFORMING'."""
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 3 or positions.shape[2] != 3 or positions.shape[0] == 0:
        raise ValueError(f"classify_motion: positions must be (N_t, V, 3) with N_t >= 1, got {positions.shape}")
    scale = _scale(positions)
    if float(np.abs(positions - positions[:1]).max(initial=0.0)) <= tol * scale:
        return "STATIC"
    ref = positions[0] if local is None else np.asarray(local, dtype=np.float64)
    if rigid_matrices(ref, positions, tol) is not None:
        return "RIGID"
    return "DEFORMING"


def reduce_static(motion: MotionData, tol: float = 1e-9) -> MotionData:
    """A static object (all samples equal, normals and attributes too) as a one-sample MotionData at
    its first sample time; any other object is returned unchanged."""
    if motion.n_samples == 1:
        return motion
    if classify_motion(motion.positions, tol=tol) != "STATIC":
        return motion
    if motion.normals is not None and classify_motion(motion.normals, tol=tol) != "STATIC":
        return motion
    attrs = {}
    for key, a in motion.attributes.items():
        a = np.asarray(a)
        if a.ndim == 3:
            if float(np.abs(a - a[:1]).max(initial=0.0)) > tol * max(float(np.abs(a).max(initial=0.0)), 1.0):
                return motion
            a = a[:1]
        attrs[key] = a
    if motion.is_rigid:
        return MotionData.rigid(motion.name, motion.faces, motion.times[:1], motion.local_positions,
                                motion.matrices[:1], uvs=motion.uvs, local_normals=motion.local_normals,
                                attributes=attrs)
    return MotionData(name=motion.name, faces=motion.faces, times=motion.times[:1],
                      positions=motion.positions[:1], uvs=motion.uvs,
                      normals=None if motion.normals is None else motion.normals[:1], attributes=attrs,
                      matrices=None if motion.matrices is None else np.asarray(motion.matrices)[:1])
