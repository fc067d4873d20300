"""Trace fragments: segments resampled on the scene-wide time grid (DESIGN.md §4, paper §4.3).

Bin k of the grid covers [k*dt, (k+1)*dt) in absolute frames.  A fragment is the part of one segment
(clipped to the object's windows) inside one bin; its time is the part's midpoint and its duration the
part's length.  Bin edges are computed once as k*dt, so the two fragments meeting at an edge read the
same float and the durations of a segment telescope to t1 - t0 up to one rounding per fragment.

Attributes at a fragment's time are exact for the TVE's linear motion: barycentrics come from the
three edge functions e_c = D . (H_j(tau) x H_k(tau)) at that tau (the kernel's own polynomial, in the
canonical edge order with the face's signs of tao.motion.edges_of), normalised by their sum -- not from
interpolating between the segment's ends, which is wrong as soon as the triangle moves in depth.

Visibility is exact (tao/visibility.py): before the grid, every piece is cut where the nearest
surface of its pixel sample changes (the lower envelope of all objects' depths over time, split where
they cross), so a fragment is wholly visible or wholly hidden and the visible fragments of a sample
tile exactly the time some surface covers it, whatever dt.  mark_visible (per pixel sample and bin:
the nearest fragment picks a connected trace) remains for fragments whose times a time modifier moved.

Lean fragments: an object flagged in make_fragments(spans=...) gets one fragment per visible or
hidden part of a piece instead of one per bin (its effects integrate their weights in closed form and
read nothing that changes along the part).

Cost: the visibility sweep counting-sorts the
pieces by pixel sample and skips, without evaluating a depth, every sample whose pieces do not overlap
in time; one compiled parallel pass plans the rows (bins and row starts per piece), one fills them.
Most of what is left is first-touch page faults of the output: make_fragments(attributes=...) leaves
out the position, normal, uv and velocity a caller does not need (88 of ~186 bytes per fragment).
"""
from __future__ import annotations

import numpy as np

from ._numba import njit, prange
from .camera import Camera
from .motion import MotionData
from .soa import Fragments, Segments
from .visibility import exact_visibility
from .soa import SkippedAttribute, SkippedAttributeError  # noqa: F401  (public here too, where they began)

# refuse grids that would need more fragments than this (memory: ~180 bytes each)
MAX_FRAGMENTS = 200_000_000
# bytes per fragment: the fields always made (sample, obj, face, segment, trace, bin, time, duration,
# bary, depth, facing, visible) and each optional attribute (position, normal, uv, velocity)
FRAGMENT_FIXED_BYTES = 90
FRAGMENT_ATTRIBUTE_BYTES = (24, 24, 16, 24)


