"""Benchmark and accuracy scenes built by code, each with its counterpart in the paper.

Import as `motion_effects.bench.scenes` after the checkout is importable as the package
`motion_effects` (tests/conftest.py, bench/accuracy.py).  Pure builders return SceneSnapshots
(no Blender); `build_bpy_comparison` builds the same comparison scene in Blender for Cycles, and
`fox_run` reads the skinned Fox through bpy.

Comparison scenes (ours vs Cycles, emission-only so shading is identical):
  checker   a flat 8x8 checkerboard square translating in its own plane, seen head-on (paper Fig. 5
            without the spotlight: an emission-only checker has an exact analytic box blur,
            `checker_reference`).  The two colours are two objects (one per checker parity), because a
            Material is per object.
  ball      a 1200-triangle UV sphere made of two objects (checker parity of the faces), spinning
            about the vertical and translating (paper Fig. 1 and 6, blur only).

Cost scenes (ours only; their effects have no Cycles counterpart):
  fig5_checker_spot   textured checker square, stationary spot light, box blur        (Fig. 5)
  fig1_ball           1200-tri ball, speed lines + instant, 160 TAO samples, dt 0.1   (Fig. 1, 6, Table 1)
  fig8_rod            spinning rod: ramp-weighted blur, time shift + strobe            (Fig. 8)
  fig7_bounce         bouncing ball, reference-time (TRACE_END) blur                   (Fig. 7)
  fox_run             the glTF Fox running (skinned), speed lines + instant            (production-like)
  wave_mesh(n)        a deforming wavy plane of ~n triangles, box blur                 (production scale)
"""
from __future__ import annotations

import math
import pathlib
from dataclasses import dataclass, field

import numpy as np

from motion_effects.effects.scene import (EffectInstance, Light, Material, ObjectSnapshot, RenderSettings,
                                          SceneSnapshot)
from motion_effects.tao.camera import Camera, look_at, perspective_frame
from motion_effects.tao.motion import MotionData

FOX_PATH = str(pathlib.Path(__file__).resolve().parents[1] / "assets" / "Fox.glb")   # credits: assets/README.md


# -- cameras --------------------------------------------------------------------------------------

@dataclass
class CameraSpec:
    """A perspective camera both renderers can be given exactly: Blender's lens / sensor (fit AUTO)."""

    eye: tuple
    target: tuple
    up: tuple = (0.0, 0.0, 1.0)
    lens_mm: float = 50.0
    sensor_mm: float = 36.0
    clip_start: float = 0.1
    clip_end: float = 1000.0

    def matrix(self) -> np.ndarray:
        return look_at(self.eye, self.target, self.up)

    def camera(self, width: int, height: int, spp: int = 1, seed: int = 0) -> Camera:
        return Camera(self.matrix(), width, height, perspective_frame(width, height, self.lens_mm, self.sensor_mm),
                      samples=spp, seed=seed, clip_start=self.clip_start, clip_end=self.clip_end)


# -- rigid parts ----------------------------------------------------------------------------------

@dataclass
class RigidMotion:
    """p(t) = R_axis(omega * (t - t_ref)) @ local + location + velocity * (t - t_ref): what a Blender
    object with LINEAR keyframes on location and on one rotation_euler channel does."""

    location: tuple
    velocity: tuple = (0.0, 0.0, 0.0)
    axis: int = 2           # rotation_euler channel: 0 X, 1 Y, 2 Z
    omega: float = 0.0      # rad per frame
    t_ref: float = 0.0

    def rotation(self, t: float) -> np.ndarray:
        return _rot(self.axis, self.omega * (t - self.t_ref))

    def offset(self, t: float) -> np.ndarray:
        return np.asarray(self.location, float) + np.asarray(self.velocity, float) * (t - self.t_ref)

    def apply(self, local: np.ndarray, times) -> np.ndarray:
        return np.stack([local @ self.rotation(t).T + self.offset(t) for t in np.atleast_1d(times)])

    def matrices(self, times) -> np.ndarray:
        """(N_t, 4, 4) world matrices [R(t) | offset(t)]: what MotionData.rigid stores (its positions
        agree with apply to rounding: the same products, summed by einsum instead of matmul)."""
        ts = np.atleast_1d(times)
        m = np.tile(np.eye(4), (ts.shape[0], 1, 1))
        for k, t in enumerate(ts):
            m[k, :3, :3] = self.rotation(t)
            m[k, :3, 3] = self.offset(t)
        return m


def _rot(axis: int, a: float) -> np.ndarray:
    """Blender's rotation matrix about one axis (right-handed, column vectors)."""
    c, s = math.cos(a), math.sin(a)
    if axis == 0:
        return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])
    if axis == 1:
        return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


