"""Instant render (Embree), EXR/PNG output and the pure render entry point."""
import numpy as np
import pytest

from motion_effects.effects.exr import to_display, write_exr, write_png
from motion_effects.effects.instant import instant_fragments
from motion_effects.tao.camera import Camera, look_at, ortho_frame, perspective_frame
from motion_effects.tao.motion import MotionData


def _square(x0, x1, y0, y1, z=0.0, times=(0.0,), dx=0.0, name="square"):
    base = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], float)
    pos = np.stack([base + [dx * t, 0, 0] for t in times])
    uvs = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], float)
    return MotionData(name, np.array([[0, 1, 2], [0, 2, 3]]), np.array(times, float), pos, uvs=uvs)


def _ortho_camera(w=8, h=8, scale=8.0, z=10.0, clip_start=0.1):
    # pixel (col i, row j) centre at x = -4 + i + 0.5, y = -4 + j + 0.5
    return Camera(look_at((0, 0, z), (0, 0, 0), up=(0, 1, 0)), w, h, ortho_frame(w, h, scale),
                  projection="ORTHO", clip_start=clip_start)


def test_instant_square_exact_coverage_and_depth():
    cam = _ortho_camera()
    sq = _square(-2.0, 1.0, -1.0, 3.0, z=0.25)  # covers columns 2..4, rows 3..6
    fr = instant_fragments([(3, sq)], cam, 0.0)
    cov = np.zeros(64)
    cov[fr.sample] = 1
    cols, rows = np.meshgrid(np.arange(8), np.arange(8))
    cx, cy = cols.ravel() - 3.5, rows.ravel() - 3.5
    expect = (cx > -2) & (cx < 1) & (cy > -1) & (cy < 3)
    assert np.array_equal(cov.astype(bool), expect)
    assert np.all(fr.depth == 9.75)
    assert np.all(fr.obj == 3) and np.all(fr.visible) and np.all(fr.facing == 1)
    np.testing.assert_allclose(fr.position[:, 2], 0.25, rtol=0, atol=0)
    # UV is the linear map of the square: u = (x + 2) / 3, v = (y + 1) / 4
    np.testing.assert_allclose(fr.uv[:, 0], (fr.position[:, 0] + 2) / 3, atol=1e-14)
    np.testing.assert_allclose(fr.uv[:, 1], (fr.position[:, 1] + 1) / 4, atol=1e-14)


def test_instant_perspective_depth_and_time():
    cam = Camera(look_at((0, 0, 4), (0, 0, 0), up=(0, 1, 0)), 16, 9, perspective_frame(16, 9))
    sq = _square(-10, 10, -10, 10, times=(0.0, 2.0), dx=1.0)
    fr = instant_fragments([(0, sq)], cam, 1.0)
    assert len(fr) == 16 * 9
    np.testing.assert_allclose(fr.depth, 4.0, rtol=1e-15)
    np.testing.assert_allclose(fr.velocity, np.broadcast_to([1.0, 0, 0], (len(fr), 3)), rtol=1e-15)
    assert np.all(fr.time == 1.0)


def test_instant_respects_clip_start_and_nearest_object():
    cam = _ortho_camera(clip_start=1.0)
    near = _square(-4, 0, -4, 4, z=9.5, name="behind_near_plane")  # depth 0.5 < clip_start
    mid = _square(-4, 4, -4, 4, z=2.0, name="mid")
    far = _square(-4, 4, -4, 4, z=-3.0, name="far")
    fr = instant_fragments([(0, near), (1, mid), (2, far)], cam, 0.0)
    assert len(fr) == 64 and np.all(fr.obj == 1) and np.all(fr.depth == 8.0)


def test_huge_world_coordinates():
    off = 2.0 ** 27
    cam = Camera(look_at((off, off, 10), (off, off, 0), up=(0, 1, 0)), 8, 8, ortho_frame(8, 8, 8.0),
                 projection="ORTHO")
    sq = _square(off - 2.0, off + 1.0, off - 1.0, off + 3.0)
    fr = instant_fragments([(0, sq)], cam, 0.0)
    # camera-relative arithmetic: depth keeps full precision (one rounding of the barycentric sum),
    # where world-space float64 would leave ~2^27 * eps = 3e-8 and float32 Embree ~16
    assert len(fr) == 12
    np.testing.assert_allclose(fr.depth, 10.0, rtol=1e-15)