class FragmentBudgetError(ValueError):
    """make_fragments would need more memory than max_bytes; .n_fragments and .nbytes say how much."""

    def __init__(self, message, n_fragments, nbytes):
        super().__init__(message)
        self.n_fragments, self.nbytes = n_fragments, nbytes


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
    """Kernel directions D of the given pixel samples, bit-identical to camera.sample_directions().
    A camera with band_directions() (effects.render's band camera: the directions of its band's
    samples, made once, and the first sample's index) gives them by indexing."""
    band = getattr(camera, "band_directions", None)
    if band is not None and samples.shape[0]:
        d, p0 = band()
        if int(samples.min()) >= p0 and int(samples.max()) < p0 + d.shape[0]:
            return d[samples - p0]
    if camera.samples == 1:
        # the pixel centre: exactly the sample_positions() value, without building all of them
        pix = samples
        pos = np.empty((samples.shape[0], 2))
        pos[:, 0] = (pix % camera.width).astype(np.float64) + 0.5
        pos[:, 1] = (pix // camera.width).astype(np.float64) + 0.5
        return camera.sample_directions(pos)
    return camera.sample_directions(camera.sample_positions()[samples])


# Optional attributes (make_fragments(attributes=...)); time, duration, bary, depth, the copied segment
# fields and visible are always made.
ATTRIBUTES = ("position", "normal", "uv", "velocity")


def _skipped(name: str) -> SkippedAttribute:
    return SkippedAttribute(name, f"fragment attribute '{name}' was not computed: make_fragments was called with "
                                  f"attributes= leaving it out; include '{name}' in attributes (or pass "
                                  f"attributes=None for all of {', '.join(ATTRIBUTES)})")


def _wanted(attributes) -> tuple:
    """(position, normal, uv, velocity) flags from make_fragments' attributes argument."""
    if attributes is None:
        return (True,) * len(ATTRIBUTES)
    if isinstance(attributes, str):
        attributes = (attributes,)
    names = set(attributes)
    unknown = sorted(str(n) for n in names - set(ATTRIBUTES))
    if unknown:
        raise ValueError(f"make_fragments: unknown attribute(s) {', '.join(map(repr, unknown))} in attributes; "
                         f"the optional ones are {', '.join(ATTRIBUTES)} (time, duration, bary, depth and "
                         f"visible are always made)")
    return tuple(n in names for n in ATTRIBUTES)


def _face_edge_signs(faces: np.ndarray) -> np.ndarray:
    """tao.motion.edges_of's face_edge_sign alone, (F, 3) int8 (the same formula, without finding the
    unique edges: made per call for the whole mesh): +1 where corner c's edge (v[(c+1)%3],
    v[(c+2)%3]) runs from the lower vertex index to the higher, else -1."""
    faces = np.asarray(faces, dtype=np.int64)
    return np.where(faces[:, [1, 2, 0]] < faces[:, [2, 0, 1]], 1, -1).astype(np.int8)


def _pieces(t0: np.ndarray, t1: np.ndarray, obj: np.ndarray, windows, n_obj: int):
    """Segments (given by their times and objects) clipped to their object's windows:
    (index into t0, a, b) per piece."""
    if windows is None:
        # the times themselves: nothing downstream writes to a piece's ends
        return np.arange(t0.shape[0], dtype=np.int64), t0, t1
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
def _bin_range(a, b, dt):
    """First and last bin index touched by the piece [a, b] (a part of zero length only when a == b).
    The division may round across an edge: k*dt <= a < (k+1)*dt is made to hold for the products used.
    tests/test_fragments.py checks it bit for bit against a numpy form."""
    klo = np.floor(a / dt)
    if klo * dt > a:
        klo -= 1.0
    if (klo + 1.0) * dt <= a:
        klo += 1.0
    khi = np.ceil(b / dt) - 1.0
    if (khi + 1.0) * dt < b:
        khi += 1.0
    if khi * dt >= b:
        khi -= 1.0
    if khi < klo:
        khi = klo
    return klo, khi


@njit(parallel=True, cache=True, nogil=True)
def _plan(pa, pb, pn, dt, start, kmin, kmax):
    """One parallel pass over the pieces: start[p] = first fragment row of piece p (start[n] = the
    total), and per block of pieces the smallest first bin (kmin) and largest last bin (kmax).  A
    piece with pn[p] = 0 gets one fragment per time bin it touches, one with pn[p] = n > 0 n
    fragments of equal length (n = 1: lean fragments, one however long)."""
    n = pa.shape[0]
    n_blocks = kmin.shape[0]
    bsum = np.zeros(n_blocks, np.int64)
    for blk in prange(n_blocks):
        p0 = blk * n // n_blocks
        p1 = (blk + 1) * n // n_blocks
        acc = np.int64(0)
        lo = np.inf
        hi = -np.inf
        for p in range(p0, p1):
            klo, khi = _bin_range(pa[p], pb[p], dt)
            acc += pn[p] if pn[p] > 0 else np.int64(khi - klo) + 1
            start[p + 1] = acc
            lo = min(lo, klo)
            hi = max(hi, khi)
        bsum[blk] = acc
        kmin[blk] = lo
        kmax[blk] = hi
    off = np.int64(0)
    for blk in range(n_blocks):
        c = bsum[blk]
        bsum[blk] = off
        off += c
    start[0] = 0
    for blk in prange(n_blocks):
        o = bsum[blk]
        if o:
            for p in range(blk * n // n_blocks, (blk + 1) * n // n_blocks):
                start[p + 1] += o


@njit(cache=True, inline="always")
def _attributes(r, s, ds, ftime, i0, seg_interval, seg_interval1, seg_tau0, seg_tau1, seg_dir,
                times, cam, world, ortho, normals, has_normals, uvs, has_uvs, faces, signs, f, want,
                bary, depth, position, normal, uv, velocity):
    """The attributes of fragment row r (segment s on face f, direction row ds of seg_dir) at time
    ftime, in TAO interval i0 (the one holding ftime; 0 for a single sample); want: the flags of
    ATTRIBUTES to write."""
    want_position, want_normal, want_uv, want_velocity = want
    n_t = times.shape[0]
    if n_t == 1:
        i1 = 0
        tau = 0.0
        span = 0.0
    else:
        ia = seg_interval[s]
        ib = max(seg_interval1[s], ia)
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
    if want_position or want_velocity:
        for x in range(3):
            if want_position:
                p0 = _lerp(world, i0, i1, v0, x, tau)
                p1 = _lerp(world, i0, i1, v1, x, tau)
                p2 = _lerp(world, i0, i1, v2, x, tau)
                position[r, x] = b0 * p0 + b1 * p1 + b2 * p2
            if want_velocity:
                if span > 0.0:
                    velocity[r, x] = (b0 * (world[i1, v0, x] - world[i0, v0, x])
                                      + b1 * (world[i1, v1, x] - world[i0, v1, x])
                                      + b2 * (world[i1, v2, x] - world[i0, v2, x])) / span
                else:
                    velocity[r, x] = 0.0
    if want_normal:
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
    if want_uv:
        if has_uvs:
            uv[r, 0] = b0 * uvs[f, 0, 0] + b1 * uvs[f, 1, 0] + b2 * uvs[f, 2, 0]
            uv[r, 1] = b0 * uvs[f, 0, 1] + b1 * uvs[f, 1, 1] + b2 * uvs[f, 2, 1]
        else:
            uv[r, 0] = 0.0
            uv[r, 1] = 0.0


@njit(parallel=True, cache=True, nogil=True)
def _fill(prows, pseg, pa, pb, pvis, pn, pstart, dt,
          seg_sample, seg_obj, seg_face, seg_trace, seg_facing, seg_interval, seg_interval1, seg_tau0, seg_tau1,
          seg_dir, dir_by_sample,
          times, cam, world, ortho, normals, has_normals, uvs, has_uvs, faces, signs, want,
          o_segment, o_sample, o_obj, o_face, o_trace, o_facing, o_bin, o_time, o_duration, o_visible,
          bary, depth, position, normal, uv, velocity):
    """Every fragment of the listed pieces (pn as for _plan): bin part or equal part, time, duration,
    visible (pvis of its piece),
    copied segment fields and
    the attributes flagged in want, written in place (rows pstart[p] .. pstart[p + 1] - 1 for piece p; one
    pass, no per-fragment temporaries).  seg_dir holds one kernel direction per pixel sample
    (dir_by_sample) or per segment."""
    n_t = times.shape[0]
    for q in prange(prows.shape[0]):
        p = prows[q]
        s = pseg[p]
        ds = seg_sample[s] if dir_by_sample else s
        a = pa[p]
        b = pb[p]
        k0, _ = _bin_range(a, b, dt)
        r0 = pstart[p]
        smp = seg_sample[s]
        ob = seg_obj[s]
        f = seg_face[s]
        tr = seg_trace[s]
        fc = seg_facing[s]
        ia = seg_interval[s]
        ib = max(seg_interval1[s], ia)
        i0 = ia
        vis = pvis[p]
        n_eq = pn[p]
        for m in range(pstart[p + 1] - r0):
            r = r0 + m
            if n_eq > 0:
                # n_eq equal parts of the piece (one: the whole piece); an inner edge is the same
                # expression on both sides, so durations telescope.  The bin is the one holding t.
                lo = a if m == 0 else a + (b - a) * (m / n_eq)
                hi = b if m == n_eq - 1 else a + (b - a) * ((m + 1) / n_eq)
                t = 0.5 * (lo + hi)
                kf, _ = _bin_range(t, t, dt)
            else:
                kf = k0 + m
                # bin edges as k*dt: the same float on both sides of an edge, so durations telescope
                lo = max(a, kf * dt)
                hi = min(b, (kf + 1.0) * dt)
                t = 0.5 * (lo + hi)
            o_segment[r] = s
            o_sample[r] = smp
            o_obj[r] = ob
            o_face[r] = f
            o_trace[r] = tr
            o_facing[r] = fc
            o_bin[r] = np.int64(kf)
            o_time[r] = t
            o_duration[r] = hi - lo
            o_visible[r] = vis
            if n_t == 1:
                i0 = 0
            else:
                # the interval holding t: the last i in [ia, ib] with times[i] <= t (ia if none).  The
                # times of a piece's fragments do not decrease, so the search goes on from the last one.
                while i0 < ib and times[i0 + 1] <= t:
                    i0 += 1
            _attributes(r, s, ds, t, i0, seg_interval, seg_interval1, seg_tau0, seg_tau1, seg_dir,
                        times, cam, world, ortho, normals, has_normals, uvs, has_uvs, faces, signs, f, want,
                        bary, depth, position, normal, uv, velocity)


class Adapt:
    """How an object's fragments adapt to what its shading reads (make_fragments(adapt=)).

    texel_uvs   (M, F, 3, 2) per UV map the shading's image textures read: each face's corner UVs
                times the texture's size in texels over the texel tolerance; None: no texture
    angle       the tolerance on the shading normal's turn along a fragment, radians (0: not read)
    max_length  the longest fragment, frames (inf: no bound), e.g. the occluders' time sampling
    cuts        sorted times every fragment is cut at (the edges of the effects' windows)
    keep_hidden False: the hidden parts are left out (the object's effects read only what is
                visible there; the parts a grid callable claims keep theirs)"""

    def __init__(self, texel_uvs=None, angle: float = 0.0, max_length: float = np.inf, cuts=(),
                 keep_hidden: bool = True):
        self.keep_hidden = bool(keep_hidden)
        self.texel_uvs = None if texel_uvs is None else np.ascontiguousarray(texel_uvs, dtype=np.float64)
        if self.texel_uvs is not None and (self.texel_uvs.ndim != 4 or self.texel_uvs.shape[2:] != (3, 2)
                                           or not np.all(np.isfinite(self.texel_uvs))):
            raise ValueError("Adapt: texel_uvs must be finite (M, F, 3, 2) corner UVs in texels")
        self.angle = float(angle)
        if not (np.isfinite(self.angle) and self.angle >= 0.0):
            raise ValueError(f"Adapt: the normal tolerance must be a finite angle >= 0, got {angle}")
        self.max_length = float(max_length)
        if not self.max_length > 0.0:
            raise ValueError(f"Adapt: max_length must be > 0 frames, got {max_length}")
        self.cuts = np.unique(np.asarray(cuts, dtype=np.float64))
        if not np.all(np.isfinite(self.cuts)):
            raise ValueError("Adapt: cut times must be finite")


def _split_at(a, b, cuts, rows):
    """For pieces `rows` (ends a, b): the number of cut times strictly inside each and the index of
    the first in `cuts`."""
    first = np.searchsorted(cuts, a[rows], side="right")
    last = np.searchsorted(cuts, b[rows], side="left")
    return np.maximum(last - first, 0), first


def _adapted(idx, a, b, pvis, pn, segments, adapt, grid, dt, object_data, motions, seg_dir, dir_by_sample,
             ortho, n_obj):
    """The pieces of adapted objects (not lean) cut at their Adapt.cuts, and pn of each part that
    grid does not claim from _adaptive_counts; other pieces as they were, in the same order."""
    n = idx.shape[0]
    sobj = segments.obj[idx] if n_obj > 1 else np.zeros(n, np.int32)
    live = pn == 0
    extra = np.zeros(n, np.int64)
    first = np.zeros(n, np.int64)
    cut_list, offset = [], 0
    chosen = np.zeros(n, bool)
    for o in range(min(n_obj, len(adapt))):
        ad = adapt[o]
        if ad is None or object_data[o] is None:
            continue
        rows = np.flatnonzero(live & (sobj == o))
        if not rows.size:
            continue
        chosen[rows] = True
        if ad.cuts.size:
            k, f0 = _split_at(a, b, ad.cuts, rows)
            extra[rows] = k
            first[rows] = f0 + offset
            cut_list.append(ad.cuts)
            offset += ad.cuts.size
    if not chosen.any():
        return idx, a, b, pvis, pn
    if extra.any():
        cuts = np.concatenate(cut_list)
        rep = extra + 1
        src = np.repeat(np.arange(n), rep)
        start = np.cumsum(rep) - rep
        j = np.arange(src.shape[0]) - start[src]          # part j of its piece, 0 .. extra
        ci = first[src] + j                               # the cut ending part j (when j < extra)
        na = np.where(j == 0, a[src], cuts[np.clip(ci - 1, 0, cuts.size - 1)])
        nb = np.where(j == extra[src], b[src], cuts[np.clip(ci, 0, cuts.size - 1)])
        idx, a, b, pvis, pn, chosen, sobj = idx[src], na, nb, pvis[src], pn[src], chosen[src], sobj[src]
    drop = None
    for o in range(min(n_obj, len(adapt))):
        ad = adapt[o]
        if ad is None or object_data[o] is None:
            continue
        rows = np.flatnonzero(chosen & (sobj == o))
        if rows.size and grid is not None:
            keep = np.asarray(grid(o, segments.sample[idx[rows]], a[rows], b[rows]), bool)
            if keep.shape != rows.shape:
                raise ValueError(f"make_fragments: grid gave {keep.shape} flags for {rows.shape[0]} parts")
            rows = rows[~keep]
        if not ad.keep_hidden and rows.size:
            hidden = rows[~pvis[rows]]
            if hidden.size:
                drop = np.zeros(idx.shape[0], bool) if drop is None else drop
                drop[hidden] = True
                rows = rows[pvis[rows]]
        if not rows.size:
            continue
        m = motions[o]
        times, cam, faces, signs, positions = object_data[o]
        normals = m.normals if ad.angle > 0.0 else None
        has_normals = normals is not None
        if not has_normals:
            normals = np.zeros((1, 1, 3))
        texel_uvs = ad.texel_uvs if ad.texel_uvs is not None else np.zeros((0, m.n_faces, 3, 2))
        if texel_uvs.shape[1] != m.n_faces:
            raise ValueError(f"make_fragments: object '{m.name}': Adapt.texel_uvs has {texel_uvs.shape[1]} faces, "
                             f"the mesh {m.n_faces}")
        _adaptive_counts(rows, idx, a, b, dt, segments.sample, segments.face, segments.interval,
                         segments.interval1, segments.tau0, segments.tau1, seg_dir, dir_by_sample, times, cam,
                         positions, ortho, normals, has_normals, faces, signs, texel_uvs,
                         1.0 / ad.angle if ad.angle > 0.0 else 0.0,
                         1.0 / ad.max_length if np.isfinite(ad.max_length) else 0.0, pn)
    if drop is not None:
        keep = ~drop
        idx, a, b, pvis, pn = idx[keep], a[keep], b[keep], pvis[keep], pn[keep]
    return idx, a, b, pvis, pn


@njit(parallel=True, cache=True, nogil=True)
def _adaptive_counts(prows, pseg, pa, pb, dt, seg_sample, seg_face, seg_interval, seg_interval1, seg_tau0, seg_tau1,
                     seg_dir, dir_by_sample, times, cam, world, ortho, normals, has_normals, faces, signs,
                     texel_uvs, inv_angle, inv_length, pn):
    """pn[p] for the listed pieces of one object: the fewest equal parts that keep, along each, the
    travel of every texture under the pixel sample (texel_uvs (M, F, 3, 2): the corner UVs of each
    map in texels over the texel tolerance, so the travel is |sum_c db_c uv_c| for the change db of
    the barycentrics between the piece's ends), the angle between the shading normals at its ends
    times inv_angle (1 / the angle tolerance; 0: not read) and its length times inv_length at most 1
    per part; 0 (one fragment per time bin, as without adaptation) when that is as many parts as
    the piece has bins."""
    n_t = times.shape[0]
    want = (False, inv_angle > 0.0, False, False)
    none3 = np.zeros((0, 3))
    none2 = np.zeros((0, 2))
    no_uvs = np.zeros((1, 3, 2))
    n = prows.shape[0]
    n_blocks = min(n, 256)
    for blk in prange(n_blocks):
        # scratch rows for the two ends, once per block of pieces
        bary = np.empty((2, 3))
        depth = np.empty(2)
        normal = np.empty((2, 3))
        for q in range(blk * n // n_blocks, (blk + 1) * n // n_blocks):
            p = prows[q]
            a = pa[p]
            b = pb[p]
            klo, khi = _bin_range(a, b, dt)
            n_bins = np.int64(khi - klo) + 1
            if n_bins <= 1:
                pn[p] = 0
                continue
            s = pseg[p]
            ds = seg_sample[s] if dir_by_sample else s
            f = seg_face[s]
            ia = seg_interval[s]
            ib = max(seg_interval1[s], ia)
            for e in range(2):
                t = a if e == 0 else b
                i0 = ia
                if n_t == 1:
                    i0 = 0
                else:
                    while i0 < ib and times[i0 + 1] <= t:
                        i0 += 1
                _attributes(e, s, ds, t, i0, seg_interval, seg_interval1, seg_tau0, seg_tau1, seg_dir,
                            times, cam, world, ortho, normals, has_normals, no_uvs, False, faces, signs, f, want,
                            bary, depth, none3, normal, none2, none3)
            d0 = bary[1, 0] - bary[0, 0]
            d1 = bary[1, 1] - bary[0, 1]
            d2 = bary[1, 2] - bary[0, 2]
            need = (b - a) * inv_length
            for mp in range(texel_uvs.shape[0]):
                for x in range(2):
                    d = abs(d0 * texel_uvs[mp, f, 0, x] + d1 * texel_uvs[mp, f, 1, x] + d2 * texel_uvs[mp, f, 2, x])
                    need = max(need, d)
            if inv_angle > 0.0:
                c = normal[0, 0] * normal[1, 0] + normal[0, 1] * normal[1, 1] + normal[0, 2] * normal[1, 2]
                c = min(1.0, max(-1.0, c))
                need = max(need, np.arccos(c) * inv_angle)
            if need != need:
                k = n_bins          # NaN: no bound on the change, so the bins
            elif need > 1.0:
                k = np.int64(np.ceil(min(need, 1e18)))
            else:
                k = np.int64(1)
            pn[p] = 0 if k >= n_bins else k


def _kept(keep, idx, a, b, pvis, segments, n_obj):
    """The pieces keep() says some effect reads (make_fragments(keep=))."""
    mask = np.ones(idx.shape[0], bool)
    po = segments.obj[idx]
    for o in (range(n_obj) if n_obj > 1 else (int(po[0]),)):
        sel = np.flatnonzero(po == o) if n_obj > 1 else None
        rows = idx if sel is None else idx[sel]
        if rows.shape[0] == 0:
            continue
        r = keep(int(o), segments.face[rows], segments.sample[rows], a if sel is None else a[sel],
                 b if sel is None else b[sel], pvis if sel is None else pvis[sel])
        if r is None:
            continue
        r = np.asarray(r, bool)
        if r.shape != rows.shape:
            raise ValueError(f"make_fragments: keep() gave {r.shape} flags for {rows.shape[0]} pieces of object {o}")
        if sel is None:
            mask = r.copy()
        else:
            mask[sel] = r
    if mask.all():
        return idx, a, b, pvis
    return idx[mask], a[mask], b[mask], pvis[mask]


def make_fragments(segments: Segments, motions: list, camera: Camera, dt: float,
                   windows: list | None = None, rows: np.ndarray | None = None,
                   attributes=None, max_bytes: int | None = None, spans=None, adapt=None,
                   grid=None, keep=None, by_object: bool = False) -> Fragments:
    """Resample `segments` on the grid of spacing dt (frames); motions[o] is the MotionData of the
    segments with obj == o, windows[o] an optional list of (lo, hi) ranges the fragments are clipped
    to (None: the whole segment).  Visibility is exact across all objects (tao.visibility): pieces
    are cut where the nearest surface of their pixel sample changes, so a fragment is wholly visible
    or wholly hidden.

    rows: optional increasing indices of the segments to use (the others are ignored), e.g. those of
    a range of pixel samples, without copying the Segments; Fragments.segment still indexes
    `segments`.

    attributes: the optional attributes to compute, a subset of ATTRIBUTES (position, normal, uv,
    velocity); None (the default) computes all.  The others are SkippedAttribute stand-ins that
    raise SkippedAttributeError when read.  The attributes computed are the same bits whatever the
    subset (time, duration, bary, depth, visible and the segment fields are always made).

    spans: optional per-object flags (None: all False).  An object with spans[o] true gets one
    fragment per visible or hidden part of each piece, however long, instead of one per time bin:
    for effects whose result does not depend on how a surface's time is cut (weights integrated in
    closed form over [time - duration/2, time + duration/2]) and that read nothing that changes
    along it (lean fragments; the renderer decides, effects.render._lean_objects).  Its fragments'
    bin is the bin holding their time.

    adapt: optional per-object Adapt (None: one fragment per bin).  An object's pieces are cut at
    adapt[o].cuts (times where its effects' windows change), and each
    part gets as many fragments of equal length as keep the change of what its shading reads under
    the tolerance along each one (Adapt; _adaptive_counts), never more than its bins (then it is cut
    on the grid, as without adapt).  grid: optional callable(o, sample, a, b) -> bool per part of
    object o (pixel samples, ends): the parts that keep the grid (an effect that does not span may
    read them).  Fragments of an adapted part carry the bin holding their time.

    keep: optional callable(o, face, sample, a, b, visible) -> bool mask or None, called once per
    object o with its pieces after visibility (arrays of their faces, pixel samples, ends and
    visibility): the pieces no effect reads (False) give no fragments; None keeps all of them.  They
    still took part in visibility, so the others are cut and marked as without it.

    max_bytes: the fragments' memory limit (None: only MAX_FRAGMENTS); the exact count is known
    before anything is allocated, and more raises FragmentBudgetError.

    by_object: the fragments grouped by object (increasing), each object's in the order they have
    otherwise, so that one object's fragments are a slice (the same rows as a boolean take of
    obj == o, without copying them).

    A small call (fewer segments than tao._numba.SERIAL_WORK) runs its compiled passes on the calling
    thread alone (serial_below): the same fragments."""
    from ._numba import serial_below
    with serial_below(len(segments) if rows is None else np.shape(rows)[0]):
        return _make_fragments(segments, motions, camera, dt, windows, rows, attributes, max_bytes, spans, adapt,
                               grid, keep, by_object)


def _make_fragments(segments, motions, camera, dt, windows, rows, attributes, max_bytes, spans, adapt, grid, keep,
                    by_object=False):
    want = _wanted(attributes)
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
    first = segments.interval if rows is None else segments.interval[rows]
    if n_seg and int(first.min()) < 0:
        raise ValueError(f"make_fragments: segment interval {int(first.min())} is negative; segments must come "
                         f"from the kernel (interval .. interval1 of the object's TAO)")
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
    del s_iv
    if n_seg and not (np.all(np.isfinite(s_t0)) and np.all(np.isfinite(s_t1)) and np.all(s_t1 >= s_t0)):
        raise ValueError("make_fragments: segments need finite times with t1 >= t0")

    idx, a, b = _pieces(s_t0, s_t1, s_obj, windows, n_obj)
    n_pieces = idx.shape[0]
    if rows is not None:
        idx = rows[idx]
    del s_obj, s_face, s_t0, s_t1
    n_total = camera.n_pixel_samples
    if n_seg:
        smin, smax = int(s_sample.min()), int(s_sample.max())
        if smin < 0 or smax >= n_total:
            raise ValueError(f"make_fragments: segment pixel samples must lie in [0, {n_total}) for this "
                             f"camera, got {smin}..{smax}; trace with the same camera")
    dir_by_sample = n_total <= max(n_seg, len(segments) if rows is not None else 0)
    if not n_pieces:
        seg_dir = np.zeros((0, 3))
    elif dir_by_sample:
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
    del s_sample
    ortho = camera.is_ortho
    # per object: camera-space positions and face edge signs (the visibility sweep and _fill share them)
    object_data = [None] * n_obj
    if n_pieces:
        present = np.zeros(n_obj, bool)
        present[segments.obj[idx]] = True
        for o in np.flatnonzero(present):
            m = motions[o]
            signs = _face_edge_signs(m.faces)
            positions = m.positions
            object_data[o] = (m.times, camera.to_camera(positions), m.faces, signs, positions)
    # exact visibility: pieces cut where the nearest surface of their pixel sample changes
    from ._numba import numba
    piece, a, b, pvis = exact_visibility(idx, a, b, segments.sample, segments.obj, segments.face,
                                         segments.interval, segments.interval1, segments.tau0, segments.tau1,
                                         seg_dir, dir_by_sample, [None if d is None else d[:4] for d in object_data],
                                         ortho, numba.get_num_threads())
    if piece is not None:
        idx = idx[piece]
        del piece
    if keep is not None and idx.shape[0]:
        idx, a, b, pvis = _kept(keep, idx, a, b, pvis, segments, n_obj)
    n_pieces = idx.shape[0]
    piece_obj = None if n_obj <= 1 else segments.obj[idx]
    pn = np.zeros(n_pieces, np.int64)     # 0: one fragment per bin; n > 0: n equal parts (_plan)
    if spans is not None and any(spans[o] for o in range(min(n_obj, len(spans)))):
        flags = np.zeros(max(n_obj, 1), np.bool_)
        for o in range(min(n_obj, len(spans))):
            flags[o] = bool(spans[o])
        pn[flags[segments.obj[idx]]] = 1
    if adapt is not None and n_pieces and any(adapt[o] is not None for o in range(min(n_obj, len(adapt)))):
        idx, a, b, pvis, pn = _adapted(idx, a, b, pvis, pn, segments, adapt, grid, dt, object_data, motions,
                                       seg_dir, dir_by_sample, ortho, n_obj)
        n_pieces = idx.shape[0]
        piece_obj = None if n_obj <= 1 else segments.obj[idx]
    if by_object and piece_obj is not None and n_pieces:
        # a stable partition by object (a pass per object: objects are few)
        order = np.concatenate([np.flatnonzero(piece_obj == o) for o in range(n_obj)])
        idx, a, b, pvis, pn, piece_obj = idx[order], a[order], b[order], pvis[order], pn[order], piece_obj[order]
        del order
    start = np.empty(n_pieces + 1, np.int64)
    n_blocks = min(n_pieces, 64)
    kmin = np.empty(n_blocks)
    kmax = np.empty(n_blocks)
    start[0] = 0
    if n_pieces:
        _plan(a, b, pn, dt, start, kmin, kmax)
    total = int(start[-1])
    if total > MAX_FRAGMENTS:
        raise ValueError(f"make_fragments: dt={dt:g} frames would make {total} fragments; raise the trace "
                         f"sampling distance")
    nbytes = total * (FRAGMENT_FIXED_BYTES + sum(b for b, w in zip(FRAGMENT_ATTRIBUTE_BYTES, want) if w))
    if max_bytes is not None and nbytes > max_bytes:
        raise FragmentBudgetError(f"make_fragments: dt={dt:g} frames would make {total} fragments "
                                  f"({nbytes >> 20} MiB), more than the {int(max_bytes) >> 20} MiB allowed",
                                  total, nbytes)
    f8 = np.float64

    def optional(flag, name, width):
        return np.empty((total, width), f8) if flag else _skipped(name)

    fr = Fragments(sample=np.empty(total, np.int64), obj=np.empty(total, np.int32),
                   face=np.empty(total, np.int32), segment=np.empty(total, np.int64),
                   trace=np.empty(total, np.int64), bin=np.empty(total, np.int64),
                   time=np.empty(total, f8), duration=np.empty(total, f8), bary=np.empty((total, 3), f8),
                   depth=np.empty(total, f8), position=optional(want[0], "position", 3),
                   normal=optional(want[1], "normal", 3), uv=optional(want[2], "uv", 2),
                   velocity=optional(want[3], "velocity", 3), facing=np.empty(total, np.int8),
                   visible=np.zeros(total, bool))
    if not total:
        return fr
    none3 = np.zeros((0, 3))
    outs = [fr.position if want[0] else none3, fr.normal if want[1] else none3,
            fr.uv if want[2] else np.zeros((0, 2)), fr.velocity if want[3] else none3]
    for o in range(n_obj):
        prows = np.arange(n_pieces, dtype=np.int64) if piece_obj is None else np.flatnonzero(piece_obj == o)
        if prows.shape[0] == 0:
            continue
        m = motions[o]
        _, cam, _, signs, positions = object_data[o]
        normals = m.normals if want[1] else None      # a rigid object computes them on access
        has_normals = normals is not None
        if not has_normals:
            normals = np.zeros((1, 1, 3))
        has_uvs = want[2] and m.uvs is not None
        uvs = m.uvs if has_uvs else np.zeros((1, 3, 2))
        _fill(prows, idx, a, b, pvis, pn, start, dt,
              segments.sample, segments.obj, segments.face, segments.trace, segments.facing,
              segments.interval, segments.interval1, segments.tau0, segments.tau1, seg_dir, dir_by_sample,
              m.times, cam, positions, ortho, normals, has_normals, uvs, has_uvs,
              m.faces, signs, want,
              fr.segment, fr.sample, fr.obj, fr.face, fr.trace, fr.facing, fr.bin, fr.time,
              fr.duration, fr.visible, fr.bary, fr.depth, *outs)
        del prows
    return fr


# bins one pixel sample may span in the compiled visibility pass (its scratch tile holds at least one
# sample); wider bin ranges use a sort instead
_MAX_SCRATCH_BINS = 1 << 18


def _compiled_visibility_fits(nb: int, n_keys: int, n: int) -> bool:
    return nb <= _MAX_SCRATCH_BINS and n_keys <= 4 * n + (1 << 20)


@njit(cache=True, inline="always")
def _surface(trace, segment, i):
    # a segment with no trace id (-1) is a surface of its own
    return trace[i] if trace[i] >= 0 else -1 - segment[i]


# visibility scratch: (pixel samples of a tile) x (bins) slots per thread, two int64 arrays of it
_TILE_SLOTS = 1 << 18
_OFF_SHIFT = 45       # rec[:, 3] = sample offset in its tile << 45 | (bin - bmin) << 23 | row count
_BIN_SHIFT = 23


@njit(parallel=True, cache=True, nogil=True)
def _tiled_runs(rstart, unit, sample, bins, obj, trace, segment, smin, bmin, tile, counts, tstart, rec):
    """Runs of fragment rows (run p: rows rstart[p] .. rstart[p + 1] - 1 with consecutive bins, all of
    one pixel sample and surface -- a piece; or row p alone when unit), counting-sorted by tile of
    `tile` consecutive pixel samples, stably (each tile's runs in increasing row order): rec[q] =
    (first row, surface, obj, sample offset in the tile << 45 | (first bin - bmin) << 23 | row count),
    tstart[t] .. tstart[t + 1] the runs of tile t.  counts: (chunks, tiles) scratch, one histogram
    per chunk of runs (filled in parallel); the result does not depend on the number of chunks.

    Why tiles and records: the kernel's face-major order puts a sample's pieces in many places, but
    a tile's pieces in a few runs per face, so the visibility pass reads the fragments nearly in
    order, and what it needs of a run sits in one 32-byte record instead of five arrays."""
    n = rec.shape[0]
    n_tiles = tstart.shape[0] - 1
    n_chunks = counts.shape[0]
    for c in prange(n_chunks):
        for p in range(c * n // n_chunks, (c + 1) * n // n_chunks):
            r0 = p if unit else rstart[p]
            counts[c, (sample[r0] - smin) // tile] += 1
    acc = np.int64(0)
    for t in range(n_tiles):
        tstart[t] = acc
        for c in range(n_chunks):
            v = counts[c, t]
            counts[c, t] = acc
            acc += v
    tstart[n_tiles] = acc
    for c in prange(n_chunks):
        for p in range(c * n // n_chunks, (c + 1) * n // n_chunks):
            r0 = p if unit else rstart[p]
            cnt = 1 if unit else rstart[p + 1] - r0
            off = sample[r0] - smin
            t = off // tile
            q = counts[c, t]
            counts[c, t] = q + 1
            rec[q, 0] = r0
            rec[q, 1] = _surface(trace, segment, r0)
            rec[q, 2] = obj[r0]
            rec[q, 3] = ((off - t * tile) << _OFF_SHIFT) | ((bins[r0] - bmin) << _BIN_SHIFT) | cnt


@njit(parallel=True, cache=True, nogil=True)
def _visible_tiled(rec, tstart, nb, depth, n_blocks, vis):
    """O(n) visibility from _tiled_runs' records: per tile, the nearest fragment of each (pixel
    sample, bin) in a scratch slot (with its run), then each fragment compares its run's surface and
    object with its slot's winner's."""
    n_tiles = tstart.shape[0] - 1
    cmask = (np.int64(1) << _BIN_SHIFT) - 1
    kmask = (np.int64(1) << (_OFF_SHIFT - _BIN_SHIFT)) - 1
    slots = _TILE_SLOTS
    for blk in prange(n_blocks):
        best = np.full(slots, -1, np.int64)
        best_run = np.zeros(slots, np.int64)
        for t in range(blk * n_tiles // n_blocks, (blk + 1) * n_tiles // n_blocks):
            a = tstart[t]
            b = tstart[t + 1]
            for q in range(a, b):
                r0 = rec[q, 0]
                w = rec[q, 3]
                base = (w >> _OFF_SHIFT) * nb + ((w >> _BIN_SHIFT) & kmask)
                for m in range(w & cmask):
                    i = r0 + m
                    j = best[base + m]
                    # strict <: on equal depth the earlier (lower index) fragment stays
                    if j < 0 or depth[i] < depth[j]:
                        best[base + m] = i
                        best_run[base + m] = q
            for q in range(a, b):
                r0 = rec[q, 0]
                w = rec[q, 3]
                base = (w >> _OFF_SHIFT) * nb + ((w >> _BIN_SHIFT) & kmask)
                for m in range(w & cmask):
                    u = best_run[base + m]
                    vis[r0 + m] = rec[q, 2] == rec[u, 2] and rec[q, 1] == rec[u, 1]
            for q in range(a, b):
                w = rec[q, 3]
                base = (w >> _OFF_SHIFT) * nb + ((w >> _BIN_SHIFT) & kmask)
                for m in range(w & cmask):
                    best[base + m] = -1


def _visible_compiled(frags: Fragments, rstart, n_runs: int, smin: int, n_keys: int, bmin: int, nb: int):
    """frags.visible by _tiled_runs + _visible_tiled (runs: rstart, or single rows when None)."""
    from ._numba import numba
    assert nb <= _TILE_SLOTS
    tile = max(1, _TILE_SLOTS // nb)
    n_tiles = -(-n_keys // tile)
    threads = numba.get_num_threads()
    n_chunks = max(1, min(threads, 16, n_runs // max(n_tiles, 1)))
    tstart = np.empty(n_tiles + 1, np.int64)
    rec = np.empty((n_runs, 4), np.int64)
    unit = rstart is None
    _tiled_runs(np.zeros(1, np.int64) if unit else rstart, unit, frags.sample, frags.bin, frags.obj,
                frags.trace, frags.segment, smin, bmin, tile, np.zeros((n_chunks, n_tiles), np.int64), tstart, rec)
    vis = np.zeros(len(frags), bool)
    _visible_tiled(rec, tstart, nb, frags.depth, min(n_tiles, 4 * threads), vis)
    frags.visible = vis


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
        smin = int(frags.sample.min())
        n_keys = int(frags.sample.max()) - smin + 1
        if _compiled_visibility_fits(nb, n_keys, n):
            _visible_compiled(frags, None, n, smin, n_keys, bmin, nb)
            return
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
