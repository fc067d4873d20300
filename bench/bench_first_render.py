"""Enabling the add-on -> the first demo image, cold (an empty numba cache, as after installing) and
warm, with and without the background warm-up (engine/warmup.py).

Each case runs in a fresh process with its own NUMBA_CACHE_DIR (a new empty directory for cold, the
one the cold case filled for warm).  The clock starts when the add-on is registered; the demo scene
(tools/demo_scene.build_scene, 960x540) is then built, as a user would set a scene up, and F12 is
pressed after --setup seconds (at the earliest when the build is done):
  no warm-up    F12 compiles (cold) or loads (warm) the kernels itself;
  warm-up       engine.warmup.warm_up() is started at registration (what enabling the add-on with a
                scene that uses the engine does in the interactive Blender; timers do not run here).
Prints per case: seconds from registering to the first image shown (F12's coarse preview,
engine/final.py) and to the final image, the F12 render itself, the warm-up's own seconds, peak RSS.

The zip cases install the linux-x64 zip (tools/build_extension.py, built here; it reuses the numba
cache compiled into build/) into a fresh Blender user directory, as a user does, and time installing
-> the first demo image:
  zip-cold      the zip's shipped numba cache removed before enabling, an empty user cache: every
                kernel compiles (host CPU), as in a zip built with --no-numba-cache;
  zip-shipped   the zip as built: the kernels load from its cache (compiled for the generic CPU);
  zip-warm      a later start of the same install (the user cache the shipped case seeded), from
                enabling the add-on -> image.
Each prints the count of functions numba compiled in it.  --repeat N runs the warm cases N times
(alternating) and prints their medians: zip-warm against warm is generic-CPU code against host-tuned
code on the same render.

    .venv/bin/python bench/bench_first_render.py [--setup 0] [--cases cold,cold-warmup,warm,warm-warmup]
    .venv/bin/python bench/bench_first_render.py --cases zip-cold,zip-shipped,zip-warm,warm --repeat 3
    .venv/bin/python bench/bench_first_render.py --cases warm --numba-cache DIR   # DIR already warm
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
    from motion_effects.tao import _numba as numba_setup
    compiled = _count_compiles()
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
    preview = LAST_STATS.get("preview_clock")
    if warm_up:
        warmup.STATE["thread"].join()
    import numba
    return {"to_image": t2 - t0, "to_preview": None if preview is None else preview - t0,
            "f12": t2 - t1, "built": t_built, "warmup": warmup.STATE.get("seconds"),
            "compiled": len(compiled), "shipped": numba_setup.SHIPPED is not None, "cpu": numba.config.CPU_NAME,
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}


INSTALLED = "bl_ext.user_default.motion_effects"


def _count_compiles():
    import numba
    compiled = []

    class Listener(numba.core.event.Listener):
        def on_start(self, event):
            compiled.append(event.data["dispatcher"].py_func.__qualname__)

        def on_end(self, event):
            pass

    numba.core.event.register("numba:compile", Listener())
    return compiled


def child_zip(mode: str, zip_path: str):
    """One zip case in this (fresh) process; the clock starts before installing (zip-cold,
    zip-shipped) or before enabling the installed extension (zip-warm)."""
    import importlib
    import shutil
    import bpy
    t0 = time.perf_counter()
    if mode != "zip-warm":
        bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                                 enable_on_install=mode == "zip-shipped")
        if mode == "zip-cold":
            ext = pathlib.Path(bpy.utils.user_resource("EXTENSIONS")) / "user_default" / "motion_effects"
            shutil.rmtree(ext / "numba_cache")
    if INSTALLED not in bpy.context.preferences.addons:
        bpy.ops.preferences.addon_enable(module=INSTALLED)
    t_enabled = time.perf_counter() - t0
    compiled = _count_compiles()
    # demo_scene registers the checkout as `motion_effects` unless that is registered: it is (the
    # installed extension).  A factory reset of the preferences would disable the extension (and
    # Blender then removes its wheels), so the scene starts from the factory file only.
    sys.modules["motion_effects"] = importlib.import_module(INSTALLED)
    sys.path.insert(0, str(ROOT / "tools"))
    import demo_scene
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="bench_first_"))
    scene = demo_scene.build_scene(tmp / "demo", (960, 540), keep_preferences=True)
    if INSTALLED not in bpy.context.preferences.addons:
        raise RuntimeError("the extension was disabled while the scene was built")
    scene.frame_set(demo_scene.FRAME)
    t_built = time.perf_counter() - t0
    t1 = time.perf_counter()
    bpy.ops.render.render()
    t2 = time.perf_counter()
    stats = importlib.import_module(INSTALLED + ".engine.final").LAST_STATS
    if stats.get("error"):
        raise RuntimeError(stats["error"])
    preview = stats.get("preview_clock")
    numba_setup = sys.modules[INSTALLED + ".tao._numba"]
    import numba
    return {"to_image": t2 - t0, "to_preview": None if preview is None else preview - t0,
            "f12": t2 - t1, "built": t_built, "enabled": t_enabled, "warmup": None,
            "compiled": len(compiled), "shipped": numba_setup.SHIPPED is not None, "cpu": numba.config.CPU_NAME,
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}


def _zip_env(user: pathlib.Path, numba_dir: str) -> dict:
    return dict(os.environ, BLENDER_USER_RESOURCES=str(user / "resources"), BLENDER_USER_CONFIG=str(user / "config"),
                BLENDER_USER_SCRIPTS=str(user / "scripts"), NUMBA_CACHE_DIR=numba_dir)


def _run(cmd, env):
    out = subprocess.run(cmd, capture_output=True, text=True, env=env)
    line = next((ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")), None)
    if line is None:
        print(f"failed: {' '.join(cmd)}\n{out.stdout[-2000:]}\n{out.stderr[-3000:]}")
        return None
    return json.loads(line[7:])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--setup", type=float, default=0.0,
                    help="seconds after registering at which F12 is pressed (at the earliest when the scene is built)")
    ap.add_argument("--cases", default="cold,cold-warmup,warm,warm-warmup")
    ap.add_argument("--repeat", type=int, default=1, help="runs of each warm case (medians printed)")
    ap.add_argument("--numba-cache", default=None,
                    help="the warm cases use this numba cache directory as it is (no untimed run to fill one)")
    ap.add_argument("--child", nargs=2, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--zip-child", nargs=2, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print("RESULT " + json.dumps(child(args.child[0] == "1", float(args.child[1]))))
        return
    if args.zip_child:
        print("RESULT " + json.dumps(child_zip(*args.zip_child)))
        return
    sys.path.insert(0, str(ROOT / "bench"))
    import benchutil
    print(f"machine: {benchutil.machine()}")
    print(f"demo 960x540, F12 pressed {args.setup:g} s after registering (at the earliest when the scene is built)")
    cases = args.cases.split(",")
    warm_cases = [c for c in cases if c.startswith(("warm", "zip-warm"))]
    order = cases + warm_cases * (args.repeat - 1)
    cold_dir = zip_path = user = zip_numba = None
    results = {}
    for case in order:
        if case.startswith("zip-"):
            if zip_path is None:
                sys.path.insert(0, str(ROOT / "tools"))
                import build_extension
                zip_path = str(build_extension.build(["linux-x64"], output_dir=pathlib.Path(tempfile.mkdtemp()),
                                                     quiet=True, stage_root=pathlib.Path(tempfile.mkdtemp()))[0])
            if case != "zip-warm" or user is None:
                user = pathlib.Path(tempfile.mkdtemp(prefix="bench_first_user_"))
                zip_numba = tempfile.mkdtemp(prefix="bench_first_numba_")
                if case == "zip-warm":      # nothing installed yet: install (untimed) first
                    _run([sys.executable, __file__, "--zip-child", "zip-shipped", zip_path], _zip_env(user, zip_numba))
            r = _run([sys.executable, __file__, "--zip-child", case, zip_path], _zip_env(user, zip_numba))
            what = "enabling" if case == "zip-warm" else "installing"
        else:
            cold = case.startswith("cold")
            fresh = cold or cold_dir is None
            if not cold and args.numba_cache:
                cold_dir, fresh = args.numba_cache, False
            elif fresh:
                cold_dir = tempfile.mkdtemp(prefix="bench_first_numba_")
            env = dict(os.environ, NUMBA_CACHE_DIR=cold_dir)
            cmd = [sys.executable, __file__, "--child", "1" if case.endswith("warmup") else "0", str(args.setup)]
            if fresh and not cold:          # a warm case first: fill the cache (untimed)
                _run(cmd, env)
            r = _run(cmd, env)
            what = "registering"
        if r is None:
            continue
        results.setdefault(case, []).append(r)
        wu = f", warm-up {r['warmup']:.2f} s" if r["warmup"] is not None else ""
        extra = (f", {r['compiled']} functions compiled, {'shipped cache' if r['shipped'] else 'no shipped cache'}, "
                 f"CPU {r['cpu'] or 'host'}") if "compiled" in r else ""
        first = f"first (preview) image {r['to_preview']:7.2f} s, " if r.get("to_preview") is not None else ""
        print(f"{case:>12}: {what} -> {first}final image {r['to_image']:7.2f} s (scene built at {r['built']:.2f} s, "
              f"F12 {r['f12']:.2f} s{wu}{extra}), peak RSS {r['peak_rss_mib']:.0f} MiB", flush=True)
    if args.repeat > 1:
        import statistics
        for case in warm_cases:
            f12 = [r["f12"] for r in results.get(case, [])]
            if f12:
                print(f"{case:>12}: median F12 {statistics.median(f12):.2f} s over {len(f12)} runs "
                      f"({', '.join(f'{x:.2f}' for x in f12)})")
            first = [r["to_preview"] for r in results.get(case, []) if r.get("to_preview") is not None]
            if first:
                print(f"{case:>12}: median to the first (preview) image {statistics.median(first):.2f} s")
        if "zip-warm" in results and "warm" in results:
            ratio = statistics.median(r["f12"] for r in results["zip-warm"]) / statistics.median(
                r["f12"] for r in results["warm"])
            print(f"generic-CPU code (zip-warm) / host-tuned code (warm), median F12: {ratio:.3f}")
    print(f"after: {benchutil.machine()}")


if __name__ == "__main__":
    main()
