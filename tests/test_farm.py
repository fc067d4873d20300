"""tools/farm.py: frames of a shot rendered on a Dask LocalCluster of Blender (bpy module) workers.

One small shot (the demo without the Fox, 64x36, one pixel sample, 6 frames) is rendered once the way
`blender -b -a` does, in this process (the reference), and then by the farm: the same files, pixel for
pixel and byte for byte; with a worker killed mid-chunk; resumed after a partial job; and refused,
naming the worker, when a worker lacks the extension or has another version.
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
# Render metadata that differs between two renders of the same image (time, host, file name):
# off, so two renders of one frame are the same file byte for byte.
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
