"""The accuracy report: error against run time, ours beside Cycles and the paper; cost per scene; the
stiff and extreme cases, all measured in this run.

    bash bench/run_report.sh                    # the one command (sets up .venv, then runs this)
    .venv/bin/python bench/accuracy.py [--quick] [--out docs]

Writes docs/ACCURACY.md (tables), docs/accuracy_checker.png and docs/accuracy_ball.png (error vs
seconds, log-log) and docs/accuracy_results.json (every number).  Cycles runs through bpy in this
same process (scene.render.engine = 'CYCLES', CPU); both renderers are given the same scene from
bench/scenes.py (same camera, frame, box window, emission colours, box pixel filter).

Times are medians of several runs on a shared 2-core machine; a fixed numpy baseline is measured at
the start and the end so the reader can tell a slow machine from a slow renderer.  Nothing here is
asserted: the numbers are printed and written.
"""
from __future__ import annotations

import argparse
import json
import math
import pathlib
import statistics
import tempfile
import time

import numpy as np

if __package__:
    from .benchutil import ROOT, baseline_seconds, load_package, machine
else:  # run as a script: python bench/<name>.py
    from benchutil import ROOT, baseline_seconds, load_package, machine


def rmse(a, b) -> float:
    return float(np.sqrt(np.mean((np.asarray(a, float) - np.asarray(b, float)) ** 2)))


def _count(stats, name):
    """A count from render() stats ('n_<name>'; older versions used '<name>' for it)."""
    v = stats.get("n_" + name)
    if v is None and isinstance(stats.get(name), int):
        v = stats[name]
    return v


def log(*args):
    print(*args, flush=True)


# -- our engine -------------------------------------------------------------------------------------

def banded_render(snap, band_rows: int | None = None):
    """render() over bands of rows (same pixels and filter, one sub-camera per band) to bound memory
    on dense settings; returns (combined RGB (H, W, 3) float64, seconds, summed stats)."""
    from motion_effects.effects.render import render
    from motion_effects.tao.camera import Camera

    cam = snap.camera
    h = cam.height
    band_rows = h if band_rows is None else max(1, min(h, band_rows))
    rows, secs, stats_all = [], 0.0, {}
    u0, v0, u1, v1 = cam.frame
    for r0 in range(0, h, band_rows):
        r1 = min(h, r0 + band_rows)
        sub = Camera(cam.matrix_world, cam.width, r1 - r0,
                     (u0, v0 + r0 / h * (v1 - v0), u1, v0 + r1 / h * (v1 - v0)), projection=cam.projection,
                     clip_start=cam.clip_start, clip_end=cam.clip_end, samples=cam.samples, seed=cam.seed + r0)
        snap.camera = sub
        st = {}
        t0 = time.perf_counter()
        out = render(snap, stats=st, dtype=np.float64)
        secs += time.perf_counter() - t0
        rows.append(out["Combined"][:, :, :3])
        for k, v in st.items():
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                stats_all[k] = stats_all.get(k, 0) + v
    snap.camera = cam
    return np.concatenate(rows, axis=0), secs, stats_all


def _banded_stats(snap, band_rows):
    return banded_render(snap, band_rows)


def timed_ours(make_snap, runs: int, band_rows=None):
    """Median seconds over `runs` renders of fresh snapshots; image and stats of the last."""
    ts = []
    img = st = None
    for _ in range(runs):
        snap = make_snap()
        img, sec, st = banded_render(snap, band_rows)
        ts.append(sec)
    return img, statistics.median(ts), ts, st


# -- Cycles -----------------------------------------------------------------------------------------

def cycles_series(sc, width, height, spps, runs, tmp, ref=None):
    """Cycles at each spp: median seconds over `runs` renders (different seeds), RMSE of each run
    against ref (mean over runs), and the per-pixel noise variance estimated from two seeds."""
    from motion_effects.bench import scenes as S

    scene = S.build_bpy_comparison(sc, width, height)
    motion_err = S.check_bpy_motion(sc, scene)
    S.render_cycles(scene, 1, str(pathlib.Path(tmp) / "warm.exr"))     # kernel load, BVH code paths
    out = []
    imgs = {}
    for spp in spps:
        ts, errs, shots = [], [], []
        for r in range(runs):
            img, sec = S.render_cycles(scene, spp, str(pathlib.Path(tmp) / f"c{spp}_{r}.exr"), seed=17 + r)
            ts.append(sec)
            shots.append(img)
            if ref is not None:
                errs.append(rmse(img, ref))
        var = None
        if len(shots) >= 2:
            # E[(a - b)^2] / 2 = per-pixel variance of one render at this spp
            var = float(np.mean((shots[0] - shots[1]) ** 2) / 2.0)
        imgs[spp] = shots
        out.append({"spp": spp, "seconds": statistics.median(ts), "runs": ts,
                    "rmse": float(np.mean(errs)) if errs else None, "noise_rms": math.sqrt(var) if var else None})
        log(f"  cycles {spp:5d} spp  {statistics.median(ts):7.3f} s" +
            (f"  rmse {out[-1]['rmse']:.3e}" if errs else "") +
            (f"  noise {out[-1]['noise_rms']:.3e}" if var else ""))
    return out, imgs, motion_err


def error_at_time(series, t):
    """Log-log interpolation of (seconds, rmse) points at time t (clamped to the measured range)."""
    pts = sorted((p["seconds"], p["rmse"]) for p in series if p.get("rmse"))
    if not pts:
        return None
    ts = np.log([p[0] for p in pts])
    es = np.log([p[1] for p in pts])
    x = math.log(t)
    if x <= ts[0]:
        return float(math.exp(es[0]))
    if x >= ts[-1]:
        return float(math.exp(es[-1]))
    return float(math.exp(np.interp(x, ts, es)))


def time_at_error(series, e):
    """Log-log interpolation of the seconds at which a series reaches error e; None when its
    measured range never gets that low (or starts below it)."""
    pts = sorted((p["rmse"], p["seconds"]) for p in series if p.get("rmse"))
    if not pts or not (pts[0][0] <= e <= pts[-1][0]):
        return None
    return float(math.exp(np.interp(math.log(e), np.log([p[0] for p in pts]), np.log([p[1] for p in pts]))))


def best_within(series, t):
    """Smallest error among configurations that took at most t seconds."""
    ok = [p for p in series if p["seconds"] <= t and p.get("rmse") is not None]
    return min(ok, key=lambda p: p["rmse"]) if ok else None


# -- comparison scenes --------------------------------------------------------------------------------

def _our_series(sc, w, h, groups, runs, ref, band_rows=None):
    """Our engine over configuration groups [(label, [(spp, N_t, dt), ...])]: median seconds, RMSE."""
    from motion_effects.bench import scenes as S
    ours = []
    for label, configs in groups:
        for spp, nt, dt in configs:
            img, sec, rs, st = timed_ours(lambda: S.comparison_snapshot(sc, w, h, spp=spp, tao_samples=nt, dt=dt),
                                          runs, band_rows)
            e = rmse(img, ref)
            ours.append({"group": label, "spp": spp, "dt": dt, "tao_samples": nt, "seconds": sec, "runs": rs,
                         "rmse": e, "segments": _count(st, "segments"), "fragments": _count(st, "fragments")})
            log(f"  ours [{label}] spp {spp:3d} dt {dt:6.4f} N_t {nt:3d}  {sec:7.3f} s  rmse {e:.3e}  "
                f"segments {_count(st, 'segments')}  fragments {_count(st, 'fragments')}")
    return ours


