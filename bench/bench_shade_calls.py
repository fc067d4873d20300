"""Benchmark: SHADE (effects.shade.shade, shadow rays included) replayed on the very calls a render makes.

    .venv/bin/python bench/bench_shade_calls.py [--case wave|ball] [--size 480x270] [--runs 5]
                                                [--baseline-root DIR]

A child process per checkout renders the scene once (bench/scenes.py: `wave` is wave_mesh, ~37k
deforming triangles, a hard sun, a box blur of 1 frame, 1 pixel sample; `ball` is fig1_ball with a
64x64 checker texture (scenes.checker_texture; the ball has no UVs: one texel's lookup cost) and a
sun of angle 0.5 degrees, 4 pixel samples, speed lines + motion blur),
recording every call effects.render makes to SHADE (fragments, material, lights, shadow scene),
then calls SHADE on them again --runs times and prints the median process CPU seconds and wall
seconds of one replay of all the calls (Embree scenes already built: the shadow scene's cache is
warm after the render), and how many fragments they shade.  --baseline-root DIR does the same in
another checkout (e.g. a worktree of main), the two alternating run by run, and prints the ratio.
Numbers are printed, never asserted; the machine and its load are printed at the start and end.
"""
from __future__ import annotations

import argparse
import pathlib
import statistics

if __package__:
    from .benchutil import ROOT, machine, run_script_child
else:  # run as a script: python bench/<name>.py
    from benchutil import ROOT, machine, run_script_child

_CHILD = r"""
import importlib.util, json, os, sys, tempfile, time
import numpy as np
root, case, size, runs = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
spec = importlib.util.spec_from_file_location('motion_effects', root + '/__init__.py',
                                              submodule_search_locations=[root])
m = importlib.util.module_from_spec(spec); sys.modules['motion_effects'] = m; spec.loader.exec_module(m)
from motion_effects.bench import scenes as S
from motion_effects.effects import builtin  # noqa: F401
from motion_effects.effects import render as R
from motion_effects.effects.scene import EffectInstance, Light

w, h = (int(x) for x in size.split('x'))
tex = S.checker_texture(os.path.join(tempfile.mkdtemp(prefix='bench_shade_calls_'), 'checker.png'), 64, 8)

def make(w, h):
    if case == 'wave':
        return S.wave_mesh(37_000, w, h, 1, 60, 0.1)
    snap = S.fig1_ball(w, h, 4, 160, 0.1)
    for o in snap.objects:
        o.material.base_color_texture = tex
        o.effects = [EffectInstance('SPEED_LINES', window_past=20.0, name='Lines'),
                     EffectInstance('MOTION_BLUR', window_past=2.0, name='Blur')]
    snap.lights = [Light('SUN', direction=(0.3, 0.5, -0.8), energy=3.0, angle=0.00918)]
    return snap

R.render(make(64, 36))          # numba cache load
calls = []
inner = R.shade
def recording(frags, *a, **k):
    calls.append((frags, a, k))
    return inner(frags, *a, **k)
R.shade = recording
R.render(make(w, h))
R.shade = inner
cpu, wall = [], []
for _ in range(runs):
    c0 = time.process_time(); t0 = time.perf_counter()
    for frags, a, k in calls:
        inner(frags, *a, **k)
    wall.append(time.perf_counter() - t0); cpu.append(time.process_time() - c0)
print('RESULT ' + json.dumps({'cpu': sorted(cpu)[len(cpu) // 2], 'wall': sorted(wall)[len(wall) // 2],
                              'calls': len(calls), 'fragments': int(sum(len(f) for f, _, _ in calls))}))
"""


def run_child(root, case, size, runs):
    return run_script_child(_CHILD, (root, case, size, runs), f"{root} {case}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="wave", choices=("wave", "ball"))
    ap.add_argument("--size", default="480x270")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=1, help="child processes per checkout (alternating)")
    ap.add_argument("--baseline-root", default=None)
    args = ap.parse_args(argv)
    roots = [("this", ROOT)]
    if args.baseline_root:
        roots.insert(0, ("baseline", pathlib.Path(args.baseline_root).resolve()))
    print("machine:", machine(), flush=True)
    res = {name: [] for name, _ in roots}
    for r in range(args.rounds):
        for name, root in (roots if r % 2 == 0 else roots[::-1]):
            st = run_child(root, args.case, args.size, args.runs)
            res[name].append(st)
            print(f"{args.case} {args.size} [{name}] round {r + 1}: SHADE replay {st['wall']:.3f} s wall, "
                  f"{st['cpu']:.3f} s process CPU ({st['calls']} calls, {st['fragments']:,} fragments)", flush=True)
    meds = {name: {k: statistics.median(s[k] for s in res[name]) for k in ("wall", "cpu")} for name, _ in roots}
    if len(roots) > 1:
        for k in ("wall", "cpu"):
            print(f"  {k}: this / baseline = {meds['this'][k] / meds['baseline'][k]:.3f}")
    print("machine at the end:", machine())


if __name__ == "__main__":
    main()
