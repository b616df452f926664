#!/usr/bin/env bash
# Regenerate the constraints (lock) files from pyproject.toml's ranges:
#   constraints/tested.txt  the newest releases the ranges allow, exactly as CI's main job installs
#                           them: pip's resolver in a fresh venv (`pip install ".[test,docs]"`), then
#                           `pip freeze`. pip and uv can pick different, equally valid sets (with
#                           AFMReader: pip keeps psutil 7 and takes pySPM 0.2.23, uv takes pySPM
#                           0.6.3 with psutil 5.9), and CI compares against pip's. Commit it after
#                           a green CI so it names the set that passed.
#   constraints/oldest.txt  the lowest version of every direct dependency (CI's smoke check),
#                           with uv's resolver (`--resolution lowest-direct`; needs `pip install uv`)
# Usage: bash constraints/compile.sh
set -euo pipefail
cd "$(dirname "$0")/.."
py=3.11  # the Python CI runs (requires-python's lower bound)
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
python3 -m venv "$tmp/venv"
"$tmp/venv/bin/python" -m pip install --quiet --upgrade pip >/dev/null 2>&1 || true
"$tmp/venv/bin/python" -m pip install --quiet ".[test,docs]" 2>&1 | grep -v "^WARNING: Location" || true
{
  echo "# The newest set pyproject.toml's ranges allow, as pip installs it for \`pip install \".[test,docs]\"\`"
  echo "# (Python $("$tmp/venv/bin/python" -c 'import platform; print(platform.python_version())')); written by: bash constraints/compile.sh"
  "$tmp/venv/bin/python" -m pip freeze --exclude afm-twin | grep -v "^-e " | LC_ALL=C sort -f
} > constraints/tested.txt
uv pip compile pyproject.toml --extra test --python-version "$py" --annotation-style line --quiet \
  --custom-compile-command "bash constraints/compile.sh" --resolution lowest-direct -o constraints/oldest.txt
echo "constraints: wrote constraints/tested.txt ($(grep -c '==' constraints/tested.txt) packages) and constraints/oldest.txt"
