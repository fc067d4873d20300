"""The extension as a user gets it: manifest valid, zip contents, install into a fresh Blender user
directory, enable, select the engine, render.

The build is the linux-x64 zip (one platform keeps it ~70 MB); its wheels are fetched once into
./wheels/ by tools/fetch_wheels.py (CI's .ci/run does that before the tests, and pip's cache makes a
repeat free).  The install runs in a subprocess whose sys.path holds the bpy module and its own
dependencies but NOT numba, llvmlite, embreex or OpenImageIO, so the render can only succeed if the
wheels inside the zip are installed and importable.  The zip ships numba's cache of the kernels
(tools/build_extension.py): the first render after installing compiles no function.
"""
from __future__ import annotations

import json
import os
import pathlib
import re
import subprocess
import sys
import tomllib
import zipfile

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
import build_extension  # noqa: E402
import fetch_wheels  # noqa: E402

PLATFORM = "linux-x64"
WHEEL_DISTS = {"numba", "llvmlite", "embreex", "openimageio"}
# Top-level names of the venv's site-packages hidden from the install subprocess (the zip's wheels
# must provide them).
HIDDEN = ("numba", "llvmlite", "embreex", "OpenImageIO", "openimageio")


def _manifest():
    with open(ROOT / "blender_manifest.toml", "rb") as fh:
        return tomllib.load(fh)