def test_exr_round_trip(tmp_path):
    import OpenImageIO as oiio
    rng = np.random.default_rng(5)
    layers = {"Combined": rng.random((3, 5, 4)).astype(np.float32),
              "Depth": rng.random((3, 5, 1)).astype(np.float32) * 100,
              "SpeedLines": rng.random((3, 5, 4)).astype(np.float32)}
    layers["Depth"][0, 0, 0] = 1e10
    path = tmp_path / "out.exr"
    write_exr(layers, path)
    inp = oiio.ImageInput.open(str(path))
    spec = inp.spec()
    names = list(spec.channelnames)
    data = inp.read_image("float")
    inp.close()
    assert names[:5] == ["Combined.R", "Combined.G", "Combined.B", "Combined.A", "Depth.Z"]
    assert "SpeedLines.A" in names
    data = data[::-1]  # file top row first, layers bottom row first
    for name, arr in layers.items():
        letters = "RGBA" if arr.shape[2] == 4 else "Z"
        for c, letter in enumerate(letters):
            assert np.array_equal(data[:, :, names.index(f"{name}.{letter}")], arr[:, :, c]), (name, letter)


def test_exr_rejects_mismatched_layers(tmp_path):
    with pytest.raises(ValueError, match="Depth"):
        write_exr({"Combined": np.zeros((2, 2, 4)), "Depth": np.zeros((3, 2, 1))}, tmp_path / "x.exr")


def test_png_view_transform(tmp_path):
    import OpenImageIO as oiio
    img = np.zeros((2, 1, 4))
    img[0, 0] = (0.5 * 0.5, 0.0, 2.0 * 0.5, 0.5)  # bottom row, premultiplied by alpha 0.5
    img[1, 0] = (0.0031308, 1.0, 0.0, 1.0)
    disp = to_display(img)
    np.testing.assert_allclose(disp[1, 0], [0.5 ** (1 / 2.4) * 1.055 - 0.055, 0, 1, 0.5], rtol=1e-12)
    np.testing.assert_allclose(disp[0, 0], [0.0031308 * 12.92, 1, 0, 1], rtol=1e-12)
    path = tmp_path / "c.png"
    write_png(img, path)
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)  # read the file's straight alpha as stored
    inp = oiio.ImageInput.open(str(path), config)
    px = inp.read_image("uint8")
    inp.close()
    assert px.shape == (2, 1, 4) and tuple(px[1, 0]) == (188, 0, 255, 128)


# -- render(): the pure entry point ---------------------------------------------------------------

from motion_effects.effects import builtin  # noqa: E402,F401  (registers the built-in effects)
from motion_effects.effects.passes import list_passes  # noqa: E402
from motion_effects.effects.render import NO_DEPTH, RenderError, render  # noqa: E402
from motion_effects.effects.scene import (EffectInstance, Material, ObjectSnapshot, RenderSettings,  # noqa: E402
                                          SceneSnapshot)

EMIT = Material(emission=(1.0, 0.5, 0.25), emission_strength=2.0, emission_only=True)


def test_render_instant_only_scene_layers():
    cam = _ortho_camera()
    sq = ObjectSnapshot("sq", _square(-2.0, 1.0, -1.0, 3.0, z=0.25), material=EMIT)
    world = (0.1, 0.2, 0.3)
    stats = {}
    calls = []
    out = render(SceneSnapshot(cam, [sq], settings=RenderSettings(frame=0.0, world_color=world)),
                 progress=lambda f, message="": calls.append(f), stats=stats)
    assert list(out) == [p.name for p in list_passes()]
    for p in list_passes():
        assert out[p.name].shape == (8, 8, p.channels) and out[p.name].dtype == np.float32
    cols, rows = np.meshgrid(np.arange(8), np.arange(8))
    inside = (cols - 3.5 > -2) & (cols - 3.5 < 1) & (rows - 3.5 > -1) & (rows - 3.5 < 3)  # row 0 = bottom
    comb = out["Combined"]
    assert np.array_equal(comb[inside], np.tile(np.float32([2.0, 1.0, 0.5, 1.0]), (inside.sum(), 1)))
    assert np.array_equal(comb[~inside], np.tile(np.float32(world + (1.0,)), ((~inside).sum(), 1)))
    assert np.all(out["Depth"][inside] == 9.75) and np.all(out["Depth"][~inside] == np.float32(NO_DEPTH))
    inst = out["Instant"]
    assert np.array_equal(inst[inside], comb[inside]) and np.all(inst[~inside] == 0)
    for name in ("MotionBlur", "SpeedLines", "Stroboscopic", "TimeShift"):
        assert np.all(out[name] == 0)
    assert stats["n_objects_instant"] == 1 and stats["n_instant_hits"] == inside.sum()
    assert calls[-1] == 1.0 and all(a <= b for a, b in zip(calls, calls[1:]))


