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


def _shipped(tmp_path, **info):
    import json
    shipped = tmp_path / "shipped"
    (shipped / "tao_kernel").mkdir(parents=True)
    (shipped / "tao_kernel" / "k.f-10.py311.nbi").write_bytes(b"index")
    (shipped / "tao_kernel" / "k.f-10.py311.1.nbc").write_bytes(b"code")
    base = {"digest": _numba.DIGEST, "package": _numba.PACKAGE, "cpu_name": "generic", "cpu_features": ""}
    (shipped / "info.json").write_text(json.dumps({**base, **info}))
    return shipped


def test_a_shipped_cache_is_copied_into_the_user_cache_once_never_over_a_file(tmp_path):
    shipped = _shipped(tmp_path)
    cache = tmp_path / "cache"
    kernel = cache / _numba.PACKAGE / "tao_kernel"
    kernel.mkdir(parents=True)
    (kernel / "k.f-10.py311.nbi").write_bytes(b"the user's own")
    info = _numba.seed_cache(str(cache), str(shipped))
    assert info["cpu_name"] == "generic"
    assert (kernel / "k.f-10.py311.nbi").read_bytes() == b"the user's own"
    assert (kernel / "k.f-10.py311.1.nbc").read_bytes() == b"code"
    assert sorted(p.name for p in (cache / _numba.PACKAGE).iterdir()) == [".seeded", "tao_kernel"]
    (kernel / "k.f-10.py311.1.nbc").unlink()      # numba's own business once copied
    assert _numba.seed_cache(str(cache), str(shipped)) == info
    assert not (kernel / "k.f-10.py311.1.nbc").exists()


def test_a_shipped_cache_of_other_sources_or_another_package_name_is_ignored(tmp_path):
    for i, other in enumerate(({"digest": "0" * 16}, {"package": "bl_ext.blender_org.motion_effects"})):
        shipped = _shipped(tmp_path / str(i), **other)
        cache = tmp_path / str(i) / "cache"
        assert _numba.shipped_info(str(shipped)) is None
        assert _numba.seed_cache(str(cache), str(shipped)) is None
        assert not cache.exists()
    assert _numba.seed_cache(str(tmp_path / "c"), str(tmp_path / "nothing")) is None
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "info.json").write_text("{not json")
    assert _numba.shipped_info(str(tmp_path / "bad")) is None


def test_the_package_locator_names_caches_by_package_path_and_digest_not_file_stamp(tmp_path):
    # an installed extension has another absolute path and other mtimes than the build that compiled
    # its shipped cache: the package's functions are cached by path inside the package and the digest
    py_func = _numba.difference_of_products.py_func
    loc = _numba._PackageLocator.from_function(py_func, _numba.__file__)
    assert loc.get_cache_path() == os.path.join(_numba.CACHE_DIR, _numba.PACKAGE, "tao")
    assert loc.get_source_stamp() == _numba.DIGEST
    assert _numba.difference_of_products.stats.cache_path == loc.get_cache_path()
    from motion_effects.tao.kernel import bands
    fn = next(v for v in vars(bands).values()
              if hasattr(v, "stats") and getattr(v, "py_func", None) and v.py_func.__module__ == bands.__name__)
    assert fn.stats.cache_path == os.path.join(_numba.CACHE_DIR, _numba.PACKAGE, "tao_kernel")
    # a function of another file keeps numba's own locators
    outside = tmp_path / "other.py"
    outside.write_text("def f():\n    return 1\n")
    assert _numba._PackageLocator.from_function(py_func, str(outside)) is None
    # nor a file inside the checkout that the digest does not cover (a test)
    assert _numba._PackageLocator.from_function(py_func, __file__) is None
