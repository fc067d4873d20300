"""numba setup for the compiled trace kernel (DESIGN.md §3).

Import numba only through this module.  `cache=True` kernels write their compiled code to
NUMBA_CACHE_DIR; inside an installed Blender extension the package directory may be read-only, so when
the variable is unset we point it at a per-user cache directory (or a temporary one) *before* numba is
imported, and also patch numba's config in case someone imported numba first.
"""
from __future__ import annotations

import os
import tempfile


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
    current = os.environ.get("NUMBA_CACHE_DIR", "")
    if current:
        return current
    for cand in (os.path.join(os.path.expanduser("~"), ".cache", "motion_effects", "numba"),
                 os.path.join(tempfile.gettempdir(), "motion_effects_numba")):
        if _writable(cand):
            return cand
    return tempfile.mkdtemp(prefix="motion_effects_numba_")


CACHE_DIR = _choose_cache_dir()
os.environ["NUMBA_CACHE_DIR"] = CACHE_DIR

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
