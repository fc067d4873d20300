"""Depsgraph evaluations per frame of a 24-frame animation render (DESIGN.md §7: an animation render
reuses samples across frames instead of re-evaluating the depsgraph).

Scene: the Fox (armature action 'Run', carried forward) with speed lines over 8 frames and an
instant render of itself, 2 TAO samples per frame, 64x32 pixels.  The same animation is rendered
twice: with the job's sample cache (the engine's behaviour) and with the cache cleared before every
frame (what re-evaluating each window would cost).  Prints frame_set calls per frame and timings.

    .venv/bin/python bench/bench_animation.py [--frames 24] [--res 64x32]
"""
from __future__ import annotations

import argparse
import importlib.util
import pathlib
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
spec = importlib.util.spec_from_file_location("_conftest", ROOT / "tests" / "conftest.py")
spec.loader.exec_module(importlib.util.module_from_spec(spec))   # makes `motion_effects` importable

import bpy  # noqa: E402
import motion_effects  # noqa: E402
from blender_util import add_effect, fox_scene  # noqa: E402


def build(res):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "MOTION_EFFECTS"
    scene.render.resolution_x, scene.render.resolution_y = res
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = True
    scene.render.use_compositing = False
    scene.render.use_sequencer = False
    fox, _ = fox_scene(scene)
    add_effect(fox, "SPEED_LINES", past=8.0, seed_count=24, width=4.0, length=8.0)
    add_effect(fox, "INSTANT")
    scene.motion_effects.tao_samples_per_frame = 2
    return scene


def run(scene, frames, reuse, outdir):
    from motion_effects.engine import final
    from motion_effects.engine.sampling import JOB_CACHE

    def drop_cache(*_):
        JOB_CACHE.clear()

    scene.frame_start, scene.frame_end = 10, 10 + frames - 1
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = str(outdir / ("reuse_" if reuse else "fresh_"))
    if not reuse:
        bpy.app.handlers.render_pre.append(drop_cache)
    try:
        t0 = time.perf_counter()
        bpy.ops.render.render(animation=True)
        wall = time.perf_counter() - t0
    finally:
        if not reuse:
            bpy.app.handlers.render_pre.remove(drop_cache)
    return list(final.JOB_LOG), wall


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--res", default="64x32")
    args = ap.parse_args()
    res = tuple(int(x) for x in args.res.split("x"))
    motion_effects.register()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            out = pathlib.Path(tmp)
            # warm-up: numba compilation and the glTF import are not part of the measurement
            run(build(res), 1, True, out)
            results = {}
            for reuse in (True, False):
                log, wall = run(build(res), args.frames, reuse, out)
                results[reuse] = (log, wall)
        print(f"Fox 'Run', speed lines over 8 frames, 2 TAO samples/frame, {res[0]}x{res[1]}, "
              f"{args.frames} frames")
        print(f"{'frame':>6} {'evals (reuse)':>14} {'evals (no reuse)':>17} {'cache hits':>11} {'s/frame':>8}")
        for (f, n, hits, sec), (_, n2, _, _) in zip(results[True][0], results[False][0]):
            print(f"{f:6.0f} {n:14d} {n2:17d} {hits:11d} {sec:8.3f}")
        for reuse in (True, False):
            log, wall = results[reuse]
            evals = [n for _, n, _, _ in log]
            label = "with sample reuse" if reuse else "without reuse    "
            print(f"{label}: {sum(evals)} depsgraph evaluations (frame_set calls) for {len(log)} frames, "
                  f"{sum(evals) / max(1, len(log)):.2f} per frame; first frame {evals[0]}, later frames "
                  f"{sum(evals[1:]) / max(1, len(evals) - 1):.2f} each; wall {wall:.2f} s")
    finally:
        motion_effects.unregister()


if __name__ == "__main__":
    main()