def _pins():
    pins = {}
    for line in (ROOT / "requirements-test.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if "==" in line:
            name, ver = line.split("==")
            pins[name.strip().lower()] = ver.strip()
    return pins


def test_manifest_validates_with_blender_ext():
    out = build_extension.validate(ROOT)
    assert "Success" in out, out


def test_manifest_fields():
    m = _manifest()
    assert m["schema_version"] == "1.0.0"
    assert m["id"] == "motion_effects"
    assert m["type"] == "add-on"
    assert m["blender_version_min"] == "4.2.0"
    assert m["license"] == ["SPDX:GPL-3.0-or-later"]
    assert "files" in m["permissions"]
    assert {"linux-x64", "windows-x64", "macos-arm64"} <= set(m["platforms"])


def test_manifest_wheels_one_per_dist_and_platform_matching_the_pins():
    m = _manifest()
    pins = _pins()
    specs = fetch_wheels.manifest_wheels()
    seen = {}
    for s in specs:
        assert s.manifest_path.startswith("./wheels/"), s.manifest_path
        dist = s.distribution.lower()
        assert dist != "numpy", "numpy must not be bundled: Blender ships numpy 1.26"
        assert dist in WHEEL_DISTS, f"unexpected wheel {s.filename}"
        assert s.version == pins[dist], f"{s.filename}: version differs from requirements-test.txt ({pins[dist]})"
        assert s.python_tag == "cp311" and s.abi_tag == "cp311", s.filename
        key = (dist, s.blender_platform())
        assert key not in seen, f"two wheels for {key}: {seen.get(key)} and {s.filename}"
        seen[key] = s.filename
    assert set(seen) == {(d, p) for d in WHEEL_DISTS for p in m["platforms"]}


def test_subset_manifest_keeps_other_fields():
    text = (ROOT / "blender_manifest.toml").read_text()
    keep = [s.manifest_path for s in fetch_wheels.manifest_wheels() if s.blender_platform() == PLATFORM]
    sub = tomllib.loads(build_extension._subset_manifest(text, [PLATFORM], keep))
    full = tomllib.loads(text)
    assert sub["platforms"] == [PLATFORM]
    assert sub["wheels"] == keep and len(keep) == len(WHEEL_DISTS)
    for k in full:
        if k not in ("platforms", "wheels"):
            assert sub[k] == full[k], k


@pytest.fixture(scope="module")
def built_zip(tmp_path_factory):
    # The zip ships numba's cache of the kernels: compiled once into build/ (minutes), reused by every
    # later build while the compiled sources are unchanged (CI's second session, on bpy 4.2, too).
    tmp = tmp_path_factory.mktemp("ext_build")
    zips = build_extension.build([PLATFORM], output_dir=tmp / "dist", quiet=True, stage_root=tmp / "stage",
                                 cache_root=ROOT / "build")
    assert len(zips) == 1
    return zips[0]


@pytest.mark.slow    # the build compiles the shipped numba cache unless build/ holds it
def test_zip_contents(built_zip):
    assert built_zip.name == f"motion_effects-{_manifest()['version']}-linux_x64.zip"
    names = zipfile.ZipFile(built_zip).namelist()
    tops = {n.split("/", 1)[0] for n in names}
    for required in ("__init__.py", "blender_manifest.toml", "tao", "effects", "engine", "ui", "wheels"):
        assert required in tops, f"{required} missing from {sorted(tops)}"
    for excluded in ("tests", "tools", "bench", "docs", "assets", ".ci", ".venv", ".git", "dist", "build", "out",
                     "requirements-test.txt"):
        assert excluded not in tops, f"{excluded} must not ship"
    assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc")]
    wheels = sorted(n.split("/", 1)[1] for n in names if n.startswith("wheels/"))
    expected = sorted(s.filename for s in fetch_wheels.manifest_wheels() if s.blender_platform() == PLATFORM)
    assert wheels == expected
    # The built manifest names exactly this platform and its wheels.
    built = tomllib.loads(zipfile.ZipFile(built_zip).read("blender_manifest.toml").decode())
    assert built["build"]["generated"]["platforms"] == [PLATFORM]
    assert sorted(pathlib.PurePosixPath(w).name for w in built["build"]["generated"]["wheels"]) == expected


@pytest.mark.slow    # the build compiles the shipped numba cache unless build/ holds it
def test_zip_ships_the_numba_cache_of_its_sources(built_zip):
    # built on linux-x64 (as CI is): the zip carries numba's cache of the kernels, compiled for the
    # generic CPU under the package name of an install from disk, for exactly these sources
    assert build_extension.host_platform() == PLATFORM, "the shipped cache is built on the zip's platform"
    z = zipfile.ZipFile(built_zip)
    info = json.loads(z.read("numba_cache/info.json"))
    assert info["digest"] == build_extension.source_digest(ROOT) and len(info["digest"]) == 16
    assert info["package"] == build_extension.INSTALLED_PACKAGE == "bl_ext.user_default.motion_effects"
    assert (info["cpu_name"], info["cpu_features"], info["platform"]) == ("generic", "", PLATFORM)
    files = [n for n in z.namelist() if n.startswith("numba_cache/") and not n.endswith(("/", "info.json"))]
    assert len(files) == info["files"] and sum(z.getinfo(n).file_size for n in files) == info["bytes"]
    # the kernel's own entry point and the effect stages are in it, as index and code
    assert any(n.startswith("numba_cache/tao_kernel/") and n.endswith(".nbc") for n in files), files
    assert any(n.startswith("numba_cache/effects/") and n.endswith(".nbi") for n in files), files


@pytest.mark.slow    # the build compiles the shipped numba cache unless build/ holds it
def test_built_zip_validates(built_zip):
    assert "Success" in build_extension.validate(built_zip)


_INSTALL_AND_RENDER = r'''
import json, os, sys
import bpy
import numpy as np

zip_path, out_dir = sys.argv[-2], sys.argv[-1]
for name in ("numba", "llvmlite", "embreex", "OpenImageIO"):
    try:
        __import__(name)
    except ImportError:
        pass
    else:
        raise SystemExit(f"test harness error: {name} importable before the install")

ext_dir = bpy.utils.user_resource('EXTENSIONS')
assert ext_dir.startswith(os.environ["BLENDER_USER_RESOURCES"]), ext_dir
bpy.ops.extensions.package_install_files(filepath=zip_path, repo='user_default', enable_on_install=True)
module = "bl_ext.user_default.motion_effects"
report = {"enabled": module in bpy.context.preferences.addons}
import numba, llvmlite, embreex, OpenImageIO
report["wheel_modules"] = {m.__name__: m.__file__ for m in (numba, llvmlite, embreex, OpenImageIO)}

# every function numba compiles from here on (a cache load is no compile: numba fires this event only
# after its cache missed)
compiled = []
class CompileListener(numba.core.event.Listener):
    def on_start(self, event):
        d = event.data["dispatcher"].py_func
        compiled.append(f"{d.__module__}.{d.__qualname__}")
    def on_end(self, event):
        pass
numba.core.event.register("numba:compile", CompileListener())
report["engines"] = sorted(getattr(e, "bl_idname", "") for e in bpy.types.RenderEngine.__subclasses__())

scene = bpy.context.scene
scene.render.engine = 'MOTION_EFFECTS'
scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 64, 48, 100
scene.render.image_settings.file_format = 'PNG'
scene.render.image_settings.color_mode = 'RGBA'
scene.render.film_transparent = True
bpy.context.preferences.edit.keyframe_new_interpolation_type = 'LINEAR'
cube = bpy.data.objects["Cube"]
cube.location = (-1.5, 0.0, 0.0)
cube.keyframe_insert("location", frame=1)
cube.location = (1.5, 0.0, 0.0)
cube.keyframe_insert("location", frame=19)
effect = cube.motion_effects.effects.add()
effect.type = 'MOTION_BLUR'
effect.window_past = 6.0
effect.window_future = 0.0
scene.frame_set(10)

def render(name):
    scene.render.filepath = os.path.join(out_dir, name)
    bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(scene.render.filepath + ".png")
    px = np.empty(len(img.pixels), dtype=np.float32)
    img.pixels.foreach_get(px)
    return px.reshape(img.size[1], img.size[0], 4)

with_fx = render("with_effect")
effect.enabled = False
without_fx = render("without_effect")
report["alpha_covered"] = int((with_fx[..., 3] > 0.0).sum())
report["pixels"] = int(with_fx.shape[0] * with_fx.shape[1])
report["partial_alpha"] = int(((with_fx[..., 3] > 0.02) & (with_fx[..., 3] < 0.98)).sum())
report["max_diff"] = float(np.abs(with_fx - without_fx).max())
setup = sys.modules[module + ".tao._numba"]
report["compiled"] = compiled
report["shipped"] = setup.SHIPPED
report["cpu"] = [numba.config.CPU_NAME, numba.config.CPU_FEATURES]
report["cache_dir"] = setup.CACHE_DIR
report["cache_files"] = sorted(os.path.relpath(os.path.join(d, f), os.path.join(setup.CACHE_DIR, setup.PACKAGE))
                               for d, _, fs in os.walk(setup.CACHE_DIR) for f in fs)
print("REPORT " + json.dumps(report))
'''


def _site_without_wheel_modules(tmp: pathlib.Path) -> pathlib.Path:
    import importlib.util
    bpy_dir = pathlib.Path(importlib.util.find_spec("bpy").submodule_search_locations[0])
    site = bpy_dir.parent
    sandbox = tmp / "site"
    sandbox.mkdir()
    for entry in site.iterdir():
        if entry.name.startswith(HIDDEN) or entry.name == "__pycache__" or entry.suffix == ".pth":
            continue
        (sandbox / entry.name).symlink_to(entry)
    return sandbox


@pytest.mark.slow    # a fresh Blender process installs the zip's wheels and loads every kernel
def test_install_into_fresh_user_dir_enable_and_render(built_zip, tmp_path):
    site = _site_without_wheel_modules(tmp_path)
    user = tmp_path / "user"
    env = dict(os.environ)
    env.update(BLENDER_USER_RESOURCES=str(user / "resources"), BLENDER_USER_CONFIG=str(user / "config"),
               BLENDER_USER_SCRIPTS=str(user / "scripts"), PYTHONPATH=str(site),
               NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"))
    script = tmp_path / "install_and_render.py"
    script.write_text(_INSTALL_AND_RENDER)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    # -S: no site-packages of the venv; sys.path is the stdlib plus the sandbox only.
    proc = subprocess.run([sys.executable, "-S", str(script), str(built_zip), str(out_dir)], env=env,
                          capture_output=True, text=True, timeout=900)
    m = re.search(r"^REPORT (.*)$", proc.stdout, re.M)
    assert proc.returncode == 0 and m, f"rc={proc.returncode}\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
    report = json.loads(m.group(1))
    assert report["enabled"], report
    assert "MOTION_EFFECTS" in report["engines"], report
    local = str(user / "resources" / "extensions" / ".local")
    for name, path in report["wheel_modules"].items():
        assert path.startswith(local), f"{name} imported from {path}, not from the extension's wheels"
    # The cube covers part of the frame (not nothing, not everything) ...
    assert 0 < report["alpha_covered"] < report["pixels"], report
    # ... a moving cube under a 6-frame box blur has a wide band of partial coverage ...
    assert report["partial_alpha"] > 20, report
    # ... and disabling the effect changes the image.
    assert report["max_diff"] > 0.1, report
    # The first render compiled nothing: every kernel came from the zip's numba cache, copied into the
    # (empty) user cache, and no cache file was written besides those copies and the copy's marker.
    assert report["shipped"] and report["shipped"]["digest"] == build_extension.source_digest(ROOT), report
    assert report["cpu"] == ["generic", ""], report
    assert report["compiled"] == [], report["compiled"]
    assert report["cache_dir"].startswith(str(tmp_path / "numba-cache")), report["cache_dir"]
    shipped = sorted(os.path.relpath(n, "numba_cache") for n in zipfile.ZipFile(built_zip).namelist()
                     if n.startswith("numba_cache/") and not n.endswith(("/", "info.json")))
    assert report["cache_files"] == sorted(shipped + [".seeded"]), set(report["cache_files"]) ^ set(shipped)
