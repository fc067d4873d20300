"""Render a shot's frames on a Dask cluster (docs/FARM.md).

    python tools/farm.py FILE.blend --frames 1-240 [--chunk 8] [--scheduler tcp://host:8786]
                         [--resume] [--blender /path/to/blender] [--extension installed|DIR]

Each task renders a chunk of consecutive frames in one Blender render job (an animation render of
that range), so the engine's sample cache (engine/sampling.py SampleCache) carries the depsgraph
evaluations of frame f over to frame f+1 along the chunk.  Output goes where the scene's output
settings say, named and formatted as `blender -b FILE -E MOTION_EFFECTS -a` writes them
(scene.render.frame_path(frame=...)).

Without --scheduler a LocalCluster runs on this machine: one worker process per core (fewer if
memory is short), one thread each, every worker its own Blender (the bpy module, which a process can
import once).  With --blender PATH a worker runs that Blender binary per chunk instead
(`PATH -b FILE --python tools/farm.py -- --chunk ...`), so the workers need no bpy module.

Faults: a chunk whose worker dies is re-run elsewhere (the scheduler's allowed failures, plus one
retry on an error); a frame file appears only when complete (Blender writes it into a hidden
directory beside the output, and it is then linked into place); a re-run chunk renders only the frames
not yet written in this job, so each file is written once.  --resume skips frames whose files exist
and read back as images.

Workers are checked before any frame: each must load the extension at the client's version (from
--extension DIR, a path valid on the worker, by default this checkout on a LocalCluster; or the one
installed in the worker's Blender, the default with --scheduler or --blender); a mismatch or a
missing extension stops the job, naming the worker.

Exit status: 0 all frames written, 1 some frames failed, 2 the job did not start (bad arguments, a
worker failed its check, the output is a movie).
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import pathlib
import sys
import threading
import time
import uuid

ROOT = pathlib.Path(__file__).resolve().parents[1]
EXTENSION_ID = "motion_effects"
TOPIC = "motion-effects-farm"
# This file's text: with --blender, a worker hands it to Blender's --python (_script_file).
SOURCE = pathlib.Path(__file__).read_text()
WORKER_MODULE = "motion_effects_farm"
# A worker's Blender with the scene loaded and the engine's arrays of one frame: the LocalCluster
# starts no more workers than memory holds at this size each (docs/FARM.md).
WORKER_MEMORY = 1.5 * 2 ** 30


class FarmError(Exception):
    """A job that cannot start or a chunk that cannot render; the message says what to change."""


# -- frames and chunks (pure) ---------------------------------------------------------------------

def parse_frames(text: str) -> list[int]:
    """'1-240', '1-10,20,31-40' -> the sorted frame numbers (each once)."""
    frames = set()
    for part in str(text).replace(" ", "").split(","):
        if not part:
            continue
        lo, sep, hi = part.partition("-")
        if part.startswith("-"):          # a negative start frame: '-5-10'
            lo, sep, hi = part[1:].partition("-")
            lo = "-" + lo
        try:
            a = int(lo)
            b = int(hi) if sep else a
        except ValueError:
            raise FarmError(f"--frames: '{part}' is not a frame or a range like 1-240") from None
        if b < a:
            raise FarmError(f"--frames: the range '{part}' ends before it starts")
        frames.update(range(a, b + 1))
    if not frames:
        raise FarmError(f"--frames: '{text}' names no frame")
    return sorted(frames)


def make_chunks(frames, size: int) -> list[tuple[int, ...]]:
    """Split frames into runs of consecutive frames, each cut into chunks of at most size frames."""
    if int(size) < 1:
        raise FarmError(f"--chunk must be at least 1, got {size}")
    chunks, run = [], []
    for f in sorted(set(frames)):
        if run and (f != run[-1] + 1 or len(run) == size):
            chunks.append(tuple(run))
            run = []
        run.append(f)
    if run:
        chunks.append(tuple(run))
    return chunks


def manifest_version(root: pathlib.Path) -> str:
    """The extension version in root/blender_manifest.toml."""
    import tomllib
    path = pathlib.Path(root) / "blender_manifest.toml"
    try:
        with open(path, "rb") as fh:
            return str(tomllib.load(fh)["version"])
    except (OSError, KeyError, tomllib.TOMLDecodeError) as e:
        raise FarmError(f"no Motion Effects extension at {root}: cannot read {path} ({e})") from None


def local_workers(cores: int | None = None, memory: int | None = None) -> int:
    """Workers of a LocalCluster: one per core, no more than memory holds (WORKER_MEMORY each)."""
    if cores is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    if memory is None:
        import psutil
        memory = psutil.virtual_memory().available
    return max(1, min(int(cores), int(memory // WORKER_MEMORY)))


# -- worker side: runs in a Dask worker process (bpy module) or inside a Blender binary -----------

def _state():
    """Per-process state of the worker side (the loaded extension, the open file)."""
    mod = sys.modules.get("_motion_effects_farm_state")
    if mod is None:
        import types
        mod = types.ModuleType("_motion_effects_farm_state")
        mod.extension = None
        mod.blend = None
        sys.modules[mod.__name__] = mod
    return mod


def _exit_past_bpy42_teardown():
    """bpy 4.2's module crashes (SIGSEGV) in the interpreter's teardown once an add-on has registered
    (bpy 4.2.23; see tools/demo_scene.py): a worker leaving after its work is done must not look like
    a worker that died, so there it leaves without the teardown."""
    bpy = sys.modules.get("bpy")
    if bpy is not None and tuple(bpy.app.version[:2]) < (4, 3):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)


def _import_bpy():
    """import bpy in a worker.  A LocalCluster's workers start with the client's sys.path: a client
    that has imported bpy itself (a test) has Blender's scripts/modules on it, whose bpy/ (the
    Python half) would shadow the module; the real import puts those paths back."""
    if "bpy" not in sys.modules:
        import re
        sys.path[:] = [p for p in sys.path if not re.search(r"[/\\]bpy[/\\]\d+\.\d+[/\\]scripts", p)]
    import bpy
    return bpy


def load_extension(source: str, version: str | None = None) -> dict:
    """Load the extension in this process (once) and return {version, where, module}.  source: a
    directory with blender_manifest.toml (loaded as the package motion_effects and registered, as
    Blender does after installing it), or 'installed' (the extension installed in this Blender, in any
    extensions repository).  version: the client's; a different one raises FarmError."""
    st = _state()
    if st.extension is None:
        bpy = _import_bpy()
        if source == "installed":
            st.extension = _load_installed(bpy)
        else:
            st.extension = _load_directory(bpy, pathlib.Path(source), version)
        import atexit
        atexit.register(_exit_past_bpy42_teardown)
    ext = st.extension
    if version is not None and ext["version"] != version:
        raise FarmError(f"Motion Effects {ext['version']} (from {ext['where']}), but the client has {version}: "
                        f"install motion_effects-{version} on this worker (docs/FARM.md)")
    return ext


