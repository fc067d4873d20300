"""tools/farm.py: frames of a shot rendered on a Dask LocalCluster of Blender (bpy module) workers.

One small shot (the demo without the Fox, 64x36, one pixel sample, 6 frames) is rendered once the way
`blender -b -a` does, in this process (the reference), and then by the farm: the same files, pixel for
pixel and byte for byte; with a worker killed mid-chunk; resumed after a partial job; and refused,
naming the worker, when a worker lacks the extension or has another version.  The same with
--blender, against a shim of Blender's command line (there is no Blender binary here; see
_BLENDER_SHIM): frames byte for byte those of the shim's own `-b shot.blend -E MOTION_EFFECTS -a`, and
a machine whose Blender lacks the extension, or has another version, named before any frame.
"""
from __future__ import annotations

import os
import pathlib
import signal
import sys
import threading
import time

import distributed
import numpy as np
import pytest

import bpy
from blender_util import addon  # noqa: F401  (fixture)

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
import demo_scene  # noqa: E402
import farm  # noqa: E402

FRAMES = list(range(1, 7))
# Render metadata that differs between two renders of one frame (the date, the render time; the
# hostname and the memory, off by default) or between copies of the shot in two folders (the .blend's
# path), and the frame's timecode: off, so two renders of one frame are the same file byte for byte
# (docs/FARM.md, test_default_stamps_change_the_bytes_not_the_pixels).
_STAMPS = ("date", "time", "render_time", "memory", "hostname", "filename")


def make_shot(folder: pathlib.Path) -> pathlib.Path:
    """The shot in folder/shot.blend, writing folder/frames/f_####.png (relative to the .blend)."""
    folder.mkdir(parents=True, exist_ok=True)
    demo_scene.build_scene(folder / "shot", (64, 36), None)
    scene = bpy.context.scene
    scene.motion_effects.pixel_samples = 1
    scene.frame_start, scene.frame_end = FRAMES[0], FRAMES[-1]
    scene.render.filepath = "//frames/f_"
    for name in _STAMPS:
        setattr(scene.render, "use_stamp_" + name, False)
    bpy.context.preferences.filepaths.save_version = 0
    blend = folder / "shot.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return blend


def frame_file(blend: pathlib.Path, f: int) -> pathlib.Path:
    return blend.parent / "frames" / f"f_{f:04d}.png"


def pixels(path: pathlib.Path) -> np.ndarray:
    import OpenImageIO as oiio
    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, f"{path} does not read as an image"
    try:
        return np.array(inp.read_image(format="uint16"))
    finally:
        inp.close()


@pytest.fixture(scope="module")
def reference(addon, tmp_path_factory):  # noqa: F811
    """The shot rendered as `blender -b shot.blend -E MOTION_EFFECTS -a` does, in one process."""
    blend = make_shot(tmp_path_factory.mktemp("reference"))
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    scene = bpy.context.scene
    scene.render.engine = "MOTION_EFFECTS"
    bpy.ops.render.render(animation=True)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    files = {f: frame_file(blend, f) for f in FRAMES}
    assert all(p.is_file() for p in files.values()), sorted(os.listdir(blend.parent / "frames"))
    return files


@pytest.fixture(scope="module")
def cluster():
    """Two Blender workers, one thread each, as the farm's own LocalCluster makes them."""
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=":0") as lc:
        yield lc


def run_farm(blend, cluster, *extra):
    return farm.run([str(blend), "--frames", f"{FRAMES[0]}-{FRAMES[-1]}", "--scheduler", cluster.scheduler_address,
                     "--extension", str(ROOT), *extra])


def assert_same_frames(blend, reference):
    frames_dir = blend.parent / "frames"
    assert sorted(p.name for p in frames_dir.iterdir()) == [f"f_{f:04d}.png" for f in FRAMES], \
        "the frames, and nothing else (no partial files) in the output folder"
    for f in FRAMES:
        got, want = frame_file(blend, f), reference[f]
        np.testing.assert_array_equal(pixels(got), pixels(want), err_msg=f"frame {f}")
        assert got.read_bytes() == want.read_bytes(), f"frame {f}: same pixels, different file"


