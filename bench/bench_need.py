"""Benchmark: need-driven tracing against full tracing on the issue-18 ball (pure pipeline).

    .venv/bin/python bench/bench_need.py [--width 960 --height 540] [--spp 1]

The scene of issue 18, built as a SceneSnapshot (not through Blender): a UV sphere of 32 segments and
20 rings with a 64x64 checker texture rolls along x from -6 to 6 with two turns over frames 1..48
(4 TAO samples per frame), one sun of strength 3, the camera 16 units away; frame 30, SPEED_LINES
(window_past 20, its defaults otherwise) and MOTION_BLUR (window_past 2).  Renders once with
need_driven=False and once with need_driven=True (after a warm-up render that loads the kernels) and
prints seconds per stage, segments, kernel tests, fragments, emitted fragments and the largest
difference between the two images.  Numbers are printed, never asserted.

2026-12-18 18:36 UTC, 2-core development machine under load (5-7), c5aedfd: full tracing 37.9 s
(kernel 7.6 s, fragments 20.0 s), 5,687,964 segments, 14,404,206 fragments; need-driven 12.6 s
(kernel 4.5 s, fragments 2.5 s), 178 kernel regions, 1,166,772 segments, 2,511,320 fragments; the
same 700,951 emitted fragments and no difference in any layer.
"""
from __future__ import annotations

import argparse
import math
import pathlib
import sys
import tempfile
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from benchutil import load_package, machine  # noqa: E402  (this folder: run as python bench/bench_need.py)


def uv_sphere(segments=32, rings=20):
    """(verts, faces, per-corner uvs) of a closed UV sphere of radius 1."""
    import numpy as np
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

    def uv(r, s):
        # s runs to segments at the seam: the last column's u is 1, not 0
        return (s / segments, 1.0 - r / rings)

    faces, uvs = [], []
    for s in range(segments):
        faces.append((0, v(1, s), v(1, s + 1)))
        uvs.append((((s + 0.5) / segments, 1.0), uv(1, s), uv(1, s + 1)))
    for r in range(1, rings - 1):
        for s in range(segments):
            a, b, c, d = v(r, s), v(r + 1, s), v(r + 1, s + 1), v(r, s + 1)
            ua, ub, uc, ud = uv(r, s), uv(r + 1, s), uv(r + 1, s + 1), uv(r, s + 1)
            faces += [(a, b, c), (a, c, d)]
            uvs += [(ua, ub, uc), (ua, uc, ud)]
    for s in range(segments):
        faces.append((v(rings - 1, s), south, v(rings - 1, s + 1)))
        uvs.append((uv(rings - 1, s), ((s + 0.5) / segments, 0.0), uv(rings - 1, s + 1)))
    return np.array(verts, float), np.array(faces, np.int64), np.array(uvs, float)


def checker(path, n=64, cells=8):
    import numpy as np
    import OpenImageIO as oiio
    i = np.arange(n) * cells // n
    img = np.where(((i[:, None] + i[None, :]) % 2 == 0)[:, :, None], [0.9, 0.9, 0.9], [0.1, 0.1, 0.1])
    out = oiio.ImageOutput.create(path)
    out.open(path, oiio.ImageSpec(n, n, 3, "float"))
    out.write_image(np.ascontiguousarray(img, dtype=np.float32))
    out.close()


def scene(width, height, spp, texture):
    from motion_effects.effects.scene import (EffectInstance, Light, Material, ObjectSnapshot, RenderSettings,
                                              SceneSnapshot)
    from motion_effects.tao.camera import Camera, look_at, perspective_frame
    from motion_effects.bench.scenes import issue18_roll
    from motion_effects.tao.motion import MotionData
    verts, faces, uvs = uv_sphere()
    times, pos = issue18_roll(verts, per_frame=4)
    motion = MotionData("Ball", faces, times, pos, uvs=uvs)
    effects = [EffectInstance("SPEED_LINES", window_past=20.0), EffectInstance("MOTION_BLUR", window_past=2.0)]
    ball = ObjectSnapshot("Ball", motion, material=Material(base_color_texture=texture), effects=effects)
    cam = Camera(look_at((0.0, -16.0, 0.0), (0.0, 0.0, 0.0), up=(0, 0, 1)), width, height,
                 perspective_frame(width, height), samples=spp)
    return SceneSnapshot(cam, [ball], lights=[Light("SUN", direction=(0.3, 0.6, -1.0), energy=3.0)],
                         settings=RenderSettings(frame=30.0, dt=0.1, world_color=(0.05, 0.05, 0.05)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=960)
    ap.add_argument("--height", type=int, default=540)
    ap.add_argument("--spp", type=int, default=1)
    args = ap.parse_args(argv)
    load_package()
    import numpy as np
    from motion_effects.effects.render import render

    print("machine:", machine())
    with tempfile.TemporaryDirectory() as tmp:
        tex = str(pathlib.Path(tmp) / "checker.exr")
        checker(tex)
        sc = scene(args.width, args.height, args.spp, tex)
        print(f"scene: issue-18 ball (UV sphere 32x20, 189 samples over frames 1..48), {args.width}x{args.height}, "
              f"{args.spp} spp, frame 30, SPEED_LINES past 20 + MOTION_BLUR past 2, dt 0.1")
        render(scene(32, 18, 1, tex), dtype=np.float64)          # loads the kernels
        out = {}
        for need in (False, True):
            stats = {}
            t0 = time.perf_counter()
            out[need] = render(sc, stats=stats, dtype=np.float64, need_driven=need)
            wall = time.perf_counter() - t0
            ks = stats["kernel_stats"]
            print(f"need_driven={need}: {wall:.2f} s (kernel {stats['kernel']:.2f}, fragments {stats['fragments']:.2f}, "
                  f"speed lines {stats.get('effect:SPEED_LINES', 0.0):.2f}, blur {stats.get('effect:MOTION_BLUR', 0.0):.2f}, "
                  f"shading {stats['shading']:.2f}); regions {stats['n_trace_regions']}, "
                  f"segments {stats['n_segments']:,}, tests {ks['tests']:,}, fragments {stats['n_fragments']:,}, "
                  f"emitted {stats['n_emitted']:,} (speed lines {stats.get('n_emitted:SPEED_LINES', 0):,})")
        diff = max(float(np.abs(out[True][k] - out[False][k]).max()) for k in out[True])
        print(f"largest difference between the two images (all layers): {diff:.3g}")


if __name__ == "__main__":
    main()
