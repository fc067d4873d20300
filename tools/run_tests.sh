#!/usr/bin/env bash
# The whole test suite (README command).  Sets up .venv with the pinned dependencies on first use.
# Extra arguments go to pytest instead of the default `tests` (e.g. tests/test_demo.py -x).
# Exit code is pytest's: 0 all passed, 1 failures, 5 no tests collected, ...
set -euo pipefail
cd "$(dirname "$0")/.."
source tools/venv.sh
if [ "$#" -eq 0 ]; then set -- tests; fi
exec python -m pytest -q "$@"