def run_analytic(kind, cfg, tmp):
    """The square / checker: ours and Cycles against the exact box-filtered, box-shuttered image."""
    from motion_effects.bench import scenes as S
    w, h = cfg["checker_res"]
    sc = S.COMPARISONS[kind]()
    ref = S.checker_reference(sc, w, h)
    log(f"{kind} {w}x{h}: box window {sc.window}, analytic reference")
    ours = _our_series(sc, w, h, cfg[f"{kind}_ours"], cfg["runs"], ref)
    cyc, _, motion_err = cycles_series(sc, w, h, cfg["cycles_spp"], cfg["cycles_runs"], tmp, ref)
    conv = cyc[-1]
    return {"kind": kind, "width": w, "height": h, "window": sc.window, "ours": ours, "cycles": cyc,
            "bpy_motion_max_error": motion_err, "reference": "analytic (exact pixel-area x window integral)",
            "converged_cycles_rmse": conv["rmse"], "converged_cycles_noise": conv["noise_rms"],
            "converged_cycles_spp": conv["spp"]}


def run_ball(cfg, tmp):
    """The ball against converged Cycles (an independent seed at cfg['ball_ref_spp']): both the TAO's
    chord error and the visibility at the two objects' boundaries are then measured, not
    assumed away; the reference's own noise is estimated and printed."""
    from motion_effects.bench import scenes as S
    w, h = cfg["ball_res"]
    sc = S.ball_comparison()
    ref_spp = cfg["ball_ref_spp"]
    log(f"ball {w}x{h}: box window {sc.window}; reference: Cycles at {ref_spp} spp (own seed)")
    scene = S.build_bpy_comparison(sc, w, h)
    t0 = time.perf_counter()
    ref, _ = S.render_cycles(scene, ref_spp, str(pathlib.Path(tmp) / "ball_ref.exr"), seed=1000)
    t_ref = time.perf_counter() - t0
    log(f"  reference in {t_ref:.1f} s")
    ours = _our_series(sc, w, h, cfg["ball_ours"], cfg["runs"], ref, cfg["band_rows"])
    cyc, _, motion_err = cycles_series(sc, w, h, cfg["cycles_spp_ball"], cfg["cycles_runs"], tmp, ref)
    # noise of the reference itself: one render's variance at n spp scales as 1/n
    big = cyc[-1]
    ref_noise = big["noise_rms"] * math.sqrt(big["spp"] / ref_spp) if big.get("noise_rms") else None
    if ref_noise:
        log(f"  reference noise (from two {big['spp']}-spp seeds, scaled): {ref_noise:.2e}")
    return {"kind": "ball", "width": w, "height": h, "window": sc.window, "ours": ours, "cycles": cyc,
            "bpy_motion_max_error": motion_err, "reference": f"Cycles at {ref_spp} spp (independent seed)",
            "reference_seconds": t_ref, "reference_noise": ref_noise,
            "converged_cycles_rmse": big["rmse"], "converged_cycles_noise": big["noise_rms"],
            "converged_cycles_spp": big["spp"]}


# -- cost scenes ----------------------------------------------------------------------------------------

def run_costs(cfg, tmp):
    from motion_effects.bench import scenes as S
    tex = S.checker_texture(str(pathlib.Path(tmp) / "checker.png"))
    jobs = [
        ("fig5_checker_spot", "Fig. 5 checker square + spot light, box blur",
         lambda: S.fig5_checker_spot(*cfg["cost_res"], texture=tex), 3),
        ("fig1_ball_1280", "Fig. 1/6 ball (Table 1 row), speed lines + instant, N_t 160, dt 0.1" +
         (f", in bands of {cfg['ball1280_bands']} rows (memory)" if cfg.get("ball1280_bands") else ""),
         lambda: S.fig1_ball(*cfg["ball1280_res"], 1, 160, 0.1), 1 if cfg.get("ball1280_bands") else cfg["runs"]),
        ("fig8_rod", "Fig. 8 rod: ramp blur; time shift + strobe", lambda: S.fig8_rod(*cfg["cost_res"]), 3),
        ("fig7_bounce", "Fig. 7 bouncing ball, reference-time blur", lambda: S.fig7_bounce(*cfg["cost_res"]), 3),
        ("wave_37k", "deforming wave mesh ~37k tris, N_t 60, box blur 1 frame",
         lambda: S.wave_mesh(37_000, *cfg["wave_res"], 1, 60, 0.1), cfg["big_runs"]),
        ("wave_122k", "deforming wave mesh ~122k tris, N_t 60, box blur 1 frame",
         lambda: S.wave_mesh(122_000, *cfg["wave_res"], 1, 60, 0.1), cfg["big_runs"]),
    ]
    if cfg["fox"] and pathlib.Path(S.FOX_PATH).exists():
        t0 = time.perf_counter()
        fox = S.fox_run(*cfg["cost_res"])
        t_read = time.perf_counter() - t0
        jobs.insert(4, ("fox_run", f"Fox running (skinned, read by bpy in {t_read:.1f} s), speed lines + instant",
                        lambda: fox, 3))
    out = []
    from motion_effects.effects.render import render
    for key, label, make, runs in jobs:
        per = []
        snap = None
        bands = cfg.get("ball1280_bands") if key == "fig1_ball_1280" else None
        for _ in range(runs):
            snap = make()
            st = {}
            t0 = time.perf_counter()
            if bands:
                # the full frame's segments and fragments would not fit beside the other users' memory:
                # the same pixels in bands of rows, stage seconds and counts summed over the bands
                _, _, st = _banded_stats(snap, bands)
            else:
                render(snap, stats=st)
            st["wall"] = time.perf_counter() - t0
            per.append(st)
        stages = {}
        for k in ("kernel", "fragments", "shading", "instant", "compositing", "filter", "total", "wall"):
            vals = [p.get(k, 0.0) for p in per]
            stages[k] = statistics.median(vals)
        for k in per[-1]:
            if k.startswith("effect:"):
                stages[k] = statistics.median([p.get(k, 0.0) for p in per])
        mib = sum(o.motion.nbytes() for o in snap.objects) / 2 ** 20
        per_vertex_mib = sum(o.motion.per_vertex_nbytes() for o in snap.objects) / 2 ** 20
        tris = sum(o.motion.n_faces for o in snap.objects)
        nts = [o.motion.n_samples for o in snap.objects]
        row = {"key": key, "label": label, "width": snap.camera.width, "height": snap.camera.height,
               "spp": snap.camera.samples, "tris": tris, "tao_samples": max(nts), "dt": snap.settings.dt,
               "tao_mib": mib, "tao_per_vertex_mib": per_vertex_mib, "segments": _count(per[-1], "segments"),
               "fragments": _count(per[-1], "fragments"),
               "emitted": _count(per[-1], "emitted"), "stages": stages, "runs": [p["total"] for p in per]}
        out.append(row)
        log(f"  {key:18s} {row['width']}x{row['height']} {row['spp']} spp, {tris} tris, N_t {max(nts)}: "
            f"total {stages['total']:.2f} s (kernel {stages['kernel']:.2f}, fragments {stages['fragments']:.2f}), "
            f"TAO {mib:.2f} MiB, {row['segments']} segments, {row['fragments']} fragments")
    return out


