"""Pictures for docs/: each built-in effect on the spinning, translating checkered ball (paper Fig. 1, 6).

    .venv/bin/python tools/render_docs_images.py [--out docs] [--width 480 --height 270] [--spp 4]

Pure pipeline (effects.render.render on a SceneSnapshot built here), no Blender.  The checker texture
is made with numpy and written with OpenImageIO to a temporary file, so it goes through the same
texture path (OIIO TextureSystem, UV v flip, sRGB decode) as a Blender image would.  Writes one PNG
per effect (sRGB view transform of Combined) into --out.  bench/bench_effects.py reuses ball_scene().
"""
from __future__ import annotations

import argparse
import importlib.util
import pathlib
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
PKG = "motion_effects"


def load_package():
    """Import the checkout as the package `motion_effects` (its extension id), like tests/conftest.py."""
    if PKG not in sys.modules:
        spec = importlib.util.spec_from_file_location(PKG, ROOT / "__init__.py", submodule_search_locations=[str(ROOT)])
        module = importlib.util.module_from_spec(spec)
        sys.modules[PKG] = module
        spec.loader.exec_module(module)
    return sys.modules[PKG]


def write_checker(path: str, n: int = 256, checks: int = 8, a=(0.9, 0.08, 0.05), b=(0.95, 0.95, 0.92)) -> str:
    """An n x n sRGB PNG checkerboard with checks x checks squares (8 bit)."""
    import OpenImageIO as oiio

    i = np.arange(n) * checks // n
    mask = (i[:, None] + i[None, :]) % 2 == 0
    img = np.where(mask[:, :, None], np.array(a), np.array(b))
    data = np.ascontiguousarray(np.round(img * 255).astype(np.uint8))
    out = oiio.ImageOutput.create(path)
    if out is None or not out.open(path, oiio.ImageSpec(n, n, 3, oiio.TypeUInt8)):
        raise OSError(f"cannot write the checker texture '{path}': {oiio.geterror()}")
    out.write_image(data)
    out.close()
    return path


def uv_sphere(radius: float = 1.0, segments: int = 32, rings: int = 16):
    """(local vertices (V, 3), faces (F, 3), per-corner UVs (F, 3, 2)) of a UV sphere; the seam
    vertices are duplicated so UVs stay continuous inside every face."""
    th = np.linspace(0.0, np.pi, rings + 1)             # polar angle from +z
    ph = np.linspace(0.0, 2.0 * np.pi, segments + 1)    # azimuth (last column = seam copy)
    T, P = np.meshgrid(th, ph, indexing="ij")
    verts = radius * np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], axis=-1).reshape(-1, 3)
    uv = np.stack([P / (2.0 * np.pi), 1.0 - T / np.pi], axis=-1).reshape(-1, 2)
    idx = np.arange((rings + 1) * (segments + 1)).reshape(rings + 1, segments + 1)
    faces = []
    for r in range(rings):
        for s in range(segments):
            a, b, c, d = idx[r, s], idx[r + 1, s], idx[r + 1, s + 1], idx[r, s + 1]
            if r > 0:
                faces.append((a, b, d))
            if r < rings - 1:
                faces.append((b, c, d))
    faces = np.array(faces, dtype=np.int64)
    return verts, faces, uv[faces]


