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
"""
from __future__ import annotations

import argparse
import glob
import importlib.util
import os
import pathlib
import re
import shutil
import subprocess
import sys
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


def build(platforms: list[str] | None = None, output_dir: pathlib.Path | None = None,
          quiet: bool = False, stage_root: pathlib.Path | None = None) -> list[pathlib.Path]:
    """Fetch wheels, validate and build; return the zip paths (one per platform).

    output_dir defaults to dist/, stage_root (for subset builds) to build/; tests pass temporary
    directories so that concurrent runs in one checkout do not share them.
    """
    output_dir = (output_dir or ROOT / "dist").resolve()
    stage_root = (stage_root or ROOT / "build").resolve()
    output_dir.mkdir(parents=True, exist_ok=True)
    all_platforms = fetch_wheels.manifest_platforms()
    wanted = list(platforms) if platforms else all_platforms
    wheel_paths = fetch_wheels.fetch(wanted, quiet=quiet)
    validate(ROOT)
    source = ROOT if wanted == all_platforms else _stage(wanted, wheel_paths, stage_root)
    if source is not ROOT:
        validate(source)
    out = run_blender_ext("build", "--source-dir", str(source), "--output-dir", str(output_dir), "--split-platforms")
    if not quiet:
        print(out.stdout, end="")
    zips = []
    with open(ROOT / MANIFEST_NAME, "rb") as fh:
        m = tomllib.load(fh)
    for p in wanted:
        z = output_dir / f"{m['id']}-{m['version']}-{p.replace('-', '_')}.zip"
        if not z.exists():
            raise SystemExit(f"build_extension: expected {z} after the build; blender_ext said:\n{out.stdout}")
        zips.append(z)
    return zips


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--platform", action="append", help="Blender platform (repeatable); default: every manifest platform")
    ap.add_argument("--output-dir", type=pathlib.Path, default=None, help="default: dist/")
    ap.add_argument("-q", "--quiet", action="store_true")
    args = ap.parse_args(argv)
    for z in build(args.platform, args.output_dir, args.quiet):
        print(f"{z}  {z.stat().st_size / 1e6:.1f} MB")


if __name__ == "__main__":
    main()
