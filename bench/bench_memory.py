"""Benchmark: peak memory and time of the issue-18 ball rendered in bands under the memory budget.

    .venv/bin/python bench/bench_memory.py [--configs 1920x1080x4,cycles:1920x1080x64] [--profile N]
    .venv/bin/python bench/bench_memory.py --configs 3840x2160x4,cycles:3840x2160x64

Each configuration WxHxSPP[:BUDGET] (BUDGET in MiB; 'inf' = 1 TiB, one band; default: the scene
setting's default) is rendered in a child process of its own, through bpy.ops.render.render (the
engine as Blender runs it), so each peak RSS (the child's resource.getrusage ru_maxrss, Blender and
Python included) is that render's alone.  The scene is issue 18's, built in Blender: a UV sphere of
32 segments and 20 rings with a packed 64x64 checker image texture rolls along x from -6 to 6 with
two turns over frames 1..48 (linear keys), one sun of strength 3, the camera 16 units away, frame 30,
SPEED_LINES (window_past 20) and MOTION_BLUR (window_past 2), engine defaults otherwise.  Printed per
configuration: seconds (the render call; the engine's own total beside it), peak RSS, bands, the
renderer's own arrays at their peak (stats 'peak_bytes', what the budget bounds), the stage table and
the segment / fragment / emitted counts.  A configuration 'cycles:WxHxSPP' renders the same scene
with Cycles (CPU, SPP samples, motion blur with a shutter of 2 frames ending at the frame, no
denoising, Cycles' defaults otherwise), so the issue's target (ours at
4 spp <= 0.5x Cycles at 64 spp) is a ratio measured in one run; the ratio of ours (default budget)
to Cycles is printed for every resolution given both ways.  A configuration 'grid:WxHxSPP' renders
ours with adaptive fragments off (effects.render.ADAPTIVE_FRAGMENTS: one fragment per time bin, as
before them); the ratio of ours to it is printed too, wall and process CPU.  A configuration 'serial:WxHxSPP'
renders ours one band at a time (effects.render.BAND_WORKERS = 1, as before two bands ran at once in
threads, effects/bandpool.py); the ratio of ours to it is printed the same way.  --profile N
prints the N largest cumulative entries of a cProfile of the first configuration of ours.  Numbers are
printed, never asserted.

2026-12-23 20:01-20:33 UTC, 2-core AMD EPYC (Zen 3) VM shared with other jobs (load 2-7), one run
each (issue 18's figures before bands: 1080p 1 spp 27-33 s, 4.4 GiB; 4 spp 184 s, 14.9 GiB):

| configuration | budget | seconds | peak RSS | bands | renderer arrays at peak |
|---|---|---|---|---|---|
| 1920x1080, 1 spp (untiled) | 1 TiB | 14.5 | 1.78 GiB | 1 | 1,030 MiB |
| 1920x1080, 1 spp | 1024 MiB | 24.5 | 1.70 GiB | 2 | 931 MiB |
| 1920x1080, 4 spp | 1024 MiB | 114.0 | 1.99 GiB | 7 | 893 MiB |
| 3840x2160, 4 spp | 1024 MiB | 353.5 | 2.61 GiB | 25 | 993 MiB |
| 1920x1080, 4 spp | 768 MiB (default) | 92.8 | 1.89 GiB | 10 | 666 MiB |
| 3840x2160, 4 spp | 768 MiB (default) | 235.4 | 2.56 GiB | 37 | 717 MiB |

(The default is 768 MiB for a margin under the issue's 2 GiB at 1080p x 4; about 1.2 GiB of the
peak RSS is Blender, Python, numba, Blender's own render result and temporaries the budget does
not count.  The last two ran at load 2-4, the first four at 4-7.)

(The 1 spp pair ran back to back; every stage of the banded one took 1.5-1.9x as long, shading and
compositing included, which the bands do not repeat: the machine's load moved.  Segment and
emitted counts then differed by ~1% between any two runs through Blender: bpy 5.0 stores the
operator-made sphere with its polygons in another order in each process, and the speed-line seeds
followed the face order; now they are drawn over a canonical face order (effects/seeds.py) and
the counts repeat.  The pure pipeline's
tiled == untiled is tests/test_tiles.py.)
"""
from __future__ import annotations

import argparse
import json
import math
import pathlib
import subprocess
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from benchutil import ROOT, machine  # noqa: E402  (this folder: run as python bench/bench_memory.py)

DEFAULT_CONFIGS = "1920x1080x4,cycles:1920x1080x64"
STAGES = ("kernel", "fragments", "visibility", "effect:SPEED_LINES", "effect:MOTION_BLUR", "shading", "instant", "compositing",
          "filter", "total")


