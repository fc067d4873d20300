# Sourced: creates .venv (Python 3.11) with requirements-test.txt on first use, then activates it.
py="${PYTHON:-python3.11}"
if ! command -v "$py" >/dev/null 2>&1; then py=python3; fi
stamp=".venv/.requirements-test.txt"
if [ ! -x .venv/bin/python ] || ! cmp -s requirements-test.txt "$stamp"; then
  "$py" -m venv .venv
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -r requirements-test.txt
  cp requirements-test.txt "$stamp"
fi
source .venv/bin/activate
export NUMBA_CACHE_DIR="${NUMBA_CACHE_DIR:-$PWD/.venv/numba-cache}"
