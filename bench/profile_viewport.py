"""Where the viewport's first coarse step after a frame change spends its time (demo scene).

The code path of engine/view_render.py without the worker thread: ViewportSource.snapshot("frame")
(the scene read on the main thread, as the read timer makes it) and ViewportSource.render of the first
step (engine/viewport.coarse_snapshot at scale 1/16), called here on the main thread so that cProfile
sees them.  One warm-up frame (loads the kernels, fills the caches a frame change keeps), then
--changes frame changes; prints per change the read's and the render's seconds, the render's stage
seconds (effects.render.render's stats), the render's user and system CPU seconds and minor page
faults, and for the last change the --top functions by cumulative time.  Process CPU seconds beside
wall seconds (the machine is shared).  --band-workers 1 renders one band at a time on this thread
(effects.render.BAND_WORKERS), so that cProfile sees the bands' Python instead of lock waits.

    .venv/bin/python bench/profile_viewport.py [--region 960 540] [--changes 2] [--scale 16] [--step 0]
                                               [--top 30] [--no-profile] [--band-workers N] [--faults]
                                               [--budget MIB] [--bands] [--trim-min-free MIB]
                                               [--texel-tolerance T] [--alternate-trim MIB]
                                               [--alternate-render NAME=VALUE] [--rows]

--faults profiles minor page faults instead of seconds (cProfile's timer is the process's minor
fault count: a function's "time" is the faults taken while it ran, all threads counted), to see
which passes fault fresh memory in (docs/PERFORMANCE.md, 2026-12-24 19:10).  --budget sets the
scene's Memory Budget; --bands prints each band's rows, seconds and the renderer arrays it held at
its peak (an overflowed band, planned again, is marked); --trim-min-free sets the free heap below
which effects.limits.release_freed_memory skips its trim (a huge value: no trims); --texel-tolerance
sets effects.adapt.TEXEL_TOLERANCE (adaptive fragments' texel travel); --alternate-trim renders
every second change with that --trim-min-free instead, in the same process (the machine's noise
shared), and prints the medians per setting; --alternate-render does so with a module constant of
effects/render.py (BALANCE_BANDS=3, PARALLEL_MIN_SAMPLES=20000).  --rows renders as the viewport's
full-resolution steps do, each band of rows handed over as it finishes (effects.render on_band).
"""
from __future__ import annotations

import argparse
import cProfile
import io
import pathlib
import pstats
import resource
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT / "tools"))

