"""Build the Motion Effects extension zip(s) into dist/ with Blender's own extension tool.

    python tools/build_extension.py                       # all manifest platforms, one zip each
    python tools/build_extension.py --platform linux-x64  # just one platform (what the tests use)

Steps: fetch the manifest's wheels (tools/fetch_wheels.py), `blender_ext.py validate`, then
`blender_ext.py build --split-platforms`.  blender_ext.py ships inside the bpy wheel
(bpy/<version>/scripts/addons_core/bl_pkg/cli/); set BLENDER_EXT to use another copy.

blender_ext.py has no option to build a subset of the manifest's platforms, so a subset build runs
it on a staging copy of the source (build/stage-<platforms>/) whose manifest lists only those
platforms and their wheels.  The staging copy is the same tree, so the manifest's
paths_exclude_pattern decides what ships in both cases.

The zip of the platform the build runs on also ships numba's cache of the kernels (numba_cache/, a
few MB; --no-numba-cache leaves it out): a child process imports the staged package under the name
Blender gives an extension installed from disk (bl_ext.user_default.motion_effects) and runs the
warm-up render (engine/warmup.py) with NUMBA_CPU_NAME=generic, so that the code runs on any machine
of the platform; tao/_numba.py finds and loads it after installing (DESIGN.md §7).  numba cannot
compile for another platform, so the other zips compile at their first render as before.  The cache
is kept in build/numba-cache-<platform>-<digest of the compiled sources>/ and reused while those
sources are unchanged (compiling it takes minutes).
"""
from __future__ import annotations

import argparse
import glob
import importlib.util
import json
import os
import pathlib
import platform as _platform
import re
import shutil
import subprocess
import sys
import tempfile
import tomllib

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import fetch_wheels  # noqa: E402  (sibling script, not part of the extension)

ROOT = fetch_wheels.ROOT
MANIFEST_NAME = "blender_manifest.toml"

# Never copied into a staging tree: version control, environments and build products.  What ships
# is still decided by the manifest's paths_exclude_pattern; this only keeps the copy small.
_STAGE_IGNORE = shutil.ignore_patterns(".git", ".venv", ".pytest_cache", "__pycache__", "dist", "build",
                                       "out", "wheels", "*.zip")


def find_blender_ext() -> pathlib.Path:
    if os.environ.get("BLENDER_EXT"):
        return pathlib.Path(os.environ["BLENDER_EXT"])
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise SystemExit("build_extension: the bpy module is not installed in this Python "
                         f"({sys.executable}); run `source tools/venv.sh` first or set BLENDER_EXT")
    for loc in spec.submodule_search_locations:
        hits = sorted(glob.glob(os.path.join(loc, "*", "scripts", "addons_core", "bl_pkg", "cli", "blender_ext.py")))
        if hits:
            return pathlib.Path(hits[-1])
    raise SystemExit("build_extension: blender_ext.py not found inside the bpy package; set BLENDER_EXT")


def run_blender_ext(*args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(find_blender_ext()), *args]
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"build_extension: {' '.join(cmd)} failed ({out.returncode}):\n{out.stdout}{out.stderr}")
    return out


def validate(source: pathlib.Path = ROOT) -> str:
    return run_blender_ext("validate", str(source)).stdout


def _subset_manifest(text: str, platforms: list[str], wheels: list[str]) -> str:
    """The manifest text with `platforms` and `wheels` replaced (everything else byte-identical)."""
    def toml_list(items):
        return "[\n" + "".join(f'  "{i}",\n' for i in items) + "]"
    text, n1 = re.subn(r"^platforms\s*=\s*\[[^\]]*\]", "platforms = " + toml_list(platforms), text, flags=re.M)
    text, n2 = re.subn(r"^wheels\s*=\s*\[[^\]]*\]", "wheels = " + toml_list(wheels), text, flags=re.M)
    if n1 != 1 or n2 != 1:
        raise SystemExit("build_extension: blender_manifest.toml must contain one `platforms = [...]` and one "
                         "`wheels = [...]` list at the start of a line")
    return text


