"""Benchmark: each compiled shading and compositing pass against the numpy formula it replaced, on the
same random input in one process (effects/sorting.py, effects/shadowrays.py, effects/bsdf_kernels.py).

    .venv/bin/python bench/bench_shade_kernels.py [--n 2000000] [--runs 5]

Per pass: the median process CPU seconds (time.process_time, all threads) of --runs calls of the numpy
formula and of the compiled pass (after one warm-up call each: numba's cache load), their ratio, and
whether the results are equal (they must be: tests/test_sorting.py, test_shadows.py and
test_shade_compiled.py assert it).  n rows of random input: emitted fragments with about 1.4 per
pixel sample (the issue-18 ball's), fragments of one SHADE call sharing a 16-stratum sun, 3-channel
texture values, a dielectric's view and light cosines.  Prints the machine and the peak RSS.
Numbers are printed, never asserted.
"""
from __future__ import annotations

import argparse
import math
import resource
import statistics
import time

import numpy as np

from benchutil import load_package, machine  # noqa: E402  (this folder: run as python bench/bench_shade_kernels.py)


def _median_cpu(fn, runs):
    out = fn()
    ts = []
    for _ in range(runs):
        t0 = time.process_time()
        fn()
        ts.append(time.process_time() - t0)
    return statistics.median(ts), out


def _equal(a, b):
    if isinstance(a, tuple):
        return all(_equal(x, y) for x, y in zip(a, b))
    return bool(np.array_equal(a, b))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2_000_000)
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args(argv)
    load_package()
    from motion_effects.effects import bsdf, shadows
    from motion_effects.effects.bsdf import Principled
    from motion_effects.effects.shadowrays import sun_rays
    from motion_effects.effects.sorting import lex_order, share_counts, srgb_to_linear_inplace
    from motion_effects.effects.textures import srgb_to_linear

    n = args.n
    rng = np.random.default_rng(0)
    print("machine:", machine())
    print(f"n = {n:,} rows, median of {args.runs} runs, process CPU seconds")
    rows = []

    sample = rng.integers(0, int(n / 1.4), n).astype(np.int64)
    depth = rng.random(n) * 10.0
    rows.append(("composite order: lexsort((depth, sample))",
                 lambda: np.lexsort((depth, sample)), lambda: lex_order(sample, depth)))

    s_sample = rng.integers(0, n // 6, n).astype(np.int64)
    s_time = rng.random(n) * 2.0 + 28.0

    def share_numpy():
        order = np.lexsort((s_time, s_sample))
        s = s_sample[order]
        starts = np.flatnonzero(np.r_[True, s[1:] != s[:-1]])
        counts = np.diff(np.r_[starts, n])
        rank_sorted = np.arange(n) - np.repeat(starts, counts)
        per = np.repeat(-(-16 // counts), counts)
        rank = np.empty(n, np.int64)
        rank[order] = rank_sorted
        n_strata = np.empty(n, np.int64)
        n_strata[order] = per
        return n_strata, (rank * n_strata) % 16
    rows.append(("share_strata (16 strata)", share_numpy, lambda: share_counts(s_sample, s_time, 16)))

    tex = rng.random((n, 3))

    def srgb_new():
        out = tex.copy()
        srgb_to_linear_inplace(out, 3)
        return out
    rows.append(("sRGB decode (n, 3)", lambda: srgb_to_linear(tex), srgb_new))

    m_rays = max(1, n // 8)         # a shadow call's fragments, 2 strata each
    p = rng.normal(size=(m_rays, 3)) * 10.0
    ng = shadows._unit(rng.normal(size=(m_rays, 3)))
    off = rng.random(m_rays) * 1e-5
    keys = rng.integers(0, 2 ** 63, m_rays, dtype=np.uint64)
    strata = rng.integers(0, 16, (m_rays, 2))
    direction = (0.3, -0.2, -0.9)
    cos_max = math.cos(0.5 * 0.00918)
    axis1 = shadows._unit(-np.asarray(direction)[None, :])
    e1, e2 = shadows._frame(axis1)

    def rays_numpy():
        u = shadows.strata_points(strata, 4, keys)
        axis = shadows._unit(-np.broadcast_to(np.asarray(direction), (m_rays, 3)))
        dirs = shadows.cone_directions(axis, np.full(m_rays, cos_max), u)
        o, d, _, ok = shadows._float32_rays(p, ng, off, dirs, np.full(strata.shape, np.inf))
        return o, d, ok
    rows.append((f"soft sun rays ({m_rays:,} x 2)", rays_numpy,
                 lambda: sun_rays(p, ng, off, strata, 4, keys, shadows._stream(0), shadows._stream(1),
                                  axis1[0], e1[0], e2[0], cos_max)))

    mu = rng.random(n)
    base = rng.random((n, 3))
    cos_nl, cos_nh, cos_hv = rng.random(n) * 2 - 1, rng.random(n), rng.random(n)

    def principled(compiled):
        def run():
            bsdf.COMPILED = compiled
            b = Principled(mu, base, roughness=0.5, ior=1.5)
            f = b.direct(cos_nl, cos_nh, cos_hv)
            d, g = b.ambient_parts()
            bsdf.COMPILED = True
            return f, d, g
        return run
    rows.append(("Principled dielectric: set-up + direct + ambient", principled(False), principled(True)))

    print(f"{'pass':52s} {'numpy s':>9s} {'compiled s':>11s} {'ratio':>7s}  equal")
    for name, old, new in rows:
        t_old, r_old = _median_cpu(old, args.runs)
        t_new, r_new = _median_cpu(new, args.runs)
        print(f"{name:52s} {t_old:9.3f} {t_new:11.3f} {t_old / max(t_new, 1e-9):7.1f}  {_equal(r_old, r_new)}")
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20:.2f} GiB")


if __name__ == "__main__":
    main()
