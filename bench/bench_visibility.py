"""Exact visibility and the fragment stage (issue 18 items 3, 4): printed, never asserted.

    .venv/bin/python bench/bench_visibility.py                 # every case, each in its own process
    .venv/bin/python bench/bench_visibility.py --case ball     # one case: ball, checker, square

- ball: the Table 1 ball (bench/scenes.fig1_ball, 1280x720, 1 spp, N_t 160, dt 0.1, speed lines +
  instant) through effects.render.render(): fragment stage seconds, segment and fragment counts,
  total seconds, peak RSS of the process (median of --runs).
- checker: the two-object sliding checker (bench/scenes.checker_comparison, 128x96, 16 spp, box blur
  over the window) at dt 0.2 and 0.0125: RMSE against the analytic reference, seconds, counts.
- square: the one-object square at 64 spp, dt 0.05 (the docs/ACCURACY.md row) and dt 1.0 (the whole
  window): RMSE against the analytic reference and seconds, for the equal-time comparison.

Run it from a worktree of main as well to get the baseline of the same session (the script only uses
render() and its stats): `git worktree add --detach ../base main`, copy this file there, and run the
two one after the other (the machine is shared: alternate them and compare medians).
"""
from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time

import numpy as np

if __package__:
    from .benchutil import ROOT, baseline_seconds, load_package, machine
else:  # run as a script: python bench/<name>.py
    from benchutil import ROOT, baseline_seconds, load_package, machine


def _rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _render(snap):
    from motion_effects.effects.render import render
    st = {}
    t0 = time.perf_counter()
    out = render(snap, stats=st, dtype=np.float64)
    st["wall"] = time.perf_counter() - t0
    return out["Combined"][:, :, :3], st


def case_ball(runs):
    from motion_effects.bench import scenes as S
    _render(S.fig1_ball(64, 36, 1, 160, 0.1))      # warm-up: numba cache load
    per = []
    for _ in range(runs):
        _, st = _render(S.fig1_ball(1280, 720, 1, 160, 0.1))
        per.append(st)
    med = {k: statistics.median(p.get(k, 0.0) for p in per) for k in ("fragments", "kernel", "total", "wall")}
    return {"case": "ball 1280x720 1 spp N_t 160 dt 0.1", "runs": [p["fragments"] for p in per],
            "fragments_s": med["fragments"], "kernel_s": med["kernel"], "total_s": med["total"],
            "segments": per[-1].get("n_segments"), "fragments": per[-1].get("n_fragments"),
            "emitted": per[-1].get("n_emitted"), "peak_rss_mib": _rss_mib()}


def _analytic(kind, configs, runs, w=128, h=96):
    from motion_effects.bench import scenes as S
    sc = S.COMPARISONS[kind]()
    ref = S.checker_reference(sc, w, h)
    _render(S.comparison_snapshot(sc, 16, 12, spp=1))
    rows = []
    for spp, dt in configs:
        ts, img, st = [], None, None
        for _ in range(runs):
            img, st = _render(S.comparison_snapshot(sc, w, h, spp=spp, tao_samples=2, dt=dt))
            ts.append(st["total"])
        e = float(np.sqrt(np.mean((img - ref) ** 2)))
        rows.append({"case": f"{kind} {w}x{h} {spp} spp dt {dt}", "rmse": e, "total_s": statistics.median(ts),
                     "fragments_s": st.get("fragments"), "segments": st.get("n_segments"),
                     "fragments": st.get("n_fragments")})
    return rows


def case_checker(runs):
    return _analytic("checker", [(16, 0.2), (16, 0.0125)], runs)


def case_square(runs):
    return _analytic("square", [(64, 0.05), (64, 1.0)], runs)


CASES = {"ball": case_ball, "checker": case_checker, "square": case_square}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", choices=sorted(CASES), default=None)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args(argv)
    if args.case is None:
        print("machine:", machine(), flush=True)
        print(f"numpy baseline {baseline_seconds() * 1e3:.1f} ms", flush=True)
        for name in ("checker", "square", "ball"):
            subprocess.run([sys.executable, __file__, "--case", name, "--runs", str(args.runs)], check=True)
        print(f"numpy baseline at the end {baseline_seconds() * 1e3:.1f} ms", flush=True)
        return
    load_package()
    from motion_effects.effects import builtin  # noqa: F401  (registers the built-in effects)
    res = CASES[args.case](args.runs)
    for row in res if isinstance(res, list) else [res]:
        print(json.dumps(row, default=float), flush=True)
    print(f"  ({ROOT.name}: peak RSS {_rss_mib():.0f} MiB)", flush=True)


if __name__ == "__main__":
    main()
