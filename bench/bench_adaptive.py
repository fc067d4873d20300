"""Benchmark: what each tolerance of adaptive fragments costs on the issue-18 ball (effects/adapt.py).

    .venv/bin/python bench/bench_adaptive.py [--size 960x540x4] [--variants shipped,grid,...]

Renders bench/bench_memory.py's scene (SPEED_LINES past 20 + MOTION_BLUR past 2 on the rolling,
textured ball) through bpy.ops.render.render, once per variant, in one process (a first render
warms the kernels and is not printed): 'shipped' (adaptive fragments as the renderer makes them),
'grid' (effects.render.ADAPTIVE_FRAGMENTS off: one fragment per time bin), 'no-texel',
'no-normal', 'no-step' (the texel tolerance, the normal's, the occluders' time step lifted) and
'none' (all three lifted: one fragment per piece between cuts, the floor).  Printed per variant:
Motion Blur's emitted fragments, all fragments, seconds and process CPU seconds of the render, and
the difference of its Combined image (written as a float EXR to a temporary folder and read back)
from the grid's: largest, mean and 99th percentile over the channels R, G, B.  Numbers are printed,
never asserted (docs/PERFORMANCE.md "Adaptive fragments" has a run).
"""
from __future__ import annotations

import argparse
import pathlib
import shutil
import sys
import tempfile
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from benchutil import load_package, machine  # noqa: E402  (this folder: run as python bench/bench_adaptive.py)

VARIANTS = ("shipped", "grid", "no-texel", "no-normal", "no-step", "none")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="960x540x4", help="WxHxSPP")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    args = ap.parse_args(argv)
    w, h, spp = (int(x) for x in args.size.split("x"))
    variants = args.variants.split(",")
    unknown = sorted(set(variants) - set(VARIANTS))
    if unknown:
        raise SystemExit(f"unknown variants {unknown}; choose from {', '.join(VARIANTS)}")
    import bpy
    import numpy as np
    import bench_memory
    load_package().register()
    from motion_effects.effects import render as render_module
    from motion_effects.engine import final
    print("machine:", machine())
    bench_memory.build(w, h, spp, None)
    real = render_module._adapt_objects

    def render(variant):
        def patched(*a, **k):
            out, grid = real(*a, **k)
            for ad in out or ():
                if ad is None:
                    continue
                if variant in ("no-texel", "none"):
                    ad.texel_uvs = None
                if variant in ("no-normal", "none"):
                    ad.angle = 0.0
                if variant in ("no-step", "none"):
                    ad.max_length = np.inf
            return out, grid
        render_module._adapt_objects = patched
        render_module.ADAPTIVE_FRAGMENTS = variant != "grid"
        scene = bpy.context.scene
        scene.render.filepath = str(pathlib.Path(tmp) / f"{variant}.exr")
        scene.render.image_settings.file_format = "OPEN_EXR"
        scene.render.image_settings.color_depth = "32"
        try:
            t0, c0 = time.perf_counter(), time.process_time()
            bpy.ops.render.render(write_still=True)
            sec, cpu = time.perf_counter() - t0, time.process_time() - c0
        finally:
            render_module._adapt_objects = real
            render_module.ADAPTIVE_FRAGMENTS = True
        img = bpy.data.images.load(scene.render.filepath)
        rgb = np.array(img.pixels[:], dtype=np.float64).reshape(-1, 4)[:, :3]
        bpy.data.images.remove(img)
        return sec, cpu, final.LAST_STATS.get("render", {}), rgb

    tmp = tempfile.mkdtemp(prefix="bench_adaptive_")
    render("shipped")       # warm-up: kernels loaded, textures read
    print(f"issue-18 ball {w}x{h} x {spp} spp, load average at start: {machine().split('load average')[-1]}")
    rows = [(v,) + render(v) for v in variants]
    grid = next((r[4] for r in rows if r[0] == "grid"), None)
    print("| variant | Motion Blur emitted | fragments | seconds | CPU seconds | vs grid: max / mean / p99 |")
    print("|---|---|---|---|---|---|")
    for v, sec, cpu, st, rgb in rows:
        diff = ""
        if grid is not None:
            d = np.abs(rgb - grid)
            diff = f"{d.max():.2e} / {d.mean():.2e} / {np.percentile(d, 99):.2e}"
        print(f"| {v} | {st.get('n_emitted:MOTION_BLUR', 0):,} | {st.get('n_fragments', 0):,} | {sec:.1f} | {cpu:.1f} "
              f"| {diff} |")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
