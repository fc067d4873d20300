"""The speed lines' seed search and face test on the Table 1 ball's seeds (effects/builtin/speed_lines.py
_nearest_seed with a margin, _speed_lines_faces), from any checkout: printed, never asserted.

    .venv/bin/python bench/bench_seed_search.py [--root DIR] [--fragments 3000000] [--runs 3]

The ball of bench/scenes.fig1_ball (1200 triangles, 160 TAO samples over 16 frames), 24 seeds
(seed_mode AUTO), and --fragments synthetic fragments: parts of up to 0.1 frame at uniform times,
their points near random seeds' paths (normal scatter of 0.3).  --root loads the package from another
checkout (e.g. a worktree of an older main) to compare, one run after the other.  Prints per run the
wall and process CPU seconds of the search (margin 0.06, the width) and of the face test, with the
count of fragments that found a seed and the sum of their distances (the same in every checkout that
searches alike), then the machine.
"""
from __future__ import annotations

import argparse
import importlib.util
import pathlib
import sys
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--root", default=str(HERE.parent))
    ap.add_argument("--fragments", type=int, default=3_000_000)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    root = str(pathlib.Path(args.root).resolve())
    spec = importlib.util.spec_from_file_location("motion_effects", root + "/__init__.py",
                                                  submodule_search_locations=[root])
    module = importlib.util.module_from_spec(spec)
    sys.modules["motion_effects"] = module
    spec.loader.exec_module(module)
    sys.path.insert(0, str(HERE))
    from benchutil import machine
    from motion_effects.bench import scenes
    from motion_effects.effects import seeds as seed_module
    from motion_effects.effects.builtin import speed_lines

    print(f"machine: {machine()}; package from {root}")
    motion = scenes.fig1_ball(1280, 720, 1, 160, 0.1).objects[0].motion
    fn = seed_module.make_seed_fn(motion, {"seed_mode": "AUTO", "seed_count": 24})
    rng = np.random.default_rng(1)
    n = args.fragments
    a = rng.uniform(0.0, 16.0, n)
    b = a + 0.1 * rng.random(n)
    pos = fn.positions_of(rng.uniform(0.0, 16.0, n), rng.integers(0, 24, n)) + rng.normal(0.0, 0.3, (n, 3))
    speed_lines._nearest_seed(fn, a[:1000], b[:1000], pos[:1000], margin=0.06)     # loads the compiled code
    inp = type("Inputs", (), {"seeds": fn, "motion": motion, "current_time": 16.0, "window": (0.0, 16.0),
                              "dt": 0.1})()
    p = {"width": 0.06, "width_tail": 1.0, "length": 14.0, "gap": 0.0, "use_hidden": False}
    speed_lines._speed_lines_faces(p, inp)
    for _ in range(args.runs):
        c0, t0 = time.process_time(), time.perf_counter()
        j, d, _, _ = speed_lines._nearest_seed(fn, a, b, pos, margin=0.06)
        c1, t1 = time.process_time(), time.perf_counter()
        near, _ = speed_lines._speed_lines_faces(p, inp)
        c2, t2 = time.process_time(), time.perf_counter()
        print(f"search: wall {t1 - t0:.3f} s, cpu {c1 - c0:.3f} s, {int((j >= 0).sum()):,} fragments with a "
              f"seed, distances {float(np.sum(d[j >= 0])):.6f}; face test: wall {t2 - t1:.3f} s, cpu "
              f"{c2 - c1:.3f} s, {int(np.sum(near))} faces", flush=True)
    print(f"after: {machine()}")


if __name__ == "__main__":
    main()
