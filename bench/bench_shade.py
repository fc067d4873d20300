"""Benchmark: SHADE's cost per fragment on the Table 1 ball (bench/scenes.py fig1_ball), before and after
the Principled BSDF.

    .venv/bin/python bench/bench_shade.py [--width 1280 --height 720] [--spp 1] [--runs 7]

The fragments are the ball's closest hits at the current frame (effects.instant), one sun.  "before"
is the surface model SHADE had until the Principled BSDF (Lambert + an uncoloured normalised
Blinn-Phong lobe + uniform world), re-stated below in the same numpy style so both run on the same
fragments in the same process; "after" is effects.shade.shade with a dielectric, a metal, a Mix of
the two and two material slots.  Prints the machine, the one-off table build (first use per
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
    cases = [("before: Lambert + Blinn-Phong", lambda: _before(frags, m, snap.lights, world, snap.camera)),
             ("after: Principled dielectric", lambda: shade(frags, m, snap.lights, world, snap.camera)),
             ("after: Principled metal", lambda: shade(frags, metal, snap.lights, world, snap.camera)),
             ("after: Mix of the two", lambda: shade(frags, MixMaterial(0.5, m, metal), snap.lights, world,
                                                    snap.camera)),
             ("after: two material slots", lambda: shade(frags, slots, snap.lights, world, snap.camera))]
    base = None
    for name, fn in cases:
        sec = _median(fn, args.runs)
        base = base or sec
        print(f"{name:32s} {sec * 1e3:8.2f} ms  {sec / n * 1e9:7.1f} ns/fragment  x{sec / base:.2f}")
    print(f"peak RSS: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    main()
