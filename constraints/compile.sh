#!/usr/bin/env bash
# Regenerate the constraints (lock) files from pyproject.toml's ranges, with uv's resolver:
#   constraints/tested.txt  the newest releases the ranges allow (what CI's main job installs;
#                           commit it after a green CI so it names the set that passed)
#   constraints/oldest.txt  the lowest version of every direct dependency (CI's smoke check)
# Usage: bash constraints/compile.sh   (needs `pip install uv`)
set -euo pipefail
cd "$(dirname "$0")/.."
py=3.11  # the Python CI runs (requires-python's lower bound)
common=(pyproject.toml --extra test --python-version "$py" --annotation-style line --quiet
        --custom-compile-command "bash constraints/compile.sh")
uv pip compile "${common[@]}" -o constraints/tested.txt
uv pip compile "${common[@]}" --resolution lowest-direct -o constraints/oldest.txt
echo "constraints: wrote constraints/tested.txt and constraints/oldest.txt"
