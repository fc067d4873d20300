#!/usr/bin/env bash
# The accuracy report in one command: sets up .venv (tools/venv.sh, pinned requirements-test.txt),
# adds the plotting pins of bench/requirements-bench.txt (matplotlib, for the report only), then runs
# bench/accuracy.py, which rewrites docs/ACCURACY.md, docs/accuracy_*.png and
# docs/accuracy_results.json.  Extra arguments go to bench/accuracy.py (e.g. --quick, --out DIR).
set -euo pipefail
cd "$(dirname "$0")/.."
source tools/venv.sh
_stamp=".venv/.requirements-bench.txt"
if ! cmp -s bench/requirements-bench.txt "$_stamp"; then
  echo "bench/run_report.sh: installing bench/requirements-bench.txt into .venv ..." >&2
  # requirements-test.txt as constraints: the plotting stack must not move numpy off its pin (pip
  # takes no extras in a constraint, e.g. dask[distributed]: the pins without them)
  python -m pip install -q -r bench/requirements-bench.txt -c <(sed -E 's/\[[^]]*\]//' requirements-test.txt)
  cp bench/requirements-bench.txt "$_stamp"
fi
t0=$(date +%s)
# Blender's render log lines ("Fra:", "Saved:") are noise here; the report's own lines are kept.
python -u bench/accuracy.py "$@" 2>&1 | grep --line-buffered -v -E '^Fra:|Saved: |^ Time:|\| INFO' || true
test "${PIPESTATUS[0]}" -eq 0
echo "bench/run_report.sh: done in $(( $(date +%s) - t0 )) s" >&2