@dataclass
class RigidPart:
    """One object of a comparison scene: local mesh, emission colour, shared rigid motion."""

    name: str
    local: np.ndarray
    faces: np.ndarray
    color: tuple
    motion: RigidMotion
    smooth_normals: np.ndarray | None = None


@dataclass
class ComparisonScene:
    """What both renderers are given: parts, camera, current frame, box window, world colour."""

    kind: str
    parts: list
    camera: CameraSpec
    frame: float
    shutter: float              # box window [frame - shutter/2, frame + shutter/2] (Cycles CENTER)
    world: tuple = (0.05, 0.05, 0.05)
    t_range: tuple = (0.0, 10.0)    # keyframed time range (linear keys at both ends)
    notes: dict = field(default_factory=dict)

    @property
    def window(self) -> tuple:
        return (self.frame - 0.5 * self.shutter, self.frame + 0.5 * self.shutter)


def _grid_quads(nx, ny, x0, x1, y0, y1):
    xs, ys = np.linspace(x0, x1, nx + 1), np.linspace(y0, y1, ny + 1)
    X, Y = np.meshgrid(xs, ys, indexing="xy")
    verts = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)
    w = nx + 1
    quads = [(j * w + i, j * w + i + 1, (j + 1) * w + i + 1, (j + 1) * w + i, i, j)
             for j in range(ny) for i in range(nx)]
    return verts, quads


def checker_cells(n: int = 8, size: float = 2.0):
    """The two parity sets of an n x n checker of side `size` centred at the origin in the plane
    z = 0: [(local verts, faces, [(x0, x1, y0, y1) per cell])] for parity 0 and 1."""
    out = []
    h = 0.5 * size
    step = size / n
    for parity in (0, 1):
        verts, faces, cells = [], [], []
        for j in range(n):
            for i in range(n):
                if (i + j) % 2 != parity:
                    continue
                x0, y0 = -h + i * step, -h + j * step
                x1, y1 = x0 + step, y0 + step
                b = len(verts)
                verts += [(x0, y0, 0.0), (x1, y0, 0.0), (x1, y1, 0.0), (x0, y1, 0.0)]
                faces += [(b, b + 1, b + 2), (b, b + 2, b + 3)]
                cells.append((x0, x1, y0, y1))
        out.append((np.array(verts, float), np.array(faces, np.int64), cells))
    return out


CHECKER_COLORS = ((0.9, 0.35, 0.08), (0.85, 0.85, 0.8))


def checker_comparison(shutter: float = 1.0, speed: float = 0.5, distance: float = 8.0) -> ComparisonScene:
    """Fig. 5 without the light: a 2 x 2 checker square sliding along +x at `speed` units per frame
    in the plane z = 0, camera on the axis at height `distance` (head-on, so the projection is an
    exact scale and the analytic reference holds for every pixel)."""
    motion = RigidMotion(location=(-2.5, 0.0, 0.0), velocity=(speed, 0.0, 0.0))
    parts = []
    for parity, (verts, faces, cells) in enumerate(checker_cells()):
        parts.append(RigidPart(f"Checker{parity}", verts, faces, CHECKER_COLORS[parity], motion))
    cam = CameraSpec(eye=(0.0, 0.0, distance), target=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0), lens_mm=50.0)
    sc = ComparisonScene("checker", parts, cam, frame=5.0, shutter=shutter, t_range=(0.0, 10.0))
    sc.notes["cells"] = [c for _, _, c in checker_cells()]
    sc.notes["speed"] = speed
    sc.notes["distance"] = distance
    return sc


def square_comparison(shutter: float = 1.0, speed: float = 0.5, distance: float = 8.0) -> ComparisonScene:
    """The checker's geometry as ONE object of one colour (a plain 2 x 2 square of 128 triangles):
    the same analytic reference, without boundaries between objects (before exact visibility, the
    per-bin visibility between objects made the two-object checker's error depend on dt)."""
    sc = checker_comparison(shutter, speed, distance)
    verts = np.concatenate([p.local for p in sc.parts])
    offs = np.cumsum([0] + [len(p.local) for p in sc.parts[:-1]])
    faces = np.concatenate([p.faces + o for p, o in zip(sc.parts, offs)])
    sc.parts = [RigidPart("Square", verts, faces, CHECKER_COLORS[0], sc.parts[0].motion)]
    sc.notes["cells"] = [[c for cells in sc.notes["cells"] for c in cells]]
    sc.kind = "square"
    return sc


