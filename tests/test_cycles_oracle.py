"""Cycles as an external oracle (DESIGN.md §8): a box-shuttered square sliding in its own plane,
emission-only, rendered by Cycles (through bpy, in this process) and by our engine from the same
scene description (bench/scenes.py: same camera matrix, lens, sensor, frame, window, colours).

Tolerances come from Cycles' own Monte-Carlo noise: a Cycles pixel is the mean of N samples, each of
which sees the square (colour S) or the world (colour W), so with p the exact coverage its standard
deviation per channel is at most sigma_p = |S - W| sqrt(p (1 - p) / N) (plain Monte Carlo; Cycles'
low-discrepancy sampling does better, so the bound is conservative).  The mean absolute error of an
unbiased render is then below the mean sigma_p; we allow 3x that.
"""
import math

import numpy as np

from motion_effects.bench import scenes as S
from motion_effects.effects import builtin  # noqa: F401  (registers the built-in effects)
from motion_effects.effects.render import render

W, H = 32, 24
CYCLES_SPP = 1024


def _exact_per_sample(sc, cam):
    """Our engine's exact answer: per pixel sample (at the camera's own jittered positions) the
    time inside the square / window, times the colour, over the world for the rest; box-filtered."""
    d = float(sc.notes["distance"])
    speed = float(sc.notes["speed"])
    lo, hi = sc.window
    dirs = cam.sample_directions()
    x, y = dirs[:, 0] * d, dirs[:, 1] * d          # the head-on plane z = 0 at distance d
    x0 = sc.parts[0].motion.offset(lo)[0]
    half = 1.0
    # inside while |x - (x0 + speed (t - lo))| < 1 and |y| < 1
    t_a = lo + (x - half - x0) / speed
    t_b = lo + (x + half - x0) / speed
    inside = np.clip(np.minimum(t_b, hi) - np.maximum(t_a, lo), 0.0, None) / (hi - lo)
    inside = np.where(np.abs(y) < half, inside, 0.0)
    col = np.asarray(sc.parts[0].color)
    world = np.asarray(sc.world)
    vals = inside[:, None] * col + (1.0 - inside)[:, None] * world
    return vals.reshape(cam.height, cam.width, cam.samples, 3).mean(axis=2)


def test_ours_is_exact_per_pixel_sample_on_the_perspective_square():
    sc = S.square_comparison()
    snap = S.comparison_snapshot(sc, W, H, spp=16, tao_samples=2, dt=0.05)
    ours = render(snap, dtype=np.float64)["Combined"][:, :, :3]
    exact = _exact_per_sample(sc, snap.camera)
    assert np.abs(ours - exact).max() < 1e-9


def test_converged_cycles_box_shutter_agrees_with_ours_and_the_analytic_blur(tmp_path):
    import bpy  # noqa: F401  (headless Blender: the oracle)

    sc = S.square_comparison()
    ref = S.checker_reference(sc, W, H)           # exact pixel-area x window integral
    scene = S.build_bpy_comparison(sc, W, H)
    # both renderers see the same motion: Blender's evaluated positions equal the scene's to float32
    assert S.check_bpy_motion(sc, scene) < 1e-5
    cyc, _ = S.render_cycles(scene, CYCLES_SPP, str(tmp_path / "cycles.exr"), seed=3)

    # coverage p per pixel from the exact reference (one colour over the world)
    col, world = np.asarray(sc.parts[0].color), np.asarray(sc.world)
    p = np.clip((ref[:, :, 0] - world[0]) / (col[0] - world[0]), 0.0, 1.0)
    sigma = np.abs(col - world)[None, None, :] * np.sqrt(p * (1.0 - p) / CYCLES_SPP)[:, :, None]
    sigma_mean = float(sigma.mean())
    assert sigma_mean > 0.0                     # the blur is really there (partly covered pixels)
    assert 0.05 < float(p.mean()) < 0.5

    # Cycles is unbiased against the analytic blur: no shutter offset, same camera, same colours
    err_cycles = np.abs(cyc - ref)
    assert float(err_cycles.mean()) < 3.0 * sigma_mean, (err_cycles.mean(), sigma_mean)
    assert abs(float((cyc - ref).mean())) < 3.0 * math.sqrt(float((sigma ** 2).sum())) / sigma.size
    # fully covered and empty pixels have no noise at all
    flat = (p == 0.0) | (p == 1.0)
    assert flat.sum() > 100 and float(err_cycles[flat].max()) < 1e-5

    # ours (16 stratified spp) against converged Cycles: within Cycles' noise plus our own pixel
    # sampling error, measured against the exact image
    ours = render(S.comparison_snapshot(sc, W, H, spp=16, tao_samples=2, dt=0.05), dtype=np.float64)["Combined"][:, :, :3]
    # (time is exact, test above; what is left is the spatial sampling of 16 spp)
    ours_err = float(np.abs(ours - ref).mean())
    assert float(np.abs(ours - cyc).mean()) < 3.0 * sigma_mean + ours_err


def test_a_shutter_offset_would_be_caught(tmp_path):
    """The oracle can fail: the same comparison with Cycles' shutter at START instead of CENTER
    (the window moved by half its length) is far outside the tolerance."""
    import bpy  # noqa: F401

    sc = S.square_comparison()
    ref = S.checker_reference(sc, W, H)
    scene = S.build_bpy_comparison(sc, W, H)
    scene.render.motion_blur_position = "START"
    cyc, _ = S.render_cycles(scene, 64, str(tmp_path / "start.exr"))
    col, world = np.asarray(sc.parts[0].color), np.asarray(sc.world)
    p = np.clip((ref[:, :, 0] - world[0]) / (col[0] - world[0]), 0.0, 1.0)
    sigma = np.abs(col - world)[None, None, :] * np.sqrt(p * (1.0 - p) / 64)[:, :, None]
    assert float(np.abs(cyc - ref).mean()) > 3.0 * float(sigma.mean())
