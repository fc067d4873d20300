"""A/B of the kernel's tile mask (effects.render.TRACE_MASK): need-driven objects traced once per band
with a mask of (4-pixel tile, TAO interval) against once per region of the need plan.

    .venv/bin/python bench/bench_trace_mask.py [--case ball|wave] [--size 1280x720] [--runs 3]

ball: the Table 1 ball (bench/scenes.fig1_ball: 1200 triangles, 160 TAO samples, dt 0.1, speed lines
+ instant); wave: bench/scenes.wave_mesh (37k triangles, 60 TAO samples, a 1-frame box blur: not
need-driven, a control).  One process, after a warm-up render of each path at 64x36 (the kernels'
cache load): per run the regions path then the mask path, through effects.render.render() at the
engine's default memory budget.  Prints per render wall and process CPU seconds, the stage seconds
render() reports (thread-seconds summed over bands), segments / read / fragments / emitted, kernel
tests, the mask's bytes; then medians per path and their ratio, peak RSS of the process, the machine
and its load before and after.  Numbers are printed, never asserted.
"""
from __future__ import annotations

import argparse
import pathlib
import resource
import statistics
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from benchutil import load_package, machine  # noqa: E402  (this folder: run as python bench/bench_trace_mask.py)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", choices=("ball", "wave"), default="ball")
    ap.add_argument("--size", default="1280x720")
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    w, h = (int(x) for x in args.size.split("x"))
    print(f"machine: {machine()}")
    load_package()
    from motion_effects.bench import scenes as S
    from motion_effects.effects import builtin  # noqa: F401
    from motion_effects.effects import render as R

    def make(width, height):
        if args.case == "ball":
            return S.fig1_ball(width, height, 1, 160, 0.1)
        return S.wave_mesh(37_000, width, height, 1, 60, 0.1)

    for flag in (False, True):
        R.TRACE_MASK = flag
        R.render(make(64, 36))
    times = {False: [], True: []}
    for _ in range(args.runs):
        for flag in (False, True):
            R.TRACE_MASK = flag
            st = {}
            c0, t0 = time.process_time(), time.perf_counter()
            R.render(make(w, h), stats=st)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            times[flag].append((wall, cpu))
            ks = st.get("kernel_stats", {})
            stages = ", ".join(f"{k} {st[k]:.2f}" for k in ("kernel", "fragments", "effect:SPEED_LINES",
                                                            "effect:MOTION_BLUR", "shading", "compositing")
                               if k in st)
            print(f"{'mask   ' if flag else 'regions'} wall {wall:.2f} s, cpu {cpu:.2f} s; {stages}; segments "
                  f"{st.get('n_segments', 0):,}, read {st.get('n_segments_read', 0):,}, fragments "
                  f"{st.get('n_fragments', 0):,}, emitted {st.get('n_emitted', 0):,}; kernel tests "
                  f"{ks.get('tests', 0):,}; regions {st.get('n_trace_regions', 0)}, masked traces "
                  f"{st.get('n_masked_traces', 0)}, mask bytes {st.get('mask_bytes', 0):,}", flush=True)
    med = {f: (statistics.median(x for x, _ in v), statistics.median(c for _, c in v)) for f, v in times.items()}
    print(f"medians of {args.runs}: regions {med[False][0]:.2f} s (cpu {med[False][1]:.2f}), mask "
          f"{med[True][0]:.2f} s (cpu {med[True][1]:.2f}); mask / regions wall {med[True][0] / med[False][0]:.2f}, "
          f"cpu {med[True][1] / med[False][1]:.2f}")
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0:.0f} MiB")
    print(f"after: {machine()}")


if __name__ == "__main__":
    main()