def _load_directory(bpy, root: pathlib.Path, version: str | None) -> dict:
    import importlib.util
    found = manifest_version(root)
    if version is not None and found != version:      # before importing anything of it
        raise FarmError(f"Motion Effects {found} at {root}, but the client has {version}: "
                        f"point --extension at motion_effects {version}")
    if EXTENSION_ID in sys.modules and hasattr(bpy.types.Scene, "motion_effects"):
        module = sys.modules[EXTENSION_ID]
    else:
        spec = importlib.util.spec_from_file_location(EXTENSION_ID, root / "__init__.py",
                                                      submodule_search_locations=[str(root)])
        module = importlib.util.module_from_spec(spec)
        sys.modules[EXTENSION_ID] = module
        spec.loader.exec_module(module)
        module.register()
    return {"version": found, "where": str(root), "module": module}


def _load_installed(bpy) -> dict:
    import addon_utils
    import importlib
    names = [m.__name__ for m in addon_utils.modules()
             if m.__name__ == EXTENSION_ID or m.__name__.endswith("." + EXTENSION_ID)]
    if not names:
        raise FarmError("the Motion Effects extension is not installed in this Blender "
                        f"({bpy.app.version_string}): install the zip with `blender --command extension "
                        "install-file -r user_default -e motion_effects-<version>-<platform>.zip` "
                        "(docs/FARM.md), or pass --extension DIR with a checkout the worker can read")
    name = names[0]
    if not hasattr(bpy.types.Scene, "motion_effects"):
        addon_utils.enable(name, default_set=True, handle_error=None)
    module = importlib.import_module(name)
    info = addon_utils.module_bl_info(module)
    version = ".".join(str(v) for v in info.get("version", ()))
    return {"version": version, "where": getattr(module, "__file__", name), "module": module}


