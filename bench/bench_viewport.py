"""Viewport (Rendered shading) after a frame change on the demo scene: time to the first coarse image
and to the full image (engine/view_render.py, engine/viewport.py), warm numba cache.

The demo scene of tools/demo_scene.py; the viewport is a camera view of the scene camera (its view
and projection matrices, as Blender's camera view gives them) over a region of --region pixels.
Headless there is no event loop: the view_update callback and the read timer are called directly, as
Blender would call them; the worker thread is the real one.  One warm-up request (the first image
loads the kernels), then --changes frame changes (frame 10 -> 11 -> ...), each waited for.  Prints per
change the seconds from the frame change to each step (the scene read on the main thread included)
and to the first band of rows a full-resolution step shows before it ends,
the medians, the read's depsgraph evaluations, the numpy baseline measured before each change
(bench/benchutil.baseline_seconds: how fast the shared machine ran then), and peak RSS.
--until full-1spp stops each change after its full-resolution 1-spp step (the last step, at the
scene's pixel samples, is F12's image and costs what F12 costs): a request whose scene read fails
cancels the running job (FrameProducer.request), which is how the stop is made, with the producer's
public calls only, so the same script measures an older checkout.

--scrub SECONDS measures scrubbing instead: per change a frame change, SECONDS later (the job is in
a later step by then) the next frame, and the seconds from that second change to its first image
(the old job's step has to stop first: FrameProducer cancels it); the step the old job was in is
printed.

    .venv/bin/python bench/bench_viewport.py [--region 960 540] [--changes 4] [--until full-1spp]
                                             [--scrub SECONDS]
"""
from __future__ import annotations

import argparse
import pathlib
import resource
import statistics
import sys
import tempfile
import time
import types

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT / "tools"))


def _label(key):
    scale, samples, first_rows = key
    return (f"1/{scale}" if scale > 1 else "full") + f" ({samples} spp)" + (" first rows" if first_rows else "")


def _order(item):
    (scale, samples, first_rows), _ = item
    return (-scale, samples, not first_rows)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--region", type=int, nargs=2, default=(960, 540))
    ap.add_argument("--changes", type=int, default=4)
    ap.add_argument("--until", choices=("all", "full-1spp"), default="all")
    ap.add_argument("--scrub", type=float, default=None)
    args = ap.parse_args()
    import benchutil
    benchutil.load_package()
    import bpy
    import demo_scene
    from motion_effects.engine import view_render

    print(f"machine: {benchutil.machine()}")
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="bench_viewport_"))
    scene = demo_scene.build_scene(tmp / "demo", (960, 540))
    scene.frame_set(demo_scene.FRAME)
    w, h = args.region
    st = scene.motion_effects
    print(f"demo scene, region {w}x{h}, pixel samples {st.pixel_samples} (the steps before the last 1), "
          f"filter {st.filter_type} {st.filter_width:g}, "
          + (f"scrubbing: a frame change {args.scrub:g} s after the last" if args.scrub is not None
             else f"steps until {args.until}"))

    def view():
        dgraph = bpy.context.evaluated_depsgraph_get()
        cam = scene.camera
        rv3d = types.SimpleNamespace(view_matrix=cam.matrix_world.inverted(),
                                     window_matrix=cam.calc_matrix_camera(dgraph, x=w, y=h))
        return types.SimpleNamespace(region=types.SimpleNamespace(width=w, height=h), region_data=rv3d)

    engine = types.SimpleNamespace(update_stats=lambda *a: None)
    ctx = view()
    marks = []

    stop_message = "bench: stopped after the full-resolution 1-spp step"

    def stop_read(_reason):
        raise RuntimeError(stop_message)

    def change():
        t0 = time.perf_counter()
        view_render.view_update(engine, ctx, bpy.context.evaluated_depsgraph_get())
        state = engine._motion_view
        producer = state.producer

        def on_image(im):
            # a full-resolution step's bands of rows shown before it ends (engine/viewport.py): the
            # first of them is marked apart (an older checkout's images have no such fields)
            whole = getattr(im, "done", 1.0) >= 1.0 and getattr(im, "part", 0) == 0
            key = (im.scale, im.samples, not whole)
            if whole or not any(k == key for k, _ in marks):
                marks.append((key, time.perf_counter()))
            if args.until == "full-1spp" and whole and im.scale == 1 and im.samples == 1 and not im.final:
                read, producer.snapshot_fn = producer.snapshot_fn, stop_read
                try:
                    producer.request("stop")   # the read fails: the rest of the job is cancelled
                finally:
                    producer.snapshot_fn = read

        producer.on_image = on_image
        marks.clear()
        state._read()                      # the timer: reads the scene, hands it to the worker
        t_read = time.perf_counter() - t0
        if not producer.wait(900):
            raise RuntimeError("viewport: no full image within 900 s")
        if producer.error and producer.error != stop_message:
            raise RuntimeError(producer.error)
        return t_read, {s: t - t0 for s, t in marks}, dict(view_render.LAST_VIEW_STATS)

    if args.scrub is not None:
        args.until = "full-1spp"
        t_read, steps, stats = change()
        print(f"warm-up (first request, loads the kernels): last step {max(steps.values()):.2f} s")
        scrub(args, scene, engine, ctx, demo_scene, view_render, stop_read, stop_message)
        return

    t_read, steps, stats = change()
    print(f"warm-up (first request, loads the kernels): read {t_read:.2f} s, last step {max(steps.values()):.2f} s, "
          + ", ".join(f"{_label(k)} {t:.2f} s" for k, t in sorted(steps.items(), key=_order)))
    rows = []
    bases = []
    for k in range(args.changes):
        # how fast the shared machine runs just now (benchutil.baseline_seconds, between changes)
        bases.append(benchutil.baseline_seconds())
        scene.frame_set(demo_scene.FRAME + 1 + k)
        t_read, steps, stats = change()
        rows.append((t_read, steps))
        print(f"frame {demo_scene.FRAME + 1 + k}: read {t_read:.2f} s ({stats['frame_sets']} depsgraph evaluations, "
              f"{stats['cache_hits']} cached samples), "
              + ", ".join(f"{_label(k)} {t:.2f} s" for k, t in sorted(steps.items(), key=_order))
              + f" (numpy baseline before it {bases[-1] * 1e3:.1f} ms)")
    med = {k: statistics.median(r[1][k] for r in rows) for k in rows[0][1]}
    print("median after a frame change: " + ", ".join(
        f"{_label(k)} {t:.2f} s" for k, t in sorted(med.items(), key=_order))
        + f"; scene read on the main thread {statistics.median(r[0] for r in rows):.2f} s; numpy baseline "
        f"{min(bases) * 1e3:.1f}-{max(bases) * 1e3:.1f} ms (median {statistics.median(bases) * 1e3:.1f})")
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0:.0f} MiB")
    print(f"after: {benchutil.machine()}")
    engine._motion_view.close()


