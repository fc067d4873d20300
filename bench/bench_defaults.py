"""What the default pixel samples and filter cost on the demo (tools/demo_scene.py, frame 10).

Each setting (pixel samples, filter, Memory Budget) is rendered in its own process (peak RSS is per process), with the same scene built by
tools/demo_scene.build_scene and F12 (bpy.ops.render.render), warm numba cache.  Prints, per setting,
the median render seconds over --runs renders after a warm-up render, the peak RSS, and the ratio against the first setting
of the same run, and the render's warnings (an object over the budget renders without effects);
--save DIR writes each setting's Combined as DIR/<name>.png for a look at the edges.

    .venv/bin/python bench/bench_defaults.py [--runs 2] [--resolution 960 540] [--save out/defaults]
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import resource
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

# (label, pixel samples, filter, filter width, memory budget MiB)
SETTINGS = [
    ("1spp_box", 1, "BOX", 1.5, 1024),
    ("4spp_box", 4, "BOX", 1.5, 2048),
    ("4spp_bh1.5", 4, "BLACKMAN_HARRIS", 1.5, 2048),
    ("9spp_bh1.5", 9, "BLACKMAN_HARRIS", 1.5, 2048),
]


def one(samples, filt, width, budget, runs, resolution, save):
    sys.path.insert(0, str(ROOT / "tools"))
    import bpy
    import demo_scene
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="bench_defaults_"))
    scene = demo_scene.build_scene(tmp / "demo", tuple(resolution))
    scene.frame_set(demo_scene.FRAME)
    st = scene.motion_effects
    st.pixel_samples, st.filter_type, st.filter_width, st.memory_budget = samples, filt, width, budget
    from motion_effects.engine.final import LAST_STATS
    t0 = time.perf_counter()
    bpy.ops.render.render()          # warm-up: loads (or, on an empty cache, compiles) the kernels
    first = time.perf_counter() - t0
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        bpy.ops.render.render()
        times.append(time.perf_counter() - t0)
        if LAST_STATS.get("error"):
            raise RuntimeError(LAST_STATS["error"])
    warnings = list(LAST_STATS.get("warnings", []))
    if save:
        img = bpy.data.images["Render Result"]
        scene.render.image_settings.file_format = "PNG"
        img.save_render(save, scene=scene)
    return {"first": first, "seconds": times, "median": statistics.median(times),
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "warnings": warnings}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--resolution", type=int, nargs=2, default=(960, 540))
    ap.add_argument("--save", type=pathlib.Path, default=None)
    ap.add_argument("--only", default=None, help="comma-separated labels of SETTINGS to run")
    ap.add_argument("--one", nargs=4, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--save-one", default="", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        import benchutil
        benchutil.load_package()
        s, f, w, b = args.one
        print("RESULT " + json.dumps(one(int(s), f, float(w), int(b), args.runs, args.resolution, args.save_one)))
        return
    import benchutil
    print(f"machine: {benchutil.machine()}")
    print(f"demo {args.resolution[0]}x{args.resolution[1]}, frame 10, median of {args.runs} F12 renders each")
    chosen = SETTINGS if not args.only else [s for s in SETTINGS if s[0] in args.only.split(",")]
    base = None
    for label, samples, filt, width, budget in chosen:
        cmd = [sys.executable, __file__, "--one", str(samples), filt, str(width), str(budget), "--runs", str(args.runs),
               "--resolution", *map(str, args.resolution)]
        if args.save:
            args.save.mkdir(parents=True, exist_ok=True)
            cmd += ["--save-one", str((args.save / f"{label}.png").resolve())]
        out = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ))
        line = next((ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")), None)
        if line is None:
            print(f"{label}: failed\n{out.stdout[-2000:]}\n{out.stderr[-2000:]}")
            continue
        r = json.loads(line[7:])
        base = base or r["median"]
        print(f"{label:>12}: {r['median']:6.2f} s (runs {', '.join(f'{t:.2f}' for t in r['seconds'])}), "
              f"x{r['median'] / base:.2f} of {chosen[0][0]}, peak RSS {r['peak_rss_mib']:.0f} MiB "
              f"(warm-up render {r['first']:.2f} s), budget {budget} MiB, {len(r['warnings'])} warnings")
        for w in r["warnings"]:
            print(f"    warning: {w[:160]}")
    print(f"after: {benchutil.machine()}")


if __name__ == "__main__":
    main()
