#!/usr/bin/env bash
# README command: set up .venv with the pinned dependencies (first run only) and render the demo
# (frame 10) to out/demo.png, out/demo.exr (multi-layer) and out/demo.blend.
# Extra arguments go to tools/demo_scene.py (e.g. --resolution 480 270, --output out/small).
set -euo pipefail
cd "$(dirname "$0")/.."
t0=$(date +%s)
source tools/venv.sh
python tools/demo_scene.py --output out/demo "$@"
echo "render_demo: done in $(( $(date +%s) - t0 )) s" >&2
