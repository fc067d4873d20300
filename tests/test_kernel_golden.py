"""The trace kernel's output, bit for bit, on fixed workloads (bench/kernel_bits.py): a change to the
kernel that claims the same bits must leave every Segments field's digest as recorded in
tests/golden/kernel_bits.json.  A deliberate change of the output rewrites that file with
`python bench/kernel_bits.py --write` and says why in its commit."""
import importlib.util
import json
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("kernel_bits", ROOT / "bench" / "kernel_bits.py")
kernel_bits = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(kernel_bits)

GOLDEN = json.loads(kernel_bits.GOLDEN.read_text())


@pytest.fixture(scope="module")
def digests():
    return kernel_bits.digests()


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_kernel_output_has_the_recorded_bits(digests, name):
    assert kernel_bits.compare({name: digests[name]}, {name: GOLDEN[name]}) == []


def test_golden_file_covers_every_workload(digests):
    assert sorted(digests) == sorted(GOLDEN)
    # the workloads reach the kernel's special paths: the near plane cuts, several samples per pixel
    assert GOLDEN["near_plane"]["n"] > 0 and GOLDEN["ball_spp3_merge1_ends1"]["n"] > 0


def test_compare_names_the_field_that_differs():
    a = {"w": {"n": 1, "t0": "aa", "face": "bb"}}
    b = {"w": {"n": 1, "t0": "ab", "face": "bb"}}
    assert kernel_bits.compare(a, b) == ["w.t0: aa != ab"]