def issue18_roll(verts, per_frame: int = 2):
    """Issue 18's rolling ball: (times, positions (N_t, V, 3)) of verts rolling along x from -6 to 6
    with two turns about y over frames 1..48, sampled per_frame times a frame."""
    verts = np.asarray(verts, dtype=np.float64)
    times = np.linspace(1.0, 48.0, 47 * int(per_frame) + 1)
    pos = []
    for t in times:
        f = (t - 1.0) / 47.0
        ang = -4.0 * math.pi * f
        c, s = math.cos(ang), math.sin(ang)
        rot = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
        pos.append(verts @ rot.T + [-6.0 + 12.0 * f, 0.0, 0.0])
    return times, np.array(pos)


def uv_sphere(radius=1.0, segments=40, rings=16):
    """(verts, faces, labels (F, 2) = (ring, segment)) of a closed UV sphere: segments * (2 rings - 2)
    triangles (40 x 16: 1200, the paper's ball)."""
    verts = [(0.0, 0.0, radius)]
    for r in range(1, rings):
        th = math.pi * r / rings
        for s in range(segments):
            ph = 2.0 * math.pi * s / segments
            verts.append((radius * math.sin(th) * math.cos(ph), radius * math.sin(th) * math.sin(ph),
                          radius * math.cos(th)))
    verts.append((0.0, 0.0, -radius))
    south = len(verts) - 1

    def v(r, s):
        return 1 + (r - 1) * segments + (s % segments)

    faces, labels = [], []
    for s in range(segments):
        faces.append((0, v(1, s), v(1, s + 1)))
        labels.append((0, s))
    for r in range(1, rings - 1):
        for s in range(segments):
            a, b, c, d = v(r, s), v(r + 1, s), v(r + 1, s + 1), v(r, s + 1)
            faces += [(a, b, c), (a, c, d)]
            labels += [(r, s), (r, s)]
    for s in range(segments):
        faces.append((v(rings - 1, s), south, v(rings - 1, s + 1)))
        labels.append((rings - 1, s))
    return np.array(verts, float), np.array(faces, np.int64), np.array(labels, np.int64)


def _split(verts, faces, mask):
    """The faces where mask holds, with their own compacted vertex list."""
    f = faces[mask]
    used, inv = np.unique(f.ravel(), return_inverse=True)
    return verts[used], inv.reshape(f.shape).astype(np.int64)


