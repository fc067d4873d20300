"""Cost of node-compiled effect programs (effects/nodegraph/): compile time (cold, cached) and the
per-fragment cost of evaluating fields, against the plain built-in program on the same fragments.

    .venv/bin/python bench/bench_nodes.py [n_fragments]

Prints numbers; asserts nothing about time.
"""
from __future__ import annotations

import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))
import conftest  # noqa: E402,F401  (makes the repository importable as motion_effects)

import numpy as np  # noqa: E402

from motion_effects.effects import builtin  # noqa: E402
from motion_effects.effects import nodegraph as ng  # noqa: E402
from motion_effects.effects.nodegraph import GraphDesc, LinkDesc as L, NodeDesc as N  # noqa: E402
from motion_effects.effects.scene import EffectInstance  # noqa: E402
from motion_effects.tao.soa import Fragments  # noqa: E402


def fragments(n: int, seed: int = 0) -> Fragments:
    rng = np.random.default_rng(seed)
    f = Fragments.empty(n)
    f.sample[:] = rng.integers(0, max(1, n // 50), n)
    f.time[:] = rng.uniform(0.0, 10.0, n)
    f.duration[:] = 0.1
    f.bin[:] = np.floor(f.time / 0.1).astype(np.int64)
    f.trace[:] = f.sample
    f.depth[:] = rng.uniform(4.0, 6.0, n)
    f.position[:] = rng.normal(size=(n, 3))
    f.normal[:] = f.position / np.linalg.norm(f.position, axis=1, keepdims=True)
    f.uv[:] = rng.uniform(0.0, 1.0, (n, 2))
    f.velocity[:] = rng.normal(scale=0.2, size=(n, 3))
    f.visible[:] = rng.random(n) < 0.5
    f.facing[:] = 1
    return f


def tree(i: int) -> GraphDesc:
    """Motion blur whose coverage fades with age (Float Curve) and whose colour comes from speed
    (Color Ramp) times noise; i varies a value so each call is a cold compile."""
    return GraphDesc(
        [N("frag", "FRAGMENT"), N("curve", "FLOAT_CURVE", {"curve": ((0.0, 1.0), (1.0, 0.0))}),
         N("ramp", "COLOR_RAMP", {"elements": ((0.0, (1, 0, 0, 1)), (0.5, (0, 0, 1, 1)))}),
         N("noise", "NOISE", {"detail": 1, "scale": 3.0 + i}), N("mix", "MIX_COLOR", {"blend_type": "MULTIPLY"}),
         N("blur", "EFFECT_MOTION_BLUR", {"window_past": 8.0}), N("out", "OUTPUT")],
        [L("frag", "age_normalized", "curve", "value"), L("curve", "value", "blur", "coverage_factor"),
         L("frag", "speed", "ramp", "factor"), L("ramp", "color", "mix", "a"), L("noise", "color", "mix", "b"),
         L("mix", "result", "blur", "emit_color"), L("blur", "effect", "out", "effects")])


def main():
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 200_000
    fr = fragments(n)
    shade = lambda f: np.full((len(f), 3), 0.5)   # noqa: E731
    inst = EffectInstance("MOTION_BLUR", 8.0, 0.0, {})
    ctx = builtin.make_context(inst, 10.0, shade, dt=0.1)

    ng.clear_cache()
    reps = 20
    t = time.perf_counter()
    for i in range(reps):
        ng.compile_graph(tree(i))
    cold = (time.perf_counter() - t) / reps
    t = time.perf_counter()
    for _ in range(reps):
        compiled = ng.compile_graph(tree(0))
    hot = (time.perf_counter() - t) / reps
    print(f"compile: cold {cold * 1e3:.2f} ms, cached {hot * 1e6:.1f} us (7 nodes, 7 links)")

    t = time.perf_counter()
    ref = builtin.motion_blur_program(fr, ctx)
    t_builtin = time.perf_counter() - t
    m = len(ref.index)
    print(f"fragments: {n} in, {m} emitted")
    print(f"built-in Motion Blur:                      {t_builtin * 1e3:8.1f} ms")
    no_noise = tree(0)
    no_noise.nodes = [nd for nd in no_noise.nodes if nd.name not in ("noise", "mix")]
    no_noise.links = [lk for lk in no_noise.links if lk.to_node != "mix" and lk.from_node != "mix"]
    no_noise.links.append(L("ramp", "color", "blur", "emit_color"))
    for label, c in (("+ Float Curve, Color Ramp (4 field nodes)", ng.compile_graph(no_noise)),
                     ("+ the same with Noise x Mix (6 field nodes)", compiled)):
        t = time.perf_counter()
        out = c.effects[0].program(fr, ctx)
        dt = time.perf_counter() - t
        assert np.array_equal(out.index, ref.index)
        print(f"{label}: {dt * 1e3:8.1f} ms ({(dt - t_builtin) / max(m, 1) * 1e9:.0f} ns per emitted fragment "
              "for the fields)")


if __name__ == "__main__":
    main()