def test_render_transparent_film():
    cam = _ortho_camera()
    sq = ObjectSnapshot("sq", _square(-2.0, 1.0, -1.0, 3.0), material=EMIT)
    out = render(SceneSnapshot(cam, [sq], settings=RenderSettings(transparent=True)))
    assert out["Combined"][0, 0, 3] == 0.0 and np.all(out["Combined"][0, 0] == 0)
    assert out["Combined"][4, 3, 3] == 1.0


def test_render_rejects_unknown_effect_by_object_name():
    cam = _ortho_camera()
    sq = ObjectSnapshot("Cube.001", _square(-1, 1, -1, 1), effects=[EffectInstance("SPARKLES")])
    with pytest.raises(RenderError, match="Cube.001.*SPARKLES"):
        render(SceneSnapshot(cam, [sq]))


def _sliding_square_scene(effects, spp=1, filt="BOX"):
    # a 2 x 2 square sliding along +x at 1 unit per frame in its own plane, x offset = t - 5, seen
    # head-on by an orthographic camera whose pixel centres sit at x, y = -3.5 .. 3.5
    times = np.arange(0.0, 10.5, 1.0)
    base = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    pos = np.stack([base + [t - 5.0, 0, 0] for t in times])
    motion = MotionData("slider", np.array([[0, 1, 2], [0, 2, 3]]), times, pos)
    cam = Camera(look_at((0, 0, 10), (0, 0, 0), up=(0, 1, 0)), 8, 8, ortho_frame(8, 8, 8.0),
                 projection="ORTHO", samples=spp)
    obj = ObjectSnapshot("slider", motion, material=EMIT, effects=effects)
    return SceneSnapshot(cam, [obj], settings=RenderSettings(frame=5.0, dt=0.25, filter=filt, transparent=True))