def ball_comparison(shutter: float = 1.0) -> ComparisonScene:
    """Fig. 1/6 blur only: the 1200-triangle ball, checker of 4 x 2 segments per check as two
    objects, spinning 0.35 rad/frame about the vertical (world Z) and moving +x at 0.3 units per
    frame, seen from the front; the pole is tilted toward the camera so the spin reads."""
    verts, faces, labels = uv_sphere(1.0, 40, 16)
    tilt = _rot(0, 0.45)
    verts = verts @ tilt.T
    parity = ((labels[:, 0] // 2) + (labels[:, 1] // 4)) % 2
    motion = RigidMotion(location=(-1.5, 0.0, 0.0), velocity=(0.3, 0.0, 0.0), axis=2, omega=0.35)
    parts = []
    for k in (0, 1):
        v, f = _split(verts, faces, parity == k)
        parts.append(RigidPart(f"Ball{k}", v, f, CHECKER_COLORS[k], motion))
    cam = CameraSpec(eye=(0.0, -7.0, 0.0), target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0), lens_mm=50.0)
    return ComparisonScene("ball", parts, cam, frame=5.0, shutter=shutter, t_range=(0.0, 10.0))


def square_fast_comparison() -> ComparisonScene:
    """The one-object square with a long blur: 3 units per frame over a 1-frame box window (about 12
    times the speed of `square`, a streak of ~1.5 square widths), the regime motion effects are for."""
    sc = square_comparison(speed=3.0)
    sc.parts[0].motion.location = (-15.0, 0.0, 0.0)     # centred on x = 0 at frame 5
    sc.kind = "square_fast"
    return sc


COMPARISONS = {"checker": checker_comparison, "square": square_comparison, "square_fast": square_fast_comparison,
               "ball": ball_comparison}


def comparison_snapshot(sc: ComparisonScene, width: int, height: int, spp: int = 1, tao_samples: int = 2,
                        dt: float = 0.05, seed: int = 0, filt: str = "BOX") -> SceneSnapshot:
    """Our engine's view of a comparison scene: each part a TAO of `tao_samples` uniform samples over
    the window, emission-only, one box MOTION_BLUR over the window."""
    lo, hi = sc.window
    times = np.linspace(lo, hi, max(int(tao_samples), 2))
    half = 0.5 * sc.shutter
    objects = []
    for p in sc.parts:
        m = MotionData.rigid(p.name, p.faces, times, p.local, p.motion.matrices(times))
        mat = Material(emission=tuple(p.color), emission_strength=1.0, emission_only=True)
        fx = [EffectInstance("MOTION_BLUR", window_past=half, window_future=half, params={"weight": "BOX"},
                             name="Blur")]
        objects.append(ObjectSnapshot(p.name, m, material=mat, effects=fx))
    settings = RenderSettings(frame=sc.frame, dt=dt, filter=filt, filter_width=1.0, world_color=sc.world,
                              transparent=False)
    return SceneSnapshot(sc.camera.camera(width, height, spp, seed), objects, settings=settings)


# -- the analytic reference of the checker ---------------------------------------------------------

def _ramp2(x):
    return 0.5 * np.maximum(x, 0.0) ** 2


def _overlap_integral(p0, p1, q0, q1, s0, s1):
    """Integral over s in [s0, s1] of |[p0, p1] & [q0 + s, q1 + s]| (exact: the overlap length is
    R(p1-q0-s) - R(p1-q1-s) - R(p0-q0-s) + R(p0-q1-s) with R the ramp, whose integral is R2)."""
    total = 0.0
    for c, sign in ((p1 - q0, 1.0), (p1 - q1, -1.0), (p0 - q0, -1.0), (p0 - q1, 1.0)):
        total = total + sign * (_ramp2(c - s0) - _ramp2(c - s1))
    return total


def checker_reference(sc: ComparisonScene, width: int, height: int) -> np.ndarray:
    """(H, W, 3) exact box-filtered, box-shuttered linear RGB of the checker scene (row 0 = bottom):
    per pixel, (1 / (pixel area * window)) * integral over the pixel and the window of the colour,
    i.e. per cell (area-time overlap) / (pixel area * window) times its colour, plus the world colour
    for the rest."""
    cam = sc.camera.camera(width, height)
    u0, v0, u1, v1 = cam.frame
    d = float(sc.notes["distance"])
    speed = float(sc.notes["speed"])
    lo, hi = sc.window
    x0_at = sc.parts[0].motion.offset(lo)[0]
    s0, s1 = 0.0, speed * (hi - lo)       # shift of the square over the window
    xs = (u0 + (u1 - u0) * np.arange(width + 1) / width) * d
    ys = (v0 + (v1 - v0) * np.arange(height + 1) / height) * d
    px0, px1 = xs[:-1][None, :], xs[1:][None, :]
    py0, py1 = ys[:-1][:, None], ys[1:][:, None]
    area = (px1 - px0) * (py1 - py0)
    img = np.zeros((height, width, 3))
    cover = np.zeros((height, width))
    for parity, cells in enumerate(sc.notes["cells"]):
        frac = np.zeros((height, width))
        for (cx0, cx1, cy0, cy1) in cells:
            oy = np.maximum(0.0, np.minimum(py1, cy1) - np.maximum(py0, cy0))
            ox = _overlap_integral(px0, px1, cx0 + x0_at, cx1 + x0_at, s0, s1) / speed   # frames * length
            frac += oy * ox / (area * (hi - lo))
        img += frac[:, :, None] * np.asarray(sc.parts[parity].color)
        cover += frac
    img += (1.0 - cover)[:, :, None] * np.asarray(sc.world)
    return img


# -- the same comparison scene in Blender, for Cycles ----------------------------------------------

def build_bpy_comparison(sc: ComparisonScene, width: int, height: int):
    """A fresh Blender scene equal to `sc` for Cycles: same camera (matrix, lens, sensor, fit AUTO),
    parts with LINEAR keyframes (location and the one rotation channel), emission shaders of the same
    colour (strength 1), world background of the world colour, box pixel filter of width 1, box
    shutter of length sc.shutter centred on sc.frame (motion_blur_position CENTER), no denoising, no
    adaptive sampling, no bounces (camera rays see emission directly).  Returns the bpy scene."""
    import bpy
    from mathutils import Matrix

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.context.preferences.edit.keyframe_new_interpolation_type = "LINEAR"
    scene = bpy.context.scene
    r = scene.render
    r.engine = "CYCLES"
    r.resolution_x, r.resolution_y, r.resolution_percentage = width, height, 100
    r.fps = 24
    r.use_motion_blur = True
    r.motion_blur_shutter = float(sc.shutter)
    r.motion_blur_position = "CENTER"
    r.film_transparent = False
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure = 0.0
    scene.view_settings.gamma = 1.0
    cy = scene.cycles
    cy.device = "CPU"
    cy.use_denoising = False
    cy.use_adaptive_sampling = False
    cy.pixel_filter_type = "BOX"
    cy.filter_width = 1.0
    cy.max_bounces = 0
    cy.sample_clamp_direct = 0.0
    cy.sample_clamp_indirect = 0.0

    world = bpy.data.worlds.new("World")
    if world.node_tree is None:
        world.use_nodes = True
    bg = world.node_tree.nodes.get("Background")
    bg.inputs["Color"].default_value = (*sc.world, 1.0)
    bg.inputs["Strength"].default_value = 1.0
    scene.world = world

    cd = bpy.data.cameras.new("Camera")
    cd.lens = sc.camera.lens_mm
    cd.sensor_width = sc.camera.sensor_mm
    cd.sensor_fit = "AUTO"
    cd.clip_start, cd.clip_end = sc.camera.clip_start, sc.camera.clip_end
    cam = bpy.data.objects.new("Camera", cd)
    scene.collection.objects.link(cam)
    cam.matrix_world = Matrix(sc.camera.matrix().tolist())
    scene.camera = cam

    t0, t1 = sc.t_range
    for p in sc.parts:
        me = bpy.data.meshes.new(p.name)
        me.from_pydata([tuple(v) for v in p.local], [], [tuple(int(i) for i in f) for f in p.faces])
        me.validate()
        ob = bpy.data.objects.new(p.name, me)
        scene.collection.objects.link(ob)
        mat = bpy.data.materials.new(p.name)
        if mat.node_tree is None:
            mat.use_nodes = True
        nt = mat.node_tree
        for n in list(nt.nodes):
            nt.nodes.remove(n)
        em = nt.nodes.new("ShaderNodeEmission")
        em.inputs["Color"].default_value = (*p.color, 1.0)
        em.inputs["Strength"].default_value = 1.0
        out = nt.nodes.new("ShaderNodeOutputMaterial")
        nt.links.new(em.outputs["Emission"], out.inputs["Surface"])
        me.materials.append(mat)
        m = p.motion
        for t in (t0, t1):
            ob.location = tuple(m.offset(t))
            ob.keyframe_insert("location", frame=t)
            rot = [0.0, 0.0, 0.0]
            rot[m.axis] = m.omega * (t - m.t_ref)
            ob.rotation_euler = rot
            ob.keyframe_insert("rotation_euler", frame=t)
        _linearize(ob)
        # Cycles samples the transform at 2^(steps-1)+1 times and interpolates them (slerp for the
        # rotation): exact for a constant-rate rotation about one axis whatever the count.
        ob.cycles.motion_steps = 2
    scene.frame_set(int(math.floor(sc.frame)), subframe=sc.frame - math.floor(sc.frame))
    return scene


def _linearize(ob):
    """Make every keyframe of ob's action LINEAR (the new-key preference is not honoured by every
    bpy build); handles layered actions (Blender 4.4+) and legacy ones."""
    act = ob.animation_data.action if ob.animation_data else None
    if act is None:
        return
    curves = list(getattr(act, "fcurves", []) or [])
    for layer in getattr(act, "layers", []):
        for strip in layer.strips:
            for bag in getattr(strip, "channelbags", []):
                curves += list(bag.fcurves)
    for fc in curves:
        for kp in fc.keyframe_points:
            kp.interpolation = "LINEAR"
        fc.update()


def check_bpy_motion(sc: ComparisonScene, scene, times=None) -> float:
    """Largest distance between Blender's evaluated world vertex positions and RigidMotion.apply at
    `times` (default: the window's ends and centre); restores the frame.  This is how we know both
    renderers see the same motion."""
    lo, hi = sc.window
    times = (lo, sc.frame, hi) if times is None else times
    worst = 0.0
    import bpy
    for t in times:
        scene.frame_set(int(math.floor(t)), subframe=t - math.floor(t))
        for p in sc.parts:
            ob = bpy.data.objects[p.name]
            mw = np.array(ob.matrix_world, dtype=np.float64)
            world = p.local @ mw[:3, :3].T + mw[:3, 3]
            worst = max(worst, float(np.abs(world - p.motion.apply(p.local, [t])[0]).max()))
    scene.frame_set(int(math.floor(sc.frame)), subframe=sc.frame - math.floor(sc.frame))
    return worst


def render_cycles(scene, samples: int, path: str, seed: int = 0) -> tuple:
    """Render the current frame with Cycles at `samples` spp; returns ((H, W, 3) linear RGB with row
    0 = bottom, seconds of bpy.ops.render.render).  The EXR is float32 and scene-linear (no view
    transform is applied to float files)."""
    import time

    import bpy
    import OpenImageIO as oiio

    scene.cycles.samples = int(samples)
    scene.cycles.seed = int(seed)
    scene.render.filepath = path
    s = scene.render.image_settings
    s.file_format = "OPEN_EXR"
    s.color_depth = "32"
    s.color_mode = "RGBA"
    s.exr_codec = "NONE"
    t0 = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    seconds = time.perf_counter() - t0
    buf = oiio.ImageBuf(path)
    px = buf.get_pixels(oiio.FLOAT)
    if px is None or px.ndim != 3:
        raise RuntimeError(f"render_cycles: could not read '{path}': {oiio.geterror()}")
    return np.ascontiguousarray(px[::-1, :, :3], dtype=np.float64), seconds


# -- cost scenes (ours only) -------------------------------------------------------------------------

def _obj(name, motion, material, effects, seed_vertices=None):
    return ObjectSnapshot(name, motion, material=material, effects=effects, seed_vertices=seed_vertices)


def checker_texture(path: str, n: int = 256, checks: int = 8) -> str:
    """An n x n sRGB PNG checker (checks x checks squares) written with OpenImageIO; returns path."""
    import OpenImageIO as oiio
    i = np.arange(n) * checks // n
    mask = (i[:, None] + i[None, :]) % 2 == 0
    img = np.where(mask[:, :, None], np.array([0.9, 0.35, 0.08]), np.array([0.92, 0.92, 0.88]))
    out = oiio.ImageOutput.create(path)
    if out is None or not out.open(path, oiio.ImageSpec(n, n, 3, oiio.TypeUInt8)):
        raise OSError(f"cannot write the checker texture '{path}': {oiio.geterror()}")
    out.write_image(np.ascontiguousarray(np.round(img * 255).astype(np.uint8)))
    out.close()
    return path


def fig5_checker_spot(width=640, height=360, spp=4, dt=0.05, texture=None) -> SceneSnapshot:
    """Fig. 5: a textured checker square (one object, UVs) sliding past a stationary spot light,
    Lambert shading, box blur over one frame."""
    verts, quads = _grid_quads(8, 8, -1.0, 1.0, -1.0, 1.0)
    faces, uvs = [], []
    for a, b, c, d, i, j in quads:
        faces += [(a, b, c), (a, c, d)]
        uv = lambda k: ((verts[k, 0] + 1) / 2, (verts[k, 1] + 1) / 2)  # noqa: E731
        uvs += [(uv(a), uv(b), uv(c)), (uv(a), uv(c), uv(d))]
    motion = RigidMotion(location=(-2.5, 0.0, 0.0), velocity=(0.5, 0.0, 0.0))
    times = np.linspace(0.0, 10.0, 11)
    m = MotionData.rigid("CheckerSquare", np.array(faces), times, verts, motion.matrices(times), uvs=np.array(uvs))
    mat = Material(base_color=(0.8, 0.8, 0.8), base_color_texture=texture, specular=0.0)
    spot = Light("SPOT", position=(0.0, 0.0, 3.0), direction=(0.0, 0.0, -1.0), energy=300.0,
                 spot_size=math.radians(50.0), spot_blend=0.3)
    fx = [EffectInstance("MOTION_BLUR", window_past=0.5, window_future=0.5, name="Blur")]
    cam = CameraSpec(eye=(0.0, -4.0, 6.0), target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)).camera(width, height, spp)
    return SceneSnapshot(cam, [_obj("CheckerSquare", m, mat, fx)], lights=[spot],
                         settings=RenderSettings(frame=5.0, dt=dt, world_color=(0.02, 0.02, 0.025)))