STAGES = ("kernel", "fragments", "shading", "shadow_rays", "instant", "compositing", "filter", "total")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--region", type=int, nargs=2, default=(960, 540))
    ap.add_argument("--changes", type=int, default=2)
    ap.add_argument("--scale", type=int, default=16)
    ap.add_argument("--step", type=int, default=0, help="the step's index in the plan (0: the first, unshadowed)")
    ap.add_argument("--top", type=int, default=30)
    ap.add_argument("--no-profile", action="store_true", help="time every change, profile none")
    ap.add_argument("--faults", action="store_true",
                    help="profile minor page faults (all threads) instead of seconds")
    ap.add_argument("--band-workers", type=int, default=None,
                    help="effects.render.BAND_WORKERS (default: the renderer's own)")
    ap.add_argument("--budget", type=int, default=None, help="the scene's Memory Budget, MiB")
    ap.add_argument("--rows", action="store_true",
                    help="render with on_rows (the bands handed over as they finish, as the viewport's "
                         "full-resolution steps after the first are)")
    ap.add_argument("--bands", action="store_true", help="print every band's rows, seconds and peak")
    ap.add_argument("--trim-min-free", type=int, default=None,
                    help="MiB of free heap below which the trim between bands is skipped")
    ap.add_argument("--texel-tolerance", type=float, default=None, help="effects.adapt.TEXEL_TOLERANCE")
    ap.add_argument("--alternate-trim", type=int, default=None,
                    help="every second change with this --trim-min-free (MiB); medians per setting")
    ap.add_argument("--alternate-render", default=None, metavar="NAME=VALUE",
                    help="every second change with effects.render's module constant NAME set to VALUE "
                         "(a number); medians per setting")
    args = ap.parse_args()
    import benchutil
    benchutil.load_package()
    import bpy
    import demo_scene
    from motion_effects.engine import view_render, viewport
    import motion_effects.effects.render as render_module
    if args.band_workers is not None:
        render_module.BAND_WORKERS = max(1, args.band_workers)
    if args.texel_tolerance is not None:
        import motion_effects.effects.adapt as adapt_module
        adapt_module.TEXEL_TOLERANCE = float(args.texel_tolerance)
    from motion_effects.effects import limits
    trim = {"min_free": limits.TRIM_MIN_FREE if args.trim_min_free is None else int(args.trim_min_free) << 20}
    if args.trim_min_free is not None or args.alternate_trim is not None:
        render_module.release_freed_memory = lambda *a, **k: limits.release_freed_memory(trim["min_free"])
    trim_settings = [trim["min_free"]] if args.alternate_trim is None else [trim["min_free"], args.alternate_trim << 20]
    render_settings = [None]
    if args.alternate_render is not None:
        name, value = args.alternate_render.split("=", 1)
        if not hasattr(render_module, name):
            ap.error(f"effects.render has no {name}")
        kind = type(getattr(render_module, name))
        render_settings = [(name, getattr(render_module, name)), (name, kind(float(value)))]
        trim_settings = [trim["min_free"]]
    if args.bands:
        band = render_module._band

        def timed_band(o0, o1, *a, **k):
            t = time.perf_counter()
            try:
                held = band(o0, o1, *a, **k)
            except render_module._Overflow as err:
                print(f"  band {o0}..{o1}: over its share after {time.perf_counter() - t:.2f} s "
                      f"({err.held / 2**20:.0f} MiB), planned again", flush=True)
                raise
            print(f"  band {o0}..{o1}: {time.perf_counter() - t:.2f} s, peak {held.peak / 2**20:.0f} MiB", flush=True)
            return held
        render_module._band = timed_band

    print(f"machine: {benchutil.machine()}")
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="profile_viewport_"))
    scene = demo_scene.build_scene(tmp / "demo", (960, 540))
    scene.frame_set(demo_scene.FRAME)
    w, h = args.region
    dgraph = bpy.context.evaluated_depsgraph_get()
    cam = scene.camera
    vm, wm = cam.matrix_world.inverted(), cam.calc_matrix_camera(dgraph, x=w, y=h)
    st = scene.motion_effects
    if args.budget is not None:
        st.memory_budget = int(args.budget)

    def camera():
        return viewport.view_camera(vm, wm, w, h, samples=int(st.pixel_samples), seed=int(st.seed))

    source = view_render.ViewportSource(scene.name, bpy.context.view_layer.name, camera)

    def step(reason, profile=None):
        t0, c0 = time.perf_counter(), time.process_time()
        snap = source.snapshot(reason)
        t1, c1 = time.perf_counter(), time.process_time()
        ru = resource.getrusage(resource.RUSAGE_SELF)
        full = snap.camera
        coarse = viewport.coarse_snapshot(snap, viewport.scaled_camera(full, args.scale, samples=1),
                                          first=args.step == 0)
        if profile is not None:
            profile.enable()
        if args.rows:
            source.render(coarse, lambda: False, on_rows=lambda r0, r1, rows: None)
        else:
            source.render(coarse, lambda: False)
        if profile is not None:
            profile.disable()
        stats = dict(getattr(source, "last_stats", {}))   # (older checkouts keep none)
        t2, c2 = time.perf_counter(), time.process_time()
        ru2 = resource.getrusage(resource.RUSAGE_SELF)
        stats["_rusage"] = (ru2.ru_utime - ru.ru_utime, ru2.ru_stime - ru.ru_stime, ru2.ru_minflt - ru.ru_minflt)
        return (t1 - t0, c1 - c0), (t2 - t1, c2 - c1), stats

    (rw, rc), (tw, tc), stats = step("update")
    print(f"warm-up (loads the kernels): read {rw:.2f} s, 1/{args.scale} render {tw:.2f} s")
    timed = []
    for k in range(args.changes):
        trim["min_free"] = trim_settings[k % len(trim_settings)]
        setting = render_settings[k % len(render_settings)]
        if setting is not None:
            setattr(render_module, *setting)
        scene.frame_set(demo_scene.FRAME + 1 + k)
        last = k == args.changes - 1 and not args.no_profile
        if not last:
            prof = None
        elif args.faults:
            prof = cProfile.Profile(timer=lambda: resource.getrusage(resource.RUSAGE_SELF).ru_minflt, timeunit=1.0)
        else:
            prof = cProfile.Profile()
        (rw, rc), (tw, tc), stats = step("frame", prof)
        stages = ", ".join(f"{s} {stats[s]:.3f}" for s in STAGES if s in stats)
        user, system, faults = stats["_rusage"]
        trim_note = "" if args.alternate_trim is None else f" [trim min free {trim['min_free'] >> 20} MiB]"
        if setting is not None:
            trim_note = f" [{setting[0]} = {setting[1]}]"
        print(f"frame {demo_scene.FRAME + 1 + k}{trim_note}: read {rw:.3f} s (cpu {rc:.3f}), 1/{args.scale} render "
              f"{tw:.3f} s (cpu {tc:.3f}: user {user:.2f}, system {system:.2f}, {faults} minor page faults); "
              f"stages: {stages}; {stats.get('n_segments', 0):,} segments, {stats.get('n_fragments', 0):,} fragments")
        if not last:
            timed.append((tw, tc, faults, trim["min_free"] if setting is None else setting, stats.get("bands")))
        if last:
            out = io.StringIO()
            pstats.Stats(prof, stream=out).sort_stats("cumulative").print_stats(args.top)
            print(out.getvalue())
            out = io.StringIO()
            pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(args.top)
            print(out.getvalue())
            out = io.StringIO()
            pstats.Stats(prof, stream=out).sort_stats("cumulative").print_callers("typeof_pyval")
            print(out.getvalue())
    if timed:
        import statistics
        for setting in (trim_settings if render_settings == [None] else render_settings):
            mine = [x for x in timed if x[3] == setting]
            if not mine:
                continue
            note = "" if args.alternate_trim is None else f" with trim min free {setting >> 20} MiB"
            if render_settings != [None]:
                note = f" with {setting[0]} = {setting[1]}"
            bands = sorted({x[4] for x in mine if x[4] is not None})
            print(f"median of {len(mine)} unprofiled changes{note}: 1/{args.scale} render "
                  f"{statistics.median(x[0] for x in mine):.3f} s, process CPU "
                  f"{statistics.median(x[1] for x in mine):.3f} s, {statistics.median(x[2] for x in mine):.0f} faults"
                  + (f", bands {bands}" if bands else ""))
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0:.0f} MiB")
    print(f"after: {benchutil.machine()}")


if __name__ == "__main__":
    main()