# -- stiff and extreme cases ------------------------------------------------------------------------------

SQUARE = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]])
SQUARE_FACES = np.array([[0, 1, 2], [0, 2, 3]])


def _pixel_camera(u, v, origin=(0.0, 0.0, 0.0), **kw):
    from motion_effects.tao.camera import Camera
    m = np.eye(4)
    m[:3, 3] = origin
    h = 0.25
    return Camera(m, 1, 1, (u - h, v - h, u + h, v + h), **kw)


def _grid_camera(n, half=1.0, **kw):
    from motion_effects.tao.camera import Camera
    return Camera(np.eye(4), n, n, (-half, -half, half, half), **kw)


def _square_motion(offsets, times, z=-5.0, name="square", base=SQUARE):
    from motion_effects.tao.motion import MotionData
    pos = np.stack([base + np.array([0.0, 0.0, z]) + np.asarray(o, float) for o in offsets])
    return MotionData(name, SQUARE_FACES, np.asarray(times, float), pos)


def _intervals(seg, sample=0):
    out = {}
    m = seg.sample == sample
    for tid in np.unique(seg.trace[m]):
        k = m & (seg.trace == tid)
        out[int(tid)] = (float(seg.t0[k].min()), float(seg.t1[k].max()), float(np.sum(seg.t1[k] - seg.t0[k])))
    return sorted(out.values())


def _coverage(seg, n):
    return np.bincount(seg.sample, weights=seg.t1 - seg.t0, minlength=n)


def _nonfinite(seg) -> int:
    return int(sum(np.count_nonzero(~np.isfinite(getattr(seg, f)))
                   for f in ("t0", "t1", "tau0", "tau1", "depth0", "depth1", "bary0", "bary1")))


def _fan_grid(n_cells, spacing, z=-5.0, offset=(0.0, 0.0)):
    k = np.arange(n_cells + 1) - n_cells / 2
    xs, ys = np.meshgrid(k * spacing + offset[0], k * spacing + offset[1], indexing="xy")
    verts = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)], axis=1)
    faces = []
    w = n_cells + 1
    for r in range(n_cells):
        for c in range(n_cells):
            a, b, cc, d = r * w + c, r * w + c + 1, (r + 1) * w + c + 1, (r + 1) * w + c
            faces += [[a, b, cc], [a, cc, d]] if (r + c) % 2 else [[a, b, d], [b, cc, d]]
    return verts, np.array(faces)


def sliding_square_render(extra_objects=(), spp=1, dt=0.25):
    """The sliding square of tests/test_render.py through render(): 2 x 2, +x at 1 unit/frame in its
    own plane, orthographic head-on camera, box blur over [3, 7]; returns (out, expected alpha (8, 8))."""
    from motion_effects.effects.render import render
    from motion_effects.effects.scene import EffectInstance, Material, ObjectSnapshot, RenderSettings, SceneSnapshot
    from motion_effects.tao.camera import Camera, look_at, ortho_frame
    from motion_effects.tao.motion import MotionData
    times = np.arange(0.0, 10.5, 1.0)
    base = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    pos = np.stack([base + [t - 5.0, 0, 0] for t in times])
    objs = []
    colors = [(2.0, 1.0, 0.5)] + [c for c in extra_objects]
    for k, col in enumerate(colors):
        m = MotionData(f"slider{k}", np.array([[0, 1, 2], [0, 2, 3]]), times, pos)
        blur = EffectInstance("MOTION_BLUR", window_past=2.0, window_future=2.0, params={"weight": "BOX"})
        objs.append(ObjectSnapshot(f"slider{k}", m, material=Material(emission=col, emission_only=True),
                                   effects=[blur]))
    cam = Camera(look_at((0, 0, 10), (0, 0, 0), up=(0, 1, 0)), 8, 8, ortho_frame(8, 8, 8.0),
                 projection="ORTHO", samples=spp)
    snap = SceneSnapshot(cam, objs, settings=RenderSettings(frame=5.0, dt=dt, filter="BOX", transparent=True))
    out = render(snap, dtype=np.float64)
    expect = np.zeros((8, 8))
    for col in range(8):
        cx = col - 3.5
        lo, hi = max(cx + 4.0, 3.0), min(cx + 6.0, 7.0)
        expect[3:5, col] = max(hi - lo, 0.0) / 4.0
    return out, expect


