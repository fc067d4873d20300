"""Benchmark: the trace kernel on the paper's Table 1 ball (DESIGN.md §3).

    .venv/bin/python bench/bench_trace.py [--runs 5] [--width 1280 --height 720] [--fresh-compile]

A 1200-triangle UV sphere spinning and translating (bench/scenes.py fig1_ball), 160 TAO samples, the
window covering all of them, 1280x720 at 1 spp.  Prints the machine, the first call (numba compile or
cache load) separately, then medians over --runs of each stage of the trace as the render engine runs it
(end_attributes=False: no end barycentrics and depths in the segments; the total with them,
trace_object's default, is printed too, and the kernel stage of the same trace on one thread, the rate
of one core): setup (camera space, windows, candidate boxes), kernel (one
pass over bands of pixel rows), connectivity (connected traces, run inside the kernel's band tasks),
output (each task's segments copied into the result arrays: the first touch of their fresh pages; the
three share the tasks' wall time in proportion to their thread-seconds) and, when tao/fragments.py is
there, the fragment stage (make_fragments, resampling + visibility) twice: with all attributes and
with the minimal set (time, duration, bary, depth, visible: attributes=()); pixel-TVE tests per second
per core (the tests evaluated, and the pixel samples in the TVEs' screen boxes, which earlier
versions all tested), segment count and TAO memory (as stored, and what per-vertex positions and
normals would take).
The fragment stage runs on the whole image when /proc/meminfo's MemAvailable holds an estimate of its
memory, else on every 8th pixel row, scaled by the segment count (--fragment-band N forces N).
Before and after the runs it measures the machine's speed (benchutil: a numpy sort and a first write
to fresh pages), since the same code runs up to twice as long from one hour to the next here.
--fresh-compile also times a compile from an empty numba cache in a subprocess; --baseline REV times
trace_object of another git revision (e.g. the previous stop's commit) against this checkout in the same
run, paired (two warm worker processes, one trace on each side in turn), and prints per-stage ratios.  Printed, never
asserted.  The paper's Table 1 for this case: 12 MiB TAO, 2.6 min on 8 cores at 2.8 GHz.
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

if __package__:
    from .benchutil import ROOT, baseline_seconds, fresh_memory_seconds, load_package, machine
else:  # run as a script: python bench/<name>.py
    from benchutil import ROOT, baseline_seconds, fresh_memory_seconds, load_package, machine


_FRESH = """
import sys, time, importlib.util, numpy as np
spec = importlib.util.spec_from_file_location('motion_effects', {root!r} + '/__init__.py',
                                              submodule_search_locations=[{root!r}])
m = importlib.util.module_from_spec(spec); sys.modules['motion_effects'] = m; spec.loader.exec_module(m)
t = time.perf_counter()
from motion_effects.tao.camera import Camera
from motion_effects.tao.motion import MotionData
from motion_effects.tao.kernel import trace_object

sq = np.array([[-1, -1, -5], [1, -1, -5], [1, 1, -5]], float)
md = MotionData('t', [[0, 1, 2]], [0.0, 1.0], np.stack([sq, sq + 0.5]))
trace_object(md, Camera(np.eye(4), 4, 4, (-0.3, -0.3, 0.3, 0.3)))
print(time.perf_counter() - t)
"""


def fresh_compile_seconds() -> float:
    with tempfile.TemporaryDirectory(prefix="bench_trace_numba_") as d:
        env = dict(os.environ, NUMBA_CACHE_DIR=d)
        out = subprocess.run([sys.executable, "-c", _FRESH.format(root=str(ROOT))], env=env,
                             capture_output=True, text=True, check=True)
        return float(out.stdout.strip().splitlines()[-1])


# bytes per fragment with all attributes (tao.soa.Fragments), and per segment of make_fragments'
# scratch (piece ends, row starts, the visibility sort's records)
_FRAGMENT_BYTES = 186
_SCRATCH_PER_SEGMENT = 64


def mem_available() -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def fragments_fit(seg, dt: float) -> bool:
    """Would make_fragments of all `seg` fit in MemAvailable (with a quarter to spare)?  The
    fragment count is bounded by the bins each segment touches."""
    import numpy as np
    avail = mem_available()
    if avail is None:
        return False
    n_frag = int((np.floor(seg.t1 / dt) - np.floor(seg.t0 / dt)).sum()) + 2 * len(seg)
    need = n_frag * _FRAGMENT_BYTES + len(seg) * _SCRATCH_PER_SEGMENT
    return need < 0.75 * avail


_WORKER = """
import json, sys, time, importlib.util, inspect
root = {root!r}
spec = importlib.util.spec_from_file_location('motion_effects', root + '/__init__.py',
                                              submodule_search_locations=[root])