def test_rigid_tao_renders_as_its_per_vertex_form_and_stays_rigid():
    # a turning, sliding square stored by matrices: render reads its positions once (per_vertex) and
    # gives the same bits as the same motion stored per vertex; the caller's scene keeps the rigid form
    effects = [EffectInstance("MOTION_BLUR", window_past=2.0, window_future=2.0),
               EffectInstance("SPEED_LINES", window_past=4.0, params={"length": 3.0, "width": 0.4, "seed_count": 6})]
    scene = _sliding_square_scene(effects)
    m = scene.objects[0].motion
    base = m.positions[0] - [-5.0, 0.0, 0.0]
    mats = []
    for t in m.times:
        c, s_ = np.cos(0.2 * t), np.sin(0.2 * t)
        mats.append(np.array([[c, -s_, 0, t - 5.0], [s_, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]))
    rigid = MotionData.rigid("slider", m.faces, m.times, base, np.stack(mats))
    scene.objects[0].motion = rigid
    flat = _sliding_square_scene(effects)
    flat.objects[0].motion = MotionData("slider", m.faces, m.times, rigid.positions)
    got, ref = render(scene, dtype=np.float64), render(flat, dtype=np.float64)
    assert scene.objects[0].motion is rigid and rigid.is_rigid
    assert np.array_equal(rigid.per_vertex().positions, rigid.positions) and not rigid.per_vertex().is_rigid
    assert got["Combined"][..., 3].max() > 0
    for name in ref:
        assert np.array_equal(got[name], ref[name]), name


def test_box_blur_of_sliding_square_is_time_inside_over_window():
    blur = EffectInstance("MOTION_BLUR", window_past=2.0, window_future=2.0, params={"weight": "BOX"})
    stats = {}
    out = render(_sliding_square_scene([blur]), stats=stats, dtype=np.float64)
    comb = out["Combined"].astype(np.float64)
    for col in range(8):
        cx = col - 3.5
        lo, hi = max(cx + 4.0, 3.0), min(cx + 6.0, 7.0)  # inside while |cx - (t - 5)| < 1
        cover = max(hi - lo, 0.0) / 4.0
        for row in (3, 4):  # pixel centres y = -0.5, 0.5 lie inside the square's y range
            assert abs(comb[row, col, 3] - cover) <= 1e-9, (col, comb[row, col, 3], cover)
            np.testing.assert_allclose(comb[row, col, :3], cover * np.array([2.0, 1.0, 0.5]), rtol=0, atol=2e-9)
        assert np.all(comb[[0, 1, 2, 5, 6, 7], col, 3] == 0)
    assert np.array_equal(out["MotionBlur"], out["Combined"])
    assert np.all(out["Depth"][3:5][comb[3:5, :, 3] > 0] == 10.0)
    for key in ("kernel", "fragments", "effect:MOTION_BLUR", "shading", "compositing", "filter", "total"):
        assert isinstance(stats[key], float) and stats[key] >= 0.0
    assert stats["n_objects_traced"] == 1 and stats["n_emitted"] == stats["n_emitted:MOTION_BLUR"] > 0


def _with_occluder(effects, holdout=None):
    # an instant-rendered (no effects) green plate in front of the slider's left half: x < 0
    scene = _sliding_square_scene(effects)
    plate = _square(-4.0, 0.0, -4.0, 4.0, z=1.0, name="plate")
    green = Material(emission=(0.0, 1.0, 0.0), emission_strength=1.0, emission_only=True)
    scene.objects.append(ObjectSnapshot("plate", plate, material=green))
    return scene


def test_instant_object_occludes_blur_and_holdout_layers():
    blur = EffectInstance("MOTION_BLUR", window_past=2.0, window_future=2.0)
    scene = _with_occluder([blur])
    out = render(scene, dtype=np.float64)
    comb, mb, inst = out["Combined"], out["MotionBlur"], out["Instant"]
    left, right = slice(0, 4), slice(4, 8)   # pixel centres x < 0 and x > 0
    assert np.array_equal(comb[:, left], np.broadcast_to([0.0, 1.0, 0.0, 1.0], (8, 4, 4)))
    assert np.all(out["Depth"][:, left] == 9.0)
    # right of the plate the blur is as without it (column 4 is x = 0.5: 2 of 4 frames inside)
    np.testing.assert_allclose(comb[3, 4], [1.0, 0.5, 0.25, 0.5], rtol=0, atol=1e-12)
    # layers composited alone: the blur layer shows the blur behind the plate too
    np.testing.assert_allclose(mb[3, 3, 3], 0.5, atol=1e-12)          # x = -0.5: t in (3.5, 5.5)
    assert np.all(inst[:, left, 3] == 1.0) and np.all(inst[:, right] == 0)
    held = render(scene, dtype=np.float64, layer_holdout=True)
    assert np.all(held["MotionBlur"][:, left] == 0)
    assert np.array_equal(held["MotionBlur"][:, right], mb[:, right])
    assert np.array_equal(held["Combined"], comb)


def test_render_layers_to_exr(tmp_path):
    import OpenImageIO as oiio
    blur = EffectInstance("MOTION_BLUR", window_past=2.0, window_future=2.0)
    out = render(_sliding_square_scene([blur]))
    path = tmp_path / "frame.exr"
    write_exr(out, path)
    inp = oiio.ImageInput.open(str(path))
    names = list(inp.spec().channelnames)
    data = inp.read_image("float")[::-1]
    inp.close()
    expect = []
    for p in list_passes():
        expect += [f"{p.name}.{c}" for c in p.chan_id]
    assert names == expect
    assert np.array_equal(data[:, :, names.index("MotionBlur.A")], out["MotionBlur"][:, :, 3])
    assert np.array_equal(data[:, :, names.index("Depth.Z")], out["Depth"][:, :, 0])


def test_render_blackman_harris_keeps_a_flat_field_flat():
    cam = Camera(look_at((0, 0, 10), (0, 0, 0), up=(0, 1, 0)), 6, 4, ortho_frame(6, 4, 6.0), projection="ORTHO",
                 samples=4)
    plate = ObjectSnapshot("plate", _square(-10, 10, -10, 10), material=EMIT)
    out = render(SceneSnapshot(cam, [plate], settings=RenderSettings(filter="BLACKMAN_HARRIS", filter_width=2.5)),
                 dtype=np.float64)
    np.testing.assert_allclose(out["Combined"], np.broadcast_to([2.0, 1.0, 0.5, 1.0], (4, 6, 4)), rtol=1e-14)


def test_render_cancel_and_bad_motion():
    from motion_effects.tao.kernel import TraceCancelled
    blur = EffectInstance("MOTION_BLUR", window_past=2.0)
    with pytest.raises(TraceCancelled):
        render(_sliding_square_scene([blur]), should_cancel=lambda: True)
    scene = _sliding_square_scene([blur])
    scene.objects[0].motion = None
    with pytest.raises(RenderError, match="slider"):
        render(scene)
    scene = _sliding_square_scene([blur])
    scene.settings.dt = 0.0
    with pytest.raises(RenderError, match="dt"):
        render(scene)


def test_rendering_by_ranges_of_pixel_samples_changes_nothing():
    # every built-in program works per pixel sample and compositing is order independent, so
    # splitting the fragments into ranges of pixel samples must give bit-identical layers
    effects = [EffectInstance("TIME_SHIFT", params={"magnitude": -0.3, "max_shift": 1.0}),
               EffectInstance("SPEED_LINES", window_past=4.0, params={"length": 3.0, "width": 0.4, "seed_count": 6}),
               EffectInstance("STROBOSCOPIC", window_past=4.0, params={"spacing": 1.5}),
               EffectInstance("MOTION_BLUR", window_past=2.0, window_future=1.0)]
    for spp in (1, 4):
        scene = _sliding_square_scene(effects, spp=spp)
        scene.objects[0].material = Material(base_color=(0.6, 0.3, 0.2), specular=0.0)
        one, many = {}, {}
        ref = render(scene, stats=one, dtype=np.float64, chunk_segments=10 ** 9)
        got = render(scene, stats=many, dtype=np.float64, chunk_segments=3)
        assert one["n_chunks"] == 1 and many["n_chunks"] > 3
        assert one["n_fragments"] == many["n_fragments"] and one["n_emitted"] == many["n_emitted"] > 0
        for k in ("n_emitted:SPEED_LINES", "n_emitted:STROBOSCOPIC", "n_emitted:MOTION_BLUR"):
            assert one[k] == many[k] > 0, k
        for name in ref:
            assert np.array_equal(ref[name], got[name]), (spp, name)


def test_kernel_stats_add_up_over_traced_objects():
    """Two traced objects: the kernel's counts in stats are the sums over both, not the last one's."""
    from motion_effects.tao.kernel import trace_object

    blur = EffectInstance("MOTION_BLUR", window_past=2.0, window_future=2.0, params={"weight": "BOX"})
    scene = _sliding_square_scene([blur])
    (obj,) = scene.objects
    shifted = MotionData("slider2", obj.motion.faces, obj.motion.times, obj.motion.positions + [0.0, 2.0, 0.0])
    scene.objects.append(ObjectSnapshot("slider2", shifted, material=EMIT, effects=[blur]))
    stats = {}
    render(scene, stats=stats)
    singles = [{}, {}]
    for i, o in enumerate(scene.objects):
        trace_object(o.motion, scene.camera, obj_index=i, windows=[(3.0, 7.0)], stats=singles[i])
    assert singles[0]["segments"] > 0 and singles[1]["segments"] > 0
    for key in ("segments", "tests", "tves"):
        assert stats["kernel_stats"][key] == singles[0][key] + singles[1][key], key
    assert stats["n_segments"] == singles[0]["segments"] + singles[1]["segments"]


def test_time_shift_layer_holds_what_the_effects_after_the_shift_emit():
    """[blur, time shift, instant]: the TimeShift layer is the instant copy drawn from the shifted
    fragments (identical to the Instant layer here), and the blur before the shift is not in it."""
    blur = EffectInstance("MOTION_BLUR", window_past=2.0, window_future=0.0, params={"weight": "BOX"})
    shift = EffectInstance("TIME_SHIFT", params={"magnitude": -1.0, "max_shift": 2.0})
    instant = EffectInstance("INSTANT")
    out = render(_sliding_square_scene([blur, shift, instant]), dtype=np.float64)
    assert out["Instant"][:, :, 3].sum() > 0
    assert np.array_equal(out["TimeShift"], out["Instant"])
    blur_only = (out["MotionBlur"][:, :, 3] > 0) & (out["Instant"][:, :, 3] == 0)
    assert blur_only.any() and np.all(out["TimeShift"][blur_only] == 0)
    # with the shift last, nothing follows it: an empty layer
    out2 = render(_sliding_square_scene([blur, instant, shift]), dtype=np.float64)
    assert np.all(out2["TimeShift"] == 0) and out2["Instant"][:, :, 3].sum() > 0


# -- fragment attributes: render computes only what the effects and SHADE read ---------------------

from motion_effects.effects import render as render_module  # noqa: E402
from motion_effects.effects.api import EffectDecl, Emitted, Param  # noqa: E402
from motion_effects.effects.scene import Light  # noqa: E402
from motion_effects.tao.fragments import ATTRIBUTES, SkippedAttributeError  # noqa: E402

LIT = Material(base_color=(0.7, 0.4, 0.2), specular=0.5, roughness=0.4)


def _tumbling_grid(n=5):
    """A bent n x n grid with UVs and shading normals, turning about y and flying toward the camera
    and sideways over frames 0..8: every attribute (position, normal, uv, velocity) varies."""
    u = np.linspace(0.0, 1.0, n)
    gx, gy = np.meshgrid(u, u)
    local = np.column_stack([2.0 * gx.ravel() - 1.0, 2.0 * gy.ravel() - 1.0, 0.3 * np.sin(3.0 * gx.ravel())])
    faces, uvs = [], []
    uv_of = np.column_stack([gx.ravel(), gy.ravel()])
    for j in range(n - 1):
        for i in range(n - 1):
            a, b, c, d = j * n + i, j * n + i + 1, (j + 1) * n + i + 1, (j + 1) * n + i
            for f in ((a, b, c), (a, c, d)):
                faces.append(f)
                uvs.append(uv_of[list(f)])
    times = np.arange(0.0, 8.5, 0.5)
    pos, nrm = [], []
    for t in times:
        ang = 0.15 * t
        rot = np.array([[np.cos(ang), 0.0, np.sin(ang)], [0.0, 1.0, 0.0], [-np.sin(ang), 0.0, np.cos(ang)]])
        pos.append(local @ rot.T + [0.3 * t - 1.2, 0.1 * t, 0.25 * t])
        lnrm = np.column_stack([-0.9 * np.cos(3.0 * local[:, 0]), np.zeros(n * n), np.ones(n * n)])
        nrm.append(lnrm / np.linalg.norm(lnrm, axis=1, keepdims=True) @ rot.T)
    return MotionData("grid", np.array(faces), times, np.array(pos), uvs=np.array(uvs), normals=np.array(nrm))


def _checker(tmp_path):
    import OpenImageIO as oiio
    i = np.arange(16) // 4
    img = np.where(((i[:, None] + i[None, :]) % 2 == 0)[:, :, None], [0.9, 0.1, 0.05], [0.95, 0.9, 0.9])
    path = str(tmp_path / "checker.exr")
    out = oiio.ImageOutput.create(path)
    assert out.open(path, oiio.ImageSpec(16, 16, 3, "float"))
    out.write_image(np.ascontiguousarray(img, dtype=np.float32))
    out.close()
    return path


def _grid_scene(effects, material, spp=1):
    cam = Camera(look_at((0.0, 0.0, 6.0), (0.0, 0.0, 0.0), up=(0, 1, 0)), 24, 16, perspective_frame(24, 16),
                 samples=spp)
    obj = ObjectSnapshot("grid", _tumbling_grid(), material=material, effects=effects)
    lights = [Light("POINT", position=(2.0, 3.0, 5.0), energy=400.0), Light("SUN", direction=(0.3, -0.2, -1.0),
                                                                         energy=2.0)]
    return SceneSnapshot(cam, [obj], lights=lights,
                         settings=RenderSettings(frame=6.0, dt=0.25, world_color=(0.05, 0.05, 0.08)))


def _render_both(scene, monkeypatch):
    """(layers with the attributes render picks, its stats, layers with all attributes computed)."""
    stats = {}
    got = render(scene, stats=stats, dtype=np.float64)
    with monkeypatch.context() as m:
        m.setattr(render_module, "_fragment_attributes", lambda traced: ATTRIBUTES)
        full_stats = {}
        ref = render(scene, stats=full_stats, dtype=np.float64)
    assert full_stats["fragment_attributes"] == ATTRIBUTES
    return got, stats, ref


E = EffectInstance
_LINES = dict(length=4.0, width=0.3, seed_count=6)
_ANGLE_TEX = dict(spacing=1.5, angle_falloff=0.7, texture_falloff=0.8)   # + "texture" set in the test
# (case, effects, material key, expected attributes, layers that must show something)
READS_CASES = [
    ("instant", [E("INSTANT")], "lit", ("position", "normal"), ["Instant"]),
    ("instant emission", [E("INSTANT")], "emit", (), ["Instant"]),
    ("blur textured", [E("MOTION_BLUR", window_past=2.0, window_future=1.0)], "tex",
     ("position", "normal", "uv"), ["MotionBlur"]),
    ("blur trace end", [E("MOTION_BLUR", window_past=3.0, params={"reference": "TRACE_END", "weight": "SPIKE",
                                                                  "spike_floor": 0.5})],
     "emit", (), ["MotionBlur"]),
    ("lines", [E("SPEED_LINES", window_past=5.0, params=_LINES)], "lit", ("position", "normal"), ["SpeedLines"]),
    ("lines emission", [E("SPEED_LINES", window_past=5.0, params=_LINES)], "emit", ("position",), ["SpeedLines"]),
    ("lines tubular emission", [E("SPEED_LINES", window_past=5.0, params=dict(_LINES, tubular=True))], "emit",
     ("position", "normal", "velocity"), ["SpeedLines"]),
    ("lines tubular flat colour", [E("SPEED_LINES", window_past=5.0,
                                     params=dict(_LINES, tubular=True, color_mode="COLOR", noise_amount=0.5))],
     "tex", ("position",), ["SpeedLines"]),
    ("strobe emission", [E("STROBOSCOPIC", window_past=5.0, params={"spacing": 1.5})], "emit", (), ["Stroboscopic"]),
    ("strobe angle texture emission", [E("STROBOSCOPIC", window_past=5.0, params=_ANGLE_TEX)], "emit",
     ("normal", "uv", "velocity"), ["Stroboscopic"]),
    ("strobe angle lit", [E("STROBOSCOPIC", window_past=5.0, params={"spacing": 1.5, "angle_falloff": 1.0})], "lit",
     ("position", "normal", "velocity"), ["Stroboscopic"]),
    ("shift then instant emission", [E("TIME_SHIFT", params={"magnitude": -2.0, "max_shift": 2.0}), E("INSTANT")],
     "emit", ("velocity",), ["Instant", "TimeShift"]),
    ("all five textured", [E("TIME_SHIFT", params={"magnitude": -1.0, "max_shift": 1.5}),
                           E("SPEED_LINES", window_past=5.0, params=_LINES),
                           E("STROBOSCOPIC", window_past=5.0, params={"spacing": 1.5}),
                           E("MOTION_BLUR", window_past=2.0), E("INSTANT")],
     "tex", ("position", "normal", "uv", "velocity"), ["SpeedLines", "Stroboscopic", "MotionBlur", "Instant"]),
    ("blur and strobe lit", [E("MOTION_BLUR", window_past=2.0), E("STROBOSCOPIC", window_past=4.0,
                                                                   params={"spacing": 2.0})],
     "lit", ("position", "normal"), ["MotionBlur", "Stroboscopic"]),
]


@pytest.mark.parametrize("case, effects, mat, expect, shown", READS_CASES, ids=[c[0] for c in READS_CASES])
def test_render_computes_only_the_attributes_read_and_gives_the_same_bits(case, effects, mat, expect, shown,
                                                                         tmp_path, monkeypatch):
    tex = _checker(tmp_path)
    material = {"lit": LIT, "emit": EMIT,
                "tex": Material(base_color=(0.5, 0.5, 0.5), base_color_texture=tex, specular=0.3)}[mat]
    for e in effects:
        if e.params is _ANGLE_TEX:
            e.params = dict(_ANGLE_TEX, texture=tex)
    got, stats, ref = _render_both(_grid_scene(effects, material), monkeypatch)
    assert stats["fragment_attributes"] == expect
    assert not stats["warnings"]
    for name in shown:
        assert got[name][:, :, 3].sum() > 0, name
    for name in ref:
        assert np.array_equal(got[name], ref[name]), name


def test_node_program_asks_for_all_attributes_and_a_trivial_node_for_its_effect_s(monkeypatch):
    from motion_effects.effects import nodegraph as ng
    from motion_effects.effects.nodegraph import GraphDesc, LinkDesc as L, NodeDesc as N

    # opacity driven by the fragment's normal: a ProgramInstance, which may read anything
    desc = GraphDesc([N("frag", "FRAGMENT"),
                      N("dot", "VECTOR_MATH", {"operation": "DOT_PRODUCT", "b": (0.0, 0.0, 1.0)}),
                      N("fx", "EFFECT_MOTION_BLUR"), N("out", "OUTPUT")],
                     [L("frag", "normal", "dot", "a"), L("dot", "value", "fx", "opacity"),
                      L("fx", "effect", "out", "effects")])
    (inst,) = ng.compile_graph(desc).instances()
    assert type(inst) is ng.ProgramInstance
    inst.window_past = 2.0
    got, stats, ref = _render_both(_grid_scene([inst], EMIT), monkeypatch)
    assert stats["fragment_attributes"] == ATTRIBUTES
    assert got["MotionBlur"][:, :, 3].sum() > 0
    for name in ref:
        assert np.array_equal(got[name], ref[name]), name
    # the same node unlinked is exactly its declared effect: the built-in's set
    desc = GraphDesc([N("fx", "EFFECT_MOTION_BLUR"), N("out", "OUTPUT")], [L("fx", "effect", "out", "effects")])
    (plain,) = ng.compile_graph(desc).instances()
    assert type(plain) is EffectInstance
    plain.window_past = 2.0
    got, stats, ref = _render_both(_grid_scene([plain], EMIT), monkeypatch)
    assert stats["fragment_attributes"] == ()
    for name in ref:
        assert np.array_equal(got[name], ref[name]), name


def _custom_effect(monkeypatch, reads_kw, attr="normal"):
    from motion_effects.effects import api

    def program(frags, ctx):
        idx = np.flatnonzero(frags.visible)
        col = np.abs(getattr(frags, attr)[idx, :1]) * np.ones((1, 3))
        return Emitted(idx, col, np.full(idx.size, 0.5), frags.depth[idx].copy())

    decl = EffectDecl("TEST_READS", "Test", "reads one attribute", (Param("opacity", "FLOAT", 1.0, "unused"),),
                      program, "MotionBlur", **reads_kw)
    monkeypatch.setitem(api._REGISTRY, "TEST_READS", decl)
    return decl


def test_a_declared_reads_that_is_too_small_fails_loudly(monkeypatch):
    _custom_effect(monkeypatch, {"reads": ("position",)})
    scene = _grid_scene([E("TEST_READS", window_past=1.0)], EMIT)
    with pytest.raises(SkippedAttributeError, match="'normal'"):
        render(scene)
    # a built-in whose declaration forgets one: the angle falloff's velocity
    from dataclasses import replace
    from motion_effects.effects import api
    strobe = api.get_effect("STROBOSCOPIC")
    monkeypatch.setitem(api._REGISTRY, "STROBOSCOPIC", replace(strobe, reads=lambda p, shade: {"normal"}))
    scene = _grid_scene([E("STROBOSCOPIC", window_past=4.0, params={"angle_falloff": 0.5})], EMIT)
    with pytest.raises(SkippedAttributeError, match="'velocity'"):
        render(scene)


def test_an_effect_without_reads_gets_every_attribute_and_bad_names_are_reported(monkeypatch):
    _custom_effect(monkeypatch, {}, attr="velocity")   # a third-party declaration: reads=None
    stats = {}
    render(_grid_scene([E("TEST_READS", window_past=1.0)], EMIT), stats=stats)
    assert stats["fragment_attributes"] == ATTRIBUTES
    _custom_effect(monkeypatch, {"reads": ("position", "colour")})
    with pytest.raises(RenderError, match="grid.*TEST_READS.*'colour'"):
        render(_grid_scene([E("TEST_READS", window_past=1.0)], EMIT))
    # one set for the scene: the union over the traced objects (an emission-only INSTANT reads nothing)
    _custom_effect(monkeypatch, {"reads": ("uv",)}, attr="uv")
    scene = _grid_scene([E("INSTANT")], EMIT)
    other = ObjectSnapshot("grid2", _tumbling_grid(), material=EMIT, effects=[E("TEST_READS", window_past=1.0)])
    scene.objects.append(other)
    stats = {}
    render(scene, stats=stats)
    assert stats["fragment_attributes"] == ("uv",)


def test_first_render_in_a_process_says_the_kernel_may_compile():
    """Before the first trace of a process the trace kernel is not ready (numba compiles it on the first
    render after installing, ~30 s, else loads it): the progress message says so while it happens, and
    only then (a fresh interpreter; numba's cache makes it a load here)."""
    import subprocess
    import sys
    import textwrap
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    code = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(root / 'tests')!r}); sys.path.insert(0, {str(root / 'bench')!r})
        import conftest  # noqa: F401  (the package as motion_effects)
        import scenes
        from motion_effects.effects.render import render
        from motion_effects.tao.kernel import kernels_ready
        print("ready before", kernels_ready())
        for run in (1, 2):
            msgs = []
            render(scenes.fig1_ball(width=64, height=36, spp=1, tao_samples=8), progress=lambda f, m='': msgs.append(m))
            print("run", run, any("compiling the trace kernel" in m for m in msgs),
                  any(m.startswith("tracing object 1 of 1") for m in msgs))
        print("ready after", kernels_ready())
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.split("\n")
    assert "ready before False" in lines
    assert "run 1 True True" in lines and "run 2 False True" in lines
    assert "ready after True" in lines


@pytest.mark.parametrize("filt", ["BOX", "BLACKMAN_HARRIS"])
def test_small_passes_on_one_thread_give_the_parallel_image(monkeypatch, filt):
    """tao._numba.serial_below runs a small render's compiled passes on the calling thread: every layer
    equals the render with every pass parallel (SERIAL_WORK = 0), bit for bit."""
    from motion_effects.bench import scenes
    from motion_effects.tao import _numba
    sc = scenes.square_fast_comparison()

    def run():
        return render(scenes.comparison_snapshot(sc, 40, 30, spp=4, tao_samples=3, dt=0.1, filt=filt),
                      dtype=np.float64)
    serial = run()
    monkeypatch.setattr(_numba, "SERIAL_WORK", 0)
    parallel = run()
    assert set(serial) == set(parallel)
    assert serial["Combined"][..., 3].max() > 0
    for name in serial:
        assert np.array_equal(serial[name], parallel[name]), name