def _worker_name() -> str:
    try:
        from distributed import get_worker
        return get_worker().address
    except (ImportError, ValueError):
        import socket
        return f"{socket.gethostname()}:{os.getpid()}"


def _event(msg: dict):
    """Tell the client (its progress bar) about a frame; printed as a JSON line inside a Blender binary."""
    msg = dict(msg, worker=msg.get("worker") or _worker_name())
    try:
        from distributed import get_worker
        get_worker().log_event(TOPIC, msg)
    except (ImportError, ValueError):
        print("FARM-EVENT " + json.dumps(msg), flush=True)


def check_worker(source: str, version: str) -> dict:
    """The check every worker passes before any frame: the extension loads at the client's version."""
    import socket
    info = {"host": socket.gethostname(), "pid": os.getpid()}
    try:
        ext = load_extension(source, version)
    except FarmError as e:
        return dict(info, error=str(e))
    import bpy
    return dict(info, version=ext["version"], where=ext["where"], blender=bpy.app.version_string)


def _open_blend(path: str):
    """Open the .blend once per worker process (again only if it changed on disk; a chunk puts back
    what it changes); return its scene."""
    import bpy
    st = _state()
    stamp = (path, os.stat(path).st_mtime_ns)
    if st.blend != stamp or bpy.data.filepath != path:
        bpy.ops.wm.open_mainfile(filepath=path, load_ui=False)
        st.blend = stamp
    scene = bpy.context.scene
    scene.render.engine = "MOTION_EFFECTS"    # what -E MOTION_EFFECTS does
    return scene


def _stat(path: str):
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    return [st.st_size, st.st_mtime_ns, st.st_ino]


def _complete(path: str) -> bool:
    """A frame file that exists and reads back as a whole image."""
    if not os.path.isfile(path) or os.path.getsize(path) == 0:
        return False
    try:
        import OpenImageIO as oiio
    except ImportError:
        return True
    inp = oiio.ImageInput.open(path)
    if inp is None:
        return False
    try:
        return inp.read_image() is not None
    finally:
        inp.close()


def plan_frames(blend: str, frames_text: str | None, source: str, version: str, resume: bool = False) -> dict:
    """Open the file on a worker: the frames (frames_text, or the scene's frame range), each one's
    output path as `blender -a` names it, its file's state now (so a re-run chunk can tell a file of
    this job from an older one) and, for resume, which files are complete (read back whole)."""
    load_extension(source, version)
    scene = _open_blend(blend)
    r = scene.render
    if frames_text:
        frames = parse_frames(frames_text)
    else:
        frames = list(range(scene.frame_start, scene.frame_end + 1, max(1, scene.frame_step)))
    if r.is_movie_format:
        raise FarmError(f"{blend}: the scene writes a movie ({r.image_settings.file_format}); a farm renders "
                        "frames to separate files: choose an image format in Output Properties")
    paths = {f: r.frame_path(frame=f) for f in frames}
    return {"scene": scene.name, "paths": paths, "before": {f: _stat(p) for f, p in paths.items()},
            "complete": [f for f, p in paths.items() if resume and _complete(p)]}