def _ball_motion_data(name, tao_samples, t0, t1, speed=0.3, omega=0.35):
    verts, faces, _ = uv_sphere(1.0, 40, 16)
    verts = verts @ _rot(0, 0.45).T
    rm = RigidMotion(location=(-2.0 - speed * t0, 0.0, 0.0), velocity=(speed, 0.0, 0.0), axis=2, omega=omega)
    times = np.linspace(t0, t1, tao_samples)
    # stored by matrices only (a rigid object's TAO); on the unit sphere the vertex is its own normal
    return MotionData.rigid(name, faces, times, verts, rm.matrices(times), local_normals=verts)


def fig1_ball(width=1280, height=720, spp=1, tao_samples=160, dt=0.1) -> SceneSnapshot:
    """Fig. 1/6 and the paper's Table 1 row: the 1200-triangle ball, 160 TAO samples over the 16
    frames of the speed lines' range, trace spacing 0.1, speed lines (tubular) + the current-frame
    instant, Lambert and a sun."""
    frame = 16.0
    m = _ball_motion_data("Ball", tao_samples, 0.0, frame)
    mat = Material(base_color=(0.8, 0.15, 0.1), specular=0.2, roughness=0.4)
    fx = [EffectInstance("SPEED_LINES", window_past=16.0, params={"length": 14.0, "width": 0.06, "seed_count": 24,
                                                                  "tubular": True}, name="Lines"),
          EffectInstance("INSTANT", name="Ball")]
    cam = CameraSpec(eye=(1.0, -12.0, 1.0), target=(1.0, 0.0, 0.0)).camera(width, height, spp)
    return SceneSnapshot(cam, [_obj("Ball", m, mat, fx)], lights=[Light("SUN", direction=(0.4, 0.6, -0.7), energy=3.0)],
                         settings=RenderSettings(frame=frame, dt=dt, world_color=(0.18, 0.2, 0.24)))


