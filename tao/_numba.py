"""numba setup for the compiled trace kernel (DESIGN.md §3).

Import numba only through this module.  `cache=True` kernels write their compiled code to
NUMBA_CACHE_DIR; inside an installed Blender extension the package directory may be read-only, so when
the variable is unset we point it at a per-user cache directory (or a temporary one) *before* numba is
imported, and also patch numba's config in case someone imported numba first.

The compiled code goes into a subdirectory named by a digest of the package's compiled sources
(compiled_sources: the modules of tao/ and effects/ that hold compiled code and what they import).
numba checks a cached function against its own file only, while a function's
cached machine code holds the code of what it calls from other files: after an edit of tao/traces.py
alone, the kernel's cached _connect_bands would still run the old connect_local (docs/PERFORMANCE.md).  A new digest means one full compile,
the same as after installing the extension.

numba's own locators name a function's cache by the absolute path of its file and check it against
the file's stamp (mtime, size); an installed extension lives elsewhere and zip extraction does not keep
mtimes, so a cache built at packaging time would never be found.  _PackageLocator (registered first
in numba's locator list) names the package's caches by package name and path inside the package
(CACHE_DIR/<package>/<subdir>) and stamps them with the source digest.  A zip built by
tools/build_extension.py carries such a cache in numba_cache/, compiled for the platform's generic
CPU (NUMBA_CPU_NAME=generic, no extra features: valid on every machine of that platform); seed_cache()
copies it into the user's CACHE_DIR once (the installed package may be read-only) and makes numba
compile for that generic CPU too, since numba's cache key holds the CPU name and features.
"""
from __future__ import annotations

import os
import tempfile

from ._sources import compiled_sources, source_digest


def _writable(path: str) -> bool:
    try:
        os.makedirs(path, exist_ok=True)
        probe = os.path.join(path, ".write_probe")
        with open(probe, "w") as fh:
            fh.write("ok")
        os.remove(probe)
        return True
    except OSError:
        return False


def _choose_cache_dir() -> str:
    base = os.environ.get("NUMBA_CACHE_DIR", "")
    if not base:
        for cand in (os.path.join(os.path.expanduser("~"), ".cache", "motion_effects", "numba"),
                     os.path.join(tempfile.gettempdir(), "motion_effects_numba")):
            if _writable(cand):
                base = cand
                break
        else:
            return tempfile.mkdtemp(prefix="motion_effects_numba_")
    name = "src-" + DIGEST
    if os.path.basename(os.path.normpath(base)) == name:
        return base     # set by a parent process that imported this module (the environment below)
    sub = os.path.join(base, name)
    if not _writable(sub):
        return base
    _prune(base, name)
    return sub


def _prune(base: str, keep: str, days: float = 30.0) -> None:
    """Remove the caches of other sources (earlier versions of the extension, ~6 MB each) that no
    process has written to in `days` days; best effort."""
    import shutil
    import time
    try:
        names = os.listdir(base)
    except OSError:
        return
    old = time.time() - days * 86400.0
    for other in names:
        path = os.path.join(base, other)
        try:
            if other.startswith("src-") and other != keep and os.path.getmtime(path) < old:
                shutil.rmtree(path, ignore_errors=True)
        except OSError:
            pass


PACKAGE_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# "motion_effects" in a checkout, "bl_ext.user_default.motion_effects" installed from disk: cached code
# refers to its modules by this name, so it is part of the cache's location
PACKAGE = (__package__ or "motion_effects.tao").rsplit(".", 1)[0]
SHIPPED_DIR = os.path.join(PACKAGE_ROOT, "numba_cache")
SHIPPED_INFO = "info.json"
COMPILED_SOURCES = compiled_sources(PACKAGE_ROOT)
DIGEST = source_digest(PACKAGE_ROOT, COMPILED_SOURCES)


def shipped_info(shipped_dir: str = SHIPPED_DIR) -> dict | None:
    """The shipped cache's description (written by tools/build_extension.py), or None when there is
    none, it is unreadable, or it was built for other sources or another package name."""
    import json
    try:
        with open(os.path.join(shipped_dir, SHIPPED_INFO), encoding="utf-8") as fh:
            info = json.load(fh)
    except (OSError, ValueError):
        return None
    if not isinstance(info, dict) or info.get("digest") != DIGEST or info.get("package") != PACKAGE:
        return None
    return info


def seed_cache(cache_dir: str, shipped_dir: str = SHIPPED_DIR) -> dict | None:
    """Copy the shipped cache's files into cache_dir/<PACKAGE>/ (never over a file that is there);
    the shipped info when it applies, else None.  Best effort: a failed copy only means a compile."""
    import shutil
    info = shipped_info(shipped_dir)
    if info is None:
        return None
    dst_root = os.path.join(cache_dir, PACKAGE)
    marker = os.path.join(dst_root, ".seeded")
    if os.path.exists(marker):
        return info
    try:
        for folder, _dirs, files in os.walk(shipped_dir):
            rel = os.path.relpath(folder, shipped_dir)
            for name in files:
                if rel == "." and name == SHIPPED_INFO:
                    continue
                dst = os.path.normpath(os.path.join(dst_root, rel, name))
                if os.path.exists(dst):
                    continue
                os.makedirs(os.path.dirname(dst), exist_ok=True)
                tmp = f"{dst}.tmp{os.getpid()}"
                shutil.copyfile(os.path.join(folder, name), tmp)
                os.replace(tmp, dst)    # a concurrent reader sees no half-written file
        with open(marker, "w") as fh:
            fh.write(DIGEST)
    except OSError:
        pass
    return info


