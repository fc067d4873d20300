"""Benchmark: TAO trace error against run time as the sample count N_t grows (paper §4.1).

    .venv/bin/python bench/bench_tao_error.py [--width 96 --height 72] [--ref 4096] [--runs 3]

Two scenes: "ease", a cube turning half a revolution about the vertical axis over frames [0, 4] with
ease-in-out angular speed; "burst", a cube sliding at constant speed over [0, 4] (exact under linear
interpolation) that turns half a revolution only in [3, 4] (where adaptive placement should put its
samples).  For each N_t,
uniform and adaptive (tao.sampling), it prints the medians over --runs of the TAO build time (choosing
times + evaluating the motion + building MotionData), the kernel time (trace_object) and the fragment
time (make_fragments), and the error against a dense uniform reference of --ref samples:

    cover  mean |covered time - reference| per pixel (frames; covered = union of the pixel's segments)
    blur   mean |box-weighted blur - reference| per pixel of a Lambert-shaded image (visible fragments)

The reference is traced in bands of rows (memory), with the same pixel centres.  Printed, never asserted.
"""
from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np

if __package__:
    from .benchutil import load_package, machine
else:  # run as a script: python bench/<name>.py
    from benchutil import load_package, machine


T_END = 4.0
LIGHT = np.array([0.4, -1.0, 0.7]) / np.linalg.norm([0.4, -1.0, 0.7])
CUBE_V = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)])
# outward-wound triangles of the cube (vertex index = 4*(x>0) + 2*(y>0) + (z>0))
CUBE_F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                   [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])


SCENES = {
    "ease": "cube turning 180 deg about z over frames [0, 4], ease in-out angular speed",
    "burst": "cube sliding in x at constant speed over [0, 4], turning 180 deg (ease in-out) only in [3, 4]",
}
SCENE = "ease"


def _smooth(s):
    s = np.clip(s, 0.0, 1.0)
    return 3 * s * s - 2 * s ** 3


def positions_at(t):
    t = np.atleast_1d(np.asarray(t, dtype=np.float64))
    if SCENE == "ease":
        a = math.pi * _smooth(t / T_END)
        shift = np.zeros_like(t)
    else:
        a = math.pi * _smooth(t - 3.0)
        shift = 0.4 * (t - 2.0)
    c, s = np.cos(a), np.sin(a)
    p = np.empty((t.shape[0], 8, 3))
    p[:, :, 0] = c[:, None] * CUBE_V[:, 0] - s[:, None] * CUBE_V[:, 1] + shift[:, None]
    p[:, :, 1] = s[:, None] * CUBE_V[:, 0] + c[:, None] * CUBE_V[:, 1]
    p[:, :, 2] = CUBE_V[:, 2]
    return p


def build(times):
    from motion_effects.tao.motion import MotionData
    return MotionData("Cube", CUBE_F, times, positions_at(times))


def camera(width, height, rows=None):
    from motion_effects.tao.camera import Camera, look_at, perspective_frame
    m = look_at((0.0, -7.0, 2.5), (0.0, 0.0, 0.0))
    u0, v0, u1, v1 = perspective_frame(width, height, lens_mm=35.0)
    if rows is None:
        return Camera(m, width, height, (u0, v0, u1, v1))
    r0, r1 = rows
    return Camera(m, width, r1 - r0, (u0, v0 + r0 / height * (v1 - v0), u1, v0 + r1 / height * (v1 - v0)))


def covered_time(seg, n_pix):
    """Per pixel sample the length of the union of its segments' time ranges."""
    if len(seg) == 0:
        return np.zeros(n_pix)
    off = seg.sample.astype(np.float64) * (2.0 * T_END + 1.0)   # keeps samples' ranges disjoint
    a, b = seg.t0 + off, seg.t1 + off
    order = np.argsort(a, kind="stable")
    a, b, smp = a[order], b[order], seg.sample[order]
    reach = np.maximum.accumulate(b)
    prev = np.concatenate([[-np.inf], reach[:-1]])
    gain = np.maximum(0.0, b - np.maximum(a, prev))
    return np.bincount(smp, weights=gain, minlength=n_pix)


def blur_image(fr, n_pix):
    shade = np.clip(fr.normal @ LIGHT, 0.0, None) * (fr.facing > 0)
    w = fr.duration * shade * fr.visible
    return np.bincount(fr.sample, weights=w, minlength=n_pix) / T_END


