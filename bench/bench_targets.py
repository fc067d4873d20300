"""Issue 18's end-to-end targets for the trace and fragment stages: printed, never asserted.

    .venv/bin/python bench/bench_targets.py [--cases ball,wave] [--runs 3] [--baseline-root DIR]
                                            [--budget MIB|inf] [--size 1280x720]

- ball: the Table 1 ball (bench/scenes.fig1_ball: 1200 triangles, 160 TAO samples, dt 0.1, speed
  lines + instant) at 1280x720, 1 pixel sample (target: <= 5 s end to end).
- wave: the deforming wave mesh of bench/scenes.wave_mesh, about 37k triangles, 60 TAO samples, a box
  blur of 1 frame, at 1280x720, 1 pixel sample (target: <= 20 s).

Each render runs through effects.render.render() in a child process of its own (after a small
warm-up render there: the numba cache load), with the scene's memory budget set to --budget (default
768 MiB, the Render Properties default; 'inf' renders in one band).  Printed per run: total seconds,
the process CPU seconds of the render (all threads: on a machine shared with other jobs it moves
less with the load than the wall time), the seconds of every stage render() reports, segment /
fragment / emitted counts, bands, peak RSS of the child.  --size renders another resolution (to
iterate at 960x540).  --baseline-root DIR runs the same cases from another checkout (e.g. a
worktree of main) too, alternating with this one run by run, and prints the medians side by side
with their ratios.
The machine and its load are printed at the start and the end.
"""
from __future__ import annotations

import argparse
import pathlib
import statistics

if __package__:
    from .benchutil import ROOT, baseline_seconds, machine, run_script_child
else:  # run as a script: python bench/<name>.py
    from benchutil import ROOT, baseline_seconds, machine, run_script_child

_CHILD = r"""
import importlib.util, json, resource, sys, time
root, case, budget, size = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4]
spec = importlib.util.spec_from_file_location('motion_effects', root + '/__init__.py',
                                              submodule_search_locations=[root])
m = importlib.util.module_from_spec(spec); sys.modules['motion_effects'] = m; spec.loader.exec_module(m)
from motion_effects.bench import scenes as S
from motion_effects.effects import builtin  # noqa: F401
from motion_effects.effects.render import render

def make(w, h):
    if case == 'ball':
        return S.fig1_ball(w, h, 1, 160, 0.1)
    return S.wave_mesh(37_000, w, h, 1, 60, 0.1)

render(make(64, 36))     # warm-up: numba cache load
snap = make(*(int(x) for x in size.split('x')))
snap.settings.memory_budget = None if budget == 'inf' else int(float(budget) * (1 << 20))
st = {}
c0 = time.process_time()
t0 = time.perf_counter()
render(snap, stats=st)
st['wall'] = time.perf_counter() - t0
st['cpu'] = time.process_time() - c0
st['peak_rss_mib'] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
print('RESULT ' + json.dumps({k: v for k, v in st.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}))
"""

COUNTS = ("n_segments", "n_segments_read", "n_fragments", "n_emitted", "bands")


def run_child(root: pathlib.Path, case: str, budget: str, size: str = "1280x720") -> dict:
    return run_script_child(_CHILD, (root, case, budget, size), f"{root} {case}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="ball,wave")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--budget", default="768", help="memory budget in MiB, or inf (one band)")
    ap.add_argument("--baseline-root", default=None, help="another checkout to measure alternately")
    ap.add_argument("--size", default="1280x720", help="the image's WIDTHxHEIGHT (the targets are at 1280x720)")
    args = ap.parse_args(argv)
    roots = [("this", ROOT)]
    if args.baseline_root:
        roots.insert(0, ("baseline", pathlib.Path(args.baseline_root).resolve()))
    print("machine:", machine(), flush=True)
    print(f"numpy baseline {baseline_seconds() * 1e3:.1f} ms", flush=True)
    for case in args.cases.split(","):
        res = {name: [] for name, _ in roots}
        for r in range(args.runs):
            for name, root in (roots if r % 2 == 0 else roots[::-1]):
                st = run_child(root, case, args.budget, args.size)
                res[name].append(st)
                stages = ", ".join(f"{k} {v:.2f}" for k, v in st.items()
                                   if isinstance(v, float) and k not in ("wall", "total", "cpu", "peak_rss_mib"))
                counts = ", ".join(f"{k} {int(st[k])}" for k in COUNTS if k in st)
                print(f"{case} [{name}] run {r + 1}: total {st['total']:.2f} s, process CPU {st['cpu']:.2f} s, peak RSS "
                      f"{st['peak_rss_mib']:.0f} MiB; {stages}; {counts}", flush=True)
        keys = [k for k in res[roots[-1][0]][0] if isinstance(res[roots[-1][0]][0][k], float)]
        print(f"\n{case}: medians of {args.runs} runs" + (" (ratio this / baseline)" if len(roots) > 1 else ""))
        for k in keys:
            meds = [statistics.median(st.get(k, 0.0) for st in res[name]) for name, _ in roots]
            ratio = f"   x{meds[1] / meds[0]:.3f}" if len(meds) > 1 and meds[0] > 0 else ""
            print(f"  {k:24s} " + "  ".join(f"{m:9.3f}" for m in meds) + ratio)
        print(flush=True)
    print("machine at the end:", machine())
    print(f"numpy baseline at the end {baseline_seconds() * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
