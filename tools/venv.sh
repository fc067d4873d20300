# Sourced (`source tools/venv.sh` from the repository root): creates .venv with Python 3.11 and the
# pinned requirements-test.txt on first use (or when that file changes), then activates it.
# Python 3.11 because the bpy 5.0 module (and Blender 4.2-5.0 itself) is CPython 3.11 only.
_me_py="${PYTHON:-python3.11}"
if ! command -v "$_me_py" >/dev/null 2>&1; then _me_py=python3; fi
if ! "$_me_py" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; then
  echo "tools/venv.sh: need Python 3.11 (bpy 5.0 is built for it); '$_me_py' is $("$_me_py" --version 2>&1)." \
       "Install python3.11 or set PYTHON=/path/to/python3.11." >&2
  return 1 2>/dev/null || exit 1
fi
# ME_BPY=4.2.23 (say) makes a second environment, .venv-bpy4.2.23, with that bpy instead of the pinned
# one: CI runs the bpy tests there too (Blender 4.2 LTS is the oldest version the manifest claims).
_me_venv=".venv"
_me_req="requirements-test.txt"
if [ -n "${ME_BPY:-}" ]; then
  _me_venv=".venv-bpy${ME_BPY}"
  _me_req="$_me_venv/requirements.txt"
  mkdir -p "$_me_venv"
  sed "s/^bpy==.*/bpy==${ME_BPY}/" requirements-test.txt > "$_me_req"
fi
# One stamp per requirements text (its checksum in the name): a changed pin installs into the existing
# environment, and checkouts of different requirements sharing one environment each keep their stamp.
_me_stamp="$_me_venv/.requirements-test.$(cksum < "$_me_req" | cut -d' ' -f1).txt"
if [ ! -x "$_me_venv/bin/python" ] || ! cmp -s "$_me_req" "$_me_stamp"; then
  _me_t0=$(date +%s)
  echo "tools/venv.sh: installing $_me_req into $_me_venv (first run, or its pins changed) ..." >&2
  # python -m venv refuses a symlinked directory; an existing environment needs only the install.
  if [ ! -x "$_me_venv/bin/python" ]; then "$_me_py" -m venv "$_me_venv"; fi
  # The stamp is written only after a complete install, so an interrupted one is redone next time.
  "$_me_venv/bin/python" -m pip install -q -r "$_me_req"
  cp "$_me_req" "$_me_stamp"
  echo "tools/venv.sh: $_me_venv ready in $(( $(date +%s) - _me_t0 )) s" >&2
fi
source "$_me_venv/bin/activate"
# numba's on-disk cache (cache=True kernels) must be writable; the package directory may not be.
export NUMBA_CACHE_DIR="${NUMBA_CACHE_DIR:-$PWD/$_me_venv/numba-cache}"
mkdir -p "$NUMBA_CACHE_DIR"
unset _me_py _me_stamp _me_t0 _me_venv _me_req