CACHE_DIR = _choose_cache_dir()
os.environ["NUMBA_CACHE_DIR"] = CACHE_DIR
SHIPPED = seed_cache(CACHE_DIR)
if SHIPPED is not None:
    # numba keys a cached function by the CPU it was compiled for: compile for the shipped cache's
    # generic CPU as well (numba reads these when it is imported; set below too in case it was).
    # This is process-wide: another add-on's numba code in this Blender compiles for it too.
    os.environ.setdefault("NUMBA_CPU_NAME", SHIPPED.get("cpu_name", "generic"))
    os.environ.setdefault("NUMBA_CPU_FEATURES", SHIPPED.get("cpu_features", ""))

import functools  # noqa: E402

import numba  # noqa: E402  (must follow the environment setup above)
from llvmlite import ir  # noqa: E402
from numba import prange, types  # noqa: E402,F401

# error_model="numpy": a float division by zero gives inf/nan (IEEE) instead of a branch and a Python
# ZeroDivisionError check on every division.  The compiled code guards each of its divisions itself,
# so no result changes; the checks only cost time in the kernel's inner loops.
njit = functools.partial(numba.njit, error_model="numpy")
from numba.core import cgutils  # noqa: E402
from numba.extending import intrinsic  # noqa: E402

if not getattr(numba.config, "CACHE_DIR", ""):
    numba.config.CACHE_DIR = CACHE_DIR
if SHIPPED is not None and numba.config.CPU_NAME is None:
    numba.config.CPU_NAME = os.environ["NUMBA_CPU_NAME"]
    numba.config.CPU_FEATURES = os.environ["NUMBA_CPU_FEATURES"]

from numba.core import caching  # noqa: E402


class _PackageLocator(caching._CacheLocator):
    """numba's cache locator for the functions of the package's compiled sources: CACHE_DIR/<PACKAGE>/
    <dir in the package>, stamped with the source digest (not the file's path and mtime, which differ
    once installed).  Other files (tests, benchmarks) keep numba's own locators: the digest does not
    cover them."""

    def __init__(self, py_func, py_file):
        self._lineno = py_func.__code__.co_firstlineno
        rel = os.path.relpath(os.path.dirname(os.path.abspath(py_file)), PACKAGE_ROOT)
        self._cache_path = os.path.join(CACHE_DIR, PACKAGE, "root" if rel == "." else rel.replace(os.sep, "_"))

    def get_cache_path(self):
        return self._cache_path

    def get_source_stamp(self):
        return DIGEST

    def get_disambiguator(self):
        return str(self._lineno)

    @classmethod
    def from_function(cls, py_func, py_file):
        try:
            rel = os.path.relpath(os.path.abspath(py_file), PACKAGE_ROOT).replace(os.sep, "/")
        except ValueError:      # another drive (Windows)
            return None
        if rel not in _COMPILED:
            return None         # not ours: numba's own locators
        self = cls(py_func, py_file)
        try:
            self.ensure_cache_path()
        except OSError:
            return None
        return self


_COMPILED = frozenset(COMPILED_SOURCES)
if _PackageLocator not in caching.CacheImpl._locator_classes:
    caching.CacheImpl._locator_classes.insert(0, _PackageLocator)


@intrinsic
def fma(typingctx, x, y, z):
    """x*y + z with a single rounding (llvm.fma; a library call where the CPU has no FMA unit)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        d = ir.DoubleType()
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(d, [d, d, d]), "llvm.fma.f64")
        return builder.call(fn, args)

    return sig, codegen


@njit(cache=True, inline="always")
def difference_of_products(a, b, c, d):
    """a*b - c*d with error below 1.5 ulp (Kahan's algorithm, as pbrt-v4's DifferenceOfProducts): the
    rounding error of c*d is recovered exactly by an FMA, so b^2 - 4ac does not cancel catastrophically
    near double roots."""
    cd = c * d
    dop = fma(a, b, -cd)
    err = fma(-c, d, cd)
    return dop + err


def thread_count() -> int:
    return int(numba.get_num_threads())


# work (array elements a pass visits) below which a parallel region is run on the calling thread alone:
# handing a region to the other worker thread costs a wake-up, tens of microseconds on an idle machine
# but a scheduler time slice on a busy one (median 6 ms per region at load 4 on 2 cores), more than a
# pass over a small render's ~10^5 elements takes on one core
SERIAL_WORK = 1 << 18


class serial_below:
    """Context manager: while `work` < limit (default SERIAL_WORK, read at each use), numba's parallel
    regions entered by this thread run
    with one thread (numba.set_num_threads is per calling thread: other threads keep theirs).  The
    compiled passes give the same bits for any number of threads, so only the time changes."""

    __slots__ = ("_serial", "_prev")

    def __init__(self, work: int, limit: int | None = None):
        self._serial = int(work) < (SERIAL_WORK if limit is None else limit)
        self._prev = None

    def __enter__(self):
        if self._serial:
            prev = int(numba.get_num_threads())
            if prev > 1:
                self._prev = prev
                numba.set_num_threads(1)
        return self

    def __exit__(self, *exc):
        if self._prev is not None:
            numba.set_num_threads(self._prev)
            self._prev = None
        return False
