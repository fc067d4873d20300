"""Benchmark: shadow rays skipped from free faces (effects/shadows.py ShadowScene._free_faces).

The issue-18 ball (bench/bench_memory.py's scene) rendered through bpy.ops.render.render with
effects.shadows.FREE_FACES off and on, alternately: seconds, the shading and shadow-ray stages,
the shadow rays cast, and whether the two images are the same bits.  --scene ground adds a ground
plane, a monkey and a torus (lit by a hard sun); ground-soft the same under a sun of angle 0.2.
Printed, never asserted.

    python bench/bench_free_faces.py --size 960x540x4 --scene ball --runs 2
"""
from __future__ import annotations

import argparse
import os
import pathlib
import statistics
import sys
import tempfile
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from benchutil import load_package, machine  # noqa: E402  (this folder: run as python bench/bench_free_faces.py)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="960x540x4", help="WIDTHxHEIGHTxPIXEL_SAMPLES")
    ap.add_argument("--scene", default="ball", choices=("ball", "ground", "ground-soft"))
    ap.add_argument("--runs", type=int, default=2, help="renders of each setting, alternately")
    args = ap.parse_args(argv)
    w, h, spp = (int(x) for x in args.size.split("x"))

    import numpy as np
    import bpy
    import bench_memory
    load_package().register()
    from motion_effects.effects import shadows
    from motion_effects.engine import final

    scene = bench_memory.build(w, h, spp, None)
    if args.scene != "ball":
        bpy.ops.mesh.primitive_plane_add(size=30, location=(0, 0, -1.2))
        bpy.ops.mesh.primitive_monkey_add(size=1.5, location=(2.5, 0.5, 0.4))
        bpy.ops.mesh.primitive_torus_add(location=(-3, 1, 0.2), rotation=(1.2, 0, 0))
        scene.objects["Sun"].data.angle = 0.2 if args.scene == "ground-soft" else 0.0
        scene.frame_set(30)
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    print(machine())
    print(f"scene: {args.scene}, {w}x{h}, {spp} pixel samples, frame 30")
    rows = {False: [], True: []}
    images = {}
    with tempfile.TemporaryDirectory() as tmp:
        for run in range(args.runs):
            for free in (False, True):
                shadows.FREE_FACES = free
                scene.render.filepath = os.path.join(tmp, f"free_{free}_{run}.exr")
                t0 = time.perf_counter()
                bpy.ops.render.render(write_still=True)
                seconds = time.perf_counter() - t0
                st = final.LAST_STATS.get("render", {})
                rows[free].append((seconds, st.get("shading", 0.0), st.get("shadow_rays", 0.0),
                                   st.get("n_shadow_rays", 0)))
                img = bpy.data.images.load(scene.render.filepath, check_existing=False)
                images.setdefault(free, np.array(img.pixels[:]))
                bpy.data.images.remove(img)
    for free in (False, True):
        med = [statistics.median(r[k] for r in rows[free]) for k in range(3)]
        print(f"FREE_FACES {str(free):5s}: {med[0]:6.2f} s, shading {med[1]:5.2f} s, shadow rays {med[2]:5.2f} s, "
              f"{rows[free][0][3]:,} shadow rays (medians of {args.runs})")
    diff = np.abs(images[True] - images[False])
    print(f"images: max difference {diff.max():.3g}, {int(np.count_nonzero(diff))} of {diff.size} values differ")
    print(machine())


if __name__ == "__main__":
    main()