def test_frames_and_chunks_pure():
    assert farm.parse_frames("1-3,7,5-6") == [1, 2, 3, 5, 6, 7]
    assert farm.parse_frames("-2-1") == [-2, -1, 0, 1]
    with pytest.raises(farm.FarmError, match="ends before"):
        farm.parse_frames("5-1")
    with pytest.raises(farm.FarmError, match="not a frame"):
        farm.parse_frames("a-b")
    assert farm.make_chunks([1, 2, 3, 4, 5, 6], 4) == [(1, 2, 3, 4), (5, 6)]
    assert farm.make_chunks([1, 2, 4, 5, 6, 9], 2) == [(1, 2), (4, 5), (6,), (9,)]
    assert farm.local_workers(cores=8, memory=4 * 2 ** 30) == 2
    assert farm.local_workers(cores=2, memory=64 * 2 ** 30) == 2
    assert farm.local_workers(cores=4, memory=0) == 1


@pytest.mark.slow
def test_two_workers_render_the_same_frames_as_one_process(addon, reference, cluster, tmp_path):  # noqa: F811
    blend = make_shot(tmp_path)
    summary = run_farm(blend, cluster, "--chunk", "3")
    assert summary["done"] == 6 and not summary["failed"] and summary["chunks"] == 2
    assert len(summary["workers"]) == 2, summary["workers"]      # both workers rendered a chunk
    assert_same_frames(blend, reference)
    # the sample cache along a chunk: frames after a chunk's first re-use most of its evaluations
    ev = summary["evaluations"]
    assert ev[2] < ev[1] and ev[5] < ev[4], ev


@pytest.mark.slow
def test_a_worker_killed_mid_chunk_still_leaves_every_frame(addon, reference, cluster, tmp_path):  # noqa: F811
    blend = make_shot(tmp_path)
    client = distributed.Client(cluster.scheduler_address)
    state = {}

    def kill_when_first_frame_lands():
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline and "summary" not in state:
            if frame_file(blend, 1).exists():
                busy = [w for w, keys in client.processing().items() if keys]
                pids = client.run(os.getpid, workers=busy)
                state["stat_1"] = os.stat(frame_file(blend, 1))
                for pid in pids.values():
                    os.kill(pid, signal.SIGKILL)
                state["killed"] = len(pids)
                return
            time.sleep(0.05)

    killer = threading.Thread(target=kill_when_first_frame_lands)
    killer.start()
    try:
        # one chunk of 6: the worker rendering it dies after its first frame; another takes it over
        state["summary"] = summary = run_farm(blend, cluster, "--chunk", "6")
    finally:
        killer.join()
        client.close()
    assert state.get("killed") == 1, state
    assert summary["done"] == 6 and not summary["failed"], summary
    assert summary["retried_chunks"] == [(1, 6)], summary
    assert_same_frames(blend, reference)
    # frame 1 was written once, by the killed worker: the retry rendered frames 2-6 only
    st = os.stat(frame_file(blend, 1))
    assert (st.st_ino, st.st_mtime_ns) == (state["stat_1"].st_ino, state["stat_1"].st_mtime_ns)
    assert 1 not in summary["evaluations"], summary["evaluations"]