def build(width, height, spp, budget_mib):
    """The issue's scene in the current (empty) Blender file, frame 30."""
    import bpy
    import numpy as np
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "MOTION_EFFECTS"
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    scene.render.use_compositing = False
    scene.render.use_sequencer = False
    scene.frame_start, scene.frame_end = 1, 48
    scene.motion_effects.pixel_samples = spp
    if budget_mib is not None:
        scene.motion_effects.memory_budget = budget_mib

    bpy.ops.mesh.primitive_uv_sphere_add(segments=32, ring_count=20, radius=1.0)
    ball = bpy.context.active_object
    ball.name = "Ball"
    n = 64
    i = np.arange(n) * 8 // n
    odd = ((i[:, None] + i[None, :]) % 2).astype(bool)
    rgb = np.where(odd[..., None], np.array([0.1, 0.1, 0.1]), np.array([0.9, 0.9, 0.9]))
    img = bpy.data.images.new("Checker", n, n, alpha=False)
    img.pixels.foreach_set(np.concatenate([rgb, np.ones((n, n, 1))], axis=2).astype(np.float32).ravel())
    img.pack()
    mat = bpy.data.materials.new("Checker")
    if mat.node_tree is None:
        mat.use_nodes = True
    bsdf = next(nd for nd in mat.node_tree.nodes if nd.bl_idname == "ShaderNodeBsdfPrincipled")
    tex = mat.node_tree.nodes.new("ShaderNodeTexImage")
    tex.image = img
    mat.node_tree.links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    ball.data.materials.append(mat)
    for frame, x, turn in ((1, -6.0, 0.0), (48, 6.0, -4.0 * math.pi)):
        ball.location = (x, 0.0, 0.0)
        ball.rotation_euler = (0.0, turn, 0.0)
        ball.keyframe_insert("location", frame=frame)
        ball.keyframe_insert("rotation_euler", frame=frame)
    _linear(ball)
    for type_id, past in (("SPEED_LINES", 20.0), ("MOTION_BLUR", 2.0)):
        e = ball.motion_effects.effects.add()
        e.type = type_id
        e.window_past = past

    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy = 3.0
    sun.rotation_euler = (0.6, 0.2, 0.3)
    scene.collection.objects.link(sun)
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.location = (0.0, -16.0, 0.0)
    cam.rotation_euler = (math.pi / 2, 0.0, 0.0)
    scene.collection.objects.link(cam)
    scene.camera = cam
    scene.frame_set(30)
    return scene


def _linear(ob):
    """Linear interpolation on every key of ob's action (layered actions of Blender 4.4+ included)."""
    act = ob.animation_data.action
    curves = []
    if hasattr(act, "layers") and act.layers:
        for layer in act.layers:
            for strip in layer.strips:
                for bag in getattr(strip, "channelbags", []):
                    curves.extend(bag.fcurves)
    elif hasattr(act, "fcurves"):
        curves = list(act.fcurves)
    for fc in curves:
        for kp in fc.keyframe_points:
            kp.interpolation = "LINEAR"