def trace(motion, cam, dt):
    from motion_effects.tao.fragments import make_fragments
    from motion_effects.tao.kernel import trace_object
    t0 = time.perf_counter()
    seg = trace_object(motion, cam, 0, [(0.0, T_END)])
    t1 = time.perf_counter()
    fr = make_fragments(seg, [motion], cam, dt, windows=[[(0.0, T_END)]])
    t2 = time.perf_counter()
    return seg, fr, t1 - t0, t2 - t1


def reference(width, height, n_ref, dt, band):
    from motion_effects.tao.sampling import uniform_times
    motion = build(uniform_times([(0.0, T_END)], n_ref))
    cover, blur = [], []
    t0 = time.perf_counter()
    n_seg = 0
    for r0 in range(0, height, band):
        r1 = min(height, r0 + band)
        cam = camera(width, height, (r0, r1))
        seg, fr, _, _ = trace(motion, cam, dt)
        n_seg += len(seg)
        cover.append(covered_time(seg, cam.n_pixel_samples))
        blur.append(blur_image(fr, cam.n_pixel_samples))
        del seg, fr
    return np.concatenate(cover), np.concatenate(blur), time.perf_counter() - t0, n_seg


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=96)
    ap.add_argument("--height", type=int, default=72)
    ap.add_argument("--ref", type=int, default=4096)
    ap.add_argument("--band", type=int, default=8, help="rows per reference band")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--dt", type=float, default=T_END / 256)
    ap.add_argument("--counts", default="4,8,16,32,64,128,256")
    ap.add_argument("--scenes", default="ease,burst", help="comma list of: " + ", ".join(SCENES))
    args = ap.parse_args(argv)
    load_package()
    from motion_effects.tao._numba import thread_count
    print("machine:", machine(), f"numba threads {thread_count()}")
    for name in args.scenes.split(","):
        run_scene(name, args)


def run_scene(name, args):
    global SCENE
    if name not in SCENES:
        raise SystemExit(f"unknown scene {name!r}; choose from {', '.join(SCENES)}")
    SCENE = name
    from motion_effects.tao.sampling import adaptive_times, uniform_times

    print(f"\nscene {name}: {SCENES[name]}, "
          f"{args.width}x{args.height}, 1 spp, dt {args.dt:g}; reference: {args.ref} uniform samples")
    cam = camera(args.width, args.height)
    n_pix = cam.n_pixel_samples
    trace(build(uniform_times([(0.0, T_END)], 8)), cam, args.dt)          # warm-up: numba cache
    ref_cover, ref_blur, t_ref, n_ref_seg = reference(args.width, args.height, args.ref, args.dt, args.band)
    print(f"reference: {n_ref_seg} segments in {t_ref:.2f} s; mean covered time {ref_cover.mean():.4f} frames, "
          f"mean blur {ref_blur.mean():.4f}")
    print(f"{'mode':9s} {'N_t':>4s} {'build s':>9s} {'kernel s':>9s} {'frags s':>9s} {'segments':>9s} "
          f"{'fragments':>10s} {'cover err':>10s} {'blur err':>10s}")

    def uniform(n):
        times = uniform_times([(0.0, T_END)], n)
        return build(times)

    def adaptive(n):
        # budget n: start from n/2 candidates, refine where the turn exceeds 0.5 deg, largest first
        times = adaptive_times([(0.0, T_END)], positions_at, n_candidates=max(3, n // 2),
                               coarsen_deg=0.25, refine_deg=0.5, max_samples=n)
        return build(times)

    for n in [int(x) for x in args.counts.split(",")]:
        for mode, make in (("uniform", uniform), ("adaptive", adaptive)):
            tb, tk, tf = [], [], []
            for _ in range(args.runs):
                a = time.perf_counter()
                motion = make(n)
                tb.append(time.perf_counter() - a)
                seg, fr, k, f = trace(motion, cam, args.dt)
                tk.append(k)
                tf.append(f)
            cover = covered_time(seg, n_pix)
            blur = blur_image(fr, n_pix)
            print(f"{mode:9s} {motion.n_samples:4d} {statistics.median(tb):9.4f} {statistics.median(tk):9.4f} "
                  f"{statistics.median(tf):9.4f} {len(seg):9d} {len(fr):10d} {np.abs(cover - ref_cover).mean():10.3e} "
                  f"{np.abs(blur - ref_blur).mean():10.3e}")


if __name__ == "__main__":
    main()
