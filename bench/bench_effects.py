"""Benchmark: the whole pure pipeline on the checkered ball with speed lines, strobe and blur together.

    .venv/bin/python bench/bench_effects.py [--width 1280 --height 720] [--spp 1] [--runs 3]
                                            [--chunk-segments N]

Prints the machine, then per stage (kernel, fragments, each effect, shading, instant, compositing,
filter, total) the median seconds over --runs renders after one warm-up render (which also fills the
numba cache), and the counts of the last run.  Numbers are printed, never asserted.
"""
from __future__ import annotations

import argparse
import pathlib
import resource
import statistics
import sys
import tempfile

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tools"))
import render_docs_images as docs  # noqa: E402  (sibling script: the ball scene)
from benchutil import machine  # noqa: E402  (this folder: run as python bench/bench_effects.py)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--spp", type=int, default=1)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--dt", type=float, default=0.25, help="trace sampling distance (frames)")
    ap.add_argument("--chunk-segments", type=int, default=None,
                    help="segments per pixel-sample range (default: effects.render.CHUNK_SEGMENTS)")
    args = ap.parse_args(argv)
    docs.load_package()
    from motion_effects.effects import builtin  # noqa: F401
    from motion_effects.effects.render import render

    print("machine:", machine())
    effects = docs.docs_effects()["ball_all"]
    print(f"scene: checkered ball (UV sphere 32x16, 49 samples over frames 0..24), {args.width}x{args.height}, "
          f"{args.spp} spp, frame 16, dt {args.dt:g}; effects: " + ", ".join(
              f"{e.type_id}[-{e.window_past:g}, +{e.window_future:g}]" for e in effects))
    with tempfile.TemporaryDirectory() as tmp:
        tex = docs.write_checker(str(pathlib.Path(tmp) / "checker.png"))
        runs = []
        for k in range(args.runs + 1):
            scene = docs.ball_scene(args.width, args.height, effects, spp=args.spp, texture=tex, dt=args.dt)
            stats = {}
            render(scene, stats=stats, chunk_segments=args.chunk_segments)
            if k > 0:  # the first render is a warm-up (numba compile / cache load, OIIO tile cache)
                runs.append(stats)
    keys = [k for k in runs[-1] if isinstance(runs[-1][k], float)]
    print(f"\nseconds per stage, median of {len(runs)} runs:")
    for key in keys:
        vals = [r.get(key, 0.0) for r in runs]
        print(f"  {key:28s} {statistics.median(vals):8.3f}   (runs: {', '.join(f'{v:.3f}' for v in vals)})")
    print("\ncounts (last run):")
    for key, v in runs[-1].items():
        if isinstance(v, int):
            print(f"  {key:28s} {v}")
    print(f"\npeak resident memory: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6:.2f} GB")
    ks = runs[-1].get("kernel_stats", {})
    if ks:
        print("kernel stats (last run):", {k: v for k, v in ks.items() if isinstance(v, (int, float))})


if __name__ == "__main__":
    main()