@pytest.mark.slow
def test_resume_renders_only_the_missing_frames(addon, reference, cluster, tmp_path):  # noqa: F811
    blend = make_shot(tmp_path)
    # a job stopped after frames 1, 2 and 4 (and one that left frame 5 half-written)
    first = farm.run([str(blend), "--frames", "1-2,4", "--scheduler", cluster.scheduler_address,
                      "--extension", str(ROOT), "--chunk", "2"])
    assert first["done"] == 3
    kept = {f: os.stat(frame_file(blend, f)) for f in (1, 2, 4)}
    full = reference[5].read_bytes()
    frame_file(blend, 5).write_bytes(full[: len(full) // 2])
    summary = run_farm(blend, cluster, "--resume", "--chunk", "4")
    assert summary["skipped_complete"] == 3 and summary["done"] == 3 and not summary["failed"], summary
    assert sorted(summary["evaluations"]) == [3, 5, 6], "only the missing and the broken frames rendered"
    for f, st in kept.items():
        now = os.stat(frame_file(blend, f))
        assert (now.st_ino, now.st_mtime_ns) == (st.st_ino, st.st_mtime_ns), f"frame {f} was rewritten"
    assert_same_frames(blend, reference)


@pytest.mark.slow
def test_a_worker_without_the_extension_stops_the_job_naming_it(addon, tmp_path):  # noqa: F811
    blend = make_shot(tmp_path)
    empty = tmp_path / "blender-user"          # a Blender with no extension installed
    env = {"BLENDER_USER_RESOURCES": str(empty / "resources"), "BLENDER_USER_CONFIG": str(empty / "config"),
           "BLENDER_USER_SCRIPTS": str(empty / "scripts")}
    old = tmp_path / "old_extension"
    old.mkdir()
    (old / "blender_manifest.toml").write_text('schema_version = "1.0.0"\nid = "motion_effects"\nversion = "0.0.1"\n')
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0",
                                  env=env) as lc:
        (worker,) = lc.scheduler_info["workers"]
        args = [str(blend), "--frames", "1-6", "--scheduler", lc.scheduler_address]
        with pytest.raises(farm.FarmError) as missing:
            farm.run(args + ["--extension", "installed"])
        with pytest.raises(farm.FarmError) as mismatch:
            farm.run(args + ["--extension", str(old)])
    text = str(missing.value)
    assert worker in text and "not installed" in text and "no frame was rendered" in text, text
    assert "extension install-file" in text, text
    text = str(mismatch.value)
    assert worker in text and "0.0.1" in text and farm.manifest_version(ROOT) in text, text
    assert not (tmp_path / "frames").exists(), "no frame may be rendered"


# -- --blender: a stand-in for the Blender binary ---------------------------------------------------
# No Blender binary on the test machines: the shim below implements the part of Blender's command line
# that tools/farm.py and docs/FARM.md use, by running the bpy module (Blender as a Python module) in a
# fresh Python process.  What it does as Blender does: it finds its user folders through
# BLENDER_USER_RESOURCES / _CONFIG / _SCRIPTS; it starts with the preferences saved there (the add-ons
# and extensions enabled there are enabled; bpy 4.2's module crashes reading them, and there the shim
# enables the extensions installed there instead); it handles its arguments in order (-b, the .blend file,
# -E, -s, -e, -a, --python-exit-code, --python, and everything after `--` left to the script); a
# script sees sys.argv as the whole command line and runs as __main__; a script that raises makes it
# exit with the --python-exit-code; `--command extension ...` runs Blender's own extension command
# (the bl_pkg add-on's handler, the code `blender --command extension` runs).  Any other argument
# stops it with exit status 64, so a farm.py that needs more of Blender fails here, not on a farm.
_BLENDER_SHIM = r'''#!{python}
import os
import sys
import traceback


def leave(code):
    sys.stdout.flush()
    sys.stderr.flush()
    bpy = sys.modules.get("bpy")
    if bpy is not None and tuple(bpy.app.version[:2]) < (4, 3):
        os._exit(code)               # bpy 4.2's module crashes in the interpreter's teardown
    sys.exit(code)


def run_script(path, exit_code):
    with open(path) as fh:
        code = compile(fh.read(), path, "exec")
    try:
        exec(code, {{"__name__": "__main__", "__file__": path, "__builtins__": __builtins__}})
    except SystemExit as e:
        leave(e.code if isinstance(e.code, int) else (0 if e.code is None else 1))
    except BaseException:
        traceback.print_exc()
        if exit_code:
            leave(exit_code)


def main(argv):
    import bpy
    prefs = os.path.join(bpy.utils.user_resource("CONFIG"), "userpref.blend")
    if os.path.isfile(prefs) and tuple(bpy.app.version[:2]) >= (4, 3):
        bpy.ops.wm.read_userpref()
    elif os.path.isfile(prefs):
        # bpy 4.2's module crashes (SIGSEGV) in read_userpref: enable instead what the user's
        # extension repositories hold (the extensions installed here, with -e)
        import addon_utils
        for m in addon_utils.modules():
            if m.__name__.startswith("bl_ext.") and m.__name__ not in bpy.context.preferences.addons:
                addon_utils.enable(m.__name__, default_set=True)
    sys.argv = [sys.argv[0]] + argv
    exit_code, i = 0, 0
    while i < len(argv):
        a = argv[i]
        nxt = argv[i + 1] if i + 1 < len(argv) else None
        if a == "--":
            break
        if a in ("-c", "--command"):
            if nxt != "extension":
                print(f"blender shim: no command {{nxt!r}}", file=sys.stderr)
                leave(64)
            import bl_pkg.bl_extension_cli
            leave(bl_pkg.bl_extension_cli.cli_extension_handler(argv[i + 2:]))
        if a in ("-b", "--background"):
            i += 1
        elif a == "--python-exit-code":
            exit_code, i = int(nxt), i + 2
        elif a in ("-P", "--python"):
            run_script(os.path.abspath(nxt), exit_code)
            i += 2
        elif a in ("-E", "--engine"):
            bpy.context.scene.render.engine, i = nxt, i + 2
        elif a in ("-s", "--frame-start"):
            bpy.context.scene.frame_start, i = int(nxt), i + 2
        elif a in ("-e", "--frame-end"):
            bpy.context.scene.frame_end, i = int(nxt), i + 2
        elif a in ("-a", "--render-anim"):
            bpy.ops.render.render(animation=True)
            i += 1
        elif not a.startswith("-"):
            bpy.ops.wm.open_mainfile(filepath=os.path.abspath(a))
            i += 1
        else:
            print(f"blender shim: argument {{a!r}} is not implemented", file=sys.stderr)
            leave(64)
    leave(0)


main(sys.argv[1:])
'''


def machine(folder: pathlib.Path) -> dict:
    """The environment of a worker machine's Blender: its own user folders (and numba cache)."""
    return {"BLENDER_USER_RESOURCES": str(folder / "resources"), "BLENDER_USER_CONFIG": str(folder / "config"),
            "BLENDER_USER_SCRIPTS": str(folder / "scripts"), "NUMBA_CACHE_DIR": str(folder / "numba-cache")}


def blender_shim(folder: pathlib.Path) -> pathlib.Path:
    """An executable named blender in folder: the shim above, running this test's Python."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "blender"
    path.write_text(_BLENDER_SHIM.format(python=sys.executable))
    path.chmod(0o755)
    return path


def shim_run(blender, env: dict, *args, timeout=900):
    import subprocess
    return subprocess.run([str(blender), *map(str, args)], env=dict(os.environ, **env), capture_output=True,
                          text=True, timeout=timeout)


def install(blender, env: dict, zip_path):
    """The worker set-up of docs/FARM.md: Blender's own extension command installs and enables the zip."""
    proc = shim_run(blender, env, "--command", "extension", "install-file", "-r", "user_default", "-e", zip_path)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]