def stiff_cases():
    """Each case: (name, what is expected, measured, tolerance, covered by)."""
    from motion_effects.tao.camera import Camera
    from motion_effects.tao.kernel import trace_object
    from motion_effects.tao.motion import MotionData
    rows = []

    def add(name, expected, measured, tol, tests, seconds):
        rows.append({"case": name, "expected": expected, "measured": float(measured), "tolerance": tol,
                     "verdict": "pass" if measured <= tol else "FAIL", "tests": tests, "seconds": seconds})
        log(f"  {name:38s} measured {measured:.3e} (tol {tol:.0e}) {rows[-1]['verdict']}  {seconds:.3f} s")

    def timed(fn):
        t0 = time.perf_counter()
        r = fn()
        return r, time.perf_counter() - t0

    # static
    def static():
        m = _square_motion([(0, 0, 0)], [3.0])
        seg = trace_object(m, _pixel_camera(0.05, 0.03), windows=[(2.0, 7.5)])
        return abs(float(np.sum(seg.t1 - seg.t0)) - 5.5) + abs(len(seg) - 1)
    r, s = timed(static)
    add("static object", "covered for the whole window [2, 7.5]: 5.5 frames, one segment", r, 0.0,
        "test_kernel.py::test_static_square_whole_window", s)

    # sliding in plane (render level)
    def sliding():
        out, expect = sliding_square_render()
        return float(np.abs(out["Combined"][:, :, 3] - expect).max())
    r, s = timed(sliding)
    add("sliding in its own plane", "box blur alpha = (time inside) / window per pixel", r, 1e-9,
        "test_render.py::test_box_blur_of_sliding_square_is_time_inside_over_window, test_effects.py", s)

    # shared-edge ties
    def ties():
        cam = _grid_camera(16, half=1.0)
        spacing = 1.25
        verts, faces = _fan_grid(14, spacing, offset=(-5 * 0.0625, -5 * 0.0625))
        pos = np.stack([verts, verts + [spacing, 0.0, 0.0], verts + [spacing, spacing, 0.0]])
        worst = 0.0
        for p, times in ((verts[None], [0.0]), (pos, [0.0, 1.0, 2.0])):
            m = MotionData("lattice", faces, times, p)
            seg = trace_object(m, cam, windows=[(0.0, 2.0)])
            worst = max(worst, float(np.abs(_coverage(seg, cam.n_pixel_samples) - 2.0).max()), _nonfinite(seg))
        return worst
    r, s = timed(ties)
    add("shared-edge / shared-vertex ties", "every ray on a vertex or edge claimed by exactly one face: "
        "covered time = window (2.0), static and moving", r, 0.0,
        "test_kernel_stiff.py::test_lattice_of_rays_on_vertices_and_edges_claimed_once", s)

    # edge-on
    def edge_on():
        base = np.array([[-1.0, 0.0, 1.0], [1.0, 0.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 0.0, -1.0]])
        bad = 0
        for offs in ([(0, 0, 0)], [(0, 0, 0), (0.5, 0, -2)]):
            m = _square_motion(offs, [0.0, 1.0][:len(offs)], base=base)
            for u in (0.0, 0.125, -0.1, 0.15):
                seg = trace_object(m, _pixel_camera(u, 0.0), windows=[(0.0, 1.0)])
                bad += len(seg) + _nonfinite(seg)
        return bad
    r, s = timed(edge_on)
    add("edge-on (ray in the face's plane)", "no hit, no NaN (segments + NaNs = 0)", r, 0.0,
        "test_kernel_stiff.py::test_square_seen_edge_on_no_hit_no_nan", s)

    # grazing
    def grazing():
        m = _square_motion([(0, 0, 0), (2, -2, 0)], [0.0, 1.0])
        seg = trace_object(m, _pixel_camera(0.4, 0.0))
        e = abs(float(np.sum(seg.t1 - seg.t0))) + _nonfinite(seg)
        seg = trace_object(m, _pixel_camera(0.375, -0.0625))
        (t0, t1, _), = _intervals(seg)
        return e + max(abs(t0 - 0.4375), abs(t1 - 0.65625))
    r, s = timed(grazing)
    add("grazing (corner touches the ray)", "touch for an instant: 0 covered time; just inside: [0.4375, 0.65625]",
        r, 1e-15, "test_kernel_stiff.py::test_grazing_corner_touches_ray_for_an_instant", s)

    # toward the camera
    def toward():
        m = _square_motion([(0, 0, 0), (0, 0, 2)], [0.0, 1.0])
        seg = trace_object(m, _pixel_camera(0.25, 0.0))
        (t0, t1, _), = _intervals(seg)
        return max(abs(t0 - 0.5), abs(t1 - 1.0), abs(seg.depth0[np.argmin(seg.t0)] - 4.0))
    r, s = timed(toward)
    add("motion toward the camera", "enters at t = 0.5 at depth 4 (perspective)", r, 1e-14,
        "test_kernel.py::test_motion_toward_camera", s)

    # fast rotation, coarse sampling
    def rotation():
        pos = np.stack([SQUARE + [0, 0, -5.0], -SQUARE + [0, 0, -5.0]])
        m = MotionData("spin", SQUARE_FACES, [0.0, 1.0], pos)
        iv = _intervals(trace_object(m, _pixel_camera(0.1, 0.05)))
        e = abs(iv[0][0]) + abs(iv[0][1] - 0.25) + abs(iv[1][0] - 0.75) + abs(iv[1][1] - 1.0)
        seg = trace_object(m, _pixel_camera(0.0, 0.0))
        return e + abs(float(np.sum(seg.t1 - seg.t0)) - 1.0) + _nonfinite(seg)
    r, s = timed(rotation)
    add("180 deg rotation in one TAO interval", "inside for |1 - 2t| >= 0.5: [0, 0.25] and [0.75, 1]; "
        "centre ray (double root at 1/2) covered throughout", r, 1e-15,
        "test_kernel_stiff.py::test_rotation_180_in_plane_in_one_interval", s)

    # 2^27
    def big():
        off = np.array([2.0 ** 27, -(2.0 ** 27), 2.0 ** 27])
        worst = 0.0
        for offs, ray, expect in [([(0, 0, 0), (4, 0, 0)], (0.3, 0.06), (0.125, 0.625)),
                                  ([(0, 0, 0), (0, 0, 2)], (0.25, 0.0), (0.5, 1.0))]:
            pos = np.stack([SQUARE + [0.0, 0.0, -5.0] + np.asarray(o, float) + off for o in offs])
            m = MotionData("far", SQUARE_FACES, [0.0, 1.0], pos)
            (t0, t1, _), = _intervals(trace_object(m, _pixel_camera(*ray, origin=off)))
            worst = max(worst, abs(t0 - expect[0]), abs(t1 - expect[1]))
        return worst
    r, s = timed(big)
    add("coordinates near 2^27", "same trace times as at the origin (camera-relative float64)", r, 1e-7,
        "test_kernel_stiff.py::test_translated_by_2_pow_27_same_answers", s)

    # a million tiny steps
    def tiny():
        n = 1_000_000
        times = np.arange(n + 1) / n
        pos = SQUARE[None] + np.array([0.0, 0.0, -5.0]) + (4.0 * times)[:, None, None] * np.array([1.0, 0.0, 0.0])
        m = MotionData("fine", SQUARE_FACES, times, pos)
        seg = trace_object(m, _pixel_camera(0.3, 0.06))
        k = np.argsort(seg.t0, kind="stable")
        gaps = int(np.count_nonzero(seg.t1[k[:-1]] != seg.t0[k[1:]]))
        return gaps + abs(float(np.sum(seg.t1 - seg.t0)) - 0.5)
    r, s = timed(tiny)
    add("10^6 tiny TAO intervals", "segments abut bit-exactly (0 gaps), total 0.5 frames", r, 1e-12,
        "test_kernel_stiff.py::test_million_tiny_intervals_abut_exactly", s)

    # coincident objects (render level)
    def coincident():
        out, expect = sliding_square_render(extra_objects=[(0.1, 0.9, 0.3)])
        a = out["Combined"][:, :, 3]
        rgb = out["Combined"][:, :, :3]
        return max(float(np.abs(a - expect).max()),
                   float(np.abs(rgb - expect[:, :, None] * np.array([2.0, 1.0, 0.5])).max()))
    r, s = timed(coincident)
    add("coincident objects", "two identical objects: alpha = one object's box blur (not doubled), "
        "colour of the lower object index (tie rule)", r, 1e-9,
        "test_stiff_report.py::test_coincident_objects_count_once", s)

    # crossing the camera plane
    def wall():
        tri = np.array([[1.0, -100.0, -100.0], [1.0, 100.0, -100.0], [1.0, 0.0, 100.0]])
        m = MotionData("wall", [[0, 1, 2]], [0.0], tri[None])
        cam = Camera(np.eye(4), 16, 4, (-2.0, -0.5, 2.0, 0.5), clip_start=1.0)
        seg = trace_object(m, cam, windows=[(0.0, 1.0)])
        u = cam.sample_directions()[:, 0]
        hit = np.zeros(cam.n_pixel_samples, bool)
        hit[seg.sample] = True
        e = float(np.count_nonzero(hit != ((u > 0) & (1.0 / np.maximum(u, 1e-300) > 1.0))))
        e += float(np.abs(seg.depth0 - 1.0 / u[seg.sample]).max() / 1.0)
        m = MotionData("wall", [[0, 1, 2]], [0.0, 1.0], np.stack([tri, tri + [2.0, 0.0, 0.0]]))
        (t0, t1, _), = _intervals(trace_object(m, _pixel_camera(1.5, 0.0, clip_start=1.0)))
        return e + abs(t0 - 0.25) + abs(t1 - 1.0)
    r, s = timed(wall)
    add("crossing the camera plane", "nothing behind the eye or nearer than clip_start; moving wall "
        "reaches the near plane at t = 0.25", r, 1e-12, "test_kernel_stiff.py::test_triangle_crossing_the_camera_plane", s)

    # degenerate faces
    def degenerate():
        verts = np.array([[-1.0, -1.0, -5.0], [1.0, -1.0, -5.0], [1.0, 1.0, -5.0], [0.0, 0.0, -5.0], [3.0, 3.0, -5.0]])
        faces = np.array([[0, 1, 2], [0, 0, 1], [0, 3, 2], [1, 1, 1], [0, 2, 4]])
        v1 = verts.copy()
        v1[2] = v1[0]
        m = MotionData("degenerate", faces, [0.0, 1.0], np.stack([verts, v1]))
        seg = trace_object(m, _grid_camera(9, half=0.4))
        return _nonfinite(seg) + int(np.count_nonzero(seg.face != 0)) + int(np.count_nonzero(seg.t1 < seg.t0))
    r, s = timed(degenerate)
    add("degenerate faces", "repeated-vertex, collinear and collapsing faces: no NaN, no hit on a "
        "zero-area face (count of violations)", r, 0.0, "test_kernel_stiff.py::test_degenerate_faces_no_crash_no_nan", s)

    # extremely fast motion
    def fast():
        r_, _ = fast_motion_coverage()
        return r_
    r, s = timed(fast)
    add("extremely fast motion (~460 px per TAO interval)", "each pixel on the path covered for exactly "
        "width / speed = 2/36 frame", r, 1e-12, "test_stiff_report.py::test_extremely_fast_motion_exact_coverage", s)
    return rows


