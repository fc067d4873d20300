"""Benchmark: SHADE's cost per fragment on the Table 1 ball (bench/scenes.py fig1_ball), before and after
the Principled BSDF; shadow rays' cost per fragment on the ball and the glTF Fox; a whole render
with shadows off and on.

    .venv/bin/python bench/bench_shade.py [--width 1280 --height 720] [--spp 1] [--runs 7] [--no-fox]
                                          [--render-width 480 --render-height 270 --render-runs 3]

The fragments are the ball's closest hits at the current frame (effects.instant), one sun.  "before"
is the surface model SHADE had until the Principled BSDF (Lambert + an uncoloured normalised
Blinn-Phong lobe + uniform world), re-stated below in the same numpy style so both run on the same
fragments in the same process; "after" is effects.shade.shade with a dielectric, a metal, a Mix of
the two, two material slots, Roughness and Metallic varying per fragment (per-corner data, as a
texture or Color Attribute linked there) and a Bump node on per-corner heights.  Prints the machine, the one-off table build (first use per
process), the median seconds over --runs calls and ns per fragment, and the peak RSS.  Numbers are
printed, never asserted.
"""
from __future__ import annotations

import argparse
import resource
import statistics
import time

import numpy as np

from benchutil import load_package, machine  # noqa: E402  (this folder: run as python bench/bench_shade.py)


def _before(frags, material, lights, world, camera):
    """The previous SHADE (Lambert + normalised Blinn-Phong, k = 2 / r^4 - 2), for the baseline."""
    from motion_effects.effects.shade import _unit, light_irradiance, view_directions
    n = len(frags)
    albedo = np.broadcast_to(np.asarray(material.base_color, dtype=np.float64), (n, 3)).copy()
    p = np.asarray(frags.position, dtype=np.float64)
    nrm, _ = _unit(np.asarray(frags.normal, dtype=np.float64))
    v = view_directions(p, camera)
    nrm[np.asarray(frags.facing) < 0] *= -1.0
    out = albedo * np.asarray(world, dtype=np.float64)
    diffuse = np.zeros((n, 3))
    specular = np.zeros((n, 3))
    ks = float(material.specular)
    r = max(float(material.roughness), 1e-3)
    k = 2.0 / r ** 4 - 2.0
    norm = (k + 8.0) / (8.0 * np.pi)
    for light in lights:
        e, l = light_irradiance(light, p, nrm)
        diffuse += e
        h, _ = _unit(l + v)
        nh = np.maximum(np.einsum("ij,ij->i", nrm, h), 0.0)
        specular += e * (ks * norm * nh ** k)[:, None]
    return out + albedo * diffuse / np.pi + specular


