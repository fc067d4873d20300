"""Bit-equality harness for the trace kernel: a digest of every Segments field on fixed workloads.

    .venv/bin/python bench/kernel_bits.py                 # digests, compared with tests/golden/kernel_bits.json
    .venv/bin/python bench/kernel_bits.py --against REV   # the same workloads traced by git revision REV
    .venv/bin/python bench/kernel_bits.py --write         # rewrite the golden file (after a deliberate change)

A kernel change that claims "same bits" proves it with --against (both sides on this machine, field by
field) and by tests/test_kernel_golden.py, which checks the golden file.  The workloads are built so their
inputs have the same bits on every x86-64 and arm64 machine: vertex positions rounded to a 2^-20 grid
(the trig that builds them may differ in the last bit between numpy builds), cameras with an identity
rotation (numpy's matmul goes through BLAS, whose kernels differ by CPU; products with 0 and 1 are exact
in any order), and jitter from numpy's PCG64 stream.  What is left is the kernel's own IEEE arithmetic.

Workloads: a spinning, translating UV sphere at 1 and 3 samples per pixel (merge on and off, end
attributes on and off), a quad flying through the near plane (the near-plane cubic), and a static
object hit over two windows (the single virtual interval).
"""
from __future__ import annotations

import argparse
import hashlib
import importlib.util
import json
import math
import pathlib
import subprocess
import sys
import tempfile

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "golden" / "kernel_bits.json"
PKG = "motion_effects"
_GRID = 2.0 ** -20


def load_package(root: pathlib.Path):
    """Import the repository at `root` as the package motion_effects (benchutil.load_package for any
    root: --against traces with another revision's package)."""
    if PKG not in sys.modules:
        spec = importlib.util.spec_from_file_location(PKG, root / "__init__.py",
                                                      submodule_search_locations=[str(root)])
        module = importlib.util.module_from_spec(spec)
        sys.modules[PKG] = module
        spec.loader.exec_module(module)
    return sys.modules[PKG]


def _grid(x) -> np.ndarray:
    return np.round(np.asarray(x, dtype=np.float64) / _GRID) * _GRID


def _sphere(segments=24, rings=10):
    """A UV sphere, kept here rather than taken from bench/scenes.py: --against imports the package of
    another revision, and the workloads must not change with the revision under test."""
    verts = [(0.0, 0.0, 1.0)]
    for r in range(1, rings):
        th = math.pi * r / rings
        for s in range(segments):
            ph = 2.0 * math.pi * s / segments
            verts.append((math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), math.cos(th)))
    verts.append((0.0, 0.0, -1.0))
    south = len(verts) - 1

    def v(r, s):
        return 1 + (r - 1) * segments + (s % segments)

    faces = [(0, v(1, s), v(1, s + 1)) for s in range(segments)]
    for r in range(1, rings - 1):
        for s in range(segments):
            a, b, c, d = v(r, s), v(r + 1, s), v(r + 1, s + 1), v(r, s + 1)
            faces += [(a, b, c), (a, c, d)]
    faces += [(v(rings - 1, s), south, v(rings - 1, s + 1)) for s in range(segments)]
    return np.array(verts), np.array(faces, np.int64)


def _camera(Camera, eye, width, height, spp, half=0.5, clip_start=0.1):
    m = np.eye(4)
    m[:3, 3] = eye
    aspect = height / width
    return Camera(matrix_world=m, width=width, height=height, frame=(-half, -half * aspect, half, half * aspect),
                  samples=spp, seed=3, clip_start=clip_start)


