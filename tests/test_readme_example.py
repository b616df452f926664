"""The README's Python example runs as written (from the repository root) and prints the quick
image's metrics; what it saves is the imaging scenario's files."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def readme_example() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    m = re.search(r"<!-- python-example:[^>]*-->\s*```python\n(.*?)```", text, re.S)
    assert m, "README.md has no python-example block"
    return m.group(1)


def test_the_readme_python_example_runs_as_written(tmp_path):
    code = readme_example()
    assert len([ln for ln in code.splitlines() if ln.strip()]) <= 5
    work = tmp_path / "repo"
    work.mkdir()
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    out = subprocess.run([sys.executable, "-c", code], cwd=work, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    printed = out.stdout
    step = float(re.search(r"'step_height_nm': ([0-9.]+)", printed).group(1))
    assert abs(step - 20.0) < 1.0  # TGQ1's 20 nm step
    assert "'ssim'" in printed and "'height_rms_error_nm'" in printed
    saved = sorted(p.name for p in (work / "runs" / "python-example").iterdir())
    assert saved == [
        "image.gsf",
        "image.gwy",
        "image.nxs",
        "image.png",
        "image_planned.png",
        "quality.json",
        "samples.gxyzf",
    ]
