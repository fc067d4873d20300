"""Bands of pixel rows rendered in worker threads, their results taken in order (DESIGN.md §10).

effects/render.py renders a frame in bands of pixel rows.  Much of a band's work is numpy and
compiled code that releases the GIL (the kernel, sorting, shading passes, Embree's rays) between
stretches of Python that hold it, so two bands at once keep both cores of a 2-core machine busy
where one band keeps about 1.2 of them (docs/PERFORMANCE.md "Two bands at once").

BandPool runs up to `workers` jobs at once.  The caller's thread submits them and takes their
results in submission order (next()): everything the renderer decides from a band's result (the
band planner's observation, a split after an overflow, writing the rows into Blender's result) is
decided in band order whatever thread finished first, so a render plans the same bands every time.
The jobs never call the caller's should_cancel or progress themselves: those may be Blender's
(RenderEngine.test_break, update_progress), which belong to the thread that called render.  A job
polls cancelled() (an event the caller's thread sets when its should_cancel says so, polled every
POLL seconds while it waits) and reports to progress() (forwarded by the caller's
thread, in the order they came).  With one worker the jobs run in the caller's thread at submit(), with should_cancel and
progress as given: the sequential render, unchanged.

Two bands at once need numba's threading layer to be threadsafe (omp or tbb: the parallel kernels
are then entered from two threads at once; numba's own workqueue layer aborts the process on that),
so threadsafe_numba() decides whether a render may use more than one worker.
"""
from __future__ import annotations

import collections
import threading
from concurrent.futures import ThreadPoolExecutor

POLL = 0.05       # seconds between the caller's polls of should_cancel while it waits for a band
# each worker's numba parallel regions (and the kernel's thread pool, sized by them) use the caller's
# thread count divided among the workers: two bands at once on two cores, each with two threads of
# its own, had four compute threads on two cores (False: every worker keeps the caller's count;
# benchmarks compare the two)
SPLIT_THREADS = True

_LAYER: list = []  # [bool] once known: whether numba's threading layer is threadsafe


def threadsafe_numba() -> bool:
    """True when numba's threading layer (started here if it was not) lets parallel kernels be
    entered from two threads at once ('omp' or 'tbb'); False for 'workqueue' or when unknown."""
    if not _LAYER:
        ok = False
        try:
            import numba
            from numba.np.ufunc import parallel

            parallel._launch_threads()
            ok = numba.threading_layer() in ("omp", "tbb")
        except Exception:       # an unknown numba: one band at a time is always safe
            ok = False
        _LAYER.append(ok)
    return _LAYER[0]


def _thread_share(workers: int):
    """An initializer giving a worker thread its share of the calling thread's numba threads
    (numba.set_num_threads is per thread), or None when numba is not there."""
    try:
        import numba
    except ImportError:
        return None
    share = max(1, int(numba.get_num_threads()) // workers)

    def init():
        numba.set_num_threads(share)

    return init


class BandPool:
    """Up to `workers` jobs at once in threads, their results taken in submission order."""

    def __init__(self, workers: int, should_cancel=None, progress=None):
        self.workers = max(1, int(workers))
        self._should_cancel = should_cancel
        self._progress = progress
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._latest: list = []     # (fraction, message) the jobs reported, not yet forwarded
        self._jobs: collections.deque = collections.deque()
        self._pool = None
        if self.workers > 1:
            init = None
            if SPLIT_THREADS:
                share = _thread_share(self.workers)
                if share is not None:
                    init = share
            self._pool = ThreadPoolExecutor(self.workers, thread_name_prefix="motion-effects-band",
                                            initializer=init)

    # -- what a job calls ------------------------------------------------------------------
    def cancelled(self) -> bool:
        if self._pool is None:
            return self._should_cancel is not None and bool(self._should_cancel())
        return self._stop.is_set()

    def progress(self, fraction: float, message: str = ""):
        if self._pool is None:
            if self._progress is not None:
                self._progress(fraction, message)
            return
        with self._lock:
            self._latest.append((fraction, message))

    # -- what the caller's thread calls ----------------------------------------------------
    def __len__(self) -> int:
        return len(self._jobs)

    def full(self) -> bool:
        return len(self._jobs) >= self.workers

    def submit(self, key, fn):
        """Run fn() (now, with one worker; else in a worker thread); next() gives its result after
        those of the jobs submitted before it."""
        if self._pool is None:
            try:
                job = (key, True, fn())
            except BaseException as err:    # given back by next(), in order
                job = (key, False, err)
        else:
            job = (key, None, self._pool.submit(fn))
        self._jobs.append(job)

    def next(self):
        """(key, result) of the oldest job, waiting for it; raises what the job raised."""
        key, ok, value = self._jobs.popleft()
        if ok is None:
            fut = value
            while True:
                try:
                    value = fut.result(timeout=POLL)
                    ok = True
                    break
                except TimeoutError:
                    pass
                except BaseException as err:
                    value, ok = err, False
                    break
                finally:
                    self._forward()
                if self._should_cancel is not None and not self._stop.is_set() and self._should_cancel():
                    self._stop.set()
        self._forward()
        if not ok:
            raise value
        return key, value

    def _forward(self):
        with self._lock:
            latest, self._latest = self._latest, []
        if self._progress is not None:
            for fraction, message in latest:
                self._progress(fraction, message)

    def close(self):
        """Stop the jobs still running (they see cancelled()), wait for them and drop their results."""
        if self._pool is not None:
            if self._jobs:
                self._stop.set()
            self._pool.shutdown(wait=True)
        self._jobs.clear()