def fast_motion_coverage(width=1024):
    """A 2 x 2 square at depth 5 crossing 36 units (~920 pixels) in two TAO intervals, seen by one row
    of `width` pixels spanning 40 units: max |covered time - 2/36| over the pixels whose centre the
    whole square passes (|x| <= 17), and the covered times."""
    from motion_effects.tao.camera import Camera
    from motion_effects.tao.kernel import trace_object
    from motion_effects.tao.motion import MotionData
    times = np.array([0.0, 0.5, 1.0])
    pos = np.stack([SQUARE + [-18.0 + 36.0 * t, 0.0, -5.0] for t in times])
    m = MotionData("fast", SQUARE_FACES, times, pos)
    cam = Camera(np.eye(4), width, 1, (-4.0, -4.0 / width, 4.0, 4.0 / width))
    seg = trace_object(m, cam, windows=[(0.0, 1.0)])
    cov = _coverage(seg, cam.n_pixel_samples)
    x = cam.sample_directions()[:, 0] * 5.0
    inner = np.abs(x) <= 17.0
    return float(np.abs(cov[inner] - 2.0 / 36.0).max()), cov


# -- plots and the markdown ---------------------------------------------------------------------------

def plot(result, path, title):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 5.0), dpi=110)
    cyc = sorted(result["cycles"], key=lambda p: p["seconds"])
    ax.loglog([p["seconds"] for p in cyc], [p["rmse"] for p in cyc], "o-", color="tab:blue", label="Cycles (spp varied)")
    for p in cyc:
        ax.annotate(f"{p['spp']}", (p["seconds"], p["rmse"]), textcoords="offset points", xytext=(4, 4), fontsize=7,
                    color="tab:blue")
    groups = {}
    for p in result["ours"]:
        groups.setdefault(p["group"], []).append(p)
    markers = iter(["s", "^", "v", "D", "P", "X", "*", "h", "<", ">"])
    colors = iter(["tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive"])
    for label, pts in groups.items():
        # one parameter varies within a group: connect the points in its order, not by (noisy) time
        pts = sorted(pts, key=lambda p: (p["spp"], p["tao_samples"], -p["dt"]))
        ax.loglog([p["seconds"] for p in pts], [p["rmse"] for p in pts], marker=next(markers), linestyle="-",
                  color=next(colors), label=f"ours: {label}")
        for p in pts:
            ax.annotate(f"{p['spp']}/{p['tao_samples']}/{p['dt']:g}", (p["seconds"], p["rmse"]),
                        textcoords="offset points", xytext=(4, -9), fontsize=6)
    ax.set_xlabel("render seconds (median, this machine)")
    ax.set_ylabel("RMSE of linear RGB vs reference")
    ax.set_title(title + "\n(ours annotated spp/N_t/dt, Cycles annotated spp)", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _fmt(x, spec=".3g"):
    return "–" if x is None else format(x, spec)


def write_markdown(res, path):
    L = []
    a = L.append
    a("# Accuracy and cost: ours beside Cycles and the paper")
    a("")
    a("Regenerated by `bash bench/run_report.sh` (bench/accuracy.py); every number below was measured in that run. "
      "Nothing here is asserted by a test except the Cycles agreement in tests/test_cycles_oracle.py.")
    a("")
    a(f"- machine: {res['machine']}")
    a(f"- numpy baseline (sort of 2M floats, median of 5): {res['baseline_start'] * 1e3:.1f} ms at the start, "
      f"{res['baseline_end'] * 1e3:.1f} ms at the end (a larger end value means the shared machine got busier)")
    a(f"- report run time: {res['report_seconds'] / 60:.1f} min; Blender {res.get('blender', '?')}")
    if res.get("plots_skipped"):
        a(f"- {res['plots_skipped']} (they show an earlier run)")
    a("- times are medians of several runs; ours = `effects.render.render()` on a SceneSnapshot "
      "(no depsgraph read); Cycles = `bpy.ops.render.render()` wall time in the same process (scene sync, BVH and "
      "EXR write included: that is what a user waits for).")
    a("")
    a("## Summary")
    a("")
    a("| scene | our time s | our RMSE | Cycles RMSE at our time | Cycles time for our RMSE s | Cycles time for 64 spp s "
      "| Cycles RMSE at 64 spp | our RMSE within that time | ratio | paper |")
    a("|---|---|---|---|---|---|---|---|---|---|")
    for key in COMPARISON_KEYS:
        r = res.get(key)
        if not r:
            continue
        s = r["summary"]
        a(f"| {s['label']} | {s['our_seconds']:.3f} | {s['our_rmse']:.2e} | {_fmt(s['cycles_rmse_at_our_time'], '.2e')} | "
          f"{_fmt(s.get('cycles_time_for_our_rmse'), '.3f')} | "
          f"{_fmt(s['cycles64_seconds'], '.3f')} | {_fmt(s['cycles64_rmse'], '.2e')} | {_fmt(s['ours_within_64'], '.2e')} | "
          f"{_fmt(s['ratio_at_64'], '.1f')}x | {s['paper']} |")
    for row in res.get("costs", []):
        paper = PAPER.get(row["key"], "–")
        a(f"| {row['label'].replace('|', '/')} ({row['width']}x{row['height']}, {row['spp']} spp) | {row['stages']['total']:.2f} | – "
          f"(no Cycles counterpart) | – | – | – | – | – | – | {paper} |")
    a("")
    ratios = ", ".join(f"{k} {_fmt(res.get(k, {}).get('summary', {}).get('ratio_at_64'), '.2g')}"
                       for k in COMPARISON_KEYS if res.get(k))
    a("Our row per comparison scene is our most accurate measured configuration.  'Cycles RMSE at our time' is "
      "interpolated log-log on the Cycles curve (clamped to its measured range); 'Cycles time for our RMSE' is the "
      "time Cycles needed for the same error ('–': not reached within the measured spp).")
    a("")
    a("The ratio column is Cycles' RMSE at 64 spp divided by our smallest RMSE among configurations that took no "
      "longer than that Cycles render ('–': none of ours was that fast).")
    a("")
    a("Targets (reported, not asserted): at the time Cycles needs for 64 spp, (Cycles error) / (our error) = "
      f"{ratios} (target >= 10; below 1 means Cycles is more accurate at that time); "
      f"the ball (1200 tris, 160 samples, dt 0.1, speed lines + instant) takes {_fmt(res.get('ball1280_seconds'), '.2f')} s "
      f"at {res.get('ball1280_res', '?')} (target: < 5 s at 1280x720"
      f"{'; ' + res['ball1280_note'] if res.get('ball1280_note') else ''}); "
      f"the 37k-triangle mesh with 60 samples takes {_fmt(res.get('wave37_seconds'), '.2f')} s at "
      f"{res.get('wave37_res', '?')} (target < 20 s).")
    a("")
    findings(res, a)
    for key, title in TITLES.items():
        r = res.get(key)
        if not r:
            continue
        a(f"## {title}")
        a("")
        a(f"![error vs time](accuracy_{key}.png)")
        a("")
        a(f"{r['width']}x{r['height']}, box window {tuple(round(x, 4) for x in r['window'])} frames (Cycles: "
          f"motion_blur_shutter {r['window'][1] - r['window'][0]:g}, position CENTER, frame {0.5 * (r['window'][0] + r['window'][1]):g}), "
          "emission-only, box pixel filter width 1, denoising and adaptive sampling off, 0 bounces.  "
          f"Blender's evaluated vertex positions match the scene's motion to {r['bpy_motion_max_error']:.1e} units.  "
          f"Reference: {r['reference']}.")
        a("")
        if key in ("square", "checker"):
            a(f"Agreement at convergence: Cycles at {r['converged_cycles_spp']} spp is {r['converged_cycles_rmse']:.2e} "
              f"RMSE from the analytic image, with an estimated Monte-Carlo noise of "
              f"{_fmt(r['cycles'][-1]['noise_rms'], '.2e')} (two seeds): the two renderers see the same scene.")
        else:
            a(f"The reference is Cycles at its own seed; its noise is about {_fmt(r.get('reference_noise'), '.2e')} "
              f"(two-seed estimate at {r['converged_cycles_spp']} spp, scaled), the floor under every curve.  "
              f"Cycles at {r['converged_cycles_spp']} spp is {r['converged_cycles_rmse']:.2e} from it, as its own noise "
              f"({_fmt(r['converged_cycles_noise'], '.2e')}) and the reference's predict; our error falls toward "
              "the same floor as dt shrinks (the table), so the two renderers agree at convergence.")
        a("")
        a(NOTES.get(key, ""))
        a("")
        a("| renderer | spp | dt | N_t | seconds | RMSE | segments | fragments |")
        a("|---|---|---|---|---|---|---|---|")
        for p in r["ours"]:
            a(f"| ours ({p['group']}) | {p['spp']} | {p['dt']:g} | {p['tao_samples']} | {p['seconds']:.3f} | {p['rmse']:.2e} | "
              f"{p['segments']} | {p['fragments']} |")
        for p in r["cycles"]:
            a(f"| Cycles | {p['spp']} | – | – | {p['seconds']:.3f} | {_fmt(p['rmse'], '.2e')} | – | – |")
        a("")
    a("## Cost per scene (ours), beside the paper's Table 1")
    a("")
    a("Stage seconds are medians of the runs (render() stats); TAO MiB is MotionData.nbytes() of all objects.")
    a("")
    a("| scene | res | spp | tris | N_t | dt | TAO MiB | segments | fragments | kernel | fragments s | effects | shading "
      "| instant | compositing | filter | total s |")
    a("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for row in res.get("costs", []):
        st = row["stages"]
        eff = sum(v for k, v in st.items() if k.startswith("effect:"))
        a(f"| {row['label'].replace('|', '/')} | {row['width']}x{row['height']} | {row['spp']} | {row['tris']} | {row['tao_samples']} | "
          f"{row['dt']:g} | {row['tao_mib']:.2f} | {row['segments']} | {row['fragments']} | {st['kernel']:.2f} | "
          f"{st['fragments']:.2f} | {eff:.2f} | {st['shading']:.2f} | {st['instant']:.2f} | {st['compositing']:.2f} | "
          f"{st['filter']:.2f} | {st['total']:.2f} |")
    a("")
    a("Paper, Table 1 (as given in our issue; the full table could not be looked up here): the 1200-triangle ball "
      "with 160 TAO samples: 12 MiB, 2.6 min on 8 cores at 2.8 GHz (2010).  Other rows of the paper's table are "
      "not reproduced because we could not verify their values.")
    a("")
    a("## Stiff and extreme cases")
    a("")
    a("Run by bench/accuracy.py itself (the constructions of the named tests); measured = the largest deviation from "
      "the exact answer (or a count of violations where the answer is a property).")
    a("")
    a("| case | expected | measured | tolerance | verdict | seconds | covered by |")
    a("|---|---|---|---|---|---|---|")
    for r in res.get("stiff", []):
        a(f"| {r['case']} | {r['expected'].replace('|', '&#124;')} | {r['measured']:.2e} | {r['tolerance']:.0e} | {r['verdict']} | "
          f"{r['seconds']:.3f} | {r['tests']} |")
    a("")
    pathlib.Path(path).write_text("\n".join(L) + "\n")


def findings(res, a):
    """What the numbers say, computed from them (so it stays true when the report is regenerated)."""
    a("## Findings")
    a("")
    sq = res.get("square")
    if sq:
        def per_sample(p, r):
            return 1e6 * p["seconds"] / (r["width"] * r["height"] * p["spp"])
        o = max(sq["ours"], key=lambda p: p["spp"])
        c = max(sq["cycles"], key=lambda p: p["spp"])
        same_spp = [p for p in sq["ours"] if p["spp"] == 16]
        errs = sorted({round(p["rmse"], 12) for p in same_spp})
        a(f"- Cost per pixel sample: ours {per_sample(o, sq):.1f} us at {o['spp']} spp, Cycles {per_sample(c, sq):.2f} us "
          f"at {c['spp']} spp on the square ({per_sample(o, sq) / per_sample(c, sq):.0f}x).  On these scenes our error is "
          "dominated by the spatial sampling of the pixel (the time integral is exact), so at equal time Cycles, "
          "whose samples are that much cheaper, reaches a lower error: the >= 10x target is not met by this "
          "implementation at these sizes.")
        if same_spp:
            a(f"- dt does not change the one-object square's error (16 spp: {', '.join(f'{e:.3e}' for e in errs)} for dt "
              f"{', '.join(format(p['dt'], 'g') for p in same_spp)}), only its cost: coverage is the exact time "
              "inside the window.")
    ch = res.get("checker")
    if ch:
        dts = sorted([p for p in ch["ours"] if p["spp"] == 16], key=lambda p: -p["dt"])
        if len(dts) >= 2:
            e_list = ", ".join(format(p["rmse"], ".2e") for p in dts)
            dt_list = ", ".join(format(p["dt"], "g") for p in dts)
            a(f"- Two coplanar objects sharing edges (the checker): RMSE {e_list} for dt "
              f"{dt_list}: visibility is exact per pixel sample over time (tao/visibility.py, the lower "
              "envelope of the objects' depths), so dt no longer changes the error (before issue 18, per-bin "
              "visibility made it linear in dt: 5.32e-02 at dt 0.2, 4.22e-03 at dt 0.0125).")
    fast = res.get("square_fast")
    if fast and sq:
        a(f"- A 6x longer blur raises Cycles' error at 64 spp from {next(p['rmse'] for p in sq['cycles'] if p['spp'] == 64):.2e} "
          f"to {next(p['rmse'] for p in fast['cycles'] if p['spp'] == 64):.2e}; ours at 16 spp goes from "
          f"{next((p['rmse'] for p in sq['ours'] if p['spp'] == 16 and p['dt'] == 0.05), float('nan')):.2e} to "
          f"{next((p['rmse'] for p in fast['ours'] if p['spp'] == 16), float('nan')):.2e}, at "
          f"{next((p['seconds'] for p in fast['ours'] if p['spp'] == 16), float('nan')):.1f} s (more segments per sample).")
    for key in ("square", "square_fast", "checker"):
        r = res.get(key)
        if r and r.get("converged_cycles_noise"):
            bias = math.sqrt(max(r["converged_cycles_rmse"] ** 2 - r["converged_cycles_noise"] ** 2, 0.0))
            a(f"- {key}: Cycles at {r['converged_cycles_spp']} spp is {r['converged_cycles_rmse']:.2e} from the analytic "
              f"image with noise {r['converged_cycles_noise']:.2e}: a residual of about {bias:.1e} that is not noise "
              "(not explained here; 0.1% of the colour or less).")
    costs = {row["key"]: row for row in res.get("costs", [])}
    w = costs.get("wave_37k")
    if w:
        st = w["stages"]
        eff = sum(v for k, v in st.items() if k.startswith("effect:"))
        a(f"- The 37k-triangle mesh ({w['width']}x{w['height']}, N_t {w['tao_samples']}): {st['total']:.1f} s, of which "
          f"kernel {st['kernel']:.1f}, fragments {st['fragments']:.1f}, effects {eff:.1f}, shading {st['shading']:.1f}, "
          f"compositing {st['compositing']:.1f}; {w['segments']} segments for {w['width'] * w['height']} pixel samples.")
    b = costs.get("fig1_ball_1280")
    if b:
        pv = b.get("tao_per_vertex_mib")        # absent in results saved before the rigid form
        stored = (f"the rigid ball is stored by its local mesh and one matrix per sample; per-vertex float64 "
                  f"positions + normals for its {b['tao_samples']} samples would take {pv:.1f} MiB"
                  if pv is not None else f"positions + normals float64 for {b['tao_samples']} samples")
        a(f"- The paper's ball row: TAO {b['tao_mib']:.2f} MiB here against 12 MiB in the paper ({stored}); "
          f"{b['stages']['total']:.1f} s at {b['width']}x{b['height']} against "
          "2.6 min on 8 cores in 2010 (the paper's resolution is not given in our issue).")
    a("")


PAPER = {"fig1_ball_1280": "1200 tris, 160 samples: 12 MiB, 2.6 min (8 cores, 2.8 GHz, 2010)"}


COMPARISON_KEYS = ("square", "square_fast", "checker", "ball")
TITLES = {"square": "Sliding square, one object (paper Fig. 5 geometry), analytic reference",
          "square_fast": "Fast sliding square (long blur, ~1.5 square widths), analytic reference",
          "checker": "Sliding checkerboard, two objects (paper Fig. 5), analytic reference",
          "ball": "Spinning, translating ball (paper Fig. 1, 6), converged reference"}
NOTES = {
    "square": "Our time integral is exact here (one object, linear motion: 2 TAO samples are exact, and the box "
              "blur's coverage is the exact time inside / window, whatever dt), so our error is only the spatial "
              "sampling of the pixel (stratified jitter); Cycles samples space and time together.",
    "square_fast": "The same square 6x faster: the blur streak is long, so Cycles' noise covers many more pixels "
                   "while our time integral stays exact.",
    "checker": "The two checker colours are two coplanar objects sharing edges.  Visibility is exact per pixel "
               "sample over time (tao/visibility.py: the nearest surface at each instant, ties to the lower "
               "object): the two objects' segments abut at bit-identical edge roots, so each object's visible "
               "time is exact and the error does not depend on dt; what remains is the spatial sampling, as "
               "for the square above (the same geometry as one object).",
    "ball": "Rotation makes the TAO an approximation: vertices move linearly between samples (chord error ~ "
            "(omega dt_TAO)^2 / 8 of the radius), so N_t matters here; the two checker colours are again two "
            "objects, whose visibility is exact (tao/visibility.py), so dt no longer matters at their boundaries.",
}


def _summary(r, default, paper):
    c64 = next((p for p in r["cycles"] if p["spp"] == 64), None)
    within = best_within(r["ours"], c64["seconds"]) if c64 else None
    return {"label": f"{r['kind']} {r['width']}x{r['height']} (ours {default['spp']} spp, N_t {default['tao_samples']}, "
                     f"dt {default['dt']:g})",
            "our_seconds": default["seconds"], "our_rmse": default["rmse"],
            "cycles_rmse_at_our_time": error_at_time(r["cycles"], default["seconds"]),
            "cycles_time_for_our_rmse": time_at_error(r["cycles"], default["rmse"]),
            "cycles64_seconds": c64["seconds"] if c64 else None, "cycles64_rmse": c64["rmse"] if c64 else None,
            "ours_within_64": within["rmse"] if within else None,
            "ours_within_64_config": (f"{within['spp']} spp, N_t {within['tao_samples']}, dt {within['dt']:g}"
                                      if within else None),
            "ratio_at_64": (c64["rmse"] / within["rmse"]) if (c64 and within and within["rmse"] > 0) else None,
            "paper": paper}


def summarize(res):
    for key, paper in (("square", "Fig. 5 (no timing given)"), ("square_fast", "–"), ("checker", "Fig. 5 (no timing given)"),
                       ("ball", "Fig. 1, 6; Table 1: 2.6 min at 160 samples (1200 tris)")):
        r = res.get(key)
        if not r:
            continue
        # the default: our most accurate configuration that is faster than Cycles' largest spp
        pts = sorted(r["ours"], key=lambda p: p["rmse"])
        default = pts[0]
        r["summary"] = _summary(r, default, paper)
    for row in res.get("costs", []):
        if row["key"] == "fig1_ball_1280":
            res["ball1280_seconds"] = row["stages"]["total"]
            res["ball1280_res"] = f"{row['width']}x{row['height']}"
            k = 1280 * 720 / (row["width"] * row["height"])
            res.pop("ball1280_note", None)
            if k > 1:
                res["ball1280_note"] = (f"1280x720 has {k:.0f}x the pixels, so about {k * row['stages']['total']:.0f} s and "
                                        f"{k * (row['segments'] or 0) / 1e6:.0f} M segments if cost stays linear in pixels; "
                                        "not run here, it would not fit the report's time and memory")
        if row["key"] == "wave_37k":
            res["wave37_seconds"] = row["stages"]["total"]
            res["wave37_res"] = f"{row['width']}x{row['height']}"


CONFIGS = {
    "full": {"runs": 2, "big_runs": 1, "cycles_runs": 2, "band_rows": 24, "fox": True,
             "checker_res": (128, 96), "cycles_spp": [4, 16, 64, 256, 1024],
             "square_ours": [("spp varied, N_t 2, dt 0.05", [(1, 2, 0.05), (4, 2, 0.05), (16, 2, 0.05), (64, 2, 0.05)]),
                             ("dt varied, 16 spp", [(16, 2, 0.2), (16, 2, 0.0125)])],
             "square_fast_ours": [("spp varied, N_t 2, dt 0.1", [(1, 2, 0.1), (4, 2, 0.1), (16, 2, 0.1)])],
             "checker_ours": [("dt varied, 16 spp", [(16, 2, 0.2), (16, 2, 0.05), (16, 2, 0.0125)]),
                              ("spp varied, dt 0.0125", [(1, 2, 0.0125), (4, 2, 0.0125)])],
             "ball_res": (96, 72), "ball_ref_spp": 4096,
             "ball_ours": [("N_t varied, 4 spp, dt 0.0125", [(4, 3, 0.0125), (4, 5, 0.0125), (4, 17, 0.0125)]),
                           ("spp varied, N_t 9, dt 0.0125", [(1, 9, 0.0125), (16, 9, 0.0125)]),
                           ("dt varied, N_t 9, 4 spp", [(4, 9, 0.2), (4, 9, 0.05), (4, 9, 0.0125), (4, 9, 0.003125)])],
             "cycles_spp_ball": [4, 16, 64, 256, 1024], "wave_res": (320, 180),
             "cost_res": (320, 180), "ball1280_res": (1280, 720), "ball1280_bands": 90},
    "quick": {"runs": 1, "big_runs": 1, "cycles_runs": 2, "band_rows": 24, "fox": True,
              "checker_res": (64, 48), "cycles_spp": [4, 16, 64],
              "square_ours": [("spp varied", [(1, 2, 0.05), (4, 2, 0.05)])],
              "square_fast_ours": [("spp varied", [(1, 2, 0.1), (4, 2, 0.1)])],
              "checker_ours": [("dt varied", [(4, 2, 0.2), (4, 2, 0.05)])],
              "ball_res": (48, 36), "ball_ref_spp": 1024,
              "ball_ours": [("N_t varied", [(4, 3, 0.05), (4, 9, 0.05)])], "cycles_spp_ball": [4, 16, 64],
              "wave_res": (320, 180), "cost_res": (160, 90), "ball1280_res": (320, 180)},
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "docs"))
    ap.add_argument("--quick", action="store_true", help="tiny sizes, a smoke run (~2 min)")
    ap.add_argument("--only", nargs="*", default=None, help="sections: stiff square square_fast checker ball costs")
    ap.add_argument("--merge", default=None, metavar="PATH",
                    help="start from a saved accuracy_results.json and re-measure only the --only sections")
    ap.add_argument("--from-json", default=None, metavar="PATH",
                    help="only rewrite ACCURACY.md and the plots from a saved accuracy_results.json")
    args = ap.parse_args(argv)
    out = pathlib.Path(args.out)
    if args.from_json:
        res = json.loads(pathlib.Path(args.from_json).read_text())
        out.mkdir(parents=True, exist_ok=True)
        finish(res, out)
        return
    cfg = CONFIGS["quick" if args.quick else "full"]
    load_package()
    from motion_effects.effects import builtin  # noqa: F401  (registers the built-in effects)
    t_start = time.perf_counter()
    res = {"machine": machine(), "config": "quick" if args.quick else "full", "baseline_start": baseline_seconds()}
    if args.merge:
        old = json.loads(pathlib.Path(args.merge).read_text())
        old.update({k: v for k, v in res.items() if k != "machine"})     # this run's numpy baselines
        # the machine line keeps the earlier run's and says which sections this run re-measured, where
        old["machine"] = (f"{old.get('machine', '?')}; the {', '.join(args.only or ['all'])} section(s) re-measured "
                          f"on {time.strftime('%Y-%m-%d', time.gmtime())} on {res['machine']}")
        res = old
    from motion_effects.tao._numba import thread_count
    res["numba_threads"] = thread_count()
    log("machine:", res["machine"], f"numba threads {res['numba_threads']}")
    log(f"baseline {res['baseline_start'] * 1e3:.1f} ms")
    import bpy
    res["blender"] = bpy.app.version_string
    out.mkdir(parents=True, exist_ok=True)
    sections = args.only or ["stiff", "square", "square_fast", "checker", "ball", "costs"]
    with tempfile.TemporaryDirectory() as tmp:
        # warm-up: numba cache load / compile, OIIO, so no timed run pays for it
        from motion_effects.bench import scenes as S
        banded_render(S.comparison_snapshot(S.checker_comparison(), 16, 12, spp=1))
        if "stiff" in sections:
            log("stiff and extreme cases:")
            res["stiff"] = stiff_cases()
        for kind in ("square", "square_fast", "checker"):
            if kind in sections:
                res[kind] = run_analytic(kind, cfg, tmp)
        if "ball" in sections:
            res["ball"] = run_ball(cfg, tmp)
        if "costs" in sections:
            log("cost per scene:")
            res["costs"] = run_costs(cfg, tmp)
    res["baseline_end"] = baseline_seconds()
    res["report_seconds"] = time.perf_counter() - t_start + (res.get("report_seconds", 0.0) if args.merge else 0.0)
    (out / "accuracy_results.json").write_text(json.dumps(res, indent=1, default=float))
    finish(res, out)


def finish(res, out):
    summarize(res)
    try:
        import matplotlib  # noqa: F401
        res.pop("plots_skipped", None)
    except ImportError:
        # the plots are optional (matplotlib is not a test or CI dependency): the tables are written
        res["plots_skipped"] = "the plots (accuracy_*.png) were not redrawn: matplotlib is not installed"
        log(f"{res['plots_skipped']} (pip install matplotlib to draw them)")
    for key, title in TITLES.items():
        if res.get(key) and "plots_skipped" not in res:
            plot(res[key], out / f"accuracy_{key}.png", title)
    (out / "accuracy_results.json").write_text(json.dumps(res, indent=1, default=float))
    write_markdown(res, out / "ACCURACY.md")
    log(f"wrote {out / 'ACCURACY.md'} ({res['report_seconds'] / 60:.1f} min of measurements)")


if __name__ == "__main__":
    main()