m = importlib.util.module_from_spec(spec); sys.modules['motion_effects'] = m; spec.loader.exec_module(m)
from motion_effects.bench import scenes
from motion_effects.tao.kernel import trace_object
snap = scenes.fig1_ball(width={width}, height={height}, spp={spp}, tao_samples={samples})
# as that revision's render engine traces (end barycentrics and depths left out where it can)
par = inspect.signature(trace_object).parameters
kw = dict(end_attributes=False) if "end_attributes" in par else {{}}
def once():
    st = {{}}
    extra = dict(stats=st) if "stats" in par else {{}}
    t = time.perf_counter(); seg = trace_object(snap.objects[0].motion, snap.camera, **kw, **extra)
    out = dict(total=time.perf_counter() - t, segments=len(seg))
    for k in ("time_kernel", "time_connect", "time_output"):
        if k in st:
            out[k[5:]] = st[k]
    return out
once()     # compile or cache load, and warm memory
print("ready", flush=True)
for line in sys.stdin:
    if line.strip() != "run":
        break
    print(json.dumps(once()), flush=True)
"""


def baseline_ratio(rev: str, args) -> None:
    """trace_object on the same ball by the commit `rev` (a temporary git worktree, its own numba
    cache) and by this checkout, paired: one warm worker process per side (each loads its tree, builds
    its ball and traces once), then --runs pairs of traces, one on each side in turn, the side that
    goes first alternating, so that both see the machine in the same state (on this shared VM the
    same trace varies by up to 2x within minutes).  Each as its render engine traces
    (end_attributes=False where the revision has it).  Prints per stage the medians and the median
    and quartiles of the per-pair ratios (all measured in this run, on this machine)."""
    import json
    import shutil
    with tempfile.TemporaryDirectory(prefix="bench_trace_base_") as d:
        tree = os.path.join(d, "tree")
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", tree, rev], check=True,
                       capture_output=True)
        workers = {}
        try:
            for name, root, cache in (("baseline", tree, os.path.join(d, "numba")),
                                      ("this checkout", str(ROOT), None)):
                env = dict(os.environ)
                if cache:
                    env["NUMBA_CACHE_DIR"] = cache
                code = _WORKER.format(root=root, width=args.width, height=args.height, spp=args.spp,
                                      samples=args.samples)
                w = subprocess.Popen([sys.executable, "-c", code], env=env, stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True)
                workers[name] = w
                if w.stdout.readline().strip() != "ready":
                    raise RuntimeError(f"bench_trace: the {name} worker failed to start (see its stderr)")
            times = {"baseline": [], "this checkout": []}
            for i in range(max(2, args.runs)):
                order = ("baseline", "this checkout") if i % 2 == 0 else ("this checkout", "baseline")
                for name in order:
                    w = workers[name]
                    w.stdin.write("run\n")
                    w.stdin.flush()
                    times[name].append(json.loads(w.stdout.readline()))
        finally:
            for w in workers.values():
                try:
                    w.stdin.close()
                    w.wait(timeout=60)
                except Exception:
                    w.kill()
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", tree], capture_output=True)
            shutil.rmtree(tree, ignore_errors=True)
    base, this = times["baseline"], times["this checkout"]
    print(f"\nsame-run baseline ({rev}), paired: {len(base)} pairs of traces, warm worker processes alternated "
          f"(segments {base[0]['segments']:,} / {this[0]['segments']:,})")
    for key in ("kernel", "connect", "output", "total"):
        if key in base[0] and key in this[0]:
            xb = [r[key] for r in base]
            xt = [r[key] for r in this]
            ratios = [t / b for b, t in zip(xb, xt)]
            q = statistics.quantiles(ratios, n=4)   # at least 2 pairs
            print(f"  {key:<8} baseline {statistics.median(xb):.3f} s, this checkout {statistics.median(xt):.3f} s: "
                  f"this / baseline {statistics.median(ratios):.3f} (quartiles {q[0]:.3f}-{q[2]:.3f})")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--spp", type=int, default=1)
    ap.add_argument("--samples", type=int, default=160, help="TAO samples")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--dt", type=float, default=0.1, help="trace sampling distance for the fragment stage")
    ap.add_argument("--fresh-compile", action="store_true")
    ap.add_argument("--baseline", metavar="REV",
                    help="also time trace_object of git revision REV against this checkout, paired in this run")
    ap.add_argument("--no-fragments", action="store_true", help="skip the fragment stage")
    ap.add_argument("--fragment-band", type=int, default=0,
                    help="time fragments on every N-th pixel row and scale up (memory); 1 = all rows; "
                         "0 (default) = all rows when they fit in MemAvailable, else 8")
    args = ap.parse_args(argv)
    load_package()
    from motion_effects.bench import scenes
    import numba
    from motion_effects.tao import _numba
    from motion_effects.tao.kernel import trace_object

    try:
        from motion_effects.tao.fragments import make_fragments
    except ImportError:
        make_fragments = None
    if args.no_fragments:
        make_fragments = None

    snap = scenes.fig1_ball(width=args.width, height=args.height, spp=args.spp, tao_samples=args.samples)
    cam = snap.camera
    motion = snap.objects[0].motion
    threads = _numba.thread_count()
    print("machine:", machine())
    speed0 = baseline_seconds(), fresh_memory_seconds()
    print(f"numba threads {threads}, cache {_numba.CACHE_DIR}")
    print(f"scene: UV sphere, {motion.n_faces} triangles, {motion.n_vertices} vertices, {motion.n_samples} TAO "
          f"samples over frames {motion.times[0]:g}..{motion.times[-1]:g}, {cam.width}x{cam.height} at "
          f"{cam.samples} spp, window = all sampled time")
    form = "rigid: local mesh + one matrix per sample" if motion.is_rigid else "per-vertex positions per sample"
    print(f"TAO memory (motion.nbytes): {motion.nbytes() / 2**20:.2f} MiB, {form}   (paper Table 1: 12 MiB)")
    print(f"  stored per vertex instead (positions{' + normals' if motion.normals is not None else ''}, "
          f"(N_t, V, 3) float64): {motion.per_vertex_nbytes() / 2**20:.2f} MiB")

    if args.fresh_compile:
        print(f"numba compile from an empty cache (subprocess, tiny trace): {fresh_compile_seconds():.1f} s")
    t = time.perf_counter()
    stats = {}
    seg = trace_object(motion, cam, stats=stats, end_attributes=False)
    print(f"first call (numba compile or cache load + one trace): {time.perf_counter() - t:.2f} s; "
          f"its stages: setup {stats['time_setup']:.2f} s, kernel {stats['time_kernel']:.2f} s, "
          f"connectivity {stats['time_connect']:.2f} s, output {stats['time_output']:.2f} s; "
          f"{stats['tests']:,} tests, {stats['segments']:,} segments",
          flush=True)

    rows = {"setup": [], "kernel": [], "connectivity": [], "output": [], "trace total": [], "trace, + ends": [],
            "kernel, 1 thread": [], "fragments": [], "fragments min": []}
    cpu_kernel = []
    n_frag = None
    band = None
    frag_bytes = {}
    for _ in range(args.runs):
        # also with the segments' end barycentrics and depths (trace_object's default), which the
        # render engine leaves out
        seg = None
        t = time.perf_counter()
        trace_object(motion, cam)
        rows["trace, + ends"].append(time.perf_counter() - t)
        stats = {}
        t = time.perf_counter()
        seg = trace_object(motion, cam, stats=stats, end_attributes=False)
        total = time.perf_counter() - t
        rows["setup"].append(stats["time_setup"])
        rows["kernel"].append(stats["time_kernel"])
        rows["connectivity"].append(stats["time_connect"])
        rows["output"].append(stats["time_output"])
        rows["trace total"].append(total)
        cpu_kernel.append(stats["cpu_kernel"])
        # the same trace on one thread: its kernel stage is the rate of one core, with no sharing of
        # the machine's two between the tasks (and no thread of the tasks' copies waiting for the other)
        seg = None
        one = {}
        numba.set_num_threads(1)
        try:
            seg = trace_object(motion, cam, stats=one, end_attributes=False)
        finally:
            numba.set_num_threads(threads)
        rows["kernel, 1 thread"].append(one["time_kernel"])
        if make_fragments is not None:
            if band is None:
                band = args.fragment_band or (1 if fragments_fit(seg, args.dt) else 8)
            # every band-th pixel row (band > 1: when all fragments would not fit in memory), scaled
            # by the segment count
            row = seg.sample // (cam.width * cam.samples)
            sub = seg.take(row % band == 0) if band > 1 else seg
            scale = len(seg) / max(len(sub), 1)
            for key, attributes in (("fragments", None), ("fragments min", ())):
                t = time.perf_counter()
                frags = make_fragments(sub, [motion], cam, args.dt, attributes=attributes)
                rows[key].append((time.perf_counter() - t) * scale)
                n_frag = len(frags) * scale
                frag_bytes[key] = frags.nbytes() * scale
                del frags
            del sub
    print(f"\nmedians over {args.runs} runs (seconds); traced as the render engine does (end_attributes=False: "
          f"fragments compute their own barycentrics and depth); 'trace, + ends' is trace_object's default, "
          f"with bary0/bary1/depth0/depth1:")
    for name, vals in rows.items():
        if vals:
            print(f"  {name:<16} {statistics.median(vals):8.3f}   (min {min(vals):.3f}, max {max(vals):.3f})")
    print("  (output: each band task's segments copied into the result arrays, the first touch of their fresh "
          "pages; the kernel stage is the kernel proper)")
    if make_fragments is None:
        print("  fragments        (not run)")
    else:
        print("  (fragments: all attributes; fragments min: time, duration, bary, depth, visible only"
              + (f"; timed on every {band}th pixel row, scaled by segment count)" if band > 1 else "; whole image)"))
    kc = statistics.median(cpu_kernel)
    print(f"  kernel CPU       {kc:8.3f}   (process CPU seconds, all threads: less sensitive to a loaded machine)")
    k = statistics.median(rows["kernel"])
    print(f"\npixel-TVE tests      {stats['tests']:,} evaluated over {stats['tves']:,} TVEs with candidate pixels; "
          f"{stats['box_tests']:,} pixel samples in their screen boxes (the candidates of earlier versions: the "
          f"kernel now tests only each row's span of the hull of a TVE's six projected vertices)")
    k1 = statistics.median(rows["kernel, 1 thread"])
    for label, n in (("tests", stats["tests"]), ("box samples", stats["box_tests"])):
        print(f"{label + ' per second':<20} {n / k / 1e6:.1f} M total, {n / k / threads / 1e6:.1f} M per core by wall "
              f"time ({threads} threads; one pass); {n / kc / 1e6:.1f} M per CPU-second (by kernel CPU time); "
              f"{n / k1 / 1e6:.1f} M on one thread (kernel stage of a one-thread trace)")
    print(f"segments             {stats['segments']:,}   ({seg.nbytes() / 2**20:.1f} MiB), traces "
          f"{int(seg.trace.max()) + 1 if len(seg) else 0:,}")
    if n_frag is not None:
        print(f"fragments            {n_frag:,.0f} at dt = {args.dt:g}" + (" (scaled)" if band > 1 else "")
              + f": {frag_bytes['fragments'] / 2**30:.2f} GiB with all attributes, "
                f"{frag_bytes['fragments min'] / 2**30:.2f} GiB minimal")
    print("paper Table 1 (this case): 2.6 min on 8 cores at 2.8 GHz")
    print(f"machine speed before / after the runs (benchutil, medians of 5): numpy sort of 2M floats "
          f"{speed0[0] * 1e3:.1f} / {baseline_seconds() * 1e3:.1f} ms, first write to 256 MiB of fresh pages "
          f"{speed0[1] * 1e3:.1f} / {fresh_memory_seconds() * 1e3:.1f} ms")
    if args.baseline:
        baseline_ratio(args.baseline, args)


if __name__ == "__main__":
    main()
