"""Frames on a farm: one process rendering `-a` against tools/farm.py on a 2-worker LocalCluster.

The demo (tools/demo_scene.py, with the Fox) at 320x180 and the engine's defaults, frames 1-24:

  * one process: a fresh Python with the bpy module opens the file and renders the animation
    (bpy.ops.render.render(animation=True), what `blender -b demo.blend -E MOTION_EFFECTS -a` does);
  * the farm with 2 workers (one Blender each, one thread) and chunks of 1, 4 and 12 frames.

Prints wall time (the farm's includes starting its cluster), seconds per frame, CPU seconds per frame
(the render processes' own, which a busy machine inflates less than wall time), depsgraph evaluations
per frame (the engine's JOB_LOG: what the sample cache saves along a chunk), peak RSS per process and
the load average.  One run of each (a 24-frame run is minutes on the 2-core machine).

    .venv/bin/python bench/bench_farm.py [--frames 1-24] [--res 320 180] [--chunks 1 4 12] [--workers 2]
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import re
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
import farm  # noqa: E402

_ONE_PROCESS = r'''
import json, sys, time, resource
sys.path.insert(0, sys.argv[1])
import demo_scene
demo_scene.load_addon()
import bpy
blend, out, first, last = sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5])
bpy.ops.wm.open_mainfile(filepath=blend)
scene = bpy.context.scene
scene.render.engine = "MOTION_EFFECTS"
scene.render.filepath = out
scene.frame_start, scene.frame_end = first, last
t0 = time.perf_counter()
bpy.ops.render.render(animation=True)
wall = time.perf_counter() - t0
from motion_effects.engine.final import JOB_LOG
print("RESULT " + json.dumps({"render_seconds": wall, "evaluations": [e for _, e, _, _ in JOB_LOG],
      "cpu_seconds": time.process_time(),
      "max_rss_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
demo_scene._exit_past_bpy42_teardown()
'''


_OUTPUT_BESIDE = r'''
import sys
sys.path.insert(0, sys.argv[2])
import demo_scene
demo_scene.load_addon()       # the file's effect settings are the add-on's properties
import bpy
bpy.ops.wm.open_mainfile(filepath=sys.argv[1])
bpy.context.scene.render.filepath = "//frames/f_"
bpy.context.preferences.filepaths.save_version = 0
bpy.ops.wm.save_mainfile()
demo_scene._exit_past_bpy42_teardown()
'''


def build_demo(folder: pathlib.Path, res) -> pathlib.Path:
    """tools/demo_scene.py's scene in folder/demo.blend, its frames going to folder/frames/."""
    out = folder / "demo"
    for cmd in ([sys.executable, str(ROOT / "tools" / "demo_scene.py"), "--output", str(out),
                 "--resolution", str(res[0]), str(res[1]), "--no-render"],
                [sys.executable, "-c", _OUTPUT_BESIDE, str(out.with_suffix(".blend")), str(ROOT / "tools")]):
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise SystemExit(f"bench_farm: building the demo failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
    return out.with_suffix(".blend")


def one_process(blend: pathlib.Path, out: pathlib.Path, frames) -> dict:
    script = out.parent / "one_process.py"
    script.write_text(_ONE_PROCESS)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, str(script), str(ROOT / "tools"), str(blend), str(out / "f_"),
                           str(frames[0]), str(frames[-1])], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    m = re.search(r"^RESULT (.*)$", proc.stdout, re.M)
    if proc.returncode != 0 or not m:
        raise SystemExit(f"bench_farm: the one-process render failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
    res = json.loads(m.group(1))
    return {"wall": wall, "cpu": res["cpu_seconds"], "evals": sum(res["evaluations"]) / len(res["evaluations"]),
            "rss_mib": [res["max_rss_kib"] / 1024]}


def on_farm(blend: pathlib.Path, frames, chunk: int, workers: int) -> dict:
    t0 = time.perf_counter()
    with open(os.devnull, "w") as quiet:
        s = farm.run([str(blend), "--frames", f"{frames[0]}-{frames[-1]}", "--chunk", str(chunk),
                      "--workers", str(workers)], stream=quiet)
    wall = time.perf_counter() - t0
    if s["failed"] or s["done"] != len(frames):
        raise SystemExit(f"bench_farm: the farm (chunk {chunk}) did not render every frame: {s}")
    return {"wall": wall, "cpu": sum(w["cpu_seconds"] for w in s["workers"].values()),
            "evals": s["evaluations_per_frame"],
            "rss_mib": [w["max_rss_mib"] for w in s["workers"].values() if w.get("max_rss_mib")]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", default="1-24")
    ap.add_argument("--res", type=int, nargs=2, default=(320, 180))
    ap.add_argument("--chunks", type=int, nargs="+", default=(1, 4, 12))
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    frames = farm.parse_frames(args.frames)
    print(f"bench_farm: demo {args.res[0]}x{args.res[1]}, frames {frames[0]}-{frames[-1]}, "
          f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}")
    header = (f"{'':32s} {'wall s':>8s} {'s/frame':>8s} {'CPU s/frame':>12s} {'evals/frame':>12s} "
              f"{'peak RSS MiB':>14s} {'load':>5s}")
    print(header, flush=True)
    with tempfile.TemporaryDirectory(prefix="bench_farm_") as tmp:
        tmp = pathlib.Path(tmp)
        runs = [("one process (-a)", None)] + [(f"farm, {args.workers} workers, chunk {c}", c) for c in args.chunks]
        for name, chunk in runs:      # each row printed when measured: a slow hour still gives some
            folder = tmp / (f"chunk{chunk}" if chunk else "one")
            blend = build_demo(folder, args.res)          # its own output folder
            if chunk is None:
                (folder / "frames").mkdir()
                r = one_process(blend, folder / "frames", frames)
            else:
                r = on_farm(blend, frames, chunk, args.workers)
            rss = "/".join(f"{x:.0f}" for x in r["rss_mib"])
            print(f"{name:32s} {r['wall']:8.1f} {r['wall'] / len(frames):8.2f} {r['cpu'] / len(frames):12.2f} "
                  f"{r['evals']:12.1f} {rss:>14s} {os.getloadavg()[0]:5.1f}", flush=True)
    print("bench_farm: CPU s/frame: the render processes' own CPU time (with the farm: all workers', "
          "including opening the file and loading the extension), which other jobs on the machine do not inflate")


if __name__ == "__main__":
    main()