def cycles_child(width, height, spp):
    """The same scene through Cycles: CPU, spp samples, a 2-frame shutter ending at frame 30 (the
    blur's window), no denoising; prints RESULT like child()."""
    import resource
    import bpy
    from benchutil import load_package
    load_package().register()
    scene = build(width, height, 1, None)
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = int(spp)
    scene.cycles.use_denoising = False
    scene.cycles.use_adaptive_sampling = False
    scene.render.use_motion_blur = True
    scene.render.motion_blur_shutter = 2.0
    scene.render.motion_blur_position = "END"
    t0 = time.perf_counter()
    bpy.ops.render.render()
    seconds = time.perf_counter() - t0
    print("RESULT " + json.dumps({"seconds": seconds, "rss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024}))


def child(width, height, spp, budget_mib, profile=0, grid=False, serial=False):
    import resource
    import bpy
    from benchutil import load_package
    pkg = load_package()
    pkg.register()
    from motion_effects.engine import final
    if grid:
        from motion_effects.effects import render as render_module
        render_module.ADAPTIVE_FRAGMENTS = False
    if serial:
        from motion_effects.effects import render as render_module
        render_module.BAND_WORKERS = 1
    build(width, height, spp, budget_mib)
    prof = None
    if profile:
        import cProfile
        prof = cProfile.Profile()
        prof.enable()
    t0 = time.perf_counter()
    c0 = time.process_time()
    bpy.ops.render.render()
    seconds = time.perf_counter() - t0
    cpu = time.process_time() - c0
    if prof is not None:
        import pstats
        prof.disable()
        pstats.Stats(prof, stream=sys.stderr).sort_stats("cumulative").print_stats(profile)
        pstats.Stats(prof, stream=sys.stderr).sort_stats("tottime").print_stats(profile)
    st = final.LAST_STATS
    r = st.get("render", {})
    out = {"seconds": seconds, "cpu": cpu, "engine_seconds": st.get("seconds"), "error": st.get("error"),
           "rss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
           "budget": bpy.context.scene.motion_effects.memory_budget,
           "stages": {k: r.get(k) for k in STAGES},
           "counts": {k: r.get(k) for k in ("bands", "peak_bytes", "n_segments", "n_fragments", "n_emitted",
                                            "n_emitted:SPEED_LINES", "n_emitted:MOTION_BLUR", "n_trace_regions",
                                            "n_adaptive_objects")},
           "warnings": st.get("warnings", [])}
    print("RESULT " + json.dumps(out))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", default=DEFAULT_CONFIGS, help="comma-separated WxHxSPP[:BUDGET_MIB|inf]")
    ap.add_argument("--profile", type=int, default=0,
                    help="print a cProfile (N entries) of the first of ours (serial: all of its work; with two "
                         "bands at once only the calling thread is profiled)")
    ap.add_argument("--child", nargs=5, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        kind, w, h, spp, budget = args.child
        if kind == "cycles":
            cycles_child(int(w), int(h), int(spp))
        else:
            child(int(w), int(h), int(spp), None if budget == "default" else int(budget), int(args.profile),
                  grid=kind == "grid", serial=kind == "serial")
        return
    print("machine:", machine(), "(shared with other jobs: times move with the load)")
    print("scene: issue-18 ball (UV sphere 32x20, packed 64x64 checker, x -6..6 with two turns over frames 1..48), "
          "frame 30, SPEED_LINES past 20 + MOTION_BLUR past 2, engine defaults, through bpy.ops.render.render")
    ours_at, cycles_at, grid_at = {}, {}, {}   # (width, height) -> (spp, seconds): ours at the default budget,
    serial_at = {}                             # Cycles, ours with the grid (adaptive fragments off), one band
    profile = args.profile                     # at a time
    for cfg in args.configs.split(","):
        kind = next((k for k in ("cycles", "grid", "serial") if cfg.startswith(k + ":")), "ours")
        size, _, budget = cfg.removeprefix(kind + ":").partition(":")
        w, h, spp = (int(x) for x in size.split("x"))
        b = "default" if not budget else str(1 << 20) if budget == "inf" else budget
        t0 = time.perf_counter()
        cmd = [sys.executable, __file__, "--child", kind, str(w), str(h), str(spp), b]
        if kind in ("ours", "serial") and profile:
            cmd += ["--profile", str(profile)]
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=str(ROOT))
        wall = time.perf_counter() - t0
        line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")), None)
        if line is None:
            print(f"{cfg}: child failed (exit {proc.returncode}, {wall:.0f} s)\n{proc.stderr[-2000:]}")
            continue
        r = json.loads(line[7:])
        if kind == "cycles":
            print(f"\nCycles {w}x{h}, {spp} spp, motion blur (shutter 2 frames): {r['seconds']:.1f} s, "
                  f"peak RSS {r['rss'] / 2**30:.2f} GiB")
            cycles_at[(w, h)] = (spp, r["seconds"])
            continue
        if kind in ("ours", "serial") and profile:
            print(proc.stderr[proc.stderr.find("   Ordered by"):] if "Ordered by" in proc.stderr else proc.stderr[-8000:])
            profile = 0
        if not budget:
            {"grid": grid_at, "serial": serial_at}.get(kind, ours_at)[(w, h)] = (spp, r["seconds"], r["cpu"])
        c = r["counts"]
        label = {"grid": "grid (adaptive fragments off) ", "serial": "serial (one band at a time) "}.get(kind, "")
        print(f"\n{label}{w}x{h}, {spp} spp, budget "
              f"{r['budget']:,} MiB: {r['seconds']:.1f} s (engine {r['engine_seconds']:.1f} s, CPU {r['cpu']:.1f} s), "
              f"peak RSS {r['rss'] / 2**30:.2f} GiB, bands {c['bands']}, renderer arrays at peak "
              f"{(c['peak_bytes'] or 0) / 2**20:,.0f} MiB" + (f", ERROR {r['error']}" if r["error"] else ""))
        print("  stages (s): " + ", ".join(f"{k} {v:.2f}" for k, v in r["stages"].items() if v is not None))
        print("  counts: " + ", ".join(f"{k} {v:,}" for k, v in c.items() if v is not None and k not in ("bands", "peak_bytes")))
        for wmsg in r["warnings"]:
            print("  warning:", wmsg)
    for (w, h), (spp, sec, cpu) in ours_at.items():
        if (w, h) in grid_at:
            g_spp, g_sec, g_cpu = grid_at[(w, h)]
            print(f"\nours {w}x{h} {spp} spp / grid {g_spp} spp, this run: wall {sec / g_sec:.2f}, CPU {cpu / g_cpu:.2f}")
        if (w, h) in serial_at:
            s_spp, s_sec, s_cpu = serial_at[(w, h)]
            print(f"\nours {w}x{h} {spp} spp / serial {s_spp} spp, this run: wall {sec / s_sec:.2f}, CPU {cpu / s_cpu:.2f}")
        if (w, h) in cycles_at:
            c_spp, c_sec = cycles_at[(w, h)]
            print(f"\nours {w}x{h} {spp} spp / Cycles {c_spp} spp, this run: {sec / c_sec:.2f}"
                  + (" (target <= 0.5)" if (w, h, spp, c_spp) == (1920, 1080, 4, 64) else ""))


if __name__ == "__main__":
    main()
