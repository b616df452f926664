#!/usr/bin/env bash
# Screenshot of the native Rerun viewer on a recording, headless (Xvfb + Mesa lavapipe Vulkan).
# Needs: apt-get install -y xvfb mesa-vulkan-drivers ; the venv with rerun-sdk.
# Usage: docs/viewer_screenshot.sh RECORDING.rrd OUT.png
# docs/viewer.png was made with:
#   python scenarios/imaging.py --curves 160 --out /tmp/img160
#   docs/viewer_screenshot.sh /tmp/img160/recording.rrd docs/viewer.png
# (rerun --headless fails with "Failed to get render context"; the GL backend on llvmpipe lacks
#  R32Float render targets; Vulkan on lavapipe works.)
set -euo pipefail
rrd=$1; out=$2
display=:$((90 + RANDOM % 100))
Xvfb "$display" -screen 0 1920x1200x24 -nolisten tcp >/dev/null 2>&1 &
xvfb=$!
trap 'kill $xvfb' EXIT
sleep 1
raw=$(mktemp --suffix=.png)
DISPLAY=$display XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-/tmp} timeout 120 \
  rerun "$rrd" --bind 127.0.0.1 --port 0 --renderer vulkan --window-size 1600x1000 --screenshot-to "$raw" >/dev/null 2>&1
python - "$raw" "$out" <<'PY'
import sys
from PIL import Image
im = Image.open(sys.argv[1]).convert("RGB").resize((1600, 1000), Image.LANCZOS)
im.quantize(colors=256, method=Image.MEDIANCUT, dither=Image.NONE).save(sys.argv[2], optimize=True)
PY
rm -f "$raw"
echo "$out"