def fig8_rod(width=640, height=360, spp=2, tao_samples=49, dt=0.1) -> SceneSnapshot:
    """Fig. 8: a rod (box 0.2 x 0.2 x 4) spinning 0.3 rad/frame about the view axis; one copy with a
    ramp-weighted blur over 3 frames, one with time shift (fast tips lag) + strobe every 2 frames."""
    bx = np.array([[x, y, z] for x in (-0.1, 0.1) for y in (-0.1, 0.1) for z in (-2.0, 2.0)])
    q = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = np.array([f for a, b, c, d in q for f in ((a, b, c), (a, c, d))])
    frame = 12.0
    times = np.linspace(0.0, frame, tao_samples)
    objs = []
    for name, x, fx in (
            ("RodBlur", -2.6, [EffectInstance("MOTION_BLUR", window_past=3.0, params={"weight": "RAMP"}, name="Blur")]),
            ("RodShift", 2.6, [EffectInstance("TIME_SHIFT", params={"magnitude": -6.0, "max_shift": 6.0}, name="Shift"),
                               EffectInstance("STROBOSCOPIC", window_past=6.0, params={"spacing": 2.0}, name="Strobe")])):
        rm = RigidMotion(location=(x, 0.0, 0.0), axis=1, omega=0.3)
        m = MotionData.rigid(name, faces, times, bx, rm.matrices(times))
        objs.append(_obj(name, m, Material(base_color=(0.15, 0.45, 0.9), specular=0.2), fx))
    cam = CameraSpec(eye=(0.0, -14.0, 0.0), target=(0.0, 0.0, 0.0)).camera(width, height, spp)
    return SceneSnapshot(cam, objs, lights=[Light("SUN", direction=(0.3, 0.8, -0.5), energy=3.0)],
                         settings=RenderSettings(frame=frame, dt=dt, world_color=(0.1, 0.1, 0.12)))


