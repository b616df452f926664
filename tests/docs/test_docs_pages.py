"""The documentation's generated pages are what their sources give, and the README stays a short guide."""

from __future__ import annotations

import importlib.util
import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def load_validation():
    spec = importlib.util.spec_from_file_location("validation", ROOT / "docs" / "validation.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_validation_page_is_generated_from_the_results():
    validation = load_validation()
    assert validation.PAGE.read_text(encoding="utf-8") == validation.render(), (
        "docs/validation.md is not what docs/results/ gives: run `python docs/validation.py`"
    )


def test_every_section_of_the_validation_page_has_its_results():
    text = load_validation().render()
    assert "Not measured yet" not in text, "a results file in docs/results/ is missing"


def test_validation_numbers_come_from_the_json(tmp_path, monkeypatch):
    """A number changed in a result file changes the page (nothing on it is typed)."""
    validation = load_validation()
    frf = validation.load("frf")
    frf["x"]["f_n_hz"] = 123.456
    monkeypatch.setattr(validation, "load", lambda name: frf if name == "frf" else None)
    assert "| resonance (Hz) | 123.46 |" in validation.frf_section()


def test_the_readme_is_short():
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 200, f"README.md has {len(lines)} lines; the guide belongs in docs/"


def test_the_readme_quick_start_is_its_first_two_shell_blocks():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```bash\n(.*?)\n```", text, re.S)
    assert blocks[:2] == [
        'pip install ".[imaging]" && python scenarios/imaging.py',
        'pip install ".[test]" && python -m pytest',
    ]


def test_no_issue_numbers_or_session_dates_in_the_code():
    """What the project's history says goes into CHANGELOG.md, not into code, docstrings or tests."""
    out = subprocess.run(
        [
            "grep",
            "-rnE",
            r"[Ii]ssue [0-9]+|20[0-9]{2}-[0-9]{2}-[0-9]{2}",
            "--include=*.py",
            "twin",
            "controllers",
            "scenarios",
            "tests",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    hits = [line for line in out.stdout.splitlines() if not line.startswith("tests/docs/test_docs_pages.py")]
    assert not hits, "\n".join(hits[:20])


def test_no_measurement_logs_of_this_machine_in_the_code():
    """Timings belong to the benchmarks that measure them, not to docstrings or comments."""
    out = subprocess.run(
        ["grep", "-rniE", r"this machine|[0-9]-core machine|[0-9] cores\)|on this project's", "--include=*.py"]
        + ["twin", "controllers"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert not out.stdout, out.stdout[:2000]


def test_no_session_dates_or_load_averages_in_the_guide():
    pages = sorted((ROOT / "docs" / "guide").glob("*.md")) + [ROOT / "README.md"]
    bad = []
    for page in pages:
        for n, line in enumerate(page.read_text(encoding="utf-8").splitlines(), 1):
            if re.search(r"20[0-9]{2}-[0-9]{2}-[0-9]{2}|load average|[Ii]ssue [0-9]+", line):
                bad.append(f"{page.relative_to(ROOT)}:{n}: {line.strip()[:100]}")
    assert not bad, "\n".join(bad)