def older_zip(folder: pathlib.Path) -> pathlib.Path:
    """An extension with the id motion_effects at version 0.0.1 (another build), as a zip."""
    import zipfile
    zip_path = folder / "motion_effects-0.0.1.zip"
    folder.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(zip_path, "w") as z:
        z.writestr("blender_manifest.toml", 'schema_version = "1.0.0"\nid = "motion_effects"\nversion = "0.0.1"\n'
                   'name = "Motion Effects"\ntagline = "An older build"\nmaintainer = "tests"\ntype = "add-on"\n'
                   'blender_version_min = "4.2.0"\nlicense = ["SPDX:GPL-3.0-or-later"]\n')
        z.writestr("__init__.py", "def register():\n    pass\n\n\ndef unregister():\n    pass\n")
    return zip_path


@pytest.fixture(scope="module")
def extension_zip(tmp_path_factory):
    """This checkout's extension zip for this platform, as tools/build_extension.py builds it (the
    numba cache it ships is compiled once into build/ and reused, as by tests/test_extension_package.py)."""
    import build_extension
    tmp = tmp_path_factory.mktemp("ext_build")
    (zip_path,) = build_extension.build(["linux-x64"], output_dir=tmp / "dist", quiet=True, stage_root=tmp / "stage",
                                        cache_root=ROOT / "build")
    return zip_path


def test_the_blender_shim_keeps_blenders_command_line(tmp_path):
    """The shim itself: sys.argv is the whole command line, a raising script exits with
    --python-exit-code, an argument it does not implement stops it."""
    blender = blender_shim(tmp_path / "bin")
    env = machine(tmp_path / "machine")
    script = tmp_path / "script.py"
    script.write_text("import sys\nprint('ARGV', sys.argv)\nif sys.argv[-1] == 'raise':\n    raise RuntimeError('no')\n")
    proc = shim_run(blender, env, "-b", "--python-exit-code", "3", "--python", script, "--", "a", "b")
    assert proc.returncode == 0, proc.stderr
    assert f"ARGV {[str(blender), '-b', '--python-exit-code', '3', '--python', str(script), '--', 'a', 'b']}" \
        in proc.stdout, proc.stdout
    proc = shim_run(blender, env, "-b", "--python-exit-code", "3", "--python", script, "--", "raise")
    assert proc.returncode == 3 and "RuntimeError: no" in proc.stderr, (proc.returncode, proc.stderr[-2000:])
    proc = shim_run(blender, env, "-b", "--python", script, "--", "raise")
    assert proc.returncode == 0, "without --python-exit-code Blender carries on"
    proc = shim_run(blender, env, "-b", "--render-output", "/x")
    assert proc.returncode == 64 and "not implemented" in proc.stderr, proc.stderr