def _median(fn, runs):
    fn()
    ts = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--spp", type=int, default=1)
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--no-fox", action="store_true", help="leave out the Fox (it needs bpy)")
    ap.add_argument("--render-width", type=int, default=480)
    ap.add_argument("--render-height", type=int, default=270)
    ap.add_argument("--render-runs", type=int, default=3)
    args = ap.parse_args(argv)
    load_package()
    from motion_effects.bench import scenes as S
    from motion_effects.effects import bsdf
    from motion_effects.effects.instant import instant_fragments
    from motion_effects.effects.scene import Material, MaterialSlots, MixMaterial
    from motion_effects.effects.shade import shade

    print("machine:", machine())
    snap = S.fig1_ball(args.width, args.height, args.spp)
    obj = snap.objects[0]
    motion = obj.motion.per_vertex()
    frags = instant_fragments([(0, motion)], snap.camera, float(snap.settings.frame))
    n = len(frags)
    world = snap.settings.world_color
    print(f"scene: Table 1 ball (1200 triangles), {args.width}x{args.height} at {args.spp} spp: {n} fragments, "
          f"1 sun; median of {args.runs} calls after one warm-up")
    t0 = time.perf_counter()
    bsdf.tables()
    print(f"Principled tables (once per process): {time.perf_counter() - t0:.3f} s")
    m = obj.material
    metal = Material(base_color=(0.9, 0.6, 0.3), metallic=1.0, roughness=0.3)
    slots = MaterialSlots([m, metal], np.arange(motion.n_faces) % 2)
    # inputs that vary over the surface (as a texture or Color Attribute linked there would)
    from motion_effects.effects import shadernodes as sn
    rng = np.random.default_rng(20)

    def per_corner(lo, hi):
        return sn.Corner(rng.uniform(lo, hi, (motion.n_faces, 3, 1)), "FLOAT", slice(0, 1), "bench")
    varying = Material(base_color=m.base_color, specular=m.specular,
                       inputs={"roughness": per_corner(0.1, 0.9), "metallic": per_corner(0.0, 1.0)})
    bumped = Material(base_color=m.base_color, roughness=m.roughness, specular=m.specular,
                      inputs={"normal": sn.Bump(sn.Value(1.0, "FLOAT"), sn.Value(0.05, "FLOAT"),
                                                per_corner(0.0, 1.0))})
    cases = [("before: Lambert + Blinn-Phong", lambda: _before(frags, m, snap.lights, world, snap.camera)),
             ("after: Principled dielectric", lambda: shade(frags, m, snap.lights, world, snap.camera)),
             ("after: Principled metal", lambda: shade(frags, metal, snap.lights, world, snap.camera)),
             ("after: Mix of the two", lambda: shade(frags, MixMaterial(0.5, m, metal), snap.lights, world,
                                                    snap.camera)),
             ("after: two material slots", lambda: shade(frags, slots, snap.lights, world, snap.camera)),
             ("after: roughness, metallic varying", lambda: shade(frags, varying, snap.lights, world, snap.camera)),
             ("after: Bump on an attribute", lambda: shade(frags, bumped, snap.lights, world, snap.camera,
                                                          motion=motion))]
    base = None
    for name, fn in cases:
        sec = _median(fn, args.runs)
        base = base or sec
        print(f"{name:32s} {sec * 1e3:8.2f} ms  {sec / n * 1e9:7.1f} ns/fragment  x{sec / base:.2f}")
    _shadows(args, frags, m, snap, motion, "Table 1 ball (1200 triangles)")
    if not args.no_fox:
        fox = S.fox_run(args.width, args.height, args.spp)
        fm = fox.objects[0].motion.per_vertex()
        ff = instant_fragments([(0, fm)], fox.camera, float(fox.settings.frame))
        _shadows(args, ff, fox.objects[0].material, fox, fm, f"glTF Fox ({fm.n_faces} triangles, skinned)")
    _render_shadows(args, S.fig1_ball(args.render_width, args.render_height, args.spp))
    print(f"peak RSS: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


def _shadows(args, frags, material, snap, motion, label):
    """Shadow rays per fragment: SHADE without shadows, with a hard sun (one ray per lit fragment),
    and a soft sun (angle 2 degrees, 16 rays); each call builds its occluder scene afresh (Embree
    build included), as a render does once per sample time."""
    import dataclasses
    import math

    from motion_effects.effects.shade import shade
    from motion_effects.effects.shadows import ShadowScene

    n = len(frags)
    world = snap.settings.world_color
    sun = snap.lights[0]
    soft = dataclasses.replace(sun, angle=math.radians(2.0))
    print(f"shadows, {label}: {n} fragments (closest hits at the current frame), one sun")
    base = _median(lambda: shade(frags, material, [sun], world, snap.camera), args.runs)
    print(f"  {'no shadows':30s} {base * 1e3:8.2f} ms  {base / n * 1e9:7.1f} ns/fragment")
    for name, light in (("hard sun (1 ray)", sun), ("soft sun (2 deg, 16 rays)", soft)):
        last = {}

        def run(light=light, last=last):
            sc = ShadowScene([(0, motion)], snap.camera.origin, float(snap.settings.frame))
            shade(frags, material, [light], world, snap.camera, shadows=sc)
            last["sc"] = sc

        sec = _median(run, args.runs)
        sc = last["sc"]
        print(f"  {name:30s} {sec * 1e3:8.2f} ms  {sec / n * 1e9:7.1f} ns/fragment  x{sec / base:.2f}; "
              f"shadow part {sc.seconds / n * 1e9:7.1f} ns/fragment, {sc.n_rays / n:.2f} rays/fragment, "
              f"{sc.seconds / max(sc.n_rays, 1) * 1e9:.0f} ns/ray")


def _render_shadows(args, snap):
    """A whole render of the Table 1 ball (speed lines + instant) with shadows off and on: SHADE's
    seconds, the shadow part, rays and occluder scenes built."""
    import dataclasses

    from motion_effects.effects.render import render

    print(f"render, Table 1 ball {args.render_width}x{args.render_height} at {args.spp} spp (speed lines + "
          f"instant), median of {args.render_runs}:")
    for on in (False, True):
        sc = dataclasses.replace(snap, settings=dataclasses.replace(snap.settings, shadows=on))
        runs = []
        for _ in range(args.render_runs):
            st = {}
            t0 = time.perf_counter()
            render(sc, stats=st)
            runs.append((time.perf_counter() - t0, st))
        runs.sort(key=lambda r: r[0])
        sec, st = runs[len(runs) // 2]
        nf = st.get("n_fragments", 0) + st.get("n_instant_hits", 0)
        print(f"  shadows {'on ' if on else 'off'}: total {sec:6.2f} s, shading {st.get('shading', 0.0):6.2f} s, "
              f"shadow rays {st.get('shadow_rays', 0.0):6.2f} s, {st.get('n_shadow_rays', 0)} rays, "
              f"{st.get('n_shadow_scenes', 0)} occluder scenes, {nf} fragments")


if __name__ == "__main__":
    main()
