"""A clone needs nothing outside itself: no code, script or manifest names a file outside the repository
(the Fox model lives in assets/, addressed relative to the repository)."""
from __future__ import annotations

import os
import pathlib
import re
import subprocess

ROOT = pathlib.Path(__file__).resolve().parents[1]
# Absolute paths code may read: kernel pseudo-files (memory and CPU figures).
SYSTEM = ("/proc/", "/sys/", "/dev/")
# Path prefixes that are never part of a clone, whether or not they exist on this machine.
FOREIGN = re.compile(r"(?<![\w.])(/work/|/home/|/Users/|/mnt/)|(?<![\w.])(\.\./)+shared\b")
LITERAL = re.compile(r"""(?P<q>["'])(?P<path>(?:/|(?:\.\./)+)[\w.~-][^"'\s]*)(?P=q)""")


def _code_files():
    out = subprocess.run(["git", "-C", str(ROOT), "ls-files", "--cached", "--others", "--exclude-standard"],
                         capture_output=True, text=True, check=True).stdout.split()
    for name in out:
        p = ROOT / name
        if p == pathlib.Path(__file__).resolve():
            continue    # this file spells out the patterns it looks for
        if p.is_file() and (p.suffix in (".py", ".sh", ".toml") or name.startswith(".ci/")):
            yield p


def _outside(path: str, base: pathlib.Path) -> bool:
    """An existing file or directory outside the repository (relative paths from the file's folder)."""
    full = pathlib.Path(path) if path.startswith("/") else (base / path)
    try:
        full = full.resolve()
    except OSError:
        return False
    if full == ROOT or ROOT in full.parents:
        return False
    return full.exists() and not str(full).startswith(SYSTEM)


def offenders(files) -> list:
    found = []
    for p in files:
        for i, line in enumerate(p.read_text(errors="replace").splitlines(), 1):
            hits = [m.group(0) for m in FOREIGN.finditer(line)]
            hits += [m.group("path") for m in LITERAL.finditer(line)
                     if not m.group("path").startswith(SYSTEM) and _outside(m.group("path"), p.parent)]
            if hits:
                found.append(f"{os.path.relpath(p, ROOT)}:{i}: {', '.join(hits)}")
    return found


def test_code_reads_nothing_outside_the_repository():
    bad = offenders(_code_files())
    assert not bad, "paths outside the repository (put the file in the repository and address it " \
                    "relative to it):\n" + "\n".join(bad)


def test_the_check_sees_foreign_paths(tmp_path):
    """The scan itself: the old Fox path, a '../shared' path and an existing absolute path outside the
    repository are found; /proc files, made-up paths and relative paths inside the repository are not."""
    outside = tmp_path / "elsewhere.glb"
    outside.write_bytes(b"x")
    src = tmp_path / "sample.py"
    src.write_text("\n".join([
        'FOX = "/work/shared/assets/Fox.glb"',
        "P = '../shared/assets/Fox.glb'",
        f"Q = {str(outside)!r}",
        'open("/proc/meminfo")',
        'T = "/x/checker.png"',
        f"R = {os.path.relpath(ROOT / 'assets' / 'Fox.glb', tmp_path)!r}",
    ]))
    got = offenders([src])
    assert len(got) == 3 and all(f":{n}:" in g for n, g in zip((1, 2, 3), got)), got