def fig7_bounce(width=640, height=360, spp=2, tao_samples=97, dt=0.1) -> SceneSnapshot:
    """Fig. 7: a ball bouncing (|sin| height, constant x speed) with the reference-time blur
    (TRACE_END): the trail's blur grows with the time since the ball passed."""
    verts, faces, _ = uv_sphere(0.5, 24, 12)
    frame = 12.0
    times = np.linspace(0.0, frame, tao_samples)
    pos = np.stack([verts + [-4.0 + 0.6 * t, 0.0, 0.5 + 3.0 * abs(math.sin(math.pi * t / 6.0))] for t in times])
    m = MotionData("Bounce", faces, times, pos)
    fx = [EffectInstance("MOTION_BLUR", window_past=12.0, params={"reference": "TRACE_END", "weight": "RAMP",
                                                                  "blur_length": 0.5, "blur_growth": 0.5},
                         name="RefBlur"),
          EffectInstance("INSTANT", name="Ball")]
    cam = CameraSpec(eye=(0.0, -14.0, 2.0), target=(0.0, 0.0, 2.0)).camera(width, height, spp)
    return SceneSnapshot(cam, [_obj("Bounce", m, Material(base_color=(0.9, 0.6, 0.1)), fx)],
                         lights=[Light("SUN", direction=(0.3, 0.8, -0.5), energy=3.0)],
                         settings=RenderSettings(frame=frame, dt=dt, world_color=(0.15, 0.15, 0.18)))


def wave_grid_size(n_tris: int) -> int:
    """Quads per side of a grid with about n_tris triangles (2 n^2)."""
    return max(1, int(round(math.sqrt(n_tris / 2.0))))


