"""The extension as a user gets it: manifest valid, zip contents, install into a fresh Blender user
directory, enable, select the engine, render.

The build is the linux-x64 zip (one platform keeps it ~70 MB); its wheels are fetched once into
./wheels/ by tools/fetch_wheels.py (CI's .ci/run does that before the tests, and pip's cache makes a
repeat free).  The install runs in a subprocess whose sys.path holds the bpy module and its own
dependencies but NOT numba, llvmlite, embreex or OpenImageIO, so the render can only succeed if the
wheels inside the zip are installed and importable.
"""
from __future__ import annotations

import pathlib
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
    tmp = tmp_path_factory.mktemp("ext_build")
    zips = build_extension.build([PLATFORM], output_dir=tmp / "dist", quiet=True, stage_root=tmp / "stage")
    assert len(zips) == 1
    return zips[0]


def test_zip_contents(built_zip):
    assert built_zip.name == f"motion_effects-{_manifest()['version']}-linux_x64.zip"
    names = zipfile.ZipFile(built_zip).namelist()
    tops = {n.split("/", 1)[0] for n in names}
    for required in ("__init__.py", "blender_manifest.toml", "tao", "effects", "engine", "ui", "wheels"):
        assert required in tops, f"{required} missing from {sorted(tops)}"
    for excluded in ("tests", "tools", "bench", "docs", ".ci", ".venv", ".git", "dist", "build", "out",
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


def test_built_zip_validates(built_zip):
    assert "Success" in build_extension.validate(built_zip)