def _stage(platforms: list[str], wheel_paths: list[pathlib.Path], stage_root: pathlib.Path) -> pathlib.Path:
    stage = stage_root / ("stage-" + "_".join(platforms))
    if stage.exists():
        shutil.rmtree(stage)
    shutil.copytree(ROOT, stage, ignore=_STAGE_IGNORE, symlinks=True)
    (stage / "wheels").mkdir()
    for w in wheel_paths:
        try:
            os.link(w, stage / "wheels" / w.name)   # no copy of ~70 MB of wheels per build
        except OSError:
            shutil.copy2(w, stage / "wheels" / w.name)
    specs = [s for s in fetch_wheels.manifest_wheels() if s.blender_platform() in platforms]
    text = (ROOT / MANIFEST_NAME).read_text()
    (stage / MANIFEST_NAME).write_text(_subset_manifest(text, platforms, [s.manifest_path for s in specs]))
    return stage


# The package name Blender gives an extension installed with "Install from Disk" (the user_default
# repository); cached code refers to its modules by name, so the shipped cache is compiled under it.
INSTALLED_PACKAGE = "bl_ext.user_default.motion_effects"
NUMBA_CACHE_NAME = "numba_cache"


def host_platform() -> str | None:
    """The Blender platform name of this machine (None for one the manifest cannot name)."""
    machine = _platform.machine().lower()
    arch = {"x86_64": "x64", "amd64": "x64", "arm64": "arm64", "aarch64": "arm64"}.get(machine)
    system = {"linux": "linux", "win32": "windows", "darwin": "macos"}.get(sys.platform)
    return f"{system}-{arch}" if arch and system else None


def source_digest(root: pathlib.Path = ROOT) -> str:
    """tao/_sources.py's digest of the compiled sources, loaded without importing numba."""
    spec = importlib.util.spec_from_file_location("_me_sources", root / "tao" / "_sources.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.source_digest(str(root))


_COMPILE_CHILD = r"""
import importlib, json, os, sys, tempfile, types
stage, package = sys.argv[1], sys.argv[2]
parts = package.split(".")
repo = tempfile.mkdtemp(prefix="me_cache_repo_")
os.symlink(stage, os.path.join(repo, parts[-1]))
for i in range(1, len(parts)):      # the parent packages, as Blender makes them for its extensions
    mod = types.ModuleType(".".join(parts[:i]))
    mod.__path__ = [repo] if i == len(parts) - 1 else []
    sys.modules[mod.__name__] = mod
numba_setup = importlib.import_module(package + ".tao._numba")
seconds = importlib.import_module(package + ".engine.warmup").run()
import numba
print("CACHE " + json.dumps({"cache_dir": numba_setup.CACHE_DIR, "digest": numba_setup.DIGEST,
                             "package": numba_setup.PACKAGE, "seconds": seconds,
                             "cpu_name": numba.config.CPU_NAME, "cpu_features": numba.config.CPU_FEATURES,
                             "numba": numba.__version__, "python": "%d.%d" % sys.version_info[:2]}))
"""


def build_numba_cache(stage: pathlib.Path, platform: str, cache_root: pathlib.Path, quiet: bool = False) -> pathlib.Path:
    """numba's cache of the staged package, compiled for the generic CPU of this platform, in
    cache_root/numba-cache-<platform>-<digest>/ (reused when it is there) with its info.json."""
    digest = source_digest(stage)
    done = cache_root / f"numba-cache-{platform}-{digest}"
    if (done / "info.json").exists():
        return done
    if not quiet:
        print(f"build_extension: compiling the kernels for the {platform} numba cache (minutes) ...", flush=True)
    with tempfile.TemporaryDirectory(prefix="me_numba_cache_") as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=os.path.join(tmp, "cache"), NUMBA_CPU_NAME="generic",
                   NUMBA_CPU_FEATURES="")
        out = subprocess.run([sys.executable, "-c", _COMPILE_CHILD, str(stage), INSTALLED_PACKAGE],
                             capture_output=True, text=True, env=env)
        line = next((ln for ln in out.stdout.splitlines() if ln.startswith("CACHE ")), None)
        if out.returncode != 0 or line is None:
            raise SystemExit(f"build_extension: compiling the numba cache failed ({out.returncode}):\n"
                             f"{out.stdout[-3000:]}{out.stderr[-3000:]}")
        info = json.loads(line[6:])
        if info["digest"] != digest or info["cpu_name"] != "generic":
            raise SystemExit(f"build_extension: the numba cache was built for {info}, not digest {digest} generic")
        compiled = pathlib.Path(info.pop("cache_dir")) / INSTALLED_PACKAGE
        files = sorted(p for p in compiled.rglob("*") if p.is_file())
        if not any(p.suffix == ".nbc" for p in files):
            raise SystemExit(f"build_extension: no numba cache files in {compiled}")
        info.update(platform=platform, files=len(files), bytes=sum(p.stat().st_size for p in files))
        partial = cache_root / f".numba-cache-{platform}-{digest}.{os.getpid()}"
        shutil.rmtree(partial, ignore_errors=True)
        shutil.copytree(compiled, partial)
        (partial / "info.json").write_text(json.dumps(info, indent=1, sort_keys=True) + "\n")
        cache_root.mkdir(parents=True, exist_ok=True)
        try:
            partial.rename(done)        # atomic: a concurrent build finds all of it or none
        except OSError:
            shutil.rmtree(partial, ignore_errors=True)
            if not (done / "info.json").exists():
                raise
    return done


