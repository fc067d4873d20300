"""Trace fragments: segments resampled on the scene-wide time grid (DESIGN.md §4, paper §4.3).

Bin k of the grid covers [k*dt, (k+1)*dt) in absolute frames.  A fragment is the part of one segment
(clipped to the object's windows) inside one bin; its time is the part's midpoint and its duration the
part's length.  Bin edges are computed once as k*dt, so the two fragments meeting at an edge read the
same float and the durations of a segment telescope to t1 - t0 up to one rounding per fragment.

Attributes at a fragment's time are exact for the TVE's linear motion: barycentrics come from the
three edge functions e_c = D . (H_j(tau) x H_k(tau)) at that tau (the kernel's own polynomial, in the
canonical edge order with the face's signs from edges_of), normalised by their sum -- not from
interpolating between the segment's ends, which is wrong as soon as the triangle moves in depth.

Visibility (mark_visible) is per pixel sample and bin: the nearest fragment picks a surface (its
connected trace), and all of that trace's fragments in the bin are visible, so they still tile its time.
"""
from __future__ import annotations

import numpy as np

from ._numba import njit, prange
from .camera import Camera
from .motion import MotionData, edges_of
from .soa import Fragments, Segments

# refuse grids that would need more fragments than this (memory: ~180 bytes each)
MAX_FRAGMENTS = 200_000_000


def interpolate_positions(motion: MotionData, times: np.ndarray) -> np.ndarray:
    """(m, V, 3) world positions at `times`: linear between samples, clamped to the first/last."""
    return _interpolate(motion.times, motion.positions, times)


def _interpolate(st: np.ndarray, data: np.ndarray, times) -> np.ndarray:
    times = np.atleast_1d(np.asarray(times, dtype=np.float64))
    if not np.all(np.isfinite(times)):
        raise ValueError("interpolate_positions: times contain NaN or inf")
    if st.shape[0] == 1:
        return np.repeat(data[:1], times.shape[0], axis=0)
    i = np.clip(np.searchsorted(st, times, side="right") - 1, 0, st.shape[0] - 2)
    t0 = st[i]
    t1 = st[i + 1]
    w = np.clip((times - t0) / (t1 - t0), 0.0, 1.0)[:, None, None]
    a = data[i]
    return a + w * (data[i + 1] - a)


