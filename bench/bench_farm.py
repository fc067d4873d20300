"""Frames on a farm: one process rendering `-a` against tools/farm.py on a 2-worker LocalCluster.

The demo (tools/demo_scene.py, with the Fox) at 320x180 and the engine's defaults, frames 1-24:

  * one process: a fresh Python with the bpy module opens the file and renders the animation
    (bpy.ops.render.render(animation=True), what `blender -b demo.blend -E MOTION_EFFECTS -a` does);
  * the farm with 2 workers (one Blender each, one thread) and chunks of 1, 4 and 12 frames.

Prints wall time (the farm's includes starting its cluster), seconds per frame, depsgraph evaluations
per frame (the engine's JOB_LOG: what the sample cache saves along a chunk) and peak RSS per process.
One run of each (a 24-frame run is minutes on the 2-core machine); say the load beside the numbers.

    .venv/bin/python bench/bench_farm.py [--frames 1-24] [--res 320 180] [--chunks 1 4 12] [--workers 2]
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import re
import resource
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
      "max_rss_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
demo_scene._exit_past_bpy42_teardown()
'''


def build_demo(folder: pathlib.Path, res) -> pathlib.Path:
    out = folder / "demo"
    proc = subprocess.run([sys.executable, str(ROOT / "tools" / "demo_scene.py"), "--output", str(out),
                           "--resolution", str(res[0]), str(res[1]), "--no-render"],
                          capture_output=True, text=True)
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
    return {"wall": wall, "evals": sum(res["evaluations"]) / len(res["evaluations"]),
            "rss_mib": [res["max_rss_kib"] / 1024]}


def on_farm(blend: pathlib.Path, frames, chunk: int, workers: int) -> dict:
    t0 = time.perf_counter()
    with open(os.devnull, "w") as quiet:
        s = farm.run([str(blend), "--frames", f"{frames[0]}-{frames[-1]}", "--chunk", str(chunk),
                      "--workers", str(workers)], stream=quiet)
    wall = time.perf_counter() - t0
    if s["failed"] or s["done"] != len(frames):
        raise SystemExit(f"bench_farm: the farm (chunk {chunk}) did not render every frame: {s}")
    return {"wall": wall, "evals": s["evaluations_per_frame"],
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
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_farm_") as tmp:
        tmp = pathlib.Path(tmp)
        blend = build_demo(tmp / "one", args.res)
        (tmp / "one" / "frames").mkdir()
        rows.append(("one process (-a)", one_process(blend, tmp / "one" / "frames", frames)))
        for chunk in args.chunks:
            blend = build_demo(tmp / f"chunk{chunk}", args.res)   # its own output folder
            rows.append((f"farm, {args.workers} workers, chunk {chunk}", on_farm(blend, frames, chunk, args.workers)))
            print(f"bench_farm: ... chunk {chunk} done, load {os.getloadavg()[0]:.1f}", flush=True)
    base = rows[0][1]["wall"]
    print(f"{'':32s} {'wall s':>8s} {'s/frame':>8s} {'vs one':>7s} {'evals/frame':>12s} {'peak RSS MiB':>14s}")
    for name, r in rows:
        rss = "/".join(f"{x:.0f}" for x in r["rss_mib"])
        print(f"{name:32s} {r['wall']:8.1f} {r['wall'] / len(frames):8.2f} {base / r['wall']:6.2f}x "
              f"{r['evals']:12.1f} {rss:>14s}")
    print(f"bench_farm: load at the end {os.getloadavg()[0]:.1f}; children peak RSS "
          f"{resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()
