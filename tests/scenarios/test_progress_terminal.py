"""The main job in a terminal (a pseudo-terminal): every phase labelled, no bar's total changing, the
bars cleared before the one-line summary."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

pytest.importorskip("pty")

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scenarios" / "imaging.py"
sys.path.insert(0, str(ROOT / "docs"))
from terminal_screenshot import run_in_terminal as _run_in_terminal, without_cursor_moves  # noqa: E402

BAR = re.compile(r"^(?P<label>.+?):\s+\d+%\|.*\|\s*(?P<n>\d+)/(?P<total>\d+) ")
STEP = re.compile(r"^(?P<label>.+?):? \(\d\d:\d\d\)$")


def run_in_terminal(*args, cols: int = 120) -> tuple[int, list[tuple[float, str]]]:
    """The main job in a pseudo-terminal of ``cols`` columns (docs/terminal_screenshot.py): its exit
    status and what it wrote, as (seconds since the start, text) chunks."""
    return _run_in_terminal(SCRIPT, list(args), cols=cols)


def frames(chunks) -> list[tuple[float, str]]:
    """Every redraw of a terminal line: the text between carriage returns and newlines, without the
    cursor movements, timed."""
    out = []
    for t, text in chunks:
        out += [(t, without_cursor_moves(part)) for part in re.split(r"[\r\n]", text)]
    return out


def base(label: str) -> str:
    """A phase's own label, without the item that a step added (``exports: image.gwy`` -> ``exports``)."""
    return label.split(": ")[0] if label.startswith(("exports", "figures")) else label


def phases_and_totals(chunks):
    seen, totals = [], {}
    for _, f in frames(chunks):
        m = BAR.match(f.strip()) or STEP.match(f.strip())
        if not m:
            continue
        label = base(m.group("label"))
        if not seen or seen[-1] != label:
            seen.append(label)
        if "total" in m.groupdict() and m.group("total") is not None:
            totals.setdefault(label, set()).add(int(m.group("total")))
    return seen, totals


def test_every_phase_is_labelled_totals_fixed_bars_cleared_before_the_summary(tmp_path):
    rc, chunks = run_in_terminal("--quick", "--out", str(tmp_path / "q"))
    assert rc == 0, "".join(t for _, t in chunks)
    seen, totals = phases_and_totals(chunks)
    expected = [
        "checking the configuration",
        "loading rerun-sdk",
        "loading python-control",
        "planning the scan",
        "building the MuJoCo stage",
        "lever + contact pass (auto)",
        "mapping the samples to images",
        "image metrics",
        "exports",
        "recording: logging the run",
        "figures",
        "recording: writing the last data",
    ]
    assert [p for p in seen if p in expected] == expected, seen
    for label, ts in totals.items():
        assert len(ts) == 1, f"{label}: its total changed: {sorted(ts)}"
    assert totals["exports"] == {4} and totals["figures"] == {2}
    text = "".join(t for _, t in chunks)
    before, line = text.rsplit("imaging: ", 1)
    tail = re.split(r"\n", before)[-1]  # what the terminal line held before the summary was printed
    assert tail.split("\r")[-1] == "" and all(not seg.strip() for seg in tail.split("\r")[-2:]), repr(tail[-200:])
    assert line.startswith("cav fast") and "->" in line


@pytest.mark.slow
def test_the_default_run_never_leaves_the_terminal_without_a_label_for_a_second(tmp_path):
    """The default run (8.5 s simulated): from the first line on, a cleared line is followed by the next
    phase's label within 1 s, and the first label appears within 1.5 s of the command's start."""
    rc, chunks = run_in_terminal("--out", str(tmp_path / "d"))
    assert rc == 0, "".join(t for _, t in chunks)
    fr = [(t, f) for t, f in frames(chunks)]
    first = next(t for t, f in fr if BAR.match(f.strip()) or STEP.match(f.strip()))
    assert first <= 1.5, f"first progress line after {first:.2f} s"
    blank_since = None
    for t, f in fr:
        if not f.strip():
            blank_since = t if blank_since is None else blank_since
        else:
            if blank_since is not None:
                assert t - blank_since <= 1.0, f"no label for {t - blank_since:.2f} s before {f.strip()[:60]!r}"
            blank_since = None