def _directions(camera: Camera, samples: np.ndarray) -> np.ndarray:
    """Kernel directions D of the given pixel samples, bit-identical to camera.sample_directions()."""
    if camera.samples == 1:
        # the pixel centre: exactly the sample_positions() value, without building all of them
        pix = samples
        pos = np.empty((samples.shape[0], 2))
        pos[:, 0] = (pix % camera.width).astype(np.float64) + 0.5
        pos[:, 1] = (pix // camera.width).astype(np.float64) + 0.5
        return camera.sample_directions(pos)
    return camera.sample_directions(camera.sample_positions()[samples])


def _bins(a: np.ndarray, b: np.ndarray, dt: float):
    """Per piece [a, b]: first and last bin index touched (a part of zero length only when a == b)."""
    klo = np.floor(a / dt)
    # the division may round across an edge: make k*dt <= a < (k+1)*dt hold for the products we use
    klo -= (klo * dt > a)
    klo += ((klo + 1.0) * dt <= a)
    khi = np.ceil(b / dt) - 1.0
    khi += ((khi + 1.0) * dt < b)
    khi -= (khi * dt >= b)
    khi = np.maximum(khi, klo)
    return klo, khi


def _pieces(t0: np.ndarray, t1: np.ndarray, obj: np.ndarray, windows, n_obj: int):
    """Segments (given by their times and objects) clipped to their object's windows:
    (index into t0, a, b) per piece."""
    if windows is None:
        idx = np.arange(t0.shape[0], dtype=np.int64)
        return idx, t0.copy(), t1.copy()
    from .sampling import merge_windows
    if len(windows) < n_obj:
        raise ValueError(f"make_fragments: windows has {len(windows)} entries but segments reference "
                         f"object {n_obj - 1}; give one entry (or None) per object")
    parts_i, parts_a, parts_b = [], [], []
    for o in range(n_obj):
        mask = obj == o
        if not mask.any():
            continue
        sel = np.nonzero(mask)[0]
        whole = sel.shape[0] == obj.shape[0]   # one object: no gathered copies of t0, t1
        if windows[o] is None:
            parts_i.append(sel)
            parts_a.append(t0.copy() if whole else t0[sel])
            parts_b.append(t1.copy() if whole else t1[sel])
            continue
        s0, s1 = (t0, t1) if whole else (t0[sel], t1[sel])
        for lo, hi in merge_windows(windows[o]):
            # positive overlap; or an instant (zero-length segment or window) touching the other
            keep = (((s1 > lo) & (s0 < hi)) | ((s0 == s1) & (s0 >= lo) & (s0 <= hi))
                    | ((lo == hi) & (s0 <= lo) & (s1 >= lo)))
            k = sel[keep]
            parts_i.append(k)
            parts_a.append(np.maximum(t0[k], lo))
            parts_b.append(np.minimum(t1[k], hi))
    if not parts_i:
        return np.zeros(0, np.int64), np.zeros(0), np.zeros(0)
    idx = np.concatenate(parts_i).astype(np.int64)
    a = np.concatenate(parts_a)
    b = np.concatenate(parts_b)
    if idx.shape[0] < 2 or bool(np.all(idx[1:] > idx[:-1])):
        # each segment at most once, in order (one merged window per object): already sorted
        return idx, a, b
    order = np.lexsort((a, idx))       # fragments come out in segment order, then time
    return idx[order], a[order], b[order]


@njit(cache=True, inline="always")
def _lerp(arr, i0, i1, v, x, tau):
    a = arr[i0, v, x]
    return a + tau * (arr[i1, v, x] - a)


@njit(cache=True, inline="always")
def _edge(cam, i0, i1, va, vb, tau, ortho, dx, dy, dz):
    """Canonical edge function D . (H_j x H_k), j < k, at tau (the kernel's polynomial, DESIGN.md §3)."""
    j = min(va, vb)
    k = max(va, vb)
    hj0 = _lerp(cam, i0, i1, j, 0, tau)
    hj1 = _lerp(cam, i0, i1, j, 1, tau)
    hk0 = _lerp(cam, i0, i1, k, 0, tau)
    hk1 = _lerp(cam, i0, i1, k, 1, tau)
    if ortho:
        hj2 = -1.0
        hk2 = -1.0
    else:
        hj2 = _lerp(cam, i0, i1, j, 2, tau)
        hk2 = _lerp(cam, i0, i1, k, 2, tau)
    return dx * (hj1 * hk2 - hj2 * hk1) + dy * (hj2 * hk0 - hj0 * hk2) + dz * (hj0 * hk1 - hj1 * hk0)


@njit(cache=True, inline="always")
def _attributes(r, s, ds, ftime, seg_face, seg_interval, seg_interval1, seg_tau0, seg_tau1, seg_dir,
                times, cam, world, ortho, normals, has_normals, uvs, has_uvs, faces, signs,
                bary, depth, position, normal, uv, velocity):
    """All attributes of fragment row r (segment s, direction row ds of seg_dir) at time ftime."""
    n_t = times.shape[0]
    f = seg_face[s]
    if n_t == 1:
        i0 = 0
        i1 = 0
        tau = 0.0
        span = 0.0
    else:
        ia = seg_interval[s]
        ib = max(seg_interval1[s], ia)
        i0 = ia
        if ib > ia:
            # a segment over several intervals: the one holding ftime (times[i0] <= ftime), by bisection
            lo_i = ia
            hi_i = ib
            while lo_i < hi_i:
                mid = (lo_i + hi_i + 1) >> 1
                if times[mid] <= ftime:
                    lo_i = mid
                else:
                    hi_i = mid - 1
            i0 = lo_i
        i1 = i0 + 1
        span = times[i1] - times[i0]
        tau = (ftime - times[i0]) / span
        if ia == ib:
            lo = min(seg_tau0[s], seg_tau1[s])
            hi = max(seg_tau0[s], seg_tau1[s])
        else:
            lo = seg_tau0[s] if i0 == ia else 0.0
            hi = seg_tau1[s] if i0 == ib else 1.0
        # rounding may put tau a hair outside the segment, where an edge function changes sign
        if tau < lo:
            tau = lo
        if tau > hi:
            tau = hi
    dx = seg_dir[ds, 0]
    dy = seg_dir[ds, 1]
    dz = seg_dir[ds, 2]
    v0 = faces[f, 0]
    v1 = faces[f, 1]
    v2 = faces[f, 2]
    # corner c's edge is the one opposite it, (v[c+1], v[c+2]), with the face's sign
    e0 = signs[f, 0] * _edge(cam, i0, i1, v1, v2, tau, ortho, dx, dy, dz)
    e1 = signs[f, 1] * _edge(cam, i0, i1, v2, v0, tau, ortho, dx, dy, dz)
    e2 = signs[f, 2] * _edge(cam, i0, i1, v0, v1, tau, ortho, dx, dy, dz)
    esum = e0 + e1 + e2
    if esum != 0.0:
        b0 = e0 / esum
        b1 = e1 / esum
        b2 = e2 / esum
    else:
        # edge-on: the kernel yields no such segment; the centroid keeps it finite
        b0 = 1.0 / 3.0
        b1 = 1.0 / 3.0
        b2 = 1.0 / 3.0
    bary[r, 0] = b0
    bary[r, 1] = b1
    bary[r, 2] = b2
    depth[r] = -(b0 * _lerp(cam, i0, i1, v0, 2, tau) + b1 * _lerp(cam, i0, i1, v1, 2, tau)
                 + b2 * _lerp(cam, i0, i1, v2, 2, tau))
    for x in range(3):
        p0 = _lerp(world, i0, i1, v0, x, tau)
        p1 = _lerp(world, i0, i1, v1, x, tau)
        p2 = _lerp(world, i0, i1, v2, x, tau)
        position[r, x] = b0 * p0 + b1 * p1 + b2 * p2
        if span > 0.0:
            velocity[r, x] = (b0 * (world[i1, v0, x] - world[i0, v0, x])
                              + b1 * (world[i1, v1, x] - world[i0, v1, x])
                              + b2 * (world[i1, v2, x] - world[i0, v2, x])) / span
        else:
            velocity[r, x] = 0.0
    if has_normals:
        n0 = b0 * _lerp(normals, i0, i1, v0, 0, tau) + b1 * _lerp(normals, i0, i1, v1, 0, tau) \
            + b2 * _lerp(normals, i0, i1, v2, 0, tau)
        n1 = b0 * _lerp(normals, i0, i1, v0, 1, tau) + b1 * _lerp(normals, i0, i1, v1, 1, tau) \
            + b2 * _lerp(normals, i0, i1, v2, 1, tau)
        n2 = b0 * _lerp(normals, i0, i1, v0, 2, tau) + b1 * _lerp(normals, i0, i1, v1, 2, tau) \
            + b2 * _lerp(normals, i0, i1, v2, 2, tau)
    else:
        # geometric normal of the face at tau, winding v0 -> v1 -> v2
        ax = _lerp(world, i0, i1, v0, 0, tau)
        ay = _lerp(world, i0, i1, v0, 1, tau)
        az = _lerp(world, i0, i1, v0, 2, tau)
        ux = _lerp(world, i0, i1, v1, 0, tau) - ax
        uy = _lerp(world, i0, i1, v1, 1, tau) - ay
        uz = _lerp(world, i0, i1, v1, 2, tau) - az
        wx = _lerp(world, i0, i1, v2, 0, tau) - ax
        wy = _lerp(world, i0, i1, v2, 1, tau) - ay
        wz = _lerp(world, i0, i1, v2, 2, tau) - az
        n0 = uy * wz - uz * wy
        n1 = uz * wx - ux * wz
        n2 = ux * wy - uy * wx
    ln = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    if ln > 0.0:
        normal[r, 0] = n0 / ln
        normal[r, 1] = n1 / ln
        normal[r, 2] = n2 / ln
    else:
        normal[r, 0] = 0.0
        normal[r, 1] = 0.0
        normal[r, 2] = 0.0
    if has_uvs:
        uv[r, 0] = b0 * uvs[f, 0, 0] + b1 * uvs[f, 1, 0] + b2 * uvs[f, 2, 0]
        uv[r, 1] = b0 * uvs[f, 0, 1] + b1 * uvs[f, 1, 1] + b2 * uvs[f, 2, 1]
    else:
        uv[r, 0] = 0.0
        uv[r, 1] = 0.0


@njit(parallel=True, cache=True)
def _fill(prows, pseg, pa, pb, pklo, pstart, pcnt, dt,
          seg_sample, seg_obj, seg_face, seg_trace, seg_facing, seg_interval, seg_interval1, seg_tau0, seg_tau1,
          seg_dir,
          dir_by_sample,
          times, cam, world, ortho, normals, has_normals, uvs, has_uvs, faces, signs,
          o_segment, o_sample, o_obj, o_face, o_trace, o_facing, o_bin, o_time, o_duration,
          bary, depth, position, normal, uv, velocity):
    """Every fragment of the listed pieces: bin part, time, duration, copied segment fields and
    the exact attributes, written in place (one pass, no per-fragment temporaries).  seg_dir holds
    one kernel direction per pixel sample (dir_by_sample) or per segment."""
    for q in prange(prows.shape[0]):
        p = prows[q]
        s = pseg[p]
        ds = seg_sample[s] if dir_by_sample else s
        a = pa[p]
        b = pb[p]
        k0 = pklo[p]
        for m in range(pcnt[p]):
            r = pstart[p] + m
            kf = k0 + m
            # bin edges as k*dt: the same float on both sides of an edge, so durations telescope
            lo = max(a, kf * dt)
            hi = min(b, (kf + 1.0) * dt)
            t = 0.5 * (lo + hi)
            o_segment[r] = s
            o_sample[r] = seg_sample[s]
            o_obj[r] = seg_obj[s]
            o_face[r] = seg_face[s]
            o_trace[r] = seg_trace[s]
            o_facing[r] = seg_facing[s]
            o_bin[r] = np.int64(kf)
            o_time[r] = t
            o_duration[r] = hi - lo
            _attributes(r, s, ds, t, seg_face, seg_interval, seg_interval1, seg_tau0, seg_tau1, seg_dir,
                        times, cam, world, ortho, normals, has_normals, uvs, has_uvs, faces, signs,
                        bary, depth, position, normal, uv, velocity)


def make_fragments(segments: Segments, motions: list, camera: Camera, dt: float,
                   windows: list | None = None, rows: np.ndarray | None = None) -> Fragments:
    """Resample `segments` on the grid of spacing dt (frames); motions[o] is the MotionData of the
    segments with obj == o, windows[o] an optional list of (lo, hi) ranges the fragments are clipped
    to (None: the whole segment).  Visibility is marked across all objects (mark_visible).

    rows: optional increasing indices of the segments to use (the others are ignored), e.g. those of
    a range of pixel samples, without copying the Segments; Fragments.segment still indexes
    `segments`."""
    dt = float(dt)
    if not (np.isfinite(dt) and dt > 0.0):
        raise ValueError(f"make_fragments: the trace sampling distance dt must be a positive number of "
                         f"frames, got {dt}")
    if rows is None:
        s_obj, s_iv, s_face, s_t0, s_t1, s_sample = (segments.obj, np.maximum(segments.interval, segments.interval1),
                                                     segments.face, segments.t0, segments.t1, segments.sample)
    else:
        rows = np.asarray(rows, dtype=np.int64)
        if rows.ndim != 1 or (rows.shape[0] and (rows.min() < 0 or rows.max() >= len(segments))):
            raise ValueError(f"make_fragments: rows must be indices into the {len(segments)} segments")
        s_obj, s_iv, s_face, s_t0, s_t1, s_sample = (segments.obj[rows],
                                                     np.maximum(segments.interval[rows], segments.interval1[rows]),
                                                     segments.face[rows], segments.t0[rows],
                                                     segments.t1[rows], segments.sample[rows])
    n_seg = s_obj.shape[0]
    n_obj = int(s_obj.max()) + 1 if n_seg else 0
    if n_seg and int(s_obj.min()) < 0:
        raise ValueError("make_fragments: segments have a negative object index")
    if len(motions) < n_obj:
        raise ValueError(f"make_fragments: segments reference object {n_obj - 1} but only {len(motions)} "
                         f"motions were given; give one MotionData per object index")
    for o in range(n_obj):
        m = motions[o]
        sel = s_obj == o
        if not sel.any():
            continue
        if m is None:
            raise ValueError(f"make_fragments: object {o} has segments but no MotionData")
        iv, fc = (s_iv, s_face) if n_obj == 1 else (s_iv[sel], s_face[sel])
        top = max(m.n_samples - 1, 1)
        if iv.min() < 0 or iv.max() >= top:
            raise ValueError(f"make_fragments: object '{m.name}': segment interval {iv.max()} out of range "
                             f"for {m.n_samples} samples")
        if fc.min() < 0 or fc.max() >= m.n_faces:
            raise ValueError(f"make_fragments: object '{m.name}': segment face {fc.max()} out of range "
                             f"for {m.n_faces} faces")
    if n_seg and not (np.all(np.isfinite(s_t0)) and np.all(np.isfinite(s_t1)) and np.all(s_t1 >= s_t0)):
        raise ValueError("make_fragments: segments need finite times with t1 >= t0")

    idx, a, b = _pieces(s_t0, s_t1, s_obj, windows, n_obj)
    piece_obj = s_obj[idx]
    if rows is not None:
        idx = rows[idx]
    del s_obj, s_iv, s_face, s_t0, s_t1
    klo, khi = _bins(a, b, dt)
    cnt = (khi - klo).astype(np.int64) + 1
    total = int(cnt.sum())
    if total > MAX_FRAGMENTS:
        raise ValueError(f"make_fragments: dt={dt:g} frames would make {total} fragments; raise the trace "
                         f"sampling distance")
    start = np.cumsum(cnt) - cnt
    f8 = np.float64
    fr = Fragments(sample=np.empty(total, np.int64), obj=np.empty(total, np.int32),
                   face=np.empty(total, np.int32), segment=np.empty(total, np.int64),
                   trace=np.empty(total, np.int64), bin=np.empty(total, np.int64),
                   time=np.empty(total, f8), duration=np.empty(total, f8), bary=np.empty((total, 3), f8),
                   depth=np.empty(total, f8), position=np.empty((total, 3), f8),
                   normal=np.empty((total, 3), f8), uv=np.empty((total, 2), f8),
                   velocity=np.empty((total, 3), f8), facing=np.empty(total, np.int8),
                   visible=np.zeros(total, bool))
    if total:
        n_total = camera.n_pixel_samples
        if int(s_sample.min()) < 0 or int(s_sample.max()) >= n_total:
            raise ValueError(f"make_fragments: segment pixel samples must lie in [0, {n_total}) for this "
                             f"camera, got {int(s_sample.min())}..{int(s_sample.max())}; trace "
                             f"with the same camera")
        dir_by_sample = n_total <= max(n_seg, len(segments) if rows is not None else 0)
        if dir_by_sample:
            # fewer pixel samples than segments: one direction per sample hit (each the same float as
            # camera.sample_directions() gives it), indexed by the segment's sample in _fill
            hit = np.zeros(n_total, bool)
            hit[s_sample] = True
            used = np.flatnonzero(hit)
            del hit
            seg_dir = np.zeros((n_total, 3))
            seg_dir[used] = _directions(camera, used)
        else:
            seg_dir = _directions(camera, segments.sample)   # indexed by the segment itself
        ortho = camera.is_ortho
        for o in range(n_obj):
            prows = np.nonzero(piece_obj == o)[0]
            if prows.shape[0] == 0:
                continue
            m = motions[o]
            _, _, signs = edges_of(m.faces)
            cam = camera.to_camera(m.positions)
            normals = m.normals if m.normals is not None else np.zeros((1, 1, 3))
            uvs = m.uvs if m.uvs is not None else np.zeros((1, 3, 2))
            _fill(prows, idx, a, b, klo, start, cnt, dt,
                  segments.sample, segments.obj, segments.face, segments.trace, segments.facing,
                  segments.interval, segments.interval1, segments.tau0, segments.tau1, seg_dir, dir_by_sample,
                  m.times, cam, m.positions, ortho, normals, m.normals is not None, uvs,
                  m.uvs is not None, m.faces, signs,
                  fr.segment, fr.sample, fr.obj, fr.face, fr.trace, fr.facing, fr.bin, fr.time,
                  fr.duration, fr.bary, fr.depth, fr.position, fr.normal, fr.uv, fr.velocity)
    mark_visible(fr)
    return fr


# scratch bins per thread block in the compiled visibility pass; wider bin ranges use a sort instead
_MAX_SCRATCH_BINS = 1 << 22


@njit(cache=True, inline="always")
def _surface(trace, segment, i):
    # a segment with no trace id (-1) is a surface of its own
    return trace[i] if trace[i] >= 0 else -1 - segment[i]


@njit(parallel=True, cache=True)
def _visible_compiled(sample, bins, bmin, depth, obj, trace, segment, n_samples, nb, vis):
    """O(n) visibility: counting sort by pixel sample (stable, so fragment index order is kept within
    a sample), then per sample the nearest fragment of each bin in a scratch row, then its surface."""
    n = sample.shape[0]
    start = np.zeros(n_samples + 1, np.int64)
    for i in range(n):
        start[sample[i] + 1] += 1
    for k in range(n_samples):
        start[k + 1] += start[k]
    fill = start[:-1].copy()
    order = np.empty(n, np.int64)
    for i in range(n):
        k = sample[i]
        order[fill[k]] = i
        fill[k] += 1
    n_blocks = min(n_samples, 256)
    for blk in prange(n_blocks):
        best = np.full(nb, -1, np.int64)
        s0 = blk * n_samples // n_blocks
        s1 = (blk + 1) * n_samples // n_blocks
        for smp in range(s0, s1):
            a = start[smp]
            b = start[smp + 1]
            for q in range(a, b):
                i = order[q]
                k = bins[i] - bmin
                j = best[k]
                # strict <: on equal depth the earlier (lower index) fragment stays
                if j < 0 or depth[i] < depth[j]:
                    best[k] = i
            for q in range(a, b):
                i = order[q]
                j = best[bins[i] - bmin]
                vis[i] = obj[i] == obj[j] and _surface(trace, segment, i) == _surface(trace, segment, j)
            for q in range(a, b):
                best[bins[order[q]] - bmin] = -1


def mark_visible(frags: Fragments) -> None:
    """frags.visible = the nearest surface of each (pixel sample, time bin), across all objects.

    The nearest fragment (smallest depth; ties to the lowest fragment index) picks the winner; every
    fragment of the same pixel sample and bin on the winner's connected trace (same obj and trace id;
    a segment with trace -1 is its own trace) is visible with it.  A trace that crosses an edge or a
    TAO sample time inside a bin has several fragments there, and they tile its time: marking only
    one would lose the rest of the bin's time (a box blur would no longer be exactly time inside /
    window).  So exactly one surface per (sample, bin) is visible.
    """
    n = len(frags)
    vis = np.zeros(n, dtype=bool)
    if n:
        bmin = int(frags.bin.min())
        nb = int(frags.bin.max()) - bmin + 1
        n_samples = int(frags.sample.max()) + 1
        if nb <= _MAX_SCRATCH_BINS and n_samples <= 4 * n + (1 << 20) and int(frags.sample.min()) >= 0:
            _visible_compiled(frags.sample, frags.bin, bmin, frags.depth, frags.obj, frags.trace,
                              frags.segment, n_samples, nb, vis)
        else:
            b = frags.bin - bmin
            surf = np.where(frags.trace >= 0, frags.trace, -1 - frags.segment)
            order = np.lexsort((frags.depth, b, frags.sample))
            s, bb = frags.sample[order], b[order]
            first = np.ones(n, dtype=bool)
            first[1:] = (s[1:] != s[:-1]) | (bb[1:] != bb[:-1])
            gid = np.empty(n, dtype=np.int64)
            gid[order] = np.cumsum(first) - 1
            win = order[first]
            vis = (frags.obj == frags.obj[win][gid]) & (surf == surf[win][gid])
    frags.visible = vis
