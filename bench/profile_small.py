"""A small render's fixed costs: the accuracy report's square (bench/scenes.py, 128x96, one object of
128 triangles, box blur over a 1-frame window, box pixel filter) at 16 pixel samples, where per-render
set-up weighs as much as the pixels do (issue 18's equal-time ratio; the viewport's first coarse step
pays the same costs).

    .venv/bin/python bench/profile_small.py [--scene square] [--spp 16] [--runs 7] [--baseline-root DIR]
                                            [--profile] [--top 30]

Each checkout renders in a child process of its own (a warm-up render first: the numba cache load),
--runs renders of a fresh snapshot each through effects.render.render(); printed per checkout the
medians of wall seconds, process CPU seconds (all threads; on a shared machine it moves less with the
load than the wall time) and of every stage render() reports, and the peak RSS.  --baseline-root DIR
(e.g. an export of main: `git archive main | tar -x -C DIR`) runs the same in that checkout too,
alternating with this one, and prints the ratios this / baseline.  --profile adds a cProfile of one
more render of this checkout (the --top functions by internal and by cumulative time).  The machine
and its load are printed at the start and the end.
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
import cProfile, importlib.util, io, json, pstats, resource, sys, time
root, scene, spp, runs, prof, top = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5] == '1', int(sys.argv[6])
spec = importlib.util.spec_from_file_location('motion_effects', root + '/__init__.py',
                                              submodule_search_locations=[root])
m = importlib.util.module_from_spec(spec); sys.modules['motion_effects'] = m; spec.loader.exec_module(m)
from motion_effects.bench import scenes as S
from motion_effects.effects import builtin  # noqa: F401
from motion_effects.effects.render import render
import numpy as np

dt = {'square': 0.05, 'square_fast': 0.1, 'checker': 0.2}.get(scene, 0.05)
sc = S.COMPARISONS[scene]()
make = lambda: S.comparison_snapshot(sc, 128, 96, spp=spp, tao_samples=2, dt=dt)
render(make(), dtype=np.float64)     # warm-up: numba cache load, first-call costs
out = []
img = None
for _ in range(runs):
    snap = make()
    st = {}
    c0 = time.process_time()
    t0 = time.perf_counter()
    res = render(snap, stats=st, dtype=np.float64)
    st['wall'] = time.perf_counter() - t0
    st['cpu'] = time.process_time() - c0
    out.append({k: v for k, v in st.items() if isinstance(v, float)})
    img = res['Combined']
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
text = ''
if prof:
    pr = cProfile.Profile()
    snap = make()
    pr.enable()
    render(snap, dtype=np.float64)
    pr.disable()
    for key in ('tottime', 'cumulative'):
        s = io.StringIO()
        pstats.Stats(pr, stream=s).sort_stats(key).print_stats(top)
        text += s.getvalue()
print('RESULT ' + json.dumps({'runs': out, 'peak_rss_mib': rss, 'checksum': float(np.asarray(img, np.float64).sum()),
                              'sha': __import__('hashlib').sha1(np.ascontiguousarray(img).tobytes()).hexdigest(),
                              'profile': text}))
"""


def run_child(root: pathlib.Path, scene: str, spp: int, runs: int, prof: bool, top: int) -> dict:
    return run_script_child(_CHILD, (root, scene, spp, runs, "1" if prof else "0", top), str(root))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="square", help="square, square_fast or checker (bench/scenes.COMPARISONS)")
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--rounds", type=int, default=1, help="child processes per checkout (alternating)")
    ap.add_argument("--baseline-root", default=None, help="another checkout to measure alternately")
    ap.add_argument("--profile", action="store_true", help="cProfile one more render of this checkout")
    ap.add_argument("--top", type=int, default=30)
    args = ap.parse_args(argv)
    roots = [("this", ROOT)]
    if args.baseline_root:
        roots.insert(0, ("baseline", pathlib.Path(args.baseline_root).resolve()))
    print("machine:", machine(), flush=True)
    print(f"numpy baseline {baseline_seconds() * 1e3:.1f} ms", flush=True)
    print(f"{args.scene} 128x96, {args.spp} spp: {args.runs} renders per child, {args.rounds} child(ren) per checkout")
    res = {name: [] for name, _ in roots}
    rss = {name: 0.0 for name, _ in roots}
    shas = {name: set() for name, _ in roots}
    profile = ""
    for r in range(args.rounds):
        for name, root in (roots if r % 2 == 0 else roots[::-1]):
            last = r == args.rounds - 1 and name == "this"
            out = run_child(root, args.scene, args.spp, args.runs, args.profile and last, args.top)
            res[name] += out["runs"]
            rss[name] = max(rss[name], out["peak_rss_mib"])
            shas[name].add(out["sha"])
            if out["profile"]:
                profile = out["profile"]
            print(f"[{name}] round {r + 1}: wall " + " ".join(f"{st['wall']:.3f}" for st in out["runs"]) +
                  f"; image sha1 {out['sha'][:12]} sum {out['checksum']:.12g}", flush=True)
    keys = [k for k in res["this"][0]]
    keys = ["wall", "cpu"] + [k for k in keys if k not in ("wall", "cpu")]
    print(f"\nmedians of {len(res['this'])} renders" + (" (ratio this / baseline)" if len(roots) > 1 else ""))
    print("  " + " " * 24 + "  ".join(f"{name:>9s}" for name, _ in roots))
    for k in keys:
        meds = [statistics.median(st.get(k, 0.0) for st in res[name]) for name, _ in roots]
        ratio = f"   x{meds[1] / meds[0]:.3f}" if len(meds) > 1 and meds[0] > 0 else ""
        print(f"  {k:24s}" + "  ".join(f"{m:9.4f}" for m in meds) + ratio)
    print("  peak RSS MiB            " + "  ".join(f"{rss[name]:9.0f}" for name, _ in roots))
    if len(roots) > 1:
        same = shas["this"] == shas["baseline"] and len(shas["this"]) == 1
        print("  image: " + ("bit-identical to the baseline's" if same else
                             f"DIFFERS from the baseline's ({shas['this']} vs {shas['baseline']})"))
    if profile:
        print("\n" + profile)
    print("machine at the end:", machine())
    print(f"numpy baseline at the end {baseline_seconds() * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
