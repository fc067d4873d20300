"""Fetch the third-party wheels listed in blender_manifest.toml into ./wheels/.

The manifest's `wheels` list is the one source: each entry names an exact wheel file, and this script
asks pip for exactly that distribution, version and platform (binary only, no dependencies: numpy
comes with Blender).  Wheels already present are kept; wheels in ./wheels/ that the manifest does
not list are removed, so a build never ships a stale one.

    python tools/fetch_wheels.py                      # every platform in the manifest
    python tools/fetch_wheels.py --platform linux-x64 # only what a linux-x64 build needs
"""
from __future__ import annotations

import argparse
import pathlib
import subprocess
import sys
import tomllib

ROOT = pathlib.Path(__file__).resolve().parents[1]
MANIFEST = ROOT / "blender_manifest.toml"

# Blender platform -> the substrings its wheel platform tags contain (the same mapping as
# blender_ext.py's blender_platforms_from_wheel_platform, restricted to what the manifest uses).
_PLATFORM_TAG_MATCH = {
    "linux-x64": (("manylinux", "musllinux", "linux"), "_x86_64"),
    "linux-arm64": (("manylinux", "musllinux", "linux"), "_aarch64"),
    "windows-x64": (("win",), "_amd64"),
    "macos-arm64": (("macosx",), "_arm64"),
    "macos-x64": (("macosx",), "_x86_64"),
}


class WheelSpec:
    """One manifest wheel entry split by the wheel filename convention (PEP 427)."""

    def __init__(self, manifest_path: str):
        self.manifest_path = manifest_path
        self.filename = pathlib.PurePosixPath(manifest_path).name
        parts = self.filename[:-len(".whl")].split("-")
        if len(parts) not in (5, 6):
            raise ValueError(f"blender_manifest.toml: wheel {manifest_path!r} is not a PEP 427 wheel filename")
        self.distribution = parts[0]
        self.version = parts[1]
        self.python_tag, self.abi_tag, self.platform_tag = parts[-3:]

    def blender_platform(self) -> str:
        for platform, (systems, machine) in _PLATFORM_TAG_MATCH.items():
            tags = self.platform_tag.split(".")
            if all(t.startswith(systems) and t.endswith(machine) for t in tags):
                return platform
        raise ValueError(f"wheel {self.filename}: platform tag {self.platform_tag!r} maps to no known "
                         f"Blender platform ({', '.join(_PLATFORM_TAG_MATCH)})")


def manifest_wheels(manifest: pathlib.Path = MANIFEST) -> list[WheelSpec]:
    with open(manifest, "rb") as fh:
        data = tomllib.load(fh)
    return [WheelSpec(w) for w in data.get("wheels", [])]


def manifest_platforms(manifest: pathlib.Path = MANIFEST) -> list[str]:
    with open(manifest, "rb") as fh:
        return list(tomllib.load(fh).get("platforms", []))


def fetch(platforms: list[str] | None = None, dest: pathlib.Path | None = None, quiet: bool = False) -> list[pathlib.Path]:
    """Make sure every manifest wheel for `platforms` (None: all) is in `dest`; return their paths."""
    specs = manifest_wheels()
    known = set(manifest_platforms())
    if platforms:
        unknown = [p for p in platforms if p not in known]
        if unknown:
            raise SystemExit(f"fetch_wheels: platform(s) {unknown} are not in blender_manifest.toml "
                             f"platforms {sorted(known)}")
        specs = [s for s in specs if s.blender_platform() in platforms]
    dest = dest or ROOT / "wheels"
    dest.mkdir(parents=True, exist_ok=True)

    listed = {s.filename for s in manifest_wheels()}
    for stale in dest.glob("*.whl"):
        if stale.name not in listed:
            stale.unlink()

    out = []
    for spec in specs:
        target = dest / spec.filename
        if not target.exists():
            cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary=:all:",
                   "--python-version", "3.11", "--implementation", "cp", "--abi", spec.abi_tag,
                   "--dest", str(dest)]
            for tag in spec.platform_tag.split("."):
                cmd += ["--platform", tag]
            cmd.append(f"{spec.distribution}=={spec.version}")
            if quiet:
                cmd.insert(4, "-q")
            subprocess.run(cmd, check=True)
            if not target.exists():
                got = sorted(p.name for p in dest.glob(f"{spec.distribution}-{spec.version}-*.whl"))
                raise SystemExit(f"fetch_wheels: pip did not produce {spec.filename} (got {got}); "
                                 f"update the wheel name in blender_manifest.toml")
        out.append(target)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--platform", action="append", help="Blender platform (repeatable); default: all in the manifest")
    ap.add_argument("--dest", type=pathlib.Path, default=None, help="directory for the wheels (default ./wheels)")
    ap.add_argument("-q", "--quiet", action="store_true")
    args = ap.parse_args(argv)
    paths = fetch(args.platform, args.dest, args.quiet)
    for p in paths:
        print(p.relative_to(ROOT) if p.is_relative_to(ROOT) else p)


if __name__ == "__main__":
    main()
