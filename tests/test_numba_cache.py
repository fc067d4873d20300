"""numba's cache directory is named by a digest of the compiled sources (tao/_numba.py): numba checks a
cached function against its own file only, so an edit of one file (traces.py) left the cached code of
its callers in another (the kernel's _connect_bands) running the old version."""
import os
import pathlib
import shutil
import subprocess
import sys

from motion_effects.tao import _numba

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _copy(tmp_path):
    dst = tmp_path / "pkg"
    for sub in ("tao", "effects"):
        shutil.copytree(ROOT / sub, dst / sub, ignore=shutil.ignore_patterns("__pycache__"))
    return dst


def test_digest_follows_every_compiled_source(tmp_path):
    pkg = _copy(tmp_path)
    d0 = _numba.source_digest(str(pkg))
    assert d0 == _numba.source_digest(str(ROOT)) and len(d0) == 16
    (pkg / "tao" / "notes.txt").write_text("not a source")
    assert _numba.source_digest(str(pkg)) == d0
    traces = pkg / "tao" / "traces.py"
    traces.write_text(traces.read_text() + "\n# an edit\n")
    d1 = _numba.source_digest(str(pkg))
    assert d1 != d0
    (pkg / "effects" / "extra.py").write_text("from ..tao._numba import njit\n")
    d2 = _numba.source_digest(str(pkg))
    assert d2 not in (d0, d1)


def test_digest_ignores_plain_python_that_no_compiled_code_reads(tmp_path):
    # render.py is plain Python: editing it must not throw away the compiled kernels
    pkg = _copy(tmp_path)
    d0 = _numba.source_digest(str(pkg))
    assert "effects/render.py" not in _numba.compiled_sources(str(pkg))
    # the surface model is plain Python too (its compiled UV footprint lives in effects/footprint.py)
    assert not {"effects/shade.py", "effects/bsdf.py", "effects/world.py"} & set(_numba.compiled_sources(str(pkg)))
    render = pkg / "effects" / "render.py"
    render.write_text(render.read_text() + "\n# an edit\n")
    assert _numba.source_digest(str(pkg)) == d0
    # a module that a compiled one imports (its constants are frozen into the compiled code) counts
    assert "tao/soa.py" in _numba.compiled_sources(str(pkg))
    # modules of subpackages too (the kernel's stages), but not the kernel's plain-Python driver
    assert {"tao/kernel/tve.py", "tao/kernel/roots.py", "tao/kernel/bands.py"} <= set(_numba.compiled_sources(str(pkg)))
    assert "tao/kernel/driver.py" not in _numba.compiled_sources(str(pkg))
    (pkg / "effects" / "consts.py").write_text("K = 2\n")
    assert _numba.source_digest(str(pkg)) == d0
    foot = pkg / "effects" / "footprint.py"
    foot.write_text("from .consts import K  # noqa\n" + foot.read_text())
    d1 = _numba.source_digest(str(pkg))
    assert d1 != d0 and "effects/consts.py" in _numba.compiled_sources(str(pkg))
    (pkg / "effects" / "consts.py").write_text("K = 3\n")
    assert _numba.source_digest(str(pkg)) not in (d0, d1)


def test_cache_dir_is_the_digest_subdirectory_also_in_child_processes(tmp_path):
    # a process that imports the package sets NUMBA_CACHE_DIR to the subdirectory; a child process
    # inheriting it uses the same directory, not one nested inside it
    code = ("import sys; sys.path.insert(0, {tests!r}); import conftest, os, subprocess\n"
            "from motion_effects.tao import _numba\n"
            "print(_numba.CACHE_DIR)\n"
            "print(subprocess.run([sys.executable, '-c', sys.argv[1]], capture_output=True, text=True, "
            "check=True).stdout.strip())\n")
    child = ("import sys; sys.path.insert(0, {tests!r}); import conftest\n"
             "from motion_effects.tao import _numba; print(_numba.CACHE_DIR)")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    out = subprocess.run([sys.executable, "-c", code.format(tests=str(ROOT / "tests")),
                          child.format(tests=str(ROOT / "tests"))], env=env, capture_output=True, text=True,
                         check=True, timeout=300).stdout.split()
    want = str(tmp_path / "cache" / ("src-" + _numba.source_digest()))
    assert out == [want, want]
    assert os.path.isdir(want)


def test_caches_of_other_sources_are_pruned_after_30_days(tmp_path):
    keep = "src-" + "0" * 16
    for name, age_days in (("src-" + "1" * 16, 40), ("src-" + "2" * 16, 3), ("unrelated", 40), (keep, 40)):
        (tmp_path / name).mkdir()
        t = os.path.getmtime(tmp_path / name) - age_days * 86400
        os.utime(tmp_path / name, (t, t))
    _numba._prune(str(tmp_path), keep)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([keep, "src-" + "2" * 16, "unrelated"])