def wave_mesh(n_tris=37_000, width=960, height=540, spp=1, tao_samples=60, dt=0.1, window=1.0) -> SceneSnapshot:
    """A production-scale deforming mesh: a 6 x 6 plane of ~n_tris triangles with a travelling wave
    z = 0.35 sin(2.2 x - 0.9 t) cos(1.7 y + 0.4 t), drifting +x at 0.25 units per frame, seen at an
    angle; TAO of `tao_samples` uniform samples over the box blur's window of `window` frames."""
    n = wave_grid_size(n_tris)
    verts, quads = _grid_quads(n, n, -3.0, 3.0, -3.0, 3.0)
    faces = np.array([f for a, b, c, d, _, _ in quads for f in ((a, b, c), (a, c, d))])
    frame = 10.0
    times = np.linspace(frame - window, frame, tao_samples)
    x, y = verts[:, 0], verts[:, 1]
    pos = np.empty((times.size, verts.shape[0], 3))
    for k, t in enumerate(times):
        pos[k, :, 0] = x + 0.25 * (t - frame)
        pos[k, :, 1] = y
        pos[k, :, 2] = 0.35 * np.sin(2.2 * x - 0.9 * t) * np.cos(1.7 * y + 0.4 * t)
    m = MotionData(f"Wave{len(faces)}", faces, times, pos)
    fx = [EffectInstance("MOTION_BLUR", window_past=window, name="Blur")]
    cam = CameraSpec(eye=(0.0, -7.5, 5.5), target=(0.0, 0.0, 0.0)).camera(width, height, spp)
    return SceneSnapshot(cam, [_obj(m.name, m, Material(base_color=(0.3, 0.6, 0.35), specular=0.3), fx)],
                         lights=[Light("SUN", direction=(0.3, 0.5, -0.8), energy=3.0)],
                         settings=RenderSettings(frame=frame, dt=dt, world_color=(0.1, 0.1, 0.12)))


def fox_run(width=640, height=360, spp=2, per_frame=4, dt=0.1, path=FOX_PATH) -> SceneSnapshot:
    """The glTF Fox (CC-BY 4.0) running its "Run" action while translating +x, read through bpy:
    per sample time one frame_set, the evaluated (skinned) mesh's world positions.  Speed lines over
    8 frames + the current-frame instant.  Needs bpy; replaces the current Blender file."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    before = set(bpy.data.objects)
    bpy.ops.import_scene.gltf(filepath=str(path))
    new = [o for o in bpy.data.objects if o not in before]
    arm = next(o for o in new if o.type == "ARMATURE")
    mesh = next(o for o in new if o.type == "MESH")
    # Blender 4.4+'s glTF importer names the action "Run", 4.2's "Run_root"
    arm.animation_data.action = bpy.data.actions.get("Run") or next(
        a for a in bpy.data.actions if a.name.startswith("Run_"))
    arm.scale = (0.022, 0.022, 0.022)
    arm.rotation_euler = (0.0, 0.0, math.radians(90.0))
    scene = bpy.context.scene
    frame = 10.0
    times = np.linspace(frame - 8.0, frame, int(8 * per_frame) + 1)
    positions, faces = [], None
    dg = bpy.context.evaluated_depsgraph_get()
    for t in times:
        arm.location = (-3.0 + 0.28 * t, 0.0, 0.0)
        scene.frame_set(int(math.floor(t)), subframe=float(t - math.floor(t)))
        ob = mesh.evaluated_get(dg)
        me = ob.to_mesh()
        co = np.empty(len(me.vertices) * 3, np.float32)
        me.vertices.foreach_get("co", co)
        if faces is None:
            me.calc_loop_triangles()
            tri = np.empty(len(me.loop_triangles) * 3, np.int32)
            me.loop_triangles.foreach_get("vertices", tri)
            faces = tri.reshape(-1, 3)
        mw = np.array(ob.matrix_world, dtype=np.float64)
        positions.append(co.reshape(-1, 3).astype(np.float64) @ mw[:3, :3].T + mw[:3, 3])
        ob.to_mesh_clear()
    m = MotionData("Fox", faces, times, np.stack(positions))
    fx = [EffectInstance("SPEED_LINES", window_past=8.0, params={"length": 8.0, "width": 0.04, "seed_count": 10},
                         name="Lines"),
          EffectInstance("INSTANT", name="Fox")]
    cam = CameraSpec(eye=(0.0, -9.0, 1.6), target=(0.0, 0.0, 0.8)).camera(width, height, spp)
    return SceneSnapshot(cam, [_obj("Fox", m, Material(base_color=(0.8, 0.45, 0.2)), fx)],
                         lights=[Light("SUN", direction=(0.3, 0.6, -0.7), energy=3.0)],
                         settings=RenderSettings(frame=frame, dt=dt, world_color=(0.15, 0.16, 0.2)))