def _shim_cluster(envs: list[dict]):
    """A scheduler and one worker (one thread) per environment: machines set up differently."""
    from distributed import Nanny, Scheduler, SpecCluster
    workers = {f"machine-{i}": {"cls": Nanny, "options": {"nthreads": 1, "env": env}} for i, env in enumerate(envs)}
    return SpecCluster(workers=workers, scheduler={"cls": Scheduler, "options": {"dashboard_address": ":0"}})


@pytest.mark.slow
def test_blender_binary_per_chunk_renders_the_same_frames(addon, reference, extension_zip, tmp_path):  # noqa: F811
    """--blender with 2 workers, each running the shim (the zip installed by Blender's extension
    command on that machine): the frames of a one-process `blender -b shot.blend -E MOTION_EFFECTS -a`
    with the same Blender, pixel for pixel and byte for byte, and the pixels of the reference."""
    blender = blender_shim(tmp_path / "bin")
    env = machine(tmp_path / "machine")
    install(blender, env, extension_zip)
    one = make_shot(tmp_path / "one")
    proc = shim_run(blender, env, "-b", one, "-E", "MOTION_EFFECTS", "-s", FRAMES[0], "-e", FRAMES[-1], "-a")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    blend = make_shot(tmp_path / "farm")
    with _shim_cluster([env, env]) as lc:
        summary = farm.run([str(blend), "--frames", f"{FRAMES[0]}-{FRAMES[-1]}", "--scheduler", lc.scheduler_address,
                            "--blender", str(blender), "--chunk", "3"])
    assert summary["done"] == 6 and not summary["failed"] and summary["chunks"] == 2, summary
    assert len(summary["workers"]) == 2, summary["workers"]
    ev = summary["evaluations"]
    assert sorted(ev) == FRAMES and ev[2] < ev[1] and ev[5] < ev[4], ev
    assert_same_frames(blend, {f: frame_file(one, f) for f in FRAMES})
    for f in FRAMES:
        np.testing.assert_array_equal(pixels(frame_file(blend, f)), pixels(reference[f]), err_msg=f"frame {f}")


@pytest.mark.slow
def test_a_blender_without_the_extension_stops_the_job_naming_the_worker(extension_zip, tmp_path):
    """Two machines, one with the zip installed, the other with nothing (then with version 0.0.1):
    the job stops before any frame, naming the second worker."""
    blender = blender_shim(tmp_path / "bin")
    good, bad = machine(tmp_path / "good"), machine(tmp_path / "bad")
    install(blender, good, extension_zip)
    blend = make_shot(tmp_path / "shot")
    args = [str(blend), "--frames", "1-6", "--blender", str(blender)]
    with _shim_cluster([good, bad]) as lc:
        names = {w["name"]: addr for addr, w in lc.scheduler_info["workers"].items()}
        with pytest.raises(farm.FarmError) as missing:
            farm.run(args + ["--scheduler", lc.scheduler_address])
        install(blender, bad, older_zip(tmp_path / "older"))
        with pytest.raises(farm.FarmError) as mismatch:
            farm.run(args + ["--scheduler", lc.scheduler_address])
    for err, words in ((missing, ["not installed", "extension install-file"]),
                       (mismatch, ["0.0.1", farm.manifest_version(ROOT)])):
        text = str(err.value)
        assert "no frame was rendered" in text and all(w in text for w in words), text
        assert names["machine-1"] in text and names["machine-0"] not in text, (names, text)
    assert not (blend.parent / "frames").exists(), "no frame may be rendered"