def scrub(args, scene, engine, ctx, demo_scene, view_render, stop_read, stop_message):
    """--scrub: the first image after a frame change that comes while the previous one's job runs."""
    import bpy
    producer = engine._motion_view.producer
    firsts = []
    for k in range(args.changes):
        f_a, f_b = demo_scene.FRAME + 1 + 2 * k, demo_scene.FRAME + 2 + 2 * k
        images = []
        producer.on_image = lambda im: images.append((im.generation, im.scale, time.perf_counter()))
        scene.frame_set(f_a)
        view_render.view_update(engine, ctx, bpy.context.evaluated_depsgraph_get())
        engine._motion_view._read()
        time.sleep(args.scrub)
        in_step = min((s for g, s, _ in images if g == producer.generation), default=None)
        scene.frame_set(f_b)
        t1 = time.perf_counter()
        view_render.view_update(engine, ctx, bpy.context.evaluated_depsgraph_get())
        engine._motion_view._read()
        t_read = time.perf_counter() - t1
        gen = producer.generation
        while not any(g == gen for g, _, _ in images):
            if time.perf_counter() - t1 > 600:
                raise RuntimeError("viewport: no image within 600 s of a frame change")
            time.sleep(0.002)
        first = next((s, t) for g, s, t in images if g == gen)
        firsts.append(first[1] - t1)
        # stop the rest of the job (a failing read cancels it) and wait for the workers
        read, producer.snapshot_fn = producer.snapshot_fn, stop_read
        try:
            producer.request("stop")
        finally:
            producer.snapshot_fn = read
        if not producer.wait(900):
            raise RuntimeError("viewport: the job did not stop within 900 s")
        step = "none yet" if in_step is None else (f"1/{in_step}" if in_step > 1 else "full")
        print(f"frame {f_a} -> {f_b} after {args.scrub:g} s (the last image of {f_a}: {step}): first image "
              f"1/{first[0]} after {firsts[-1]:.2f} s (the scene read on the main thread {t_read:.2f} s)")
    print(f"median first image when the frame changes during a job: {statistics.median(firsts):.2f} s "
          f"(min {min(firsts):.2f}, max {max(firsts):.2f})")
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0:.0f} MiB")
    print(f"after: {benchutil_machine()}")
    engine._motion_view.close()


def benchutil_machine():
    import benchutil
    return benchutil.machine()


if __name__ == "__main__":
    main()