def workloads():
    """[(name, MotionData, Camera, windows, trace_object keyword arguments)]."""
    from motion_effects.tao.camera import Camera
    from motion_effects.tao.motion import MotionData

    out = []
    verts, faces = _sphere()
    times = np.linspace(0.0, 8.0, 17)
    ball = []
    for t in times:
        a, b = 0.4 * t, 0.45
        rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1.0]])
        rx = np.array([[1.0, 0, 0], [0, math.cos(b), -math.sin(b)], [0, math.sin(b), math.cos(b)]])
        ball.append(verts @ (rz @ rx).T + np.array([-1.5 + 0.35 * t, 0.1 * t, 0.0]))
    ball = MotionData("Ball", faces, times, _grid(np.stack(ball)))
    for spp, w, h in ((1, 96, 64), (3, 48, 32)):
        cam = _camera(Camera, (0.0, 0.0, 6.0), w, h, spp)
        for merge in (True, False):
            for ends in (True, False):
                out.append((f"ball_spp{spp}_merge{int(merge)}_ends{int(ends)}", ball, cam, [(1.0, 7.5)],
                            dict(merge=merge, end_attributes=ends)))
    # a quad flying at the camera and through its near plane (clip_start 0.5)
    quad = np.array([[-0.6, -0.4, 0.0], [0.6, -0.4, 0.0], [0.6, 0.4, 0.0], [-0.6, 0.4, 0.0]])
    qt = np.linspace(0.0, 4.0, 5)
    qpos = np.stack([quad @ np.array([[1.0, 0, 0], [0, 0.8, -0.6], [0, 0.6, 0.8]]).T + [0.0, 0.0, 0.9 * t]
                     for t in qt])
    qmd = MotionData("Quad", [[0, 1, 2], [0, 2, 3]], qt, _grid(qpos))
    out.append(("near_plane", qmd, _camera(Camera, (0.0, 0.0, 3.0), 64, 48, 1, clip_start=0.5), [(0.0, 4.0)],
                dict(merge=True, end_attributes=True)))
    # a static object (one sample) over two windows
    smd = MotionData("Static", faces, [2.0], _grid(verts[None] * 0.8))
    out.append(("static_two_windows", smd, _camera(Camera, (0.0, 0.0, 5.0), 40, 30, 2), [(1.0, 1.5), (2.0, 3.0)],
                dict(merge=True, end_attributes=True)))
    return out


def digest_fields(seg) -> dict:
    """{field: sha256 of its bytes (first 16 hex digits)}, plus the segment count; skipped end
    attributes (end_attributes=False) are recorded as 'skipped'."""
    from motion_effects.tao.soa import SkippedAttribute

    out = {"n": int(len(seg))}
    for name in seg.__dataclass_fields__:
        v = seg.__dict__[name]
        if isinstance(v, SkippedAttribute):
            out[name] = "skipped"
            continue
        a = np.ascontiguousarray(v)
        out[name] = hashlib.sha256(a.dtype.str.encode() + str(a.shape).encode() + a.tobytes()).hexdigest()[:16]
    return out


def digests(root: pathlib.Path = ROOT) -> dict:
    load_package(root)
    from motion_effects.tao.kernel import trace_object

    return {name: digest_fields(trace_object(md, cam, windows=win, **kw)) for name, md, cam, win, kw in workloads()}


def compare(a: dict, b: dict) -> list:
    """Lines naming every (workload, field) that differs."""
    bad = []
    for name in sorted(set(a) | set(b)):
        fa, fb = a.get(name), b.get(name)
        if fa is None or fb is None:
            bad.append(f"{name}: only on one side")
            continue
        bad += [f"{name}.{f}: {fa.get(f)} != {fb.get(f)}" for f in sorted(set(fa) | set(fb)) if fa.get(f) != fb.get(f)]
    return bad


def _digests_of_revision(rev: str) -> dict:
    """The workloads of THIS script traced by the kernel of git revision rev (a temporary worktree)."""
    with tempfile.TemporaryDirectory() as tmp:
        wt = pathlib.Path(tmp) / "rev"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(wt), rev], check=True)
        try:
            res = subprocess.run([sys.executable, __file__, "--root", str(wt), "--json"], check=True,
                                 capture_output=True, text=True)
            return json.loads(res.stdout)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt)], check=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--against", metavar="REV", help="compare with the kernel of this git revision")
    ap.add_argument("--write", action="store_true", help=f"write the digests to {GOLDEN.relative_to(ROOT)}")
    ap.add_argument("--root", type=pathlib.Path, default=ROOT, help=argparse.SUPPRESS)
    ap.add_argument("--json", action="store_true", help="print the digests as JSON only")
    args = ap.parse_args(argv)
    mine = digests(args.root)
    if args.json:
        print(json.dumps(mine, sort_keys=True))
        return 0
    if args.write:
        GOLDEN.parent.mkdir(parents=True, exist_ok=True)
        GOLDEN.write_text(json.dumps(mine, indent=1, sort_keys=True) + "\n")
        print(f"wrote {GOLDEN.relative_to(ROOT)}: {len(mine)} workloads")
        return 0
    other = _digests_of_revision(args.against) if args.against else json.loads(GOLDEN.read_text())
    label = args.against or str(GOLDEN.relative_to(ROOT))
    for name, f in sorted(mine.items()):
        print(f"{name:32s} {f['n']:8d} segments")
    bad = compare(mine, other)
    print(f"same bits as {label} in every field of {len(mine)} workloads" if not bad
          else f"{len(bad)} fields differ from {label}:\n  " + "\n  ".join(bad))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