def test_a_chunk_sends_its_own_frames_to_blender(tmp_path):
    """render_chunk_blender hands Blender the chunk's frames, not the shot's: a shot of 4000 frames
    with long paths would not fit in one command-line argument (128 KiB on Linux)."""
    echo = tmp_path / "blender"
    echo.write_text(f"#!{sys.executable}\nimport json, sys\nspec = json.loads(sys.argv[-1])\n"
                    "print('FARM-RESULT ' + json.dumps({'paths': sorted(spec['job']['paths']), "
                    "'before': sorted(spec['job']['before']), 'frames': spec['frames']}))\n")
    echo.chmod(0o755)
    long = str(tmp_path / ("shot_" + "x" * 80) / "f_")
    job = {"id": "j", "blender": str(echo), "source": "# farm.py", "blend": str(tmp_path / "shot.blend"),
           "paths": {f: f"{long}{f:05d}.png" for f in range(1, 4001)}, "before": {f: None for f in range(1, 4001)}}
    res = farm.render_chunk_blender(job, [17, 18, 19])
    assert res["frames"] == [17, 18, 19] and res["paths"] == res["before"] == ["17", "18", "19"], res


def png_text(path: pathlib.Path) -> dict:
    """The tEXt chunks of a PNG (where Blender writes the render's metadata stamps)."""
    import struct
    data, i, text = path.read_bytes(), 8, {}
    while i < len(data):
        n, kind = struct.unpack(">I4s", data[i:i + 8])
        if kind == b"tEXt":
            key, _, value = data[i + 8:i + 8 + n].partition(b"\0")
            text[key.decode("latin-1")] = value.decode("latin-1")
        i += 12 + n
    return text


def test_default_stamps_change_the_bytes_not_the_pixels(addon, tmp_path):  # noqa: F811
    """docs/FARM.md: with Blender's default metadata, two renders of one frame are the same pixels in
    different files (the date and the render time are written into the PNG); with the date and the
    render time off (the hostname and the memory are off by default) the files are the same bytes."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    r = bpy.context.scene.render
    assert (r.use_stamp_date, r.use_stamp_render_time, r.use_stamp_hostname, r.use_stamp_memory) == \
        (True, True, False, False), "Blender's factory metadata stamps"
    factory = {k: getattr(r, k) for k in dir(r) if k.startswith("use_stamp")}
    blend = make_shot(tmp_path)
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    scene = bpy.context.scene
    scene.render.engine = "MOTION_EFFECTS"
    scene.frame_set(3)

    def render_twice(name):
        files = []
        for k in range(2):
            if k:
                time.sleep(1.1)              # the date is written to the second
            scene.render.filepath = str(tmp_path / f"{name}{k}.png")
            bpy.ops.render.render(write_still=True)
            files.append(pathlib.Path(scene.render.filepath))
        return files

    try:
        for k, v in factory.items():              # make_shot turned some off
            setattr(scene.render, k, v)
        a, b = render_twice("default")
        np.testing.assert_array_equal(pixels(a), pixels(b))
        assert a.read_bytes() != b.read_bytes()
        ta, tb = png_text(a), png_text(b)
        assert "Date" in ta and "RenderTime" in ta, ta
        assert ta["Date"] != tb["Date"], (ta, tb)
        assert {k for k in ta if ta[k] != tb.get(k)} <= {"Date", "RenderTime"}, (ta, tb)
        scene.render.use_stamp_date = scene.render.use_stamp_render_time = False     # docs/FARM.md
        c, d = render_twice("stable")
        assert c.read_bytes() == d.read_bytes()
        assert "Date" not in png_text(c) and "RenderTime" not in png_text(c), png_text(c)
        np.testing.assert_array_equal(pixels(c), pixels(a))
    finally:
        bpy.ops.wm.read_factory_settings(use_empty=True)


def test_progress_counts_each_frame_once_and_each_retry():
    import io
    out = io.StringIO()
    bar = farm.Progress(4, out, width=8)
    for ev in ({"kind": "start", "chunk": [1, 2]}, {"kind": "frame", "frame": 1},
               {"kind": "start", "chunk": [1, 2]},          # the chunk's worker died: a second attempt
               {"kind": "frame", "frame": 1}, {"kind": "frame", "frame": 2}):   # frame 1 reported again
        bar.event(ev)
    bar.finish()
    assert bar.done == 2 and bar.frames == {1, 2} and bar.starts == {(1, 2): 2}
    assert "frames [####....] 2/4" in out.getvalue(), out.getvalue()
    assert out.getvalue().count("\r") == 3, "drawn once per new frame, and once at the end when short"
