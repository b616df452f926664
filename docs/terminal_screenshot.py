"""Render what a terminal shows during a run as a PNG: every phase's last bar, in order, then the
summary line (the run is made in a pseudo-terminal, as a user's).

    python docs/terminal_screenshot.py                                  # docs/terminal.png, the quick run
    python docs/terminal_screenshot.py --out /tmp/t.png -- --freq-hz 5  # another run's arguments
    python docs/terminal_screenshot.py --checkout OTHER --out o.png     # the same run from another checkout
"""

from __future__ import annotations

import argparse
import os
import re
import select
import struct
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
COLS = 110


def run_in_terminal(script: Path, args: list[str], cols: int = COLS) -> tuple[int, list[tuple[float, str]]]:
    """Run ``script`` with stdin, stdout and stderr on a pseudo-terminal of ``cols`` columns (as a
    user's terminal); returns its exit status and what it wrote, as (seconds since its start, text)
    chunks. The tests read a run's progress with it too."""
    import fcntl
    import pty
    import termios

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 30, cols, 0, 0))
    t0 = time.perf_counter()
    p = subprocess.Popen(
        [sys.executable, str(script), *args],
        stdin=slave,
        stdout=slave,
        stderr=slave,
        close_fds=True,
        cwd=script.parent.parent,
    )
    os.close(slave)
    chunks = []
    try:
        while True:
            ready, _, _ = select.select([master], [], [], 0.05)
            if ready:
                try:
                    data = os.read(master, 65536)
                except OSError:  # the child closed the terminal
                    break
                if not data:
                    break
                chunks.append((time.perf_counter() - t0, data.decode("utf-8", "replace")))
            elif p.poll() is not None:
                break
    finally:
        os.close(master)
        rc = p.wait(timeout=600)
    return rc, chunks


#: a terminal's control sequence (e.g. tqdm's cursor up, ESC [ A, after a bar drawn below another)
CSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")


def without_cursor_moves(text: str) -> str:
    """``text`` without the terminal's control sequences (the cursor movements of nested bars)."""
    return CSI.sub("", text)


def screens(text: str) -> list[str]:
    """The last state of every bar (the frame before each clearing), then the lines that stayed."""
    shown, last = [], ""
    for part in re.split(r"(\r|\n)", without_cursor_moves(text)):
        if part in ("\r", ""):
            continue
        if part == "\n":
            if last.strip():
                shown.append(last.rstrip())
            last = ""
            continue
        if not part.strip():  # a bar cleared: keep its last state
            if last.strip():
                shown.append(last.rstrip() + "   (cleared)")
            last = ""
        else:
            last = part
    if last.strip():
        shown.append(last.rstrip())
    out = []
    for line in shown:  # one line per phase: a bar's successive states keep only the last
        label = re.split(r":\s+\d+%|\s\(\d\d:\d\d\)", line)[0]
        if out and re.split(r":\s+\d+%|\s\(\d\d:\d\d\)", out[-1])[0] == label:
            out[-1] = line
        else:
            out.append(line)
    return out


def render(lines: list[str], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h = 0.22 * (len(lines) + 2)
    fig = plt.figure(figsize=(COLS * 0.085, h), facecolor="#1e1e1e")
    fig.text(0.01, 1 - 0.11 / h, title, color="#9cdcfe", family="monospace", fontsize=9, va="top")
    for i, line in enumerate(lines):
        fig.text(0.01, 1 - (0.33 + 0.22 * i) / h, line, color="#d4d4d4", family="monospace", fontsize=9, va="top")
    fig.savefig(path, dpi=110, facecolor=fig.get_facecolor())
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "terminal.png")
    p.add_argument("--checkout", type=Path, default=ROOT, help="the source checkout to run (default this one)")
    p.add_argument("args", nargs="*", help="the run's arguments (default --quick --out a temporary folder)")
    a = p.parse_args(argv)
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        args = a.args or ["--quick", "--out", f"{tmp}/run"]
        _, chunks = run_in_terminal(a.checkout / "scenarios" / "imaging.py", args)
    text = "".join(t for _, t in chunks)
    import textwrap

    lines = [w for line in screens(text) for w in (textwrap.wrap(line, COLS, subsequent_indent="  ") or [""])]
    shown = [x for i, x in enumerate(args) if x != "--out" and (i == 0 or args[i - 1] != "--out")]
    render(lines, a.out, f"$ python scenarios/imaging.py {' '.join(shown)}")
    print(f"{len(lines)} lines -> {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
