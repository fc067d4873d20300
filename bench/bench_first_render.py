"""Enabling the add-on -> the first demo image, cold (an empty numba cache, as after installing) and
warm, with and without the background warm-up (engine/warmup.py).

Each case runs in a fresh process with its own NUMBA_CACHE_DIR (a new empty directory for cold, the
one the cold case filled for warm).  The clock starts when the add-on is registered; the demo scene
(tools/demo_scene.build_scene, 960x540) is then built, as a user would set a scene up, and F12 is
pressed after --setup seconds (at the earliest when the build is done):
  no warm-up    F12 compiles (cold) or loads (warm) the kernels itself;
  warm-up       engine.warmup.warm_up() is started at registration (what enabling the add-on with a
                scene that uses the engine does in the interactive Blender; timers do not run here).
Prints per case: seconds from registering to the image, the F12 render itself, the warm-up's own
seconds, peak RSS.

    .venv/bin/python bench/bench_first_render.py [--setup 0] [--cases cold,cold-warmup,warm,warm-warmup]
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import resource
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]


def child(warm_up: bool, setup: float):
    t0 = time.perf_counter()
    sys.path.insert(0, str(ROOT / "tools"))
    import demo_scene
    demo_scene.load_addon()
    from motion_effects.engine import warmup
    if warm_up:
        warmup.warm_up()
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="bench_first_"))
    scene = demo_scene.build_scene(tmp / "demo", (960, 540))
    scene.frame_set(demo_scene.FRAME)
    t_built = time.perf_counter() - t0
    left = setup - t_built
    if left > 0:
        time.sleep(left)
    import bpy
    t1 = time.perf_counter()
    bpy.ops.render.render()
    t2 = time.perf_counter()
    from motion_effects.engine.final import LAST_STATS
    if LAST_STATS.get("error"):
        raise RuntimeError(LAST_STATS["error"])
    if warm_up:
        warmup.STATE["thread"].join()
    return {"to_image": t2 - t0, "f12": t2 - t1, "built": t_built, "warmup": warmup.STATE.get("seconds"),
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--setup", type=float, default=0.0,
                    help="seconds after registering at which F12 is pressed (at the earliest when the scene is built)")
    ap.add_argument("--cases", default="cold,cold-warmup,warm,warm-warmup")
    ap.add_argument("--child", nargs=2, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print("RESULT " + json.dumps(child(args.child[0] == "1", float(args.child[1]))))
        return
    sys.path.insert(0, str(ROOT / "bench"))
    import benchutil
    print(f"machine: {benchutil.machine()}")
    print(f"demo 960x540, F12 pressed {args.setup:g} s after registering (at the earliest when the scene is built)")
    cold_dir = None
    for case in args.cases.split(","):
        cold = case.startswith("cold")
        if cold or cold_dir is None:
            cold_dir = tempfile.mkdtemp(prefix="bench_first_numba_")
        env = dict(os.environ, NUMBA_CACHE_DIR=cold_dir)
        cmd = [sys.executable, __file__, "--child", "1" if case.endswith("warmup") else "0", str(args.setup)]
        out = subprocess.run(cmd, capture_output=True, text=True, env=env)
        line = next((ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")), None)
        if line is None:
            print(f"{case}: failed\n{out.stdout[-2000:]}\n{out.stderr[-3000:]}")
            continue
        r = json.loads(line[7:])
        wu = f", warm-up {r['warmup']:.2f} s" if r["warmup"] is not None else ""
        print(f"{case:>12}: registering -> image {r['to_image']:7.2f} s (scene built at {r['built']:.2f} s, "
              f"F12 {r['f12']:.2f} s{wu}), peak RSS {r['peak_rss_mib']:.0f} MiB")
    print(f"after: {benchutil.machine()}")


if __name__ == "__main__":
    main()
