"""The kernel's Python driver (DESIGN.md §3): windows and their clipping to sampling intervals, the
object prepared in camera space, chunks, the thread pool of band tasks with progress and cancel, the
result arrays, and the public trace_object / trace_scene."""
from __future__ import annotations

import collections
import time

import numpy as np

from .._numba import serial_below
from ..camera import Camera
from ..motion import MotionData, edges_of
from ..sampling import merge_windows
from ..soa import CROSS_SAMPLE, CROSS_WINDOW, Segments
from .bands import _band_lists
from .bands import _connect_bands as _connect_bands_compiled
from .bands import _run_bands as _run_bands_compiled
from .boxes import _chunk_boxes, _interval_tests
from .dispatch import FastCall
from .edges import _edge_coeffs
from .output import _SEGMENT_BYTES, _alloc_out_numpy, _empty_out, _out_fields, _skipped_ends

# the band tasks' compiled functions take tuples of many arrays (O, G, C), which numba's dispatcher
# types in Python at every call (tao/kernel/dispatch.py): called through FastCall instead
_run_bands = FastCall(_run_bands_compiled)
_connect_bands = FastCall(_connect_bands_compiled)


# Longest wait for a band task before cancel is polled again (seconds).
_POLL_SECONDS = 0.1


class TraceCancelled(Exception):
    """Raised by trace_object / trace_scene when should_cancel() returned True."""


# Work per task between cancel checks: at ~40-80 ns per pixel-TVE test on one busy core, 5e6 tests
# take well under a second, so cancel answers within about a second.
_TASK_TESTS = 5_000_000
# candidate pixel samples per task at least, when a trace covers rectangles (trace_object(regions=)):
# many small rectangles would otherwise each pay for 8 tasks per thread
_RECT_TASK_SAMPLES = 20_000
# Edge coefficient memory per chunk (N at the samples, N1, N2: 9 float64 per edge and interval).
_CHUNK_COEFF_BYTES = 128 * 1024 * 1024


# per-row candidate spans in the kernel (False: whole boxes; tests compare the two)
_ROW_SPANS = True
# hits with at most two edges changing sign once each take the direct path in _tve (False: every
# hit takes the general path; tests compare the two)
_DIRECT_HITS = True


def _merge_windows(windows, name):
    """tao.sampling.merge_windows, its errors naming the object."""
    return merge_windows(windows, what=f"object '{name}': windows")


def _intersect_windows(a, b):
    """Intersection of two merged lists of (lo, hi) windows (instants kept)."""
    out = []
    for lo, hi in a:
        for blo, bhi in b:
            x, y = max(lo, blo), min(hi, bhi)
            if x <= y:
                out.append((x, y))
    return _merge_windows(out, "")


def _clip_ranges(times, windows):
    """Per interval the tau ranges to keep (CSR), with the kind and absolute time at each end: a
    window end is CROSS_WINDOW at exactly the window's time, a sample inside a window CROSS_SAMPLE.
    windows are merged (disjoint, sorted); vectorised over intervals."""
    n_int = times.shape[0] - 1
    t_first, t_last = float(times[0]), float(times[-1])
    cols = [[] for _ in range(7)]  # interval, tau_lo, tau_hi, kind_lo, kind_hi, t_lo, t_hi
    for lo, hi in windows:
        lo = max(lo, t_first)
        hi = min(hi, t_last)
        if lo > hi:
            continue
        if lo == hi:
            g = int(np.searchsorted(times, lo, side="right") - 1)
            g = min(max(g, 0), n_int - 1)
            a, b = float(times[g]), float(times[g + 1])
            tau = 0.0 if lo == a else (1.0 if lo == b else (lo - a) / (b - a))
            row = ([g], [tau], [tau], [CROSS_WINDOW], [CROSS_WINDOW], [lo], [lo])
        else:
            g_lo = max(int(np.searchsorted(times, lo, side="right") - 1), 0)
            g_hi = min(int(np.searchsorted(times, hi, side="left")), n_int)
            g = np.arange(g_lo, g_hi)
            a, b = times[g], times[g + 1]
            keep = (b > lo) & (a < hi)
            g, a, b = g[keep], a[keep], b[keep]
            cut_lo = lo > a
            cut_hi = hi < b
            row = (g,
                   np.where(cut_lo, (lo - a) / (b - a), 0.0),
                   np.where(cut_hi, (hi - a) / (b - a), 1.0),
                   np.where(cut_lo | (lo == a), CROSS_WINDOW, CROSS_SAMPLE),
                   np.where(cut_hi | (hi == b), CROSS_WINDOW, CROSS_SAMPLE),
                   np.where(cut_lo, lo, a),
                   np.where(cut_hi, hi, b))
        for c, x in zip(cols, row):
            c.append(np.asarray(x))
    if cols[0]:
        g, tlo, thi, klo, khi, wlo, whi = (np.concatenate(c) for c in cols)
    else:
        g = np.zeros(0, np.int64)
        tlo = thi = wlo = whi = np.zeros(0)
        klo = khi = np.zeros(0, np.int64)
    order = np.lexsort((tlo, g))
    ptr = np.zeros(n_int + 1, np.int64)
    ptr[1:] = np.cumsum(np.bincount(g.astype(np.int64), minlength=n_int))
    return (ptr, np.ascontiguousarray(tlo[order], np.float64), np.ascontiguousarray(thi[order], np.float64),
            np.ascontiguousarray(klo[order], np.int64), np.ascontiguousarray(khi[order], np.int64),
            np.ascontiguousarray(wlo[order], np.float64), np.ascontiguousarray(whi[order], np.float64))


class _Progress:
    def __init__(self, total, progress, should_cancel):
        self.total = max(int(total), 1)
        self.done = 0
        self.progress = progress
        self.should_cancel = should_cancel

    def check(self):
        if self.should_cancel is not None and self.should_cancel():
            raise TraceCancelled("trace cancelled")

    def advance(self, n):
        self.done += float(n)
        if self.progress is not None:
            self.progress(min(1.0, self.done / self.total))

    def finish(self):
        if self.progress is not None:
            self.progress(1.0)