def build(platforms: list[str] | None = None, output_dir: pathlib.Path | None = None,
          quiet: bool = False, stage_root: pathlib.Path | None = None, numba_cache: bool = True,
          cache_root: pathlib.Path | None = None) -> list[pathlib.Path]:
    """Fetch wheels, validate and build; return the zip paths (one per platform).

    output_dir defaults to dist/, stage_root (for subset builds and the zip that ships a numba cache)
    and cache_root (the compiled caches, reused while the compiled sources are unchanged) to build/;
    tests pass a temporary stage_root so that concurrent runs in one checkout do not share it.
    numba_cache=False: no zip ships a numba cache.
    """
    output_dir = (output_dir or ROOT / "dist").resolve()
    stage_root = (stage_root or ROOT / "build").resolve()
    cache_root = (cache_root or ROOT / "build").resolve()
    output_dir.mkdir(parents=True, exist_ok=True)
    all_platforms = fetch_wheels.manifest_platforms()
    wanted = list(platforms) if platforms else all_platforms
    wheel_paths = fetch_wheels.fetch(wanted, quiet=quiet)
    validate(ROOT)
    host = host_platform() if numba_cache else None
    groups = [[host]] if host in wanted else []
    rest = [p for p in wanted if p != host or not groups]
    if rest:
        groups.append(rest)
    out_text = ""
    for group in groups:
        if group == all_platforms:
            source = ROOT
        else:
            names = {s.filename for s in fetch_wheels.manifest_wheels() if s.blender_platform() in group}
            source = _stage(group, [w for w in wheel_paths if w.name in names], stage_root)
        if group == [host]:
            cache = build_numba_cache(source, host, cache_root, quiet=quiet)
            shutil.copytree(cache, source / NUMBA_CACHE_NAME)
        if source is not ROOT:
            validate(source)
        out = run_blender_ext("build", "--source-dir", str(source), "--output-dir", str(output_dir),
                              "--split-platforms")
        out_text += out.stdout
        if not quiet:
            print(out.stdout, end="")
    zips = []
    with open(ROOT / MANIFEST_NAME, "rb") as fh:
        m = tomllib.load(fh)
    for p in wanted:
        z = output_dir / f"{m['id']}-{m['version']}-{p.replace('-', '_')}.zip"
        if not z.exists():
            raise SystemExit(f"build_extension: expected {z} after the build; blender_ext said:\n{out_text}")
        zips.append(z)
    return zips


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--platform", action="append", help="Blender platform (repeatable); default: every manifest platform")
    ap.add_argument("--output-dir", type=pathlib.Path, default=None, help="default: dist/")
    ap.add_argument("--no-numba-cache", action="store_true",
                    help="ship no numba cache (the first render after installing compiles the kernels)")
    ap.add_argument("-q", "--quiet", action="store_true")
    args = ap.parse_args(argv)
    for z in build(args.platform, args.output_dir, args.quiet, numba_cache=not args.no_numba_cache):
        print(f"{z}  {z.stat().st_size / 1e6:.1f} MB")


if __name__ == "__main__":
    main()
