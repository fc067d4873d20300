"""Shared by the bench/ scripts: import the repository as the package `motion_effects` (as the tests do)
and describe the machine a figure was measured on (figures on this shared 2-core machine mean little
without the cores and the load)."""
from __future__ import annotations

import importlib.util
import os
import pathlib
import platform
import statistics
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
PKG = "motion_effects"


def load_package():
    if PKG not in sys.modules:
        spec = importlib.util.spec_from_file_location(PKG, ROOT / "__init__.py",
                                                      submodule_search_locations=[str(ROOT)])
        module = importlib.util.module_from_spec(spec)
        sys.modules[PKG] = module
        spec.loader.exec_module(module)
    return sys.modules[PKG]


def machine() -> str:
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    try:
        load = "load average %.1f %.1f %.1f" % os.getloadavg()
    except OSError:
        load = "load average unknown"
    return f"{platform.platform()}, Python {platform.python_version()}, {cpu}, {cores} cores available, {load}"



def _median_seconds(work, runs: int) -> float:
    ts = []
    for _ in range(runs):
        t0 = time.perf_counter()
        work()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def baseline_seconds(runs: int = 5) -> float:
    """A fixed single-threaded numpy workload (sort of 2M floats): median seconds.  Measured at the
    start and the end of a benchmark, it says how fast the shared machine ran meanwhile (the same
    code has run twice as long here from one hour to the next)."""
    import numpy as np
    x = np.random.default_rng(0).random(2_000_000)
    return _median_seconds(lambda: np.sort(x), runs)


def fresh_memory_seconds(runs: int = 5) -> float:
    """Median seconds to write one value into every 4 KiB page of 256 MiB freshly allocated: the page
    faults that the kernel's result arrays take, whose cost on this virtual machine moves more than
    its arithmetic does."""
    import numpy as np

    def touch():
        np.empty(1 << 25)[::512] = 1.0
    return _median_seconds(touch, runs)


def run_script_child(script: str, args, what: str) -> dict:
    """Run `script` (python -c) in a child process with args, in this environment, and return the
    JSON dict it printed on its line starting with 'RESULT '; RuntimeError naming `what` (with the
    tails of its output) when it printed none."""
    import json
    import subprocess
    p = subprocess.run([sys.executable, "-c", script, *[str(a) for a in args]], capture_output=True, text=True,
                       env=dict(os.environ))
    for line in p.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    raise RuntimeError(f"{what}: no result\n{p.stdout[-2000:]}\n{p.stderr[-4000:]}")