def _publish(tmp: str, final: str, before) -> bool:
    """Move a finished frame file into place; False if this job already wrote it (a duplicate)."""
    now = _stat(final)
    if now is not None and now != before:
        os.unlink(tmp)
        return False
    if now is None:
        try:
            os.link(tmp, final)          # fails if another attempt got there first
            os.unlink(tmp)
            return True
        except FileExistsError:
            os.unlink(tmp)
            return False
        except OSError:
            pass                         # no hard links here: replace instead
    os.replace(tmp, final)
    return True


def render_chunk(job: dict, frames: list[int]) -> dict:
    """Render frames (consecutive) of job['blend'] in one animation job; see the module docstring."""
    t0, cpu0 = time.perf_counter(), time.process_time()
    _event({"kind": "start", "chunk": [frames[0], frames[-1]]})
    ext = load_extension(job["extension"], job["version"])
    scene = _open_blend(job["blend"])
    import bpy
    final_mod = sys.modules[ext["module"].__name__ + ".engine.final"]
    paths = {int(f): p for f, p in job["paths"].items()}
    before = {int(f): b for f, b in job["before"].items()}
    # frames this job already wrote (an earlier attempt at this chunk) are not rendered again
    todo = [f for f in frames if _stat(paths[f]) in (None, before[f])]
    out = {"worker": _worker_name(), "pid": os.getpid(), "rendered": [], "skipped": sorted(set(frames) - set(todo)),
           "duplicates": [], "failed": {}, "evaluations": {}, "frame_seconds": {}}
    r = scene.render
    saved = (r.filepath, scene.frame_start, scene.frame_end, scene.frame_step, r.use_placeholder,
             r.use_overwrite, scene.frame_current)
    tmpdir = os.path.join(os.path.dirname(paths[frames[0]]) or ".",
                          f".farm-{job['id']}-{os.getpid()}-{uuid.uuid4().hex[:6]}")
    os.makedirs(tmpdir)

    def on_write(sc, *_):
        f = int(sc.frame_current)
        tmp = sc.render.frame_path(frame=f)
        err = final_mod.LAST_STATS.get("error")
        if err or final_mod.LAST_STATS.get("cancelled"):
            out["failed"][f] = err or "cancelled"
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            return
        if _publish(tmp, paths[f], before[f]):
            out["rendered"].append(f)
        else:
            out["duplicates"].append(f)
        _event({"kind": "frame", "frame": f})

    bpy.app.handlers.render_write.append(on_write)
    try:
        r.filepath = os.path.join(tmpdir, "f_")
        r.use_placeholder = False
        r.use_overwrite = True
        scene.frame_step = 1
        for run in make_chunks(todo, len(frames) or 1):
            scene.frame_start, scene.frame_end = run[0], run[-1]
            bpy.ops.render.render(animation=True, scene=scene.name)
            for frame, evals, _hits, seconds in final_mod.JOB_LOG:
                out["evaluations"][int(frame)] = int(evals)
                out["frame_seconds"][int(frame)] = float(seconds)
    finally:
        bpy.app.handlers.render_write.remove(on_write)
        (r.filepath, scene.frame_start, scene.frame_end, scene.frame_step, r.use_placeholder,
         r.use_overwrite, frame_current) = saved
        scene.frame_set(frame_current)
        with contextlib.suppress(OSError):
            for name in os.listdir(tmpdir):
                os.unlink(os.path.join(tmpdir, name))
            os.rmdir(tmpdir)
    missing = [f for f in todo if f not in out["rendered"] and f not in out["duplicates"] and f not in out["failed"]]
    for f in missing:
        out["failed"][f] = "Blender wrote no file for this frame"
    out["seconds"] = time.perf_counter() - t0
    out["cpu_seconds"] = time.process_time() - cpu0
    with contextlib.suppress(ImportError):       # not on Windows
        import resource
        out["max_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if out["failed"]:
        raise FarmError(f"frames {sorted(out['failed'])} failed: {sorted(set(out['failed'].values()))}")
    return out


def render_chunk_blender(job: dict, frames: list[int]) -> dict:
    """render_chunk in a Blender binary (job['blender']): `-b FILE --python this file -- --chunk`."""
    import subprocess
    script = _script_file(job["source"])
    # the chunk's frames only: one command-line argument holds at most 128 KiB on Linux, and a shot's
    # paths of every frame would not fit
    mine = {str(f) for f in frames}
    part = {k: {f: v for f, v in job[k].items() if str(f) in mine} for k in ("paths", "before")}
    spec = json.dumps({"job": dict(job, source=None, **part), "frames": list(frames)})
    cmd = [job["blender"], "-b", job["blend"], "--python-exit-code", "3", "--python", script,
           "--", "--worker-chunk", spec]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    result, tail = None, []
    for line in proc.stdout:
        if line.startswith("FARM-EVENT "):
            _event(dict(json.loads(line[len("FARM-EVENT "):]), worker=None))
        elif line.startswith("FARM-RESULT "):
            result = json.loads(line[len("FARM-RESULT "):])
        else:
            tail = (tail + [line.rstrip()])[-20:]
    rc = proc.wait()
    if result is None or "error" in result:
        why = result["error"] if result else f"exit status {rc}"
        raise FarmError(f"{job['blender']} failed on frames {frames[0]}-{frames[-1]}: {why}\n" + "\n".join(tail))
    result["worker"] = _worker_name()
    return result


def _script_file(source: str) -> str:
    """This tool's source (sent by the client) as a file on the worker, for Blender's --python."""
    import hashlib
    import tempfile
    path = os.path.join(tempfile.gettempdir(), f"motion_effects_farm_{hashlib.sha1(source.encode()).hexdigest()[:12]}.py")
    if not os.path.isfile(path):
        tmp = f"{path}.{os.getpid()}"
        with open(tmp, "w") as fh:
            fh.write(source)
        os.replace(tmp, path)
    return path


def _blender_call(blender: str, source: str, blend: str | None, argv: list[str]) -> dict:
    """Run this file inside the Blender binary blender (one check or one plan) and return its result."""
    import subprocess
    cmd = [blender, "-b"] + ([blend] if blend else []) + ["--python-exit-code", "3", "--python",
                                                         _script_file(source), "--"] + argv
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    except (OSError, subprocess.TimeoutExpired) as e:
        return {"error": f"cannot run {blender}: {e}"}
    for line in proc.stdout.splitlines():
        if line.startswith("FARM-RESULT "):
            return json.loads(line[len("FARM-RESULT "):])
    return {"error": f"{blender} exited with {proc.returncode}: {(proc.stdout + proc.stderr).strip()[-500:]}"}


def check_worker_blender(blender: str, source: str, version: str) -> dict:
    """check_worker in the Blender binary blender (its installed extension)."""
    import socket
    return dict({"host": socket.gethostname(), "pid": os.getpid()},
                **_blender_call(blender, source, None, ["--worker-check", version]))


def plan_frames_blender(job: dict, frames_text: str | None) -> dict:
    """plan_frames in the Blender binary job['blender']."""
    res = _blender_call(job["blender"], job["source"], job["blend"],
                        ["--worker-plan", json.dumps([frames_text, job["version"], job["resume"]])])
    if "error" in res:
        raise FarmError(f"{job['blender']} could not read {job['blend']}: {res['error']}")
    return res


def _blender_main(argv: list[str]):
    """Inside a Blender binary (`--python tools/farm.py -- --worker-...`): one check or one chunk."""
    try:
        if argv[0] == "--worker-check":
            res = check_worker("installed", argv[1])
        elif argv[0] == "--worker-plan":
            import bpy
            frames_text, version, resume = json.loads(argv[1])
            _state().blend = (bpy.data.filepath, os.stat(bpy.data.filepath).st_mtime_ns)
            res = plan_frames(bpy.data.filepath, frames_text, "installed", version, resume)
        else:
            spec = json.loads(argv[1])
            import bpy
            job = dict(spec["job"], blend=bpy.data.filepath, extension="installed")
            _state().blend = (job["blend"], os.stat(job["blend"]).st_mtime_ns)
            res = render_chunk(job, spec["frames"])
    except Exception as e:   # reported to the worker, which raises it for Dask
        res = {"error": f"{type(e).__name__}: {e}"}
    print("FARM-RESULT " + json.dumps(res), flush=True)
    _exit_past_bpy42_teardown()


def remove_partials(dirs: list[str], job_id: str) -> int:
    """Remove the hidden directories of this job's chunks that did not finish (a worker killed)."""
    import shutil
    n = 0
    for d in set(dirs):
        with contextlib.suppress(OSError):
            for name in os.listdir(d):
                if name.startswith(f".farm-{job_id}-"):
                    shutil.rmtree(os.path.join(d, name), ignore_errors=True)
                    n += 1
    return n


# -- client side ---------------------------------------------------------------------------------

class Progress:
    """A text progress bar over frames (stderr), fed by the workers' frame events."""

    def __init__(self, total: int, stream=None, width: int = 30):
        self.total, self.done, self.stream, self.width = total, 0, stream or sys.stderr, width
        self.t0 = time.perf_counter()
        self.lock = threading.Lock()
        self.frames = set()
        self.starts = {}          # chunk -> attempts

    def event(self, msg: dict):
        with self.lock:
            if msg.get("kind") == "start":
                key = tuple(msg["chunk"])
                self.starts[key] = self.starts.get(key, 0) + 1
            elif msg.get("kind") == "frame" and msg["frame"] not in self.frames:
                self.frames.add(msg["frame"])
                self.done += 1
                self.draw()

    def finish(self):
        if self.done < self.total:
            self.draw()
        self.stream.write("\n")

    def draw(self):
        n = self.width * self.done // max(self.total, 1)
        dt = time.perf_counter() - self.t0
        eta = dt / self.done * (self.total - self.done) if self.done else 0.0
        self.stream.write(f"\rframes [{'#' * n}{'.' * (self.width - n)}] {self.done}/{self.total} "
                          f"{dt:6.1f} s, about {eta:.0f} s left ")
        self.stream.flush()


def build_parser():
    ap = argparse.ArgumentParser(prog="tools/farm.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("blend", help="the .blend file (a path valid on the workers)")
    ap.add_argument("--frames", help="frames to render, e.g. 1-240 or 1-10,20 (default the scene's range)")
    ap.add_argument("--chunk", type=int, default=8, help="consecutive frames per task (default 8)")
    ap.add_argument("--scheduler", help="address of a running dask.distributed scheduler "
                    "(default: a LocalCluster on this machine)")
    ap.add_argument("--workers", type=int, help="LocalCluster workers (default: one per core, as memory allows)")
    ap.add_argument("--resume", action="store_true", help="skip frames whose output files are complete")
    ap.add_argument("--blender", help="run this Blender binary per chunk instead of the bpy module")
    ap.add_argument("--extension", help="where workers load the extension: a directory they can read, or "
                    "'installed' (default: this checkout on a LocalCluster, 'installed' otherwise)")
    return ap


def run(argv=None, stream=None) -> dict:
    """The farm as a function (main() is its command line): returns the summary dict."""
    args = build_parser().parse_args(argv)
    stream = stream or sys.stderr
    blend = os.path.abspath(args.blend)
    if not os.path.isfile(blend):
        raise FarmError(f"{args.blend}: no such file")
    extension = args.extension or ("installed" if (args.scheduler or args.blender) else str(ROOT))
    if args.blender and extension != "installed":
        raise FarmError("--blender runs the extension installed in that Blender: leave out --extension")
    version = manifest_version(ROOT)
    import distributed
    cluster = None
    if args.scheduler:
        client = distributed.Client(args.scheduler)
    else:
        cluster = distributed.LocalCluster(n_workers=args.workers or local_workers(), threads_per_worker=1,
                                           processes=True, dashboard_address=":0")
        client = distributed.Client(cluster)
    try:
        return _run(client, args, blend, extension, version, stream)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _worker_module(client):
    """This file as the module motion_effects_farm on every worker (and on workers that join later:
    Client.upload_file) and on the client, whose tasks name its functions: the workers need neither
    this checkout nor tools/ on their path."""
    import importlib
    import tempfile
    folder = tempfile.mkdtemp(prefix="motion_effects_farm_")
    path = os.path.join(folder, WORKER_MODULE + ".py")
    with open(path, "w") as fh:
        fh.write(SOURCE)
    try:
        client.upload_file(path)
        mod = sys.modules.get(WORKER_MODULE)     # a LocalCluster's scheduler, in this process, loaded it
        if mod is None or getattr(mod, "SOURCE", None) != SOURCE:
            sys.path.insert(0, folder)
            try:
                mod = importlib.reload(mod) if mod is not None else importlib.import_module(WORKER_MODULE)
            finally:
                sys.path.remove(folder)
    finally:
        import shutil
        shutil.rmtree(folder, ignore_errors=True)    # sent and imported: the copy is not needed again
    return mod


def _run(client, args, blend, extension, version, stream) -> dict:
    import distributed
    client.wait_for_workers(1)
    this = _worker_module(client)
    t0 = time.perf_counter()
    # One check task on each worker (a task, not Client.run: Blender is not thread-safe, and tasks
    # run in the worker's one task thread, where every later bpy call happens too).
    workers = sorted(client.scheduler_info()["workers"])
    fn, fargs = ((this.check_worker_blender, (args.blender, SOURCE, version)) if args.blender
                 else (this.check_worker, (extension, version)))
    futs = {w: client.submit(fn, *fargs, workers=[w], allow_other_workers=False, pure=False,
                             key=f"farm-check-{uuid.uuid4().hex[:8]}") for w in workers}
    checks = {}
    for w, fut in futs.items():
        try:
            checks[w] = fut.result()
        except Exception as e:
            checks[w] = e
    bad = []
    for addr, res in sorted(checks.items()):
        if isinstance(res, BaseException):
            bad.append(f"worker {addr}: the check failed: {type(res).__name__}: {res}")
        elif "error" in res:
            bad.append(f"worker {addr} (host {res['host']}, pid {res['pid']}): {res['error']}")
    if bad:
        raise FarmError("workers failed the check, no frame was rendered:\n  " + "\n  ".join(bad))
    job = {"id": uuid.uuid4().hex[:10], "blend": blend, "extension": extension, "version": version,
           "blender": args.blender, "source": SOURCE if args.blender else None, "resume": args.resume}
    if args.frames:
        parse_frames(args.frames)          # a bad --frames stops here, before any worker runs
    if args.blender:
        plan = client.submit(this.plan_frames_blender, job, args.frames, pure=False).result()
    else:
        plan = client.submit(this.plan_frames, blend, args.frames, extension, version, args.resume,
                             pure=False).result()
    frames = sorted(int(f) for f in plan["paths"])
    paths = {int(f): p for f, p in plan["paths"].items()}
    complete = set(plan["complete"])
    todo = [f for f in frames if f not in complete]
    job["paths"] = {f: paths[f] for f in todo}
    before = {int(f): b for f, b in plan["before"].items()}
    job["before"] = {f: before[f] for f in todo}
    chunks = make_chunks(todo, args.chunk)
    progress = Progress(len(todo), stream)
    client.subscribe_topic(TOPIC, lambda ev: progress.event(ev[1]))
    fn = this.render_chunk_blender if args.blender else this.render_chunk
    futures = {client.submit(fn, job, list(c), key=f"farm-{job['id']}-{c[0]}-{c[-1]}", retries=1, pure=False): c
               for c in chunks}
    results, failed = [], {}
    for fut in distributed.as_completed(futures):
        c = futures[fut]
        try:
            results.append(fut.result())
        except Exception as e:     # a chunk that failed after its retries
            for f in c:
                failed[f] = f"{type(e).__name__}: {e}"
    progress.finish()
    with contextlib.suppress(Exception):
        client.unsubscribe_topic(TOPIC)
    client.submit(this.remove_partials, sorted({os.path.dirname(p) for p in paths.values()}), job["id"],
                  pure=False).result()
    wall = time.perf_counter() - t0
    summary = _summary(frames, complete, results, failed, progress, wall, chunks)
    _print_summary(summary, stream)
    return summary


def _summary(frames, complete, results, failed, progress, wall, chunks) -> dict:
    per_worker = {}
    rendered, evals = [], {}
    for res in results:
        w = per_worker.setdefault(res["worker"], {"frames": 0, "seconds": 0.0, "cpu_seconds": 0.0})
        w["frames"] += len(res["rendered"])
        w["seconds"] += res["seconds"]
        w["cpu_seconds"] += res.get("cpu_seconds", 0.0)
        if res.get("max_rss_mib"):
            w["max_rss_mib"] = max(w.get("max_rss_mib", 0.0), res["max_rss_mib"])
        rendered += res["rendered"]
        evals.update({int(k): v for k, v in res["evaluations"].items()})
    for w in per_worker.values():
        w["seconds_per_frame"] = w["seconds"] / w["frames"] if w["frames"] else None
    # done: written in this job, whoever wrote it (a worker killed after a frame got its file in
    # place; the chunk's next attempt reports that frame as skipped)
    done = set(rendered) | set(progress.frames)
    for res in results:
        done.update(res["skipped"])
    failed = {f: why for f, why in failed.items() if f not in done}
    retried = sorted(c for c, n in progress.starts.items() if n > 1)
    return {"frames": len(frames), "done": len(done), "skipped_complete": len(complete),
            "failed": failed, "retried_chunks": retried, "chunks": len(chunks), "wall_seconds": wall,
            "workers": per_worker, "evaluations": evals,
            "evaluations_per_frame": (sum(evals.values()) / len(evals)) if evals else None}


def _print_summary(s: dict, stream):
    p = lambda *a: print(*a, file=stream)   # noqa: E731
    p(f"farm: {s['done']} frames rendered, {s['skipped_complete']} already complete, "
      f"{len(s['failed'])} failed, {len(s['retried_chunks'])} of {s['chunks']} chunks retried, "
      f"{s['wall_seconds']:.1f} s")
    if s["evaluations_per_frame"] is not None:
        p(f"farm: {s['evaluations_per_frame']:.1f} depsgraph evaluations per frame")
    for w, info in sorted(s["workers"].items()):
        spf = info["seconds_per_frame"]
        p(f"farm:   {w}: {info['frames']} frames, " + (f"{spf:.2f} s/frame" if spf is not None else "-")
          + (f", peak RSS {info['max_rss_mib']:.0f} MiB" if info.get("max_rss_mib") else ""))
    for f, why in sorted(s["failed"].items()):
        p(f"farm: frame {f} failed: {why}")


def main(argv=None) -> int:
    try:
        summary = run(argv)
    except FarmError as e:
        print(f"farm: {e}", file=sys.stderr)
        return 2
    return 1 if summary["failed"] else 0


if __name__ == "__main__":
    if {"--worker-check", "--worker-plan", "--worker-chunk"} & set(sys.argv):   # inside a Blender binary
        _blender_main(sys.argv[sys.argv.index("--") + 1:])
    else:
        sys.exit(main())
