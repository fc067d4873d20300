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


def compiled_sources(root: str | None = None) -> list[str]:
    """The package's compiled sources, as paths relative to root: every .py under tao/ and effects/
    that holds compiled code (mentions `njit`), and every package module those import, transitively.
    A compiled function freezes the globals it reads (constants such as soa.CROSS_SAMPLE) and inlines
    what it calls, so a change in any of these can leave a cached function stale; the other modules
    (effects/render.py, need.py, the node graph ...) are plain Python and never reach cached code."""
    import ast
    root = root or os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    texts = {}
    for sub in ("tao", "effects"):
        for folder, dirs, files in os.walk(os.path.join(root, sub)):
            dirs[:] = sorted(d for d in dirs if d != "__pycache__")
            for name in sorted(files):
                if name.endswith(".py"):
                    path = os.path.join(folder, name)
                    with open(path, "rb") as fh:
                        texts[os.path.relpath(path, root).replace(os.sep, "/")] = fh.read()

    def module_file(parts: list) -> str | None:
        for cand in ("/".join(parts) + ".py", "/".join(parts) + "/__init__.py"):
            if cand in texts:
                return cand
        return None

    def imports(rel: str) -> set:
        package = rel.split("/")[:-1]           # tao/kernel/bands.py -> ["tao", "kernel"]
        out = set()
        try:
            tree = ast.parse(texts[rel])
        except SyntaxError:
            return set(texts)   # unparsable: depend on everything (the digest still changes with it)
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.level >= 1:
                if node.level - 1 > len(package):
                    continue            # above the package root
                base = package[:len(package) - (node.level - 1)]
                mod = base + (node.module.split(".") if node.module else [])
                for cand in [module_file(mod)] + [module_file(mod + [a.name]) for a in node.names]:
                    if cand is not None:
                        out.add(cand)
        return out

    todo = [rel for rel, text in texts.items() if b"njit" in text]
    seen = set(todo)
    while todo:
        for dep in imports(todo.pop()):
            if dep not in seen:
                seen.add(dep)
                todo.append(dep)
    return sorted(seen)


def source_digest(root: str | None = None) -> str:
    """16 hex digits of a SHA-256 over the package's compiled sources (compiled_sources: by relative
    path and content)."""
    import hashlib
    root = root or os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    h = hashlib.sha256()
    for rel in compiled_sources(root):
        h.update(f"{rel}\0".encode())
        with open(os.path.join(root, rel), "rb") as fh:
            h.update(fh.read())
        h.update(b"\0")
    return h.hexdigest()[:16]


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
    name = "src-" + source_digest()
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