class _Prepared:
    """Everything the kernel needs for one object, in camera space."""

    def __init__(self, motion: MotionData, camera: Camera, obj_index, windows, merge=True, ends=True,
                 cull_back=False):
        self.motion = motion
        self.merge = bool(merge)
        self.ends = bool(ends)
        self.obj = int(obj_index)
        self.static = motion.n_samples == 1
        cam = camera.to_camera(motion.positions)
        H = camera.to_homogeneous(cam)
        w = -cam[..., 2]
        times = motion.times
        if windows is None:
            windows = [(float(times[0]), float(times[-1]))]
        self.windows = _merge_windows(windows, motion.name)
        if self.static:
            # one virtual interval with two bit-identical samples: every hit lasts the whole interval
            H = np.concatenate([H, H], axis=0)
            w = np.concatenate([w, w], axis=0)
            times = np.array([0.0, 1.0])
            clip = _clip_ranges(times, [(0.0, 1.0)] if self.windows else [])
        else:
            clip = _clip_ranges(times, self.windows)
        self.H = np.ascontiguousarray(H)
        self.w = np.ascontiguousarray(w)
        self.wT = np.ascontiguousarray(self.w.T)
        self.times = times
        self.clip = clip
        edges, face_edges, face_sign = edges_of(motion.faces)
        # C order always: one layout means one compiled specialisation of the kernel
        self.edges = np.ascontiguousarray(edges, np.int32)
        self.face_edges = np.ascontiguousarray(face_edges, np.int32)
        self.face_sign = np.ascontiguousarray(face_sign, np.int64)
        self.faces = np.ascontiguousarray(motion.faces, np.int32)
        self.ints = np.nonzero(np.diff(clip[0]) > 0)[0].astype(np.int64)
        self._clips = {}      # merged windows -> their _clip_ranges inside self.windows (clip_for)
        self.regions_seen = None   # (regions given to trace_object, the same checked)
        self.frame = np.array(camera.frame, dtype=np.float64)
        self.ortho = bool(camera.is_ortho)
        self.near = float(camera.clip_start)
        self.cull = _back_sign(motion.faces, cam, w, self.near) if cull_back else 0.0
        self.width, self.height, self.spp = camera.width, camera.height, camera.samples
        self.per_int = np.zeros(self.ints.shape[0], np.int64)
        self.shared = None    # per chunk its candidate boxes, made once for every band (share())
        if self.ints.shape[0]:
            # a small object's set-up on this thread alone (serial_below; the same counts)
            with serial_below(self.ints.shape[0] * self.faces.shape[0]):
                _interval_tests(self.H, self.w, self.faces, self.ints, self.ortho, self.near, self.frame,
                                self.width, self.height, self.spp, self.per_int)

    def share(self, max_bytes=None) -> int:
        """Make each chunk's candidate boxes (_SharedBoxes) once, for every trace of this preparation
        (a render traces it band of rows after band, two at once): a trace with rows or regions then
        looks only at the candidates reaching into its rows, and computes the edge coefficients of
        their faces' edges only.  Not made (0) when they could take more than max_bytes.  Returns
        the bytes they hold (read-only, shared by the threads tracing bands)."""
        if self.shared is None:
            n_tve = int(self.ints.shape[0]) * int(self.faces.shape[0])
            if max_bytes is not None and n_tve * _SharedBoxes.bytes_per(self.width, self.height) > max_bytes:
                return 0
            shared = {}
            for g0, n_int, f0, nf, _ in self.chunks():
                all_boxes = _all_boxes(self, g0, n_int, f0, nf)
                shared[(g0, n_int, f0, nf)] = _SharedBoxes(all_boxes)
                del all_boxes
            if max_bytes is not None and sum(b.nbytes for b in shared.values()) > max_bytes:
                return 0        # (a box beyond 32767 pixels: int32 columns)
            self.shared = shared
        return sum(b.nbytes for b in self.shared.values())

    def clip_for(self, windows):
        """_clip_ranges of the merged `windows` inside self.windows, made once per preparation (a
        render traces the same regions in every band of rows)."""
        key = tuple((float(lo), float(hi)) for lo, hi in windows)
        clip = self._clips.get(key)
        if clip is None:
            clip = self._clips[key] = _clip_ranges(self.times, _intersect_windows(windows, self.windows))
        return clip

    def chunks(self):
        """(first interval, n intervals, first face, n faces, tests) of runs of consecutive listed
        intervals, split only where their edge coefficients would exceed _CHUNK_COEFF_BYTES (the
        work inside a chunk is split in bands of pixel rows, see _trace_prepared)."""
        nf = self.faces.shape[0]
        ne = self.edges.shape[0]
        max_int = max(1, _CHUNK_COEFF_BYTES // max(1, ne * 80))
        ints, per = self.ints, self.per_int
        n = ints.shape[0]
        if n == 0:
            return
        brk = np.ones(n, bool)
        brk[1:] = ints[1:] != ints[:-1] + 1
        grp = np.cumsum(brk) - 1
        first = np.nonzero(brk)[0]
        pos = np.arange(n) - first[grp]
        brk |= (pos % max_int) == 0
        starts = np.nonzero(brk)[0]
        ends = np.append(starts[1:], n)
        csum = np.concatenate([[0], np.cumsum(per)])
        for m0, m1 in zip(starts.tolist(), ends.tolist()):
            yield int(ints[m0]), m1 - m0, 0, nf, int(csum[m1] - csum[m0])


def _closed_oriented(faces) -> bool:
    """Every edge of the triangle mesh is used by exactly two faces, once in each direction: a closed
    surface, consistently oriented (no degenerate face, no edge used by three faces)."""
    f = np.asarray(faces, np.int64)
    if f.shape[0] == 0 or np.any(f[:, 0] == f[:, 1]) or np.any(f[:, 1] == f[:, 2]) or np.any(f[:, 0] == f[:, 2]):
        return False
    a = f.ravel()
    b = f[:, [1, 2, 0]].ravel()
    n = int(f.max()) + 1
    fwd = np.sort(a * n + b)
    if np.any(fwd[1:] == fwd[:-1]):
        return False        # a directed edge twice: inconsistent orientation or a non-manifold edge
    return bool(np.array_equal(fwd, np.sort(b * n + a)))


def _back_sign(faces, cam, w, near) -> float:
    """The sign of det(H_a, H_b, H_c) of the faces that can never be the nearest surface, or 0.0.

    A closed, consistently oriented mesh wholly in front of the near plane at every sample (it moves
    linearly between them, so also in between) is seen from outside: along any ray the first
    surface it meets is entered, so faces whose normal points away from the eye are always behind
    one of its faces that point towards it.  With camera-space vertices p (eye at the origin) a face
    points away when its normal n = (p_b - p_a) x (p_c - p_a) has n . p_a > 0, and n . p_a =
    det(p_a, p_b, p_c) (also for the orthographic H = (x, y, -1): the same sign); outward normals
    are those of a positive signed volume.  0.0 when the mesh is not closed or oriented, reaches
    within a margin of the near plane, or its signed volume is small or changes sign over the
    samples (a deforming mesh turned inside out).  The caller allows culling only for an opaque
    object whose effects read no hidden fragment."""
    if not _closed_oriented(faces):
        return 0.0
    if not np.all(w > near + 1e-9 * max(1.0, abs(near))):
        return 0.0
    f = np.asarray(faces, np.int64)
    sign = 0.0
    for p in cam:       # sample by sample: a few arrays of the faces' size, not of the whole TAO
        vol = float(np.einsum("fi,fi->", p[f[:, 0]], np.cross(p[f[:, 1]], p[f[:, 2]]))) / 6.0
        box = float(np.prod(p.max(axis=0) - p.min(axis=0)))
        if not box > 0.0:
            return 0.0
        s = 1.0 if vol > 1e-6 * box else -1.0 if vol < -1e-6 * box else 0.0
        if s == 0.0 or (sign != 0.0 and s != sign):
            return 0.0
        sign = s
    return sign


def _available_memory():
    """Bytes the OS can still hand out (Linux MemAvailable), or None where unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


# _check_memory reads MemAvailable at most once per _MEM_SECONDS (a trace checks before every task,
# thousands of times on a need-driven trace, and each read of /proc/meminfo costs about 0.1 ms)
_MEM_SECONDS = 0.05
_mem_seen = [0.0, None, None]     # when, by which reader (a test may replace it), the bytes read


def _check_memory(name, n_segments):
    """Refuse (clearly) before allocating more segments than fit, instead of being killed by the OS."""
    need = n_segments * _SEGMENT_BYTES
    now = time.monotonic()
    reader = _available_memory
    if _mem_seen[1] is reader and now - _mem_seen[0] < _MEM_SECONDS:
        avail = _mem_seen[2]
    else:
        avail = reader()
        _mem_seen[:] = [now, reader, avail]
    if avail is not None and need > 0.9 * avail:
        raise MemoryError(
            f"object '{name}': {n_segments:,} trace segments need {need / 2**30:.1f} GiB but only "
            f"{avail / 2**30:.1f} GiB of memory is free; render fewer pixels at once (a border / lower "
            f"resolution / fewer samples per pixel), use fewer TAO samples, or shorten the effect windows")


def _chunk_coeffs(prep, g0, n_int, used=None):
    """The edge coefficients of a chunk's intervals g0 .. g0+n_int-1 for every edge, or only for the
    edges `used` (increasing edge indices; the other rows are left unwritten, and untouched pages
    cost no memory): each edge's coefficients are its own arithmetic, the same bits either way."""
    ne = prep.edges.shape[0]
    # edge-major: a face's TVEs are visited interval after interval, so its edges' coefficients for
    # consecutive intervals sit side by side in memory
    Ns = np.empty((ne, n_int + 1, 3))
    N1 = np.empty((ne, n_int, 3))
    N2 = np.empty((ne, n_int, 3))
    tie = np.empty((ne, n_int), np.int64)
    if used is None or 2 * used.shape[0] > ne:
        with serial_below(ne * n_int):
            _edge_coeffs(prep.H, prep.edges, g0, n_int, Ns, N1, N2, tie)
        return Ns, N1, N2, tie
    m = used.shape[0]
    if m:
        ns, n1, n2, ti = np.empty((m, n_int + 1, 3)), np.empty((m, n_int, 3)), np.empty((m, n_int, 3)), \
            np.empty((m, n_int), np.int64)
        with serial_below(m * n_int):
            _edge_coeffs(prep.H, np.ascontiguousarray(prep.edges[used]), g0, n_int, ns, n1, n2, ti)
        Ns[used] = ns
        N1[used] = n1
        N2[used] = n2
        tie[used] = ti
    return Ns, N1, N2, tie


def _all_boxes(prep, g0, n_int, f0, nf):
    """_chunk_boxes of a chunk: per TVE (row local interval * nf + face) its candidate box c0, c1, r0,
    r1 (inclusive; empty when c1 < c0 or r1 < r0) and its test count."""
    all_boxes = np.empty((n_int * nf, 5), np.int64)
    with serial_below(n_int * nf):
        _chunk_boxes(prep.H, prep.w, prep.faces, g0, n_int, f0, nf, prep.clip[0], prep.ortho,
                     prep.near, prep.frame, prep.width, prep.height, prep.cull, all_boxes)
    return all_boxes


class _SharedBoxes:
    """One chunk's non-empty candidate boxes (_chunk_boxes rows: c0, c1, r0, r1, test count), sorted by
    their first row, with the running maximum of their last rows: the candidates reaching into rows
    r0..r1 lie in one slice of them (rows_meeting).  Made once per preparation (_Prepared.share),
    read-only; int16 and int32 where the values fit (16 bytes per candidate below 32768 pixels)."""

    @staticmethod
    def bytes_per(width, height):
        return 16 if max(width, height) < 2**15 - 1 else 28

    def __init__(self, all_boxes):
        ok = (all_boxes[:, 1] >= all_boxes[:, 0]) & (all_boxes[:, 3] >= all_boxes[:, 2])
        rows = np.flatnonzero(ok)
        r0 = all_boxes[rows, 2]
        # (a stable sort: keys of 16 bits take numpy's radix sort)
        order = np.argsort(r0.astype(np.uint16) if rows.shape[0] and 0 <= int(r0.min()) and int(r0.max()) < 2**16
                           else r0, kind="stable")
        rows = rows[order]
        big = max(int(all_boxes.max()), -int(all_boxes.min())) if all_boxes.shape[0] else 0
        self.rows = np.ascontiguousarray(rows, np.int32 if all_boxes.shape[0] < 2**31 else np.int64)
        # column by column: c0, c1, r0, r1, near-plane state (pixel indices: int16 below 32768 pixels)
        self.cols = np.empty((5, rows.shape[0]), np.int16 if big < 2**15 else np.int32 if big < 2**31 else np.int64)
        for k in range(5):
            self.cols[k] = all_boxes[rows, k]
        self.r1max = np.maximum.accumulate(self.cols[3])
        self.nbytes = self.rows.nbytes + self.cols.nbytes + self.r1max.nbytes

    def rows_meeting(self, r0, r1):
        """(rows increasing, boxes as int64) of the candidates whose boxes reach into pixel rows r0..r1."""
        lo = int(np.searchsorted(self.r1max, r0, side="left"))     # before lo every box ends above r0
        hi = int(np.searchsorted(self.cols[2], r1, side="right"))  # from hi on every box starts below r1
        if hi <= lo:
            return np.zeros(0, np.int64), np.zeros((0, 5), np.int64)
        j = lo + np.flatnonzero(self.cols[3, lo:hi] >= r0)
        j = j[np.argsort(self.rows[j], kind="stable")]
        return self.rows[j].astype(np.int64), np.ascontiguousarray(self.cols[:, j].T, np.int64)


class _Sink:
    """The result arrays, filled part by part in task order while later tasks are still being traced:
    each task, once its predecessor has taken its rows, takes the next rows and copies its part (and
    its trace ids, offset by the traces before it, and the object's index) there.  Capacity is an estimate, grown (by doubling) when a
    part does not fit; untouched capacity costs no memory.  Trimmed views at the end."""

    def __init__(self, cap, ends, obj):
        import threading
        self.cond = threading.Condition()
        self.next = 0          # index of the task whose part goes in next
        self.aborted = False   # set when the trace stops early (cancel, error): waiting tasks give up
        self.copying = 0       # parts being copied right now (outside the lock)
        self.n = 0
        self.n_traces = 0
        self.cap = max(int(cap), 1024)
        self.ends = ends
        self.fields = _out_fields(ends)
        self.arrays = _empty_out(self.cap, ends)
        self.trace = np.empty(self.cap, np.int64)
        self.obj = obj
        self.objs = np.empty(self.cap, np.int32)   # the obj column, filled part by part like the rest

    def put(self, index, n, O, ids, n_tr):
        with self.cond:
            while self.next != index and not self.aborted:
                self.cond.wait()
            if self.aborted:
                return
            try:
                if self.n + n > self.cap:
                    # grow only when no copy is in flight (they write into the current arrays)
                    while self.copying:
                        self.cond.wait()
                    cap = max(2 * self.cap, self.n + n)
                    grown = _empty_out(cap, self.ends)
                    for name, arr in self.arrays.items():
                        grown[name][:self.n] = arr[:self.n]
                    trace = np.empty(cap, np.int64)
                    trace[:self.n] = self.trace[:self.n]
                    objs = np.empty(cap, np.int32)
                    objs[:self.n] = self.obj
                    self.arrays, self.trace, self.objs, self.cap = grown, trace, objs, cap
                a, b = self.n, self.n + n
                base = self.n_traces
                arrays, trace, objs = self.arrays, self.trace, self.objs
                self.n = b
                self.n_traces += n_tr
                self.copying += 1
            finally:
                self.next = index + 1
                self.cond.notify_all()
        # the copy itself outside the lock: the next task reserves its rows meanwhile
        try:
            for j, name in self.fields:
                arrays[name][a:b] = O[j][:n]
            if ids is not None:
                np.add(ids, base, out=trace[a:b])
            else:
                trace[a:b] = -1
            objs[a:b] = self.obj
        finally:
            with self.cond:
                self.copying -= 1
                self.cond.notify_all()

    def skip(self, index):
        with self.cond:
            while self.next != index and not self.aborted:
                self.cond.wait()
            self.next = index + 1
            self.cond.notify_all()

    def abort(self):
        with self.cond:
            self.aborted = True
            self.cond.notify_all()

    def result(self):
        out = {name: arr[:self.n] for name, arr in self.arrays.items()}
        if not self.ends:
            out.update(_skipped_ends())
        return out, self.trace[:self.n], self.objs[:self.n]


def _band_rows(camera_width, spp):
    """Rows per band: about 6144 pixel samples.  Smaller bands keep a band's segments in cache when
    its traces are connected, larger ones visit each TVE fewer times (the trade measured in
    docs/PERFORMANCE.md)."""
    return max(1, -(-6144 // max(1, camera_width * spp)))


def _check_rects(rects, width, height, name):
    """rects as a list of (c0, c1, r0, r1) inclusive pixel bounds clipped to the image (empty ones
    dropped); None: the whole image.  Input: (x0, y0, x1, y1) half-open pixel rectangles."""
    if rects is None:
        return [(0, width - 1, 0, height - 1)]
    out = []
    for r in rects:
        try:
            x0, y0, x1, y1 = (int(v) for v in r)
        except (TypeError, ValueError):
            raise ValueError(f"object '{name}': each traced rectangle must be (x0, y0, x1, y1) pixel "
                             f"integers, got {r!r}")
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, width), min(y1, height)
        if x1 > x0 and y1 > y0:
            out.append((x0, x1 - 1, y0, y1 - 1))
    return out


def _row_band_lists(rows, boxes, nf, band_rows, n_bands):
    """bands._band_lists of the TVE rows `rows` (increasing) with non-empty `boxes` (one per row), every
    other row empty: the same CSR lists (per band, face by face, each face in interval order), made
    with numpy from the few rows a small rectangle reaches instead of a compiled pass over every row."""
    # face, then interval: rows increase, so a stable sort by face keeps each face's intervals in
    # order (keys of 16 bits or less take numpy's radix sort)
    face = rows % nf
    order = np.argsort(face.astype(np.uint16) if nf <= 2**16 else face, kind="stable")
    rows, boxes = rows[order], boxes[order]
    b0 = boxes[:, 2] // band_rows
    cnt = boxes[:, 3] // band_rows - b0 + 1
    total = int(cnt.sum())
    first = np.cumsum(cnt) - cnt
    band = np.repeat(b0, cnt) + (np.arange(total) - np.repeat(first, cnt))
    by_band = np.argsort(band.astype(np.uint16) if n_bands <= 2**16 else band, kind="stable")
    lst = np.ascontiguousarray(np.repeat(rows, cnt)[by_band], np.int64)
    ptr = np.zeros(n_bands + 1, np.int64)
    ptr[1:] = np.cumsum(np.bincount(band, minlength=n_bands))
    return ptr, lst


class _CandidateGrid:
    """The non-empty candidate boxes of one chunk of TVEs (rows of _chunk_boxes' output: interval-major
    row = local interval * nf + face; columns c0, c1, r0, r1 inclusive, then the test count) binned on
    a grid of square cells, so a small rectangle finds the boxes that reach into it by looking at the
    few cells it covers instead of at every box of the chunk."""

    def __init__(self, all_boxes, nf, width, height, rows=None, scan=False):
        if rows is None:
            ok = (all_boxes[:, 1] >= all_boxes[:, 0]) & (all_boxes[:, 3] >= all_boxes[:, 2])
            self.rows = np.flatnonzero(ok)
            self.boxes = all_boxes[self.rows]
        else:
            # rows (increasing) and their non-empty boxes given (_SharedBoxes.rows_meeting)
            self.rows, self.boxes = rows, all_boxes
        self.interval = self.rows // nf
        self.scan = bool(scan)  # every rectangle looks at every candidate (a few rectangles only)
        self.width, self.height = width, height
        self.members = None     # the cell index, made at the first small rectangle (_index)

    def _index(self):
        b = self.boxes
        n = b.shape[0]
        width, height = self.width, self.height
        # cells of `cell` pixels, doubled while the boxes' cell entries are many more than the boxes
        # (large boxes: an object near the camera)
        cell = 32
        while True:
            cx = b[:, 1] // cell - b[:, 0] // cell + 1
            cy = b[:, 3] // cell - b[:, 2] // cell + 1
            per = cx * cy
            if int(per.sum()) <= 8 * n + 65536 or cell >= max(width, height):
                break
            cell *= 2
        self.cell = cell
        self.ncx = -(-width // cell)
        ncy = -(-height // cell)
        # every (box, cell) pair: box j covers cells (x0 + i % cx, y0 + i // cx), i < cx * cy
        total = int(per.sum())
        owner = np.repeat(np.arange(n), per)
        i = np.arange(total) - np.repeat(np.cumsum(per) - per, per)
        x = b[owner, 0] // cell + i % cx[owner]
        y = b[owner, 2] // cell + i // cx[owner]
        cell_id = y * self.ncx + x
        order = np.argsort(cell_id, kind="stable")
        self.members = owner[order]
        self.ptr = np.zeros(self.ncx * ncy + 1, np.int64)
        np.cumsum(np.bincount(cell_id, minlength=self.ncx * ncy), out=self.ptr[1:])

    def select(self, rect, need_int):
        """(rows, boxes clipped to rect) of the candidates of the intervals need_int marks (a bool per
        local interval) whose boxes meet rect = (c0, c1, r0, r1), rows increasing."""
        c0, c1, r0, r1 = rect
        if self.scan or (c1 - c0 + 1) * (r1 - r0 + 1) * 16 >= self.width * self.height:
            # a large rectangle (a band of rows of the whole image): every candidate is looked at
            j = np.flatnonzero((self.boxes[:, 0] <= c1) & (self.boxes[:, 1] >= c0) & (self.boxes[:, 2] <= r1)
                               & (self.boxes[:, 3] >= r0))
        else:
            if self.members is None:
                self._index()
            cell = self.cell
            xs = np.arange(c0 // cell, c1 // cell + 1)
            ys = np.arange(r0 // cell, r1 // cell + 1)
            ids = (ys[:, None] * self.ncx + xs[None, :]).ravel()
            lo, hi = self.ptr[ids], self.ptr[ids + 1]
            cnt = hi - lo
            total = int(cnt.sum())
            if total == 0:
                return self.rows[:0], self.boxes[:0]
            at = np.repeat(lo - (np.cumsum(cnt) - cnt), cnt) + np.arange(total)
            j = np.unique(self.members[at])
        j = j[need_int[self.interval[j]]]
        clipped = self.boxes[j]
        np.maximum(clipped[:, 0], c0, out=clipped[:, 0])
        np.minimum(clipped[:, 1], c1, out=clipped[:, 1])
        np.maximum(clipped[:, 2], r0, out=clipped[:, 2])
        np.minimum(clipped[:, 3], r1, out=clipped[:, 3])
        hit = (clipped[:, 1] >= clipped[:, 0]) & (clipped[:, 3] >= clipped[:, 2])
        return self.rows[j[hit]], clipped[hit]


def _trace_prepared(prep: _Prepared, camera: Camera, D, prog: _Progress, stats_acc: dict, jobs=None,
                    mask_items=None):
    """One pass, band-major: per chunk of intervals the candidate boxes of its TVEs, binned into bands
    of pixel rows; tasks of consecutive bands run concurrently (numba nogil functions on a thread pool,
    each thread writing its segments once into a buffer of its own, reused from task to task), and
    when the object is one chunk each task connects its traces band by band (all of a pixel sample's
    segments are in its band).  Each task then copies its part into the result in task order, so the
    result does not depend on the schedule.  jobs: None (prep.clip over the whole image), or a list
    of (clip, rects), clip a _clip_ranges of windows inside prep.windows and rects a list of
    (c0, c1, r0, r1) pixel bounds (_check_rects): the pixel samples inside rects are traced over
    clip's windows, by clipping the candidate boxes of the TVEs of the intervals clip needs to each
    rectangle in turn (the kernel tests only a box's samples, and a sample's tests do not depend on
    the box, so its segments are the ones a whole-image trace over those windows gives it).
    mask_items: the tile mask's items (_mask_items, _no_mask), appended to the clip ranges the kernel
    reads.  Returns (segments, traced): traced tells whether the trace ids are already set."""
    import threading
    from concurrent.futures import ThreadPoolExecutor
    from concurrent.futures import TimeoutError as FuturesTimeout
    from .._numba import thread_count

    chunks = list(prep.chunks())
    inline_connect = len(chunks) == 1 and not prep.static
    if mask_items is None:
        mask_items = _no_mask()
    threads = max(1, thread_count())
    width, height, spp = prep.width, prep.height, prep.spp
    band_rows = _band_rows(width, spp)
    n_bands = -(-height // band_rows)
    ratio = 0.25          # segments per box sample (est), re-estimated after every chunk (for capacities)
    cap = sum(c[4] for c in chunks) * ratio
    if jobs is not None:
        # rectangles (a band of rows): a few segments per sample of theirs to start with (the
        # capacity grows by doubling), not a share of the whole image's estimate
        cap = min(cap, 4 * spp * sum((c1 - c0 + 1) * (r1 - r0 + 1) for _, rl in jobs for c0, c1, r0, r1 in rl))
    sink = _Sink(cap, prep.ends, prep.obj)
    local = threading.local()
    t_kernel = 0.0        # thread-seconds in the kernel proper / in connecting / in copying the parts
    t_conn = 0.0          # into the result, to split the wall time
    t_out = 0.0
    t_a = time.perf_counter()
    c_a = time.process_time()
    task_index = 0
    chunk_key = None
    # the pixel rows the rectangles of jobs reach (a band of rows: its rows), for prep.shared
    rects_all = [r for _, rl in jobs for r in rl] if jobs is not None else []
    span = (min(r[2] for r in rects_all), max(r[3] for r in rects_all)) if rects_all else (0, -1)

    def work(index, b_lo, b_hi, cap, ptr, lst, boxes, P, G, C):
        try:
            t0 = time.perf_counter()
            O = getattr(local, "buf", None)
            if O is None:
                O = _alloc_out_numpy(max(cap, 1024), prep.ends)
            n, O, tests, in_boxes, starts = _run_bands(b_lo, b_hi, band_rows, ptr, lst, boxes, prep.merge, O, P,
                                                       G, C)
            local.buf = O
            t1 = time.perf_counter()
            ids, n_tr = None, 0
            if inline_connect and n:
                objs = getattr(local, "objs", None)   # one object: the obj column, reused by the thread's tasks
                if objs is None or objs.shape[0] < n:
                    objs = local.objs = np.full(2 * n, prep.obj, np.int32)
                ids, n_tr = _connect_bands(n, starts, b_lo, band_rows, width, height, spp, objs, O)
            t2 = time.perf_counter()
        except BaseException:
            sink.skip(index)
            raise
        sink.put(index, n, O, ids, n_tr)
        return n, tests, in_boxes, t1 - t0, t2 - t1, time.perf_counter() - t2

    def units():
        # (chunk, clip, rectangle or None, first and last local interval the clip needs, share of est)
        for c in chunks:
            if jobs is None:
                yield c, prep.clip, None, 0, c[1] - 1, 1.0
                continue
            g0, n_int = c[0], c[1]
            n_rect = sum(len(r) for _, r in jobs)
            for clip, rect_list in jobs:
                used = np.flatnonzero(np.diff(clip[0])[g0:g0 + n_int] > 0)
                if used.shape[0] == 0:
                    continue
                for rect in rect_list:
                    yield c, clip, rect, int(used[0]), int(used[-1]), 1.0 / max(n_rect, 1)

    pool = ThreadPoolExecutor(max_workers=threads)
    stopped = False
    # tasks in flight, oldest first: (future, share of its unit's estimate); the calling thread
    # prepares the next units (boxes, band lists) while the pool traces, so a need-driven trace of
    # thousands of small rectangles keeps every thread busy; results are taken in task order
    inflight = collections.deque()
    max_inflight = 4 * threads

    def free_scratch():
        # a scratch box array no task in flight reads (tasks of earlier rectangles still read theirs)
        busy = {id(b) for *_, b in inflight}
        for arr in scratch:
            if id(arr) not in busy:
                return arr
        scratch.append(np.empty((n_rows, 5), np.int64))
        return scratch[-1]
    done = {"n": 0, "tests": 0, "boxes": 0}

    def drain(limit):
        nonlocal ratio, t_kernel, t_conn, t_out
        while len(inflight) > limit:
            fu, adv, _ = inflight[0]
            while True:
                # wait in slices, polling cancel: a task (or the kernel's first load or compile,
                # which runs in the task) may take long, and Esc must answer within _POLL_SECONDS
                try:
                    n, tests, in_boxes, tk, tc, to = fu.result(timeout=_POLL_SECONDS)
                    break
                except FuturesTimeout:
                    prog.check()
            inflight.popleft()
            done["n"] += n
            done["tests"] += tests
            done["boxes"] += in_boxes
            t_kernel += tk
            t_conn += tc
            t_out += to
            if done["boxes"]:   # per box sample, as the estimates est count
                ratio = max(0.02, min(1.0, 1.5 * done["n"] / done["boxes"]))
            prog.advance(adv)
            prog.check()
            _check_memory(prep.motion.name, n)

    try:
        for (g0, n_int, f0, nf, est_all), C, rect, s_lo, s_hi, share in units():
            est = est_all * share
            prog.check()
            drain(max_inflight)
            if rect is None:
                _check_memory(prep.motion.name, sink.n + int(est * ratio))
            if chunk_key != (g0, n_int, f0, nf):
                chunk_key = (g0, n_int, f0, nf)
                n_rows = n_int * nf
                shared = None if (prep.shared is None or rect is None) else prep.shared.get(chunk_key)
                scratch = None
                if shared is None:
                    Ns, N1, N2, tie = _chunk_coeffs(prep, g0, n_int)
                    all_boxes = _all_boxes(prep, g0, n_int, f0, nf)
                else:
                    # the candidates made once for every band (_Prepared.share): those reaching
                    # into the rows of this trace's rectangles, binned on this trace's grid, and
                    # the coefficients of their faces' edges only
                    rows_in, boxes_in = shared.rows_meeting(span[0], span[1])
                    used = np.unique(prep.face_edges[f0 + rows_in % nf].ravel())
                    Ns, N1, N2, tie = _chunk_coeffs(prep, g0, n_int, used)
                    scratch = []
                    grid = _CandidateGrid(boxes_in, nf, width, height, rows=rows_in, scan=len(rects_all) <= 4)
                    cand_key = None
            if rect is None:
                boxes = all_boxes
                ptr, lst = _band_lists(boxes, n_int, nf, band_rows, n_bands)
                stats_acc["tves"] += int(np.count_nonzero((boxes[:, 1] >= boxes[:, 0]) & (boxes[:, 3] >= boxes[:, 2])))
            else:
                # the boxes of the intervals this clip needs, clipped to the rectangle, written into
                # scratch rows (the kernel reads only the rows lst names); the chunk's candidates
                # are binned on a grid once (_CandidateGrid), and each rectangle looks only at those
                # of the cells it covers: a need-driven render traces thousands of small rectangles
                if scratch is None:
                    scratch = []    # scratch box arrays: one per rectangle whose tasks are in flight
                    grid = _CandidateGrid(all_boxes, nf, width, height)
                    cand_key = None
                if cand_key != id(C):
                    cand_key = id(C)
                    need_int = np.diff(C[0])[g0:g0 + n_int] > 0
                rows_hit, clipped = grid.select(rect, need_int)
                if rows_hit.shape[0] == 0:
                    prog.advance(est)      # nothing of this chunk reaches into the rectangle
                    continue
                if shared is not None or rows_hit.shape[0] * 16 < all_boxes.shape[0]:
                    boxes = free_scratch()
                    boxes[rows_hit] = clipped
                    ptr, lst = _row_band_lists(rows_hit, clipped, nf, band_rows, n_bands)
                else:
                    # a large rectangle (a band of rows of the whole image): the compiled pass over
                    # boxes whose other rows are empty (the same lists)
                    boxes = np.empty_like(all_boxes)
                    boxes[:, 0] = 0
                    boxes[:, 1] = -1
                    boxes[rows_hit] = clipped
                    ptr, lst = _band_lists(boxes, n_int, nf, band_rows, n_bands)
                stats_acc["tves"] += int(rows_hit.shape[0])
                # a rectangle's own candidate samples (an upper bound of its tests): a small one is
                # a task or two, not 8 per thread
                area = (clipped[:, 1] - clipped[:, 0] + 1) * (clipped[:, 3] - clipped[:, 2] + 1)
                est_tasks = float(area.sum()) * spp
                # (the rectangle's own estimate: est is a share of the whole image's tests)
                _check_memory(prep.motion.name, sink.n + int(min(est, est_tasks) * ratio))
            CM = C + mask_items
            P = (g0, f0, nf, spp, width, height, prep.ortho, prep.near, prep.ends, _ROW_SPANS, _DIRECT_HITS)
            G = (D, prep.frame, prep.faces, prep.face_edges, prep.face_sign, prep.H, prep.wT, prep.times,
                 Ns, N1, N2, tie)
            # tasks of consecutive bands with about equal numbers of TVE visits, a few per thread
            used = np.nonzero(np.diff(ptr) > 0)[0]
            if used.shape[0] == 0:
                prog.advance(est)
                continue
            if rect is None:
                n_task = int(min(used.shape[0], max(8 * threads, est // _TASK_TESTS)))
            else:
                n_task = int(min(used.shape[0], max(min(8 * threads, 1 + est_tasks // _RECT_TASK_SAMPLES),
                                                    est_tasks // _TASK_TESTS)))
            load = np.cumsum(np.diff(ptr)[used])
            # the last two tasks of each thread half as big: the threads run out of work closer together
            weight = np.ones(n_task)
            weight[max(0, n_task - 2 * threads):] = 0.5
            cut = np.searchsorted(load, np.cumsum(weight)[:-1] / weight.sum() * load[-1], side="right")
            edges_b = np.unique(np.concatenate([[used[0]], used[np.minimum(cut, used.shape[0] - 1)],
                                                [used[-1] + 1]]))
            cap = int((est if rect is None else est_tasks) * ratio / len(edges_b)) + 1024
            n_fu = len(edges_b) - 1
            for lo, hi in zip(edges_b[:-1], edges_b[1:]):
                inflight.append((pool.submit(work, task_index, int(lo), int(hi), cap, ptr, lst, boxes, P, G, CM),
                                 est / n_fu, boxes))
                task_index += 1
        drain(0)
    except BaseException:
        for fu, *_ in inflight:
            fu.cancel()
        sink.abort()
        stopped = True
        raise
    finally:
        # after a cancel or an error the running tasks finish on their own (their results are
        # dropped: the sink is aborted); the caller does not wait for them
        pool.shutdown(wait=not stopped, cancel_futures=True)
    stats_acc["tests"] += done["tests"]
    stats_acc["box_tests"] += done["boxes"]
    out, trace, objs = sink.result()
    wall = time.perf_counter() - t_a
    busy = t_kernel + t_conn + t_out
    if busy > 0:
        stats_acc["time_kernel"] += wall * t_kernel / busy
        stats_acc["time_connect"] += wall * t_conn / busy
        stats_acc["time_output"] += wall * t_out / busy
    stats_acc["cpu_kernel"] += time.process_time() - c_a
    seg = Segments(obj=objs, trace=trace, **out)
    if prep.static:
        seg = _expand_static(seg, prep.windows)
    return seg, inline_connect


def _expand_static(seg: Segments, windows):
    """A static object's hits last each whole window: one segment per hit and window."""
    if not windows or len(seg) == 0:
        return seg.take(np.zeros(0, np.int64))
    parts = []
    for lo, hi in windows:
        s = seg.take(np.arange(len(seg)))
        s.interval[:] = 0
        s.interval1[:] = 0
        s.tau0[:] = 0.0
        s.tau1[:] = 1.0
        s.t0[:] = lo
        s.t1[:] = hi
        s.kind0[:] = CROSS_WINDOW
        s.kind1[:] = CROSS_WINDOW
        s.edge0[:] = -1
        s.edge1[:] = -1
        parts.append(s)
    return Segments.concat(parts)


def _new_stats():
    return {"tests": 0, "box_tests": 0, "tves": 0, "segments": 0, "time_setup": 0.0, "time_kernel": 0.0,
            "time_connect": 0.0, "time_output": 0.0, "cpu_kernel": 0.0}


def _check_inputs(motion, camera, obj_index):
    if not isinstance(motion, MotionData):
        raise TypeError(f"trace: object {obj_index} must be a MotionData, got {type(motion).__name__}")
    if not isinstance(camera, Camera):
        raise TypeError(f"trace: camera must be a tao.camera.Camera, got {type(camera).__name__}")


def kernels_ready() -> bool:
    """Whether this process has the trace kernel ready (compiled, or loaded from numba's cache); before
    its first trace it has not: loading then takes a second or two, compiling (the first render after
    installing or updating the extension) about half a minute on 2 cores."""
    global _READY
    if not _READY:      # (numba's signatures list is rebuilt at every read: asked once per band task)
        _READY = bool(_run_bands.signatures)   # (_tve, which it calls, is compiled or loaded with it)
    return _READY


_READY = False


def prepare_object(motion: MotionData, camera: Camera, obj_index: int = 0, windows: list | None = None,
                   merge: bool = True, end_attributes: bool = True, cull_back: bool = False) -> _Prepared:
    """One object's TAO in camera space, ready for trace_object(prepared=...): made once and traced
    band after band (effects/render.py) instead of once per call.  The arguments are trace_object's.

    cull_back: the caller reads no hidden piece of this object (it is opaque and its effects read
    only what is visible or the nearest surface at an instant): where the mesh is closed, oriented
    and in front of the near plane throughout (_back_sign), a TVE facing away from the eye over its
    whole interval is not traced.  Such a TVE is behind a face of the same mesh at every instant, so
    what is visible, and each visible piece, is the same; the hidden pieces are fewer."""
    _check_inputs(motion, camera, obj_index)
    if windows is None and motion.n_samples == 1:
        windows = [(float(motion.times[0]), float(motion.times[0]))]
    return _Prepared(motion, camera, obj_index, windows, merge, end_attributes, cull_back)


def trace_object(motion: MotionData, camera: Camera, obj_index: int = 0, windows: list | None = None,
                 should_cancel=None, progress=None, stats: dict | None = None, merge: bool = True,
                 end_attributes: bool = True, regions=None, prepared: _Prepared | None = None,
                 rows=None, mask=None) -> Segments:
    """All trace segments of one object's TAO for every pixel sample of the camera (or of `regions`).

    windows: absolute (t_lo, t_hi) frame ranges (merged; clamped to the sampled range of a moving
    object); None = all sampled time.  A static object (one sample) is hit for each whole window (None:
    the single instant times[0]).  Segments carry obj = obj_index and connected-trace ids.
    should_cancel() is polled between band tasks (TraceCancelled); progress(fraction) after each.
    stats (if given) receives 'tests' (pixel-TVE tests), 'box_tests' (the pixel samples in the TVEs'
    screen boxes: the kernel tests only those in each row's span of a TVE), 'tves' (TVEs with candidate pixels),
    'segments', 'time_setup'/'time_kernel'/'time_connect'/'time_output' (wall seconds; the band tasks'
    wall time is shared by the kernel proper, connecting traces and copying each task's part into the
    result arrays (the first touch of their fresh pages), in proportion to their thread-seconds) and
    'cpu_kernel' (process CPU seconds of those three, all threads).
    merge: one segment for a ray that stays inside a face across TAO sample times (interval ..
    interval1); False gives one segment per interval (they abut bit-exactly at tau 1 / 0).
    end_attributes: compute bary0, bary1, depth0 and depth1 (the default).  False leaves them out
    (SkippedAttribute stand-ins that raise SkippedAttributeError when read), as the render engine
    traces: fragments compute barycentrics and depth at their own times, and the kernel then writes
    63 instead of 127 bytes per segment.  Every other field is the same bits either way.
    regions: None (every pixel sample over `windows`), or a list of (windows_r, rects_r) for a moving
    object: the pixel samples inside rects_r (half-open (x0, y0, x1, y1) pixel rectangles, row 0 at
    the bottom, clipped to the image, disjoint; None: the whole image) are traced over windows_r, in
    one preparation of the TAO over `windows` (None: the union of the windows_r), and each gets
    exactly the segments a whole-image trace over windows_r gives it (in another order, with other
    trace ids; the regions of one pixel sample should not overlap in time, or it gets both's).
    A static object ignores regions (it is traced everywhere over `windows`, else their union).
    prepared: prepare_object's result for this motion and camera (then windows, merge and
    end_attributes are the prepared ones; regions still need their windows inside them).
    rows: (r0, r1): only the pixel rows r0 <= row < r1 are traced (regions, or the whole image,
    clipped to them), each sample getting the same segments as without rows; the kernel's
    directions are made for those rows alone (Camera.sparse_rows).
    mask: None, or (M, tile) for a moving object: M a uint8 array (tiles, intervals), tiles of tile x
    tile pixels counted row-major from the image's corner (row 0 at the bottom), intervals those of
    the TAO's sample times; a pixel sample is traced over interval g (inside the windows and
    regions) only where M[its tile, g] is not 0, and a piece starting or ending at a sample time
    next to an interval the tile does not need ends at a window there: each sample gets exactly the
    segments a region of its pixel over the windows made of its needed intervals would give it
    (effects/need.py interval_mask; a need-driven render traces with one mask instead of thousands
    of regions).  A static object ignores it."""
    from ..traces import connect_traces

    _check_inputs(motion, camera, obj_index)
    if regions is not None:
        # a render traces the same regions with one preparation band after band: checked once
        seen = getattr(prepared, "regions_seen", None)
        if seen is not None and seen[0] is regions:
            regions = seen[1]
        else:
            given = regions
            regions = [(_merge_windows(w, motion.name),
                        None if r is None else _check_rects(r, camera.width, camera.height, motion.name))
                       for w, r in regions]
            if prepared is not None:
                prepared.regions_seen = (given, regions)
        if windows is None:
            windows = [x for w, _ in regions for x in w]
        if motion.n_samples == 1:
            regions = None
    acc = _new_stats()
    t0 = time.perf_counter()
    if rows is None:
        D = np.ascontiguousarray(camera.sample_directions())
    else:
        D = camera.sparse_rows(camera.sample_directions(rows=rows), rows)
    if prepared is not None:
        if prepared.motion is not motion or prepared.obj != int(obj_index):
            raise ValueError(f"trace_object: object '{motion.name}' was given another object's preparation")
        prep = prepared
    else:
        prep = prepare_object(motion, camera, obj_index, windows, merge, end_attributes)
    jobs = None
    if regions is not None or rows is not None:
        whole = [(0, camera.width - 1, 0, camera.height - 1)]
        if regions is None:
            regions = [(prep.windows, None)]
        jobs = [(prep.clip_for(w) if not prep.static else prep.clip, whole if r is None else r) for w, r in regions]
        if rows is not None:
            r0, r1 = int(rows[0]), int(rows[1]) - 1
            jobs = [(clip, [(c0, c1, max(a, r0), min(b, r1)) for c0, c1, a, b in rects
                            if max(a, r0) <= min(b, r1)]) for clip, rects in jobs]
    mask_items = _no_mask() if (mask is None or prep.static) else _mask_items(mask, prep, camera, motion.name)
    acc["time_setup"] += time.perf_counter() - t0
    prog = _Progress(prep.per_int.sum(), progress, should_cancel)
    seg, traced = _trace_prepared(prep, camera, D, prog, acc, jobs, mask_items)
    t1 = time.perf_counter()
    if not traced:
        seg.trace = connect_traces(seg)
    prog.finish()
    acc["time_connect"] += time.perf_counter() - t1
    acc["segments"] = len(seg)
    if stats is not None:
        stats.update(acc)
    return seg


def _no_mask():
    """The kernel's mask items (tao/kernel/tve.py) of a trace without a tile mask."""
    return (_EMPTY_MASK, np.int64(1), np.int64(1), False)


_EMPTY_MASK = np.zeros(1, np.uint8)


def _mask_items(mask, prep, camera, name):
    """(mask values, tile pixels, tiles per row, True) of trace_object's mask, checked."""
    try:
        M, tile = mask
        tile = int(tile)
    except (TypeError, ValueError):
        raise ValueError(f"object '{name}': a trace mask must be (array, tile pixels), got {type(mask).__name__}") from None
    M = np.asarray(M)
    n_int = prep.times.shape[0] - 1
    nx = -(-camera.width // max(tile, 1))
    ny = -(-camera.height // max(tile, 1))
    if tile < 1 or M.ndim != 2 or M.shape != (nx * ny, n_int):
        raise ValueError(f"object '{name}': a trace mask of tiles of {tile} pixels must have shape "
                         f"({nx * ny}, {n_int}) (tiles, TAO intervals), got {M.shape}")
    return (np.ascontiguousarray(M, np.uint8).reshape(-1), np.int64(tile), np.int64(nx), True)


def trace_scene(motions: list, camera: Camera, windows: list, should_cancel=None, progress=None,
                stats=None, merge: bool = True, end_attributes: bool = True) -> Segments:
    """trace_object for every object (obj = its index in motions), with trace ids unique scene-wide.

    windows: None (all sampled time for every object), a list of (t_lo, t_hi) pairs for all objects,
    or one entry per object (each None or a list of pairs)."""
    from ..traces import connect_traces

    motions = list(motions)
    per_obj = _per_object_windows(windows, len(motions))
    acc = _new_stats()
    t0 = time.perf_counter()
    D = np.ascontiguousarray(camera.sample_directions())
    preps = []
    for k, m in enumerate(motions):
        _check_inputs(m, camera, k)
        win = per_obj[k]
        if win is None and m.n_samples == 1:
            win = [(float(m.times[0]), float(m.times[0]))]
        preps.append(_Prepared(m, camera, k, win, merge, end_attributes))
    acc["time_setup"] += time.perf_counter() - t0
    prog = _Progress(sum(int(p.per_int.sum()) for p in preps), progress, should_cancel)
    done = [_trace_prepared(p, camera, D, prog, acc) for p in preps]
    segs = [d[0] for d in done]
    t1 = time.perf_counter()
    if all(d[1] for d in done):
        # traced object by object: ids made unique scene-wide by an offset per object
        base = 0
        for sg in segs:
            if len(sg):
                sg.trace += base
                base = int(sg.trace.max()) + 1
        seg = segs[0] if len(segs) == 1 else Segments.concat(segs)
    else:
        seg = segs[0] if len(segs) == 1 else Segments.concat(segs)
        seg.trace = connect_traces(seg)
    prog.finish()
    acc["time_connect"] += time.perf_counter() - t1
    acc["segments"] = len(seg)
    if stats is not None:
        stats.update(acc)
    return seg


def _is_pair(x):
    try:
        return len(x) == 2 and all(isinstance(float(v), float) for v in x) and not hasattr(x[0], "__len__")
    except (TypeError, ValueError):
        return False


def _per_object_windows(windows, n):
    if windows is None:
        return [None] * n
    windows = list(windows)
    if windows and all(_is_pair(w) for w in windows):
        return [windows] * n
    if len(windows) != n:
        raise ValueError(f"trace_scene: windows must be None, a list of (t_lo, t_hi) pairs, or one entry "
                         f"per object ({n} objects), got {len(windows)} entries")
    return [None if w is None else list(w) for w in windows]
