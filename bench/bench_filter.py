"""The Blackman-Harris pixel filter of one band (effects/filter.py filter_planes), from any checkout:
printed, never asserted.

    .venv/bin/python bench/bench_filter.py [--root DIR] [--baseline-root DIR] [--size 1920x48] [--spp 4]
                                           [--calls 5] [--runs 3]

A band of --size pixels (1920x48: one of the issue-18 ball's bands at 1920x1080 is 49 rows) at --spp
jittered pixel samples, three planes of 4 channels (the combined image everywhere, a layer on 30 % of
the samples, another on 5 %: random values), width 1.5, the output rows 2 .. height-2 (the filter's
reach).  Each checkout runs in a child process of its own (one warm-up call: the numba cache load),
--calls calls, and prints the median wall seconds of filter_planes and of the splat alone (all
threads, and with numba's threads set to 1), and the minor page faults of one call.  --baseline-root
runs another checkout too, alternating with this one --runs times, and prints the medians' ratios.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import subprocess
import sys

HERE = pathlib.Path(__file__).resolve().parent

_CHILD = r"""
import importlib.util, json, resource, sys, time
import numpy as np
root, W, H, spp, calls = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
spec = importlib.util.spec_from_file_location('motion_effects', root + '/__init__.py',
                                              submodule_search_locations=[root])
m = importlib.util.module_from_spec(spec); sys.modules['motion_effects'] = m; spec.loader.exec_module(m)
import numba
from motion_effects.bench import scenes as S
from motion_effects.effects import filter as F
cam = S.CameraSpec(eye=(0.0, -10.0, 0.0), target=(0.0, 0.0, 0.0)).camera(W, H, spp)
n = W * H * spp
rng = np.random.default_rng(0)
planes = [rng.random((n, 4)), np.where(rng.random((n, 1)) < 0.3, rng.random((n, 4)), 0.0),
          np.where(rng.random((n, 1)) < 0.05, rng.random((n, 4)), 0.0)]
pos = cam.sample_positions()
vals = np.concatenate(planes, axis=1)
groups = np.array([0, 4, 8, 12], np.int64)
args = dict(positions=pos, sample_rows=(0, H), out_rows=(2, H - 2))
F.filter_planes(planes, cam, "BLACKMAN_HARRIS", 1.5, **args)

def median(fn):
    ts = []
    for _ in range(calls):
        t = time.perf_counter(); fn(); ts.append(time.perf_counter() - t)
    return float(np.median(ts))

res = {}
f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
F.filter_planes(planes, cam, "BLACKMAN_HARRIS", 1.5, **args)
res["faults"] = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0
res["filter_planes"] = median(lambda: F.filter_planes(planes, cam, "BLACKMAN_HARRIS", 1.5, **args))
res["splat"] = median(lambda: F._splat(vals, pos, 0.0, H, W, 1.5, 2, 2, H - 2, groups))
numba.set_num_threads(1)
res["splat, 1 thread"] = median(lambda: F._splat(vals, pos, 0.0, H, W, 1.5, 2, 2, H - 2, groups))
print("RESULT " + json.dumps(res))
"""


def run(root: str, w: int, h: int, spp: int, calls: int) -> dict:
    out = subprocess.run([sys.executable, "-c", _CHILD, root, str(w), str(h), str(spp), str(calls)],
                         capture_output=True, text=True)
    for line in out.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    raise RuntimeError(f"{root}: no result\n{out.stdout[-2000:]}\n{out.stderr[-4000:]}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--root", default=str(HERE.parent))
    ap.add_argument("--baseline-root", default=None)
    ap.add_argument("--size", default="1920x48")
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--calls", type=int, default=5)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    sys.path.insert(0, str(HERE))
    from benchutil import machine
    w, h = (int(x) for x in args.size.split("x"))
    roots = [("this", str(pathlib.Path(args.root).resolve()))]
    if args.baseline_root:
        roots.insert(0, ("baseline", str(pathlib.Path(args.baseline_root).resolve())))
    print(f"machine: {machine()}")
    print(f"band {w}x{h} x {args.spp} samples, 3 planes of 4 channels, Blackman-Harris 1.5, medians of "
          f"{args.calls} calls")
    res = {name: [] for name, _ in roots}
    for r in range(args.runs):
        for name, root in (roots if r % 2 == 0 else roots[::-1]):
            st = run(root, w, h, args.spp, args.calls)
            res[name].append(st)
            print(f"[{name}] run {r + 1}: " + ", ".join(
                f"{k} {v * 1e3:.1f} ms" if k != "faults" else f"{v} page faults" for k, v in st.items()), flush=True)
    print(f"\nmedians of {args.runs} runs" + (" (this / baseline)" if len(roots) > 1 else ""))
    for key in res[roots[-1][0]][0]:
        meds = [statistics.median(st[key] for st in res[name]) for name, _ in roots]
        text = "  ".join(f"{m:10.0f}" if key == "faults" else f"{m * 1e3:8.1f} ms" for m in meds)
        ratio = f"   x{meds[-1] / meds[0]:.3f}" if len(meds) > 1 and meds[0] > 0 else ""
        print(f"  {key:18s} {text}{ratio}")
    print(f"machine at the end: {machine()}")


if __name__ == "__main__":
    main()
