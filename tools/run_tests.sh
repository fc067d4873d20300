#!/usr/bin/env bash
# Sets up .venv with the pinned dependencies (first run only) and runs the whole test suite.
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
cd "$here"
source tools/venv.sh
python -m pytest -q tests "$@"