def _rot_y(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def ball_scene(width=480, height=270, effects=(), frame=16.0, spp=4, texture=None, dt=0.25,
               segments=32, rings=16, filt="BLACKMAN_HARRIS"):
    """The rolling checkered ball: radius 1, moving +x at 0.4 units per frame and rolling (spin about
    +y at 0.4 rad per frame), sampled every half frame over frames 0..24, seen from the front."""
    load_package()
    from motion_effects.effects.scene import Light, Material, ObjectSnapshot, RenderSettings, SceneSnapshot
    from motion_effects.tao.camera import Camera, look_at, perspective_frame
    from motion_effects.tao.motion import MotionData

    local, faces, uvs = uv_sphere(1.0, segments, rings)
    # tilt the pole toward the camera a little so the spin reads in 3D
    tilt = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(0.5), -np.sin(0.5)], [0.0, np.sin(0.5), np.cos(0.5)]])
    local = local @ tilt.T
    times = np.arange(0.0, 24.0 + 1e-9, 0.5)
    speed, spin = 0.4, 0.4
    pos = np.empty((times.size, local.shape[0], 3))
    nrm = np.empty_like(pos)
    for k, t in enumerate(times):
        r = _rot_y(spin * t)
        nrm[k] = local @ r.T
        pos[k] = nrm[k] + np.array([-5.0 + speed * t, 0.0, 0.0])
    motion = MotionData("Ball", faces, times, pos, uvs=uvs, normals=nrm)
    cam = Camera(look_at((0.0, -14.0, 1.5), (0.0, 0.0, 0.0)), width, height,
                 perspective_frame(width, height, lens_mm=50.0), samples=spp, seed=1)
    mat = Material(base_color=(0.8, 0.1, 0.1), base_color_texture=texture, roughness=0.4, specular=0.3)
    lights = [Light("SUN", direction=(0.4, 0.6, -0.7), energy=3.0),
              Light("POINT", position=(-4.0, -6.0, 5.0), energy=400.0, color=(1.0, 0.95, 0.85))]
    settings = RenderSettings(frame=float(frame), dt=dt, filter=filt, filter_width=1.5,
                              world_color=(0.18, 0.2, 0.24), transparent=False)
    obj = ObjectSnapshot("Ball", motion, material=mat, effects=list(effects))
    return SceneSnapshot(cam, [obj], lights=lights, settings=settings)


def docs_effects():
    """name -> effect list for each picture."""
    load_package()
    from motion_effects.effects.scene import EffectInstance as E

    return {
        "ball_instant": [],
        "ball_motion_blur": [E("MOTION_BLUR", window_past=1.5, window_future=0.0, name="Blur")],
        "ball_speed_lines": [E("SPEED_LINES", window_past=12.0, params={"length": 10.0, "width": 0.08,
                                                                       "seed_count": 24}, name="Lines"),
                             E("INSTANT", name="Ball")],
        "ball_stroboscopic": [E("STROBOSCOPIC", window_past=12.0, params={"spacing": 3.0}, name="Strobe")],
        "ball_time_shift": [E("TIME_SHIFT", params={"magnitude": -4.0, "max_shift": 4.0}, name="Shift"),
                            E("MOTION_BLUR", window_past=2.0, name="Blur")],
        "ball_all": [E("SPEED_LINES", window_past=12.0, params={"length": 10.0, "width": 0.08, "seed_count": 24},
                       name="Lines"),
                     E("STROBOSCOPIC", window_past=12.0, params={"spacing": 3.0}, name="Strobe"),
                     E("MOTION_BLUR", window_past=2.0, name="Blur")],
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "docs"))
    ap.add_argument("--width", type=int, default=480)
    ap.add_argument("--height", type=int, default=270)
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--only", nargs="*", help="picture names to render (default: all)")
    args = ap.parse_args(argv)
    load_package()
    from motion_effects.effects import builtin  # noqa: F401  (registers the built-in effects)
    from motion_effects.effects.exr import write_png
    from motion_effects.effects.render import render

    out_dir = pathlib.Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        tex = write_checker(str(pathlib.Path(tmp) / "checker.png"))
        for name, effects in docs_effects().items():
            if args.only and name not in args.only:
                continue
            scene = ball_scene(args.width, args.height, effects, spp=args.spp, texture=tex)
            stats = {}
            t0 = time.perf_counter()
            layers = render(scene, stats=stats)
            path = out_dir / f"{name}.png"
            write_png(layers["Combined"], path)
            print(f"{path}: {time.perf_counter() - t0:.2f} s, {stats.get('n_fragments', 0)} fragments, "
                  f"{stats.get('n_emitted', 0)} emitted", flush=True)
            for w in stats.get("warnings", []):
                print("  warning:", w)


if __name__ == "__main__":
    main()
